"""The 3D view is a function of the tab's state and never drops a layer: after a double-clicked Run, a second
rollout, a session loaded twice and a scene reloaded, the browser's scene tree (rebuilt from the websocket
messages it received, ``tests.viser_client.ClientScene``) holds the object's meshes at the rollout state and
the scene cloud without the object's own points, or, with no rollout, the cloud with them."""

from __future__ import annotations

import pytest

from tests.viser_client import settle, studio_tab_for, wait_until


@pytest.fixture()
def studio_tab(workspace, tmp_path):
    with studio_tab_for(workspace, tmp_path / "sessions", autosave_s=3600, live_fps=20.0,
                        max_points=10**7) as tab:  # every point sent: the counts tell whether the object's are in
        yield tab


def _settled(b, ctx, quiet_s: float = 0.6, timeout: float = 30.0) -> None:
    """Wait until no job runs and the browser has received nothing for ``quiet_s``."""
    wait_until(lambda: all(f.done() for f in ctx.jobs.values()), timeout=300, what="jobs done")
    settle(b, quiet_s, timeout)


def _cloud_size(ctx, drop_object: bool) -> int:
    from web_panels.view import scene_cloud

    return len(scene_cloud(ctx.state.scene, drop_object, ctx.config.max_points)[0])


def assert_object_drawn(b, ctx, with_rollout: bool) -> None:
    """The browser shows the object: as its meshes at the rollout state (and the cloud without the object's
    points), or, with no rollout, as the scene cloud's own object points."""
    _settled(b, ctx)
    sc = b.scene
    assert sc.shown("/scene/cloud"), sorted(sc.under("/scene"))
    n = sc.under("/scene/cloud")["/scene/cloud"]["n_points"]
    meshes = {k: v for k, v in sc.under("/object").items() if v["type"] in ("MeshMessage", "GlbMessage")}
    if with_rollout:
        assert ctx.state.rollout_view.get("object"), "the rollout view lost its object"
        assert meshes and all(sc.shown(k) for k in meshes), sorted(sc.under("/object"))
        assert all((v.get("n_vertices") or v.get("n_bytes") or 0) > 0 for v in meshes.values())
        assert n == _cloud_size(ctx, True) < _cloud_size(ctx, False)
    else:
        assert not meshes, sorted(meshes)
        assert n == _cloud_size(ctx, False)


def _run(b, rp, ctx, clicks: int = 1):
    ctx.state.rollout = None
    for _ in range(clicks):
        b.click(rp.run_button)
    wait_until(lambda: ctx.state.rollout is not None, timeout=300, what="rollout result")


@pytest.mark.slow  # four short expert rollouts and two session loads
def test_object_survives_double_run_repeated_runs_session_loads_and_scene_reload(studio_tab):
    st, b, ctx, panels = studio_tab
    wait_until(lambda: ctx.state.scene is not None, what="default scene")
    rp = panels["rollout"]
    b.set_value(rp.controller, "scripted expert (oracle)")
    b.set_value(rp.max_steps, "20")
    wait_until(lambda: rp.controller.value.startswith("scripted") and rp.max_steps.value == "20")

    # a double-clicked Run: the second click is refused and changes nothing
    n_err = len(ctx.errors)
    _run(b, rp, ctx, clicks=2)
    assert_object_drawn(b, ctx, with_rollout=True)
    assert len(ctx.errors) == n_err, ctx.errors

    # the next run
    _run(b, rp, ctx)
    assert_object_drawn(b, ctx, with_rollout=True)

    # saved, then loaded twice into the tab already showing that rollout
    sp = panels["session"]
    b.set_value(sp.name, "redraw")
    wait_until(lambda: sp.name.value == "redraw")
    b.click(sp.save_button)
    wait_until(lambda: sp.known.value == "redraw", what="session saved")
    for _ in range(2):
        sp.info.content = ""
        b.click(sp.load_button)
        wait_until(lambda: "restored" in sp.info.content or ctx.errors[n_err:], timeout=120, what="session loaded")
        assert not ctx.errors[n_err:], ctx.errors
        assert_object_drawn(b, ctx, with_rollout=True)

    # the scene reloaded: no rollout, the object is the cloud's own points again
    scp = panels["scene"]
    b.set_value(scp.path, "scenes/demo")
    wait_until(lambda: scp.path.value == "scenes/demo")
    b.click(scp.load_button)
    wait_until(lambda: ctx.state.rollout_view is None and ctx.jobs["Load scene"].done(), timeout=60, what="scene reloaded")
    assert_object_drawn(b, ctx, with_rollout=False)

    # and a rollout after it draws the object again
    _run(b, rp, ctx)
    assert_object_drawn(b, ctx, with_rollout=True)
    assert not ctx.errors[n_err:], ctx.errors
