"""Task envs: noise levels, determinism, observations, success / grasp tests, rendered task scenes."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.assets.splits import task_splits
from afford_studio.robot.panda import READY_Q, Panda
from afford_studio.sim.scene import CameraConfig, SimConfig
from afford_studio.sim.tasks import (
    LEVELS,
    TaskEnv,
    crop_and_sample,
    farthest_point_sample,
    nominal_object_pose,
    noisy,
    render_task_scene,
)

from afford_studio.tasks import get_task

OFF = SimConfig(render="off")


def test_noise_table_and_formula():
    assert (LEVELS["easy"].robot_pos, LEVELS["median"].robot_pos, LEVELS["hard"].robot_pos) == (0.025, 0.05, 0.1)
    assert (LEVELS["easy"].robot_dof, LEVELS["median"].robot_dof, LEVELS["hard"].robot_dof) == (0.025, 0.05, 0.1)
    assert (LEVELS["easy"].object_pos, LEVELS["median"].object_pos, LEVELS["hard"].object_pos) == (0.01, 0.05, 0.05)
    x = noisy(np.zeros(20000), 0.05, np.random.default_rng(0))
    assert x.min() >= -0.05 and x.max() < 0.05 and abs(x.mean()) < 2e-3
    assert np.std(x) == pytest.approx(0.1 / np.sqrt(12), rel=0.03)  # uniform on [-xi, xi]


@pytest.mark.parametrize("level", ["easy", "median", "hard"])
def test_reset_noise_within_level_and_deterministic(level):
    e = task_splits("PullDrawer")[0]
    env = TaskEnv("PullDrawer", e, level, seed=3, sim_config=OFF)
    nz = LEVELS[level]
    T0 = nominal_object_pose(env.asset, env.part_ann)
    panda = Panda()
    tcp_ready = panda.fk_pos(READY_Q)
    poses = []
    for s in range(6):
        env.reset(seed=s)
        T = env.object_pose
        assert np.all(np.abs(T[:2, 3] - T0[:2, 3]) <= nz.object_pos + 1e-9)
        yaw = np.arctan2(T[1, 0], T[0, 0]) - np.arctan2(T0[1, 0], T0[0, 0])
        assert abs(yaw) <= nz.object_yaw + 1e-9
        assert np.all(np.abs(np.asarray(env.noise_sample["tcp0"]) - tcp_ready) <= nz.robot_pos + 1e-9)
        q = env.sim.qpos
        q_ik = panda.ik(_pose(panda, env.noise_sample["tcp0"]), READY_Q).q
        assert np.all(np.abs(q[:7] - q_ik[:7]) <= nz.robot_dof + 2e-3)
        assert np.allclose(q[7:], 0.04, atol=1e-4)
        poses.append(T.copy())
    env.reset(seed=2)
    assert np.allclose(env.object_pose, poses[2])
    assert not np.allclose(poses[0], poses[1])


def _pose(panda, p):
    T = panda.fk(READY_Q)
    T[:3, 3] = p
    return T


def test_observation_state_and_gt_affordance():
    e = task_splits("OpenDoor")[2]
    env = TaskEnv("OpenDoor", e, "easy", seed=0, sim_config=OFF, n_points=256)
    obs = env.reset()
    assert obs.state.shape == (16,) and obs.state.dtype == np.float32
    assert np.allclose(obs.state[:9], env.sim.qpos, atol=1e-6)
    assert np.allclose(obs.state[9:12], env.panda.fk_pos(env.sim.qpos), atol=1e-6)
    assert abs(np.linalg.norm(obs.state[12:]) - 1) < 1e-5 and obs.state[12] >= 0
    c, tau = env.gt_contact(), env.gt_trajectory()
    assert tau.shape == (8, 3) and np.allclose(tau[0], c)
    # the door opens toward the robot: the contact point's path heads to -x, stays at its height
    assert tau[-1, 0] < c[0] - 0.1 and np.allclose(tau[:, 2], c[2], atol=1e-6)
    assert obs.point_cloud.shape == (256, 3)


def test_success_needs_opening_and_grasp():
    e = task_splits("PullDrawer")[0]
    env = TaskEnv("PullDrawer", e, "easy", seed=0, sim_config=OFF)
    env.reset()
    q = np.zeros(len(env._joint), dtype=np.float32)
    q[env._jidx] = get_task("PullDrawer").threshold + 0.02
    env.obj.set_qpos(q)
    env.step(env.sim.qpos)
    assert env.part_opening() >= get_task("PullDrawer").threshold
    assert not env.grasped() and not env.success()  # opened, but nobody holds the handle


def test_fps_and_crop():
    rng = np.random.default_rng(0)
    pts = np.concatenate([rng.random((5000, 3)), [[0.5, 0.5, -1.0]], rng.random((10, 3)) + 10])
    out = crop_and_sample(pts, 100, rng)
    assert out.shape == (100, 3) and out.dtype == np.float32
    assert np.all(out[:, 2] >= 0.01) and np.all(out < 1.6)
    idx = farthest_point_sample(pts[:5000], 64, np.random.default_rng(1))
    assert len(set(idx.tolist())) == 64
    # farthest point sampling spreads out: its min pairwise distance beats a random subset's
    P = pts[idx]
    R = pts[np.random.default_rng(2).choice(5000, 64, replace=False)]
    md = lambda X: np.min(np.linalg.norm(X[:, None] - X[None], axis=-1) + np.eye(len(X)) * 9)
    assert md(P) > 2 * md(R)
    assert farthest_point_sample(pts[:10], 32).shape == (32,)  # padded when too few points


def test_fps_picks_the_farthest_point_every_time():
    """Every pick is (within rounding) the point farthest from those picked before it, on a random cloud
    and on a depth-image-like grid full of exact distance ties; on the random cloud the picks equal the
    direct squared-difference formula's."""
    rng = np.random.default_rng(5)
    grid = np.stack(np.meshgrid(np.arange(40), np.arange(30), [0.0]), -1).reshape(-1, 3) * 0.01
    for cloud in (rng.uniform(-1, 1, (3000, 3)), grid):
        idx = farthest_point_sample(cloud, 48, np.random.default_rng(2), pre=100)  # no subsampling
        d = np.linalg.norm(cloud[:, None] - cloud[idx][None], axis=-1)  # (M, 48)
        for i in range(1, len(idx)):
            nearest = d[:, :i].min(1)
            assert nearest[idx[i]] >= nearest.max() - 1e-9
    cloud = rng.uniform(-1, 1, (3000, 3))
    r = np.random.default_rng(9)
    j = int(r.integers(len(cloud)))
    ref, dist = [j], ((cloud - cloud[j]) ** 2).sum(1)
    for _ in range(47):
        j = int(dist.argmax())
        ref.append(j)
        dist = np.minimum(dist, ((cloud - cloud[j]) ** 2).sum(1))
    assert farthest_point_sample(cloud, 48, np.random.default_rng(9), pre=100).tolist() == ref


