"""Panda kinematics: pinocchio FK against SAPIEN's own model, IK round trips, torch FK gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from afford_studio.robot import Panda, panda_paths
from afford_studio.robot.panda import READY_Q
from afford_studio.robot.torch_fk import tcp_positions


@pytest.fixture(scope="module")
def panda():
    return Panda()


def test_urdf_found_through_installed_package():
    p = panda_paths()
    assert p.urdf.endswith("panda_description/urdf/panda.urdf")
    assert "cmeel.prefix" in p.package_dir


def test_model_shape_and_limits(panda):
    assert panda.model.nq == 9
    assert panda.joint_names[:2] == ["panda_joint1", "panda_joint2"]
    assert np.all(panda.lower < panda.upper)
    assert np.allclose(panda.upper[7:], 0.04)


def test_fk_matches_sapien_pinocchio_model(panda):
    from afford_studio.sim.scene import SimConfig, SimScene

    sim = SimScene(SimConfig(render="off"))
    sapien_model = sim.robot.create_pinocchio_model()
    tcp_link = [lk.name for lk in sim.robot.get_links()].index("panda_hand_tcp")
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(panda.lower, panda.upper)
        sapien_model.compute_forward_kinematics(q.astype(np.float64))
        pose = sapien_model.get_link_pose(tcp_link)
        assert np.linalg.norm(pose.p - panda.fk_pos(q)) < 1e-5


def test_jacobian_matches_finite_differences(panda):
    q = READY_Q + np.random.default_rng(0).normal(0, 0.2, 9)
    J = panda.jacobian(q)
    eps = 1e-6
    for i in range(7):
        dq = np.zeros(9)
        dq[i] = eps
        fd = (panda.fk_pos(q + dq) - panda.fk_pos(q - dq)) / (2 * eps)
        assert np.allclose(J[:3, i], fd, atol=1e-6)


def test_ik_reaches_random_reachable_targets(panda):
    rng = np.random.default_rng(7)
    hits = 0
    for _ in range(200):
        q = rng.uniform(panda.lower, panda.upper)
        target = panda.fk(q)
        res = panda.ik(target, rng=rng)
        q_sol = res.q
        assert np.all(q_sol >= panda.lower - 1e-9) and np.all(q_sol <= panda.upper + 1e-9)
        err = np.linalg.norm(panda.fk(q_sol)[:3, 3] - target[:3, 3])
        hits += err < 1e-3 and res.success
    assert hits >= 198, f"IK reached only {hits}/200 targets within 1 mm"


def test_ik_position_only_and_base_pose():
    base = np.eye(4)
    base[:3, 3] = [0.2, -0.1, 0.05]
    p = Panda(base_pose=base)
    goal = np.array([0.65, 0.1, 0.4])
    res = p.ik(goal, position_only=True)
    assert res.success and np.linalg.norm(p.fk_pos(res.q) - goal) < 1e-3
    assert np.allclose(p.fk_pos(READY_Q) - Panda().fk_pos(READY_Q), base[:3, 3])


def test_torch_fk_gradcheck_float64():
    rng = np.random.default_rng(1)
    q = torch.tensor(READY_Q + rng.normal(0, 0.15, (4, 9)), dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: tcp_positions(x), (q,), eps=1e-6, atol=1e-5)


def test_torch_fk_batched_shapes_match_numpy(panda):
    q = torch.tensor(np.stack([READY_Q] * 6).reshape(2, 3, 9), dtype=torch.float32)
    p = tcp_positions(q)
    assert p.shape == (2, 3, 3) and p.dtype == torch.float32
    assert np.allclose(p[0, 0].numpy(), panda.fk_pos(READY_Q), atol=1e-6)
    with pytest.raises(ValueError, match="expects"):
        tcp_positions(torch.zeros(3, 7))


def test_state_vector_matches_the_task_env_and_quaternion_round_trips():
    from scipy.spatial.transform import Rotation

    from afford_studio.assets.splits import task_splits
    from afford_studio.robot.state import ACTION_DIM, STATE_DIM, quat_wxyz, robot_state
    from afford_studio.sim.scene import SimConfig
    from afford_studio.sim.tasks import TaskEnv

    assert (STATE_DIM, ACTION_DIM) == (16, 9)
    env = TaskEnv("PullDrawer", task_splits("PullDrawer")[0], "easy", seed=0, sim_config=SimConfig(render="off"), n_points=16)
    obs = env.reset(seed=3)
    env.close()
    np.testing.assert_allclose(robot_state(obs.qpos), obs.state, atol=1e-6)  # one layout in both builders
    rng = np.random.default_rng(0)
    for R in Rotation.random(20, random_state=1).as_matrix():
        q = quat_wxyz(R)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        np.testing.assert_allclose(Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix(), R, atol=1e-12)
    with pytest.raises(ValueError, match="9 joint values"):
        robot_state(rng.random(7))


def test_thread_panda_is_one_per_thread_and_always_placed():
    import threading

    from afford_studio.robot.panda import thread_panda

    a = thread_panda()
    shifted = np.eye(4)
    shifted[:3, 3] = [0.5, -0.2, 0.1]
    assert thread_panda(shifted) is a
    np.testing.assert_allclose(a.fk_pos(READY_Q), Panda().fk_pos(READY_Q) + shifted[:3, 3], atol=1e-12)
    assert thread_panda() is a and np.allclose(a.fk_pos(READY_Q), Panda().fk_pos(READY_Q))  # placement reset
    other = []
    t = threading.Thread(target=lambda: other.append(thread_panda()))
    t.start()
    t.join()
    assert other[0] is not a


def test_shape_aliases_check_shapes():
    from afford_studio.shapes import Joints, JointsBatch, Points, Pose

    assert isinstance(np.zeros((5, 3)), Points) and not isinstance(np.zeros((5, 2)), Points)
    assert isinstance(np.eye(4), Pose) and not isinstance(np.eye(3), Pose)
    assert isinstance(READY_Q, Joints) and isinstance(np.zeros((2, 9)), JointsBatch)
    assert not isinstance(np.zeros(3, dtype=np.int64), Joints)  # dtype is part of the alias
