"""A live rollout in the studio, over the websocket like a browser: the object's joints move in the 3D view
while a scripted expert opens the door, and "Samples here" at a replay state conditions the policy on the
observation the rollout recorded at that state (not on the scene's first frame)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.viser_client import studio_tab_for, wait_until



@pytest.fixture()
def studio_tab(workspace, tiny_policy, tmp_path):
    with studio_tab_for(workspace, tmp_path / "sessions", autosave_s=3600, live_fps=50.0) as tab:
        yield tab


@pytest.mark.slow  # an expert rollout (the door opens from step ~125) with the policy's clouds rendered, then samples
def test_live_object_joints_and_samples_at_the_replay_state(studio_tab):
    st, b, ctx, panels = studio_tab
    wait_until(lambda: ctx.state.scene is not None, what="default scene")
    b.click(panels["memory"].retrieve_button)
    wait_until(lambda: ctx.state.transfer is not None, timeout=180, what="transfer")
    rp = panels["rollout"]
    b.set_value(rp.controller, "scripted expert (oracle)")
    b.set_value(rp.max_steps, "170")
    wait_until(lambda: rp.controller.value.startswith("scripted") and rp.max_steps.value == "170")

    applied = []  # the object joint values the view applied to its URDF model, frame by frame
    draw = ctx.view._draw_object

    def spy():
        draw()
        if ctx.view.object_cfg is not None and ctx.state.live is not None:
            applied.append(ctx.view.object_cfg.copy())

    ctx.view._draw_object = spy
    b.click(rp.run_button)
    wait_until(lambda: ctx.state.rollout is not None, timeout=400, what="rollout result")
    res = ctx.state.rollout
    assert res.error is None, res.error
    rv = ctx.state.rollout_view

    # live: the door's joint moved in the view while the rollout ran, as far as the rollout opened it
    assert len(applied) >= 3
    moved = np.abs(np.asarray(applied) - applied[0]).max()
    assert res.max_opening > 0.05, "the expert did not open the door within 170 steps"
    assert moved > 0.5 * res.max_opening
    assert ctx.view.object_model is not None
    # the scene cloud hides its own (closed) object points while the model shows the object
    assert ctx.view._scene_drops_object

    # the replay moves the object too: step 0 closed, the last step open (the result's opening curve)
    oq = np.asarray(rv["object_q"])
    assert oq.shape[0] == len(rv["joints"])
    def shows(k):  # the view applied step k's recorded joints to the model (the redraw follows the state)
        cfg = ctx.view.object_cfg
        return ctx.state.replay_k == k and cfg is not None and np.allclose(np.sort(cfg), np.sort(oq[k]), atol=1e-9)

    b.set_value(rp.replay, 0)
    wait_until(lambda: shows(0), what="object at replay step 0")
    at0 = ctx.view.object_cfg.copy()
    last = len(rv["joints"]) - 1
    b.set_value(rp.replay, last)
    wait_until(lambda: shows(last), what="object at the last replay step")
    assert np.abs(ctx.view.object_cfg - at0).max() > 0.5 * res.max_opening

    # samples at a late replay state use the observation recorded there, whose cloud shows the open door
    obs = rp.observations()
    assert [o[0] for o in obs] == [c["step"] for c in rv["chunks"]]  # one per chunk, at its start step
    late = [o for o in obs if o[0] <= len(rv["joints"]) - 5][-1]
    k = late[0] + 3  # between two chunk starts: "Samples here" snaps to the chunk at or before it
    b.set_value(rp.replay, k)
    wait_until(lambda: ctx.state.replay_k == k, what="replay scrubbed")
    b.click(rp.here_button)
    wait_until(lambda: (ctx.state.samples_view or {}).get("state") == f"rollout step {late[0]}" or ctx.errors,
               timeout=180, what="samples at the replay state")
    assert not ctx.errors, ctx.errors
    assert ctx.state.replay_k == late[0]
    sv = ctx.state.samples_view
    assert np.allclose(sv["obs_cloud"], late[1][-1], atol=1e-3)
    first = obs[0][1][-1]
    assert np.abs(np.asarray(sv["obs_cloud"]) - first).max() > 0.02  # not the first frame's cloud
    # and the state is the rollout's: the robot's joints there, not the scene's start
    from afford_studio.robot.state import robot_state

    assert np.allclose(late[2][-1][:9], rv["joints"][late[0]], atol=1e-4)
    assert not np.allclose(late[2][-1], robot_state(np.asarray(ctx.state.scene.meta["robot_qpos"])), atol=1e-3)

    # the observations outlive the process: read back from the rollout's .obs.npz (a restored session does this)
    with ctx.lock:
        ctx.state.rollout_obs = None
    again = rp.observations()
    assert len(again) == len(obs) and np.array_equal(again[-1][1], obs[-1][1])

    # saved and loaded back: the object at the replay state and "Samples here" from the file; a session whose
    # observation file is gone is refused whole
    sp = panels["session"]
    b.set_value(sp.name, "rollout-test")
    wait_until(lambda: sp.name.value == "rollout-test")
    b.click(sp.save_button)
    saved = ctx.config.sessions_dir / "rollout-test.json"
    wait_until(lambda: saved.exists() and sp.known.value == "rollout-test", what="session saved")
    b.click(sp.load_button)
    wait_until(lambda: "restored" in sp.info.content, timeout=180, what="session loaded")
    assert ctx.state.rollout_view["obs_file"] == rv["obs_file"] and ctx.state.rollout_obs is None
    assert ctx.view.object_model is not None and ctx.view.object_cfg is not None
    assert ctx.state.replay_k == late[0]  # the replay step it was saved at
    b.set_value(rp.replay, late[0])
    wait_until(lambda: ctx.state.replay_k == late[0], what="replay after the load")
    ctx.state.samples_view = None
    b.click(rp.here_button)
    wait_until(lambda: ctx.state.samples_view is not None or ctx.errors, timeout=180, what="samples after the load")
    assert not ctx.errors, ctx.errors
    assert np.allclose(ctx.state.samples_view["obs_cloud"], late[1][-1], atol=1e-3)
    import json

    d = json.loads(saved.read_text())
    d["name"] = "gone"
    d["last_rollout"]["obs_file"] = str(ctx.config.runs_dir / "missing.obs.npz")
    (ctx.config.sessions_dir / "gone.json").write_text(json.dumps(d))
    before = ctx.state.rollout_view
    sp.known.options = sp._options()
    b.set_value(sp.known, "gone")
    wait_until(lambda: sp.known.value == "gone")
    b.click(sp.load_button)
    wait_until(lambda: ctx.errors, timeout=60, what="refusal")
    assert "missing.obs.npz" in ctx.errors[-1] and "is missing" in ctx.errors[-1]
    assert ctx.state.rollout_view is before