@pytest.mark.render
def test_render_task_scene_and_observe(render_ok):
    cfg = SimConfig(camera=CameraConfig(width=320, height=240))
    ts = render_task_scene("PullDrawer", "drawer_cabinet", 1, level="easy", noise_seed=0, sim_config=cfg)
    assert ts.entry.split == "seen_instance"
    sc = ts.scene
    assert sc.color.shape == (240, 320, 3) and sc.mask is not None and sc.mask.max() == 255
    for k in ("task", "category", "seed", "split", "part", "level"):
        assert k in sc.meta
    u, v = ts.scene.world_to_pixel(ts.contact)
    assert sc.mask[int(round(v)), int(round(u))] == 255  # the contact point is on the object in the image
    p = sc.pixel_to_world(int(round(v)), int(round(u)))
    assert np.linalg.norm(p - ts.contact) < 0.02
    assert ts.trajectory.shape == (8, 3) and np.allclose(ts.trajectory[0], ts.contact)
    env = TaskEnv("PullDrawer", ts.entry, "easy", seed=0, sim_config=cfg, n_points=512)
    obs = env.reset()
    pc = obs.point_cloud
    assert pc.shape == (512, 3) and np.isfinite(pc).all() and pc[:, 2].min() >= 0.01
    # the cloud covers the object: some points within 3 cm of the handle's contact point
    assert np.min(np.linalg.norm(pc - env.gt_contact(), axis=1)) < 0.03


def test_stand_placement_is_a_task_env_method():
    """The stand under a raised object follows ``set_object_xy``; ``stand_box`` says where it is."""
    from afford_studio.assets.splits import task_splits

    entry = next(e for s in ("seen_instance", "unseen_instance", "unseen_category") for e in task_splits("OpenDoor", s)
                 if TaskEnv("OpenDoor", e).asset.stand_height > 0)
    env = TaskEnv("OpenDoor", entry, "easy", sim_config=SimConfig(render="off"))
    env.reset(seed=0)
    xy0 = env.object_pose[:2, 3].copy()
    T, half = env.stand_box()
    assert np.allclose(np.asarray(env._stand.get_pose().p), T[:3, 3], atol=1e-6)
    assert np.isclose(2 * half[2], env.asset.stand_height)
    env.set_object_xy((0.9, 0.2))
    T2, _ = env.stand_box()
    assert np.allclose(env.object_pose[:2, 3], [0.9, 0.2]) and np.allclose(np.asarray(env._stand.get_pose().p), T2[:3, 3], atol=1e-6)
    assert np.allclose(T2[:2, 3] - T[:2, 3], np.subtract([0.9, 0.2], xy0), atol=1e-9)  # moved with the object
    env.close()
