"""What the TCP executor's chained IK gives up when a target cannot be reached exactly (robot.state's reach modes)."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.robot.panda import thread_panda
from afford_studio.perception.pointcloud import rotation_angle_deg
from afford_studio.robot.posture import joint_margin
from afford_studio.robot.state import (AT_LIMIT, DEFAULT_REACH, POSITION_FIRST_TOL, REACH_MODES, joints_from_tcp_actions,
                                       reach_score, rot_from_6d)

# A dev oven episode of the path-action policy (unseen category, seed 600000): the arm as it closes on the
# handle with its approach pitched about 65 degrees down, and the next eight TCP targets it sampled (base frame:
# position, 6D rotation, width). The targets pull the handle out 2.5 cm and tilt the gripper 3 degrees.
Q_OVEN = np.array([0.0167, 0.65048, -0.00804, -0.36489, 0.01132, 1.69853, -0.79729, 0.01637, 0.01637])
A_OVEN = np.array([
    [0.74959, 0.00378, 0.69282, -0.02063, 1.00025, 0.00065, 0.80936, 0.02175, 0.64073, 0.00125],
    [0.74477, 0.00582, 0.69615, -0.02308, 0.99194, 0.00691, 0.78625, 0.00981, 0.64615, 0.0],
    [0.74058, 0.00379, 0.69255, -0.01069, 0.97697, -0.01082, 0.77022, 0.00463, 0.64476, 0.0],
    [0.73871, 0.00537, 0.68895, -0.01633, 0.97922, -0.00221, 0.76872, 0.0083, 0.636, 0.0003],
    [0.73497, 0.00655, 0.68737, -0.00036, 0.97795, -0.00281, 0.7652, 0.0101, 0.65787, 0.00009],
    [0.73188, 0.00388, 0.68502, -0.02149, 0.96983, -0.00346, 0.76091, 0.0025, 0.65342, 0.0],
    [0.73163, 0.00722, 0.68495, -0.00316, 0.98984, -0.00054, 0.75616, -0.00075, 0.66339, 0.0],
    [0.7274, 0.00372, 0.68426, -0.01551, 0.97731, -0.00657, 0.75433, 0.00582, 0.67116, 0.0]])
ELBOW = 3  # panda_joint4, whose upper limit is -0.0698 rad: the arm straight


def _errors(panda, Q, A):
    """Position (m) and rotation (rad) misses (T,) of joint targets Q (T, 9) against TCP actions A (T, 10)."""
    R = rot_from_6d(A[:, 3:9])
    pos = np.array([np.linalg.norm(panda.fk_pos(q) - a[:3]) for q, a in zip(Q, A)])
    rot = np.radians([rotation_angle_deg(panda.fk(q)[:3, :3].T @ r) for q, r in zip(Q, R)])
    return pos, rot


def test_full_pose_chain_drifts_into_the_elbow_limit_and_misses_by_centimetres():
    panda = thread_panda(None)
    Q = joints_from_tcp_actions(A_OVEN, Q_OVEN, panda, reach="pose")
    pos, _ = _errors(panda, Q, A_OVEN)
    assert pos[:4].max() < 0.006  # the first four are reached (within the IK's 40 iterations)
    assert pos[4:].min() > 0.02 and pos[-1] > 0.06  # then the elbow is straight and the gripper slides off
    assert np.allclose(Q[4:, ELBOW], panda.upper[ELBOW], atol=1e-6)


def test_position_first_keeps_every_target_position_and_misses_less_orientation():
    panda = thread_panda(None)
    pose = joints_from_tcp_actions(A_OVEN, Q_OVEN, panda, reach="pose")
    first = joints_from_tcp_actions(A_OVEN, Q_OVEN, panda, reach="position_first")
    p_pos, p_rot = _errors(panda, pose, A_OVEN)
    f_pos, f_rot = _errors(panda, first, A_OVEN)
    assert np.array_equal(first[:4], pose[:4])  # no joint at a limit: the full-pose solves stand (row 0 misses 5 mm)
    assert f_pos[4:].max() < POSITION_FIRST_TOL
    assert np.degrees(f_rot.max()) < 8.0
    assert np.all(f_rot[4:] < p_rot[4:])  # it also ends nearer the commanded orientation
    assert reach_score(f_pos[4], f_rot[4]) < reach_score(p_pos[4], p_rot[4])  # the first fallback, from the same joints
    assert joint_margin(panda, pose[3]) > AT_LIMIT >= joint_margin(panda, pose[4])
    assert np.all(first[4:, ELBOW] < panda.upper[ELBOW] - 0.03)  # the elbow stays off its limit
    assert np.allclose(first[:, 7:], np.clip(A_OVEN[:, 9:] / 2, 0, 0.04))  # the fingers as commanded


def test_an_open_gripper_keeps_the_full_pose_solve_even_at_a_joint_limit():
    """Before contact the orientation is the grasp being prepared: the same targets commanded open give the
    full-pose chain in both modes, elbow limit and centimetres of miss included."""
    panda = thread_panda(None)
    A = A_OVEN.copy()
    A[:, 9] = 0.08
    pose = joints_from_tcp_actions(A, Q_OVEN, panda, reach="pose")
    assert np.array_equal(joints_from_tcp_actions(A, Q_OVEN, panda, reach="position_first"), pose)
    assert _errors(panda, pose, A)[0][-1] > 0.06


def test_both_modes_agree_wherever_the_pose_is_reached():
    panda = thread_panda(None)
    q0 = Q_OVEN.copy()
    A = np.array([np.concatenate([panda.fk_pos(q0) + [0.0, 0.01 * k, -0.005 * k], A_OVEN[0, 3:9], [0.0]])
                  for k in range(5)])
    A[:, 3:9] = np.concatenate([panda.fk(q0)[:3, 0], panda.fk(q0)[:3, 1]])  # the current orientation
    pose = joints_from_tcp_actions(A, q0, panda, reach="pose")
    first = joints_from_tcp_actions(A, q0, panda, reach="position_first")
    assert _errors(panda, pose, A)[0].max() < 1e-3
    assert np.array_equal(pose, first)


def test_an_unknown_reach_mode_is_refused_by_name():
    with pytest.raises(ValueError, match=r"unknown reach mode 'nearest'; choose one of \('pose', 'position_first'\)"):
        joints_from_tcp_actions(A_OVEN, Q_OVEN, thread_panda(None), reach="nearest")
    assert REACH_MODES == ("pose", "position_first")


def test_the_reach_mode_travels_from_the_policy_source_into_the_execution_config():
    from afford_studio.eval.controllers import execution_for
    from afford_studio.eval.episode import PolicySource, ReachMode
    from afford_studio.policy.config import ExecutionConfig, PolicyConfig

    from typing import get_args

    assert get_args(ReachMode) == REACH_MODES  # the CLI's choices are the executor's modes
    assert DEFAULT_REACH == "position_first" == ExecutionConfig().reach == PolicySource().reach
    cfg = PolicyConfig()
    for mode in ("on", "none"):  # the IK's mode is the executor's, whatever the sampler
        on = dict(kind="checkpoint", path="x", guidance=mode)
        assert execution_for(cfg, PolicySource(**on)).reach == "position_first"
        assert execution_for(cfg, PolicySource(**on, reach="pose")).reach == "pose"
    with pytest.raises(ValueError, match="ExecutionConfig.reach must be one of"):
        ExecutionConfig(reach="nearest")


