"""SAPIEN scene: a box of known size at a known pose is seen where it is; physics-only mode works."""

from __future__ import annotations

import numpy as np
import pytest
import sapien

from afford_studio.sim.scene import CameraUnavailable, SimConfig, SimScene


def _box(sim, half, pos, yaw):
    b = sim.scene.create_actor_builder()
    b.add_box_collision(half_size=half)
    b.add_box_visual(half_size=half, material=[0.8, 0.2, 0.2, 1.0])
    a = b.build_static(name="box")
    q = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
    a.set_pose(sapien.Pose(pos, q))
    return a


def test_depth_points_lie_on_box_faces(render_ok):
    sim = SimScene()
    half, pos, yaw = np.array([0.1, 0.15, 0.2]), np.array([0.8, 0.1, 0.2]), 0.3
    box = _box(sim, half.tolist(), pos.tolist(), yaw)
    s = sim.capture()
    assert s.color.shape == (480, 640, 3) and s.depth.shape == (480, 640)
    assert s.color.std() > 10, "RGB looks blank"
    ids = s.segmentation
    labels = sim.label_map()
    on_box = ids == box.per_scene_id
    on_robot = np.isin(ids, labels["robot"])
    on_ground = np.isin(ids, labels["ground"])
    assert on_box.sum() > 2000 and on_robot.sum() > 500 and on_ground.sum() > 10000
    assert not (on_box & on_robot).any()
    pts = s.point_cloud(on_box)
    c, si = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -si, 0], [si, c, 0], [0, 0, 1]])
    local = (pts - pos) @ R  # box frame
    # distance of each point to the nearest face of the box
    d_face = np.min(np.abs(np.abs(local) - half), axis=1)
    inside = np.all(np.abs(local) <= half + 0.005, axis=1)
    assert inside.mean() > 0.999
    assert np.percentile(d_face, 99) < 0.005, f"p99 distance to faces {np.percentile(d_face, 99):.4f} m"
    ground_pts = s.point_cloud(on_ground & (s.depth < 2.0))  # depth precision falls off with range
    assert np.abs(ground_pts[:, 2]).max() < 0.005


def test_intrinsics_and_pose_are_consistent(render_ok):
    sim = SimScene()
    s = sim.capture()
    assert np.isclose(s.K[0, 2], 320, atol=1) and np.isclose(s.K[1, 2], 240, atol=1)
    cam_pos = s.cam_to_world[:3, 3]
    assert np.allclose(cam_pos, sim.config.camera.position, atol=1e-5)
    fwd = s.cam_to_world[:3, 2]  # OpenCV z is the viewing direction
    want = np.subtract(sim.config.camera.look_at, sim.config.camera.position)
    assert np.allclose(fwd, want / np.linalg.norm(want), atol=1e-5)


def test_physics_only_mode_tracks_targets_and_refuses_capture():
    sim = SimScene(SimConfig(render="off"))
    q = sim.qpos.copy()
    q[0] += 0.3
    q[3] += 0.2
    for _ in range(50):
        sim.control_step(q)
    assert np.abs(sim.qpos[:7] - q[:7]).max() < 0.01
    with pytest.raises(CameraUnavailable, match="disabled"):
        sim.capture()


def test_gravity_compensation_holds_pose():
    sim = SimScene(SimConfig(render="off"))
    q0 = sim.qpos.copy()
    sim.step(500)
    assert np.abs(sim.qpos - q0).max() < 1e-3


def test_observation_camera_sees_what_the_capture_camera_sees(render_ok):
    """The depth-only observation camera at 640x480 gives the capture camera's points (same pixels; to
    0.05 mm inside the workspace crop, the float32 depth buffer's precision falls off with range beyond);
    its crop on the depth image keeps exactly the points the metric crop keeps; at 320x240 it sees the same
    surfaces at a quarter of the pixels."""
    from afford_studio.sim.tasks import WORKSPACE_MAX, WORKSPACE_MIN

    crop = lambda p: p[np.all((p >= WORKSPACE_MIN) & (p <= WORKSPACE_MAX), axis=1)]  # what the policy keeps
    sim = SimScene(SimConfig(obs_resolution=None))
    _box(sim, [0.1, 0.15, 0.2], [0.8, 0.1, 0.2], 0.3)
    ref = sim.world_points()  # (M, 3) the capture camera's Position buffer (default shader)
    assert np.array_equal(sim.observation_points(WORKSPACE_MIN, WORKSPACE_MAX), crop(ref))
    sim.use_obs_resolution((640, 480))
    obs = sim.world_points()
    assert sim.obs_camera.get_picture_names() == ["GbufferDepth"]  # no colour, position or ids rendered
    assert obs.shape == ref.shape
    err = np.linalg.norm(obs - ref, axis=1)
    rng = np.linalg.norm(ref - sim.config.camera.position, axis=1)
    in_crop = np.all((ref >= WORKSPACE_MIN) & (ref <= WORKSPACE_MAX), axis=1)
    assert err[in_crop].max() < 5e-5 and np.all(err < 1e-5 * rng**2 + 1e-5)
    cropped = sim.observation_points(WORKSPACE_MIN, WORKSPACE_MAX)
    assert np.array_equal(cropped, crop(obs)) and abs(len(cropped) - in_crop.sum()) <= 0.001 * in_crop.sum()
    sim.use_obs_resolution((320, 240))
    low = sim.world_points()
    assert abs(len(low) / len(ref) - 0.25) < 0.01
    assert np.array_equal(sim.observation_points(WORKSPACE_MIN, WORKSPACE_MAX), crop(low))
    lo, hi = crop(low), crop(ref)
    assert np.allclose(lo.min(0), hi.min(0), atol=0.01) and np.allclose(lo.max(0), hi.max(0), atol=0.01)
    sim.use_obs_resolution(None)  # back to the capture camera
    assert np.abs(sim.world_points() - ref).max() < 1e-9
    assert len(sim.capture().point_cloud()) == len(ref)  # the frame the transfer sees is unchanged


def test_scene_pool_keeps_the_render_system_and_empties_scenes(render_ok):
    from afford_studio.sim.pool import ScenePool

    with ScenePool() as pool:
        a = pool.acquire(SimConfig(obs_resolution=(320, 240)))
        rs = a.scene.render_system
        _box(a, [0.1, 0.1, 0.1], [0.8, 0.0, 0.1], 0.0)
        pool.release(a)
        assert a.scene is None  # the lent scene is closed on return
        b = pool.acquire(SimConfig(obs_resolution=(160, 120)))
        assert b.scene.render_system is rs and pool.built == 1 and pool.reused == 1
        names = {e.name for e in b.scene.entities}
        assert "box" not in names and b.obs_camera.get_width() == 160
        assert np.allclose(b.qpos, b.config.robot_qpos, atol=1e-6)
        pool.release(b)
    with pytest.raises(RuntimeError, match="closed"):
        pool.acquire(SimConfig())
