"""The studio's Demos tab, driven over the websocket like a browser: open a dataset, pick an episode, scrub
the frame slider (cloud, robot, TCP and action paths, demonstrated affordance), add the episode to the
memory and write its rerun recording."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.data.replay import Episode, ReplayWriter
from tests.viser_client import studio_tab_for, wait_until

N = 64


def _store(path, lengths):
    rng = np.random.default_rng(0)
    w = ReplayWriter(path, n_points=N, settings={"fps": 25.0})
    H, W = 24, 32
    mask = np.zeros((H, W), np.uint8)
    mask[6:18, 8:24] = 255
    K = np.array([[30.0, 0, W / 2], [0, 30.0, H / 2], [0, 0, 1]])
    for i, T in enumerate(lengths):
        q = np.zeros((T, 9))
        q[:, 3], q[:, 5] = -2.0, 2.0
        q[:, 7:9] = np.linspace(0.04, 0.01, T)[:, None]  # the gripper closes over the episode
        tcp = np.stack([np.linspace(0.3, 0.5, T), np.zeros(T), np.full(T, 0.4)], axis=1)
        state = np.concatenate([q, tcp, np.tile([1.0, 0, 0, 0], (T, 1))], axis=1).astype(np.float32)
        w.append(Episode(point_cloud=rng.random((T, N, 3)).astype(np.float32), state=state,
                         action=q.astype(np.float32), contact=np.array([0.6, 0.1 * i, 0.4], np.float32),
                         trajectory=np.linspace([0.6, 0.1 * i, 0.4], [0.4, 0.1 * i, 0.4], 8).astype(np.float32),
                         scene={"color": rng.integers(0, 255, (H, W, 3), dtype=np.uint8),
                                "depth": np.ones((H, W), np.float32), "mask": mask, "K": K, "cam_to_world": np.eye(4),
                                "meta": {}},
                         info={"task": "PullDrawer", "category": "drawer_cabinet", "seed": i, "split": "seen_instance",
                               "part": "drawer_0_0", "level": "easy", "object_id": f"drawer_cabinet-{i}", "attempt": i}))


@pytest.fixture()
def demos_tab(tmp_path):
    ws = tmp_path / "ws"
    _store(ws / "demos" / "pull.zarr", [6, 9])
    with studio_tab_for(ws, tmp_path / "sessions", autosave_s=0) as (st, b, ctx, panels):
        yield st, b, ctx, panels, ws


def test_demos_tab(demos_tab):
    st, b, ctx, panels, ws = demos_tab
    dp = panels["demos"]
    assert not [e for e in ctx.errors if "Demos" in e], ctx.errors
    assert dp.path.value.endswith("pull.zarr")  # found under the workspace
    # a path outside the workspace is refused
    b.set_value(dp.path, "/etc")
    wait_until(lambda: dp.path.value == "/etc")
    b.click(dp.open_button)
    wait_until(lambda: any("Cannot open" in e for e in ctx.errors), what="refusal")
    assert dp.store is None
    b.set_value(dp.path, "demos/pull.zarr")
    wait_until(lambda: dp.path.value == "demos/pull.zarr")
    b.click(dp.open_button)
    wait_until(lambda: dp.store is not None, what="dataset open")
    assert "2 episodes, 15 frames" in dp.summary.content and "64 points" in dp.summary.content
    # episode 1, then scrub to its last frame (once the slider is bounded by the store: a value past its old
    # bound would be put back)
    wait_until(lambda: dp.episode.max == 1, what="episode slider bounded by the store")
    b.set_value(dp.episode, 1)
    wait_until(lambda: "episode **1**" in dp.details.content, what="episode 1")
    assert len(dp.ep["state"]) == 9
    assert dp.frame.max == 8 and "drawer_cabinet-1" in dp.details.content
    np.testing.assert_allclose(dp.ep["contact"][0], [0.6, 0.1, 0.4], atol=1e-6)
    b.set_value(dp.frame, 8)
    wait_until(lambda: "frame 8" in dp.details.content, what="frame 8")
    assert "gripper 2.0 cm" in dp.details.content  # 2 x 0.01 m at the last frame
    robot = panels["scene"].robot
    assert robot is not None  # the robot is posed at the stored joints
    # the action path is forward kinematics of the stored joint targets
    from afford_studio.robot.panda import Panda

    np.testing.assert_allclose(dp.ep["action_tcp"][8], Panda().fk_pos(dp.ep["action"][8].astype(np.float64)), atol=1e-9)
    # jump from the episode to the memory
    b.click(dp.add_button)
    wait_until(lambda: dp.last_entry is not None, timeout=120, what="memory entry")
    mem = panels["memory"].memory
    e = mem[dp.last_entry]
    assert e.task == "PullDrawer" and e.object_id == "drawer_cabinet-1" and e.origin == "demo:pull.zarr#1"
    np.testing.assert_allclose(e.contact, [0.6, 0.1, 0.4], atol=1e-6)
    # and to a rerun recording of it
    b.click(dp.rrd_button)
    wait_until(lambda: dp.last_rrd is not None, timeout=180, what="recording")
    from afford_studio.eval.rerun_log import ENTITY, read_rrd
    from afford_studio.eval.rerun_log_demos import DEMO_ENTITY

    info = read_rrd(dp.last_rrd)
    assert info["/" + ENTITY["point_cloud"]].rows == 9 and info["/" + DEMO_ENTITY["gripper"]].rows == 9
