"""Studio main flow, in process, driven over the websocket like a browser: default scene, retrieval +
transfer, click-to-correct the contact, session save/reload, add to memory, a short rollout."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.viser_client import studio_tab_for, wait_until


@pytest.fixture()
def studio_tab(workspace, tmp_path):
    with studio_tab_for(workspace, tmp_path / "sessions", autosave_s=0.5) as tab:
        yield tab


def _transferred(tab):
    """Wait for the default scene, press Retrieve and wait for its transfer; the transfer and the scene's
    object cloud (M, 3)."""
    st, b, ctx, panels = tab
    wait_until(lambda: ctx.state.scene is not None, what="default scene")
    b.click(panels["memory"].retrieve_button)
    wait_until(lambda: ctx.state.transfer is not None, timeout=180, what="transfer")
    scene = ctx.state.scene
    return ctx.state.transfer, scene.point_cloud(scene.mask > 0)


def test_main_flow(studio_tab):
    st, b, ctx, panels = studio_tab
    assert not ctx.errors, ctx.errors  # every panel built
    wait_until(lambda: ctx.state.scene is not None, what="default scene")
    assert ctx.state.session.task == "OpenDoor"

    # retrieval + transfer from the memory tab
    b.click(panels["memory"].retrieve_button)
    wait_until(lambda: ctx.state.transfer is not None, timeout=180, what="transfer")
    res = ctx.state.transfer
    scores = [r.score for r in res.retrieved]
    assert scores == sorted(scores, reverse=True) and len(scores) == 2
    assert np.allclose(res.tau[0], res.c3d, atol=1e-6)
    assert "source" in panels["memory"].hits.content

    # click the cloud: a ray from the camera through an object point 4 cm from the transferred contact
    scene = ctx.state.scene
    obj = scene.point_cloud(scene.mask > 0)
    d = np.linalg.norm(obj - res.c3d, axis=1)
    target = obj[np.argmin(np.abs(d - 0.04))]
    origin = scene.cam_to_world[:3, 3]
    b.click_scene(origin, target - origin)
    wait_until(lambda: ctx.state.transfer is not res and ctx.state.transfer.overridden, timeout=60, what="corrected transfer")
    new = ctx.state.transfer
    assert np.linalg.norm(new.c3d - target) < 0.01
    assert np.allclose(new.tau[0], new.c3d, atol=1e-6)
    assert ctx.state.session.contact_override == pytest.approx(new.c3d.tolist())

    # save, change, reload the session
    sp = panels["session"]
    b.set_value(sp.name, "flow-test")
    wait_until(lambda: sp.name.value == "flow-test")
    b.click(sp.save_button)
    path = ctx.config.sessions_dir / "flow-test.json"
    wait_until(path.exists, what="session file")
    saved = json.loads(path.read_text())
    assert saved["contact_override"] == pytest.approx(new.c3d.tolist())
    assert saved["source_entry"] == new.source.id
    ctx.state.session.contact_override = None
    wait_until(lambda: "flow-test" in sp.known.options)
    b.set_value(sp.known, "flow-test")
    wait_until(lambda: sp.known.value == "flow-test")
    b.click(sp.load_button)
    wait_until(lambda: "restored" in sp.info.content, timeout=120, what="session reload")
    assert ctx.state.session.contact_override == pytest.approx(new.c3d.tolist())
    wait_until(lambda: ctx.state.transfer is not None, timeout=120, what="transfer restored from the session")
    assert np.allclose(ctx.state.transfer.c3d, new.c3d, atol=1e-6)

    # a confirmed correction becomes a memory entry
    before = len(panels["memory"].memory)
    b.set_value(sp.confirm, True)
    wait_until(lambda: sp.confirm.value)
    b.click(sp.add_button)
    wait_until(lambda: len(panels["memory"].memory) == before + 1 or ctx.errors, what="new memory entry")
    assert not ctx.errors, ctx.errors
    assert any(e.origin == "studio:flow-test" for e in panels["memory"].memory)

    # a corrupt session file gives a message, not a crash
    (ctx.config.sessions_dir / "broken.json").write_text("{oops")
    sp.known.options = sp._options()
    b.set_value(sp.known, "broken")
    wait_until(lambda: sp.known.value == "broken")
    n_err = len(ctx.errors)
    b.click(sp.load_button)
    wait_until(lambda: len(ctx.errors) > n_err)
    assert "broken.json" in ctx.errors[-1] and "not valid JSON" in ctx.errors[-1]


def test_short_rollout_with_the_expert(studio_tab):
    st, b, ctx, panels = studio_tab
    wait_until(lambda: ctx.state.scene is not None, what="default scene")
    rp = panels["rollout"]
    b.set_value(rp.controller, "scripted expert (oracle)")
    b.set_value(rp.max_steps, "40")
    wait_until(lambda: rp.controller.value.startswith("scripted") and rp.max_steps.value == "40")
    b.click(rp.run_button)
    wait_until(lambda: ctx.state.rollout is not None, timeout=300, what="rollout result")
    res = ctx.state.rollout
    assert res.error is None, res.error
    assert res.steps <= 40 and len(res.joints) == res.steps + 1
    assert res.rrd and __import__("os").path.getsize(res.rrd) > 1000
    assert not rp.replay.disabled
    assert "steps" in rp.result.content



@pytest.mark.slow  # ~11 s: trains a tiny policy, then samples it through the studio
def test_guided_and_unguided_samples(studio_tab, tiny_policy):
    st, b, ctx, panels = studio_tab
    wait_until(lambda: ctx.state.scene is not None, what="default scene")
    b.click(panels["memory"].retrieve_button)
    wait_until(lambda: ctx.state.transfer is not None, timeout=180, what="transfer")
    sp = panels["samples"]
    b.set_value(sp.n, 3)
    b.set_value(sp.theta, 0.5)
    wait_until(lambda: sp.n.value == 3 and sp.theta.value == 0.5)
    b.click(sp.draw_button)
    wait_until(lambda: ctx.state.samples or ctx.errors, timeout=120, what="samples")
    assert not ctx.errors, ctx.errors
    guided, unguided = ctx.state.samples["guided"], ctx.state.samples["unguided"]
    assert guided.action_full.shape[0] == 3 and guided.trace.tcp.shape[1:3] == (3, guided.action_full.shape[1])
    assert not sp.step.disabled and sp.step.max == guided.trace.samples.shape[0] - 1
    # the studio slider walks the denoising steps; guidance was active somewhere with theta = 0.5 m
    b.set_value(sp.step, 0)
    wait_until(lambda: "step 0/" in sp.info.content)
    assert bool(guided.trace.active.any())
    assert not np.allclose(guided.action_full.numpy(), unguided.action_full.numpy())
    assert ctx.state.session.settings["theta"] == 0.5


def test_ambiguous_transfer_shows_candidates_and_a_click_uses_one(studio_tab):
    """An ambiguous transfer draws its other candidate parts as markers; clicking one makes it the contact."""
    from afford_studio.affordance.pipeline import PartCandidate

    st, b, ctx, panels = studio_tab
    res, obj = _transferred(studio_tab)
    scene = ctx.state.scene
    other = obj[np.argmin(np.abs(np.linalg.norm(obj - res.c3d, axis=1) - 0.08))]  # a point 8 cm away
    res.ambiguous = True
    res.candidates = [PartCandidate(0, 1.0, np.asarray(res.c3d), np.zeros(2), {"kind": "door"}),
                      PartCandidate(1, 0.98, np.asarray(other), np.zeros(2), {"kind": "door"})]
    panels["memory"]._set_result(res)
    assert "ambiguous transfer" in panels["memory"].hits.content and "candidate 2" in panels["memory"].hits.content
    origin = scene.cam_to_world[:3, 3]
    b.click_node("/contact/candidate_1", ctx.client.client_id, origin, other - origin)
    wait_until(lambda: ctx.state.transfer is not res and ctx.state.transfer.overridden, timeout=60,
               what="transfer moved to the clicked candidate")
    assert np.linalg.norm(ctx.state.transfer.c3d - other) < 0.01


def test_click_preview_then_recomputed_and_the_latest_click_wins(studio_tab):
    """A click draws its contact and the trajectory moved onto it at once (a preview); while a correction is
    being recomputed, further clicks coalesce: only the latest one runs next, and the preview goes when the
    recomputed transfer arrives."""
    import threading

    from web_panels import resources

    st, b, ctx, panels = studio_tab
    first, obj = _transferred(studio_tab)
    d = np.linalg.norm(obj - first.c3d, axis=1)
    targets = [obj[np.argmin(np.abs(d - r))] for r in (0.03, 0.05, 0.07)]

    pipe = resources.pipeline(ctx.resources)
    gate, calls, real = threading.Event(), [], pipe.override

    def held(base, **kw):  # the recomputation waits until the test lets it go
        calls.append(kw)
        gate.wait(60)
        return real(base, **kw)

    pipe.override = held
    try:
        cp = panels["contact"]
        for t in targets:
            cp.set_contact(t, how="test")
            # the preview is there before any recomputation finished: marker at the click, trajectory moved onto it
            pv = ctx.state.preview
            assert pv is not None and np.allclose(pv["c3d"], t)
            assert np.allclose(pv["tau"] - pv["tau"][0], first.tau - first.tau[0]) and np.allclose(pv["tau"][0], t)
            assert ctx.state.transfer is first
        wait_until(lambda: len(calls) == 1, what="first recomputation started")
        gate.set()
        wait_until(lambda: len(ctx.state.history) == 3 and ctx.jobs["Correct contact"].done(), timeout=60,
                   what="the first and the latest click recomputed")
    finally:
        pipe.override = real
    assert len(calls) == 2  # the middle click was superseded
    assert np.allclose(calls[0]["contact"], targets[0]) and np.allclose(calls[1]["contact"], targets[2])
    assert np.linalg.norm(ctx.state.transfer.c3d - targets[2]) < 0.01
    assert ctx.state.preview is None
    assert "Contact preview" in ctx.timings
