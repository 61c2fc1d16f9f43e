"""The arm posture chosen from the affordance (robot.posture) and its execution (eval.controllers.ArcPosture)."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.robot.panda import thread_panda
from afford_studio.robot.posture import (MIN_MARGIN, SELF_MOTION_STEP, arc_motions, choose_posture, follow,
                                         joint_margin, self_motion)
from afford_studio.robot.state import joints_from_tcp_actions, rot6d

# A dev-seed dishwasher episode (docs/results/extended-protocol/dev_aligned_dishwasher_traces.json, episode 0):
# the policy's arm at its first grasp, the transferred contact and post-contact path (a 42-degree drop-down arc).
Q_GRASP = np.array([0.1487, 0.2222, -0.1757, -1.5612, 0.0769, 2.4788, -0.8509, 0.006, 0.0059])
CONTACT = np.array([0.7477, -0.0081, 0.5094])
TRAJ = np.array([[0.7477, -0.0081, 0.5094], [0.6955, -0.0085, 0.5012], [0.6445, -0.0089, 0.4875],
                 [0.5952, -0.0093, 0.4686], [0.5481, -0.0096, 0.4446], [0.5038, -0.01, 0.4158],
                 [0.4627, -0.0104, 0.3826], [0.4253, -0.0107, 0.3452]])


def _apply(M, p):
    return M[..., :3, :3] @ p + M[..., :3, 3]


def test_arc_motions_fit_a_hinge_circle_and_a_straight_pull():
    rng = np.random.default_rng(3)
    axis = np.array([0.0, 0.0, 1.0])  # a side-hinged door: vertical hinge at (0.6, 0.3)
    hinge = np.array([0.6, 0.3, 0.0])
    c = np.array([0.6, -0.1, 0.8])
    angles = np.linspace(0.1, 0.8, 8)
    path = []
    for a in angles:
        R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        path.append(hinge + R @ (c - hinge))
    M = arc_motions(c, np.array(path))
    assert M.shape == (8, 4, 4)
    assert np.abs(_apply(M, c) - np.array(path)).max() < 1e-6  # each motion carries c onto its path point
    for Mk, a in zip(M, angles):
        ang = np.arccos(np.clip((np.trace(Mk[:3, :3]) - 1) / 2, -1, 1))
        assert ang == pytest.approx(a, abs=1e-6)
        w = np.array([Mk[2, 1] - Mk[1, 2], Mk[0, 2] - Mk[2, 0], Mk[1, 0] - Mk[0, 1]])
        assert abs(abs(w @ axis) / np.linalg.norm(w) - 1) < 1e-6  # about the hinge axis
        assert np.linalg.norm(_apply(Mk, hinge + 0.3 * axis) - (hinge + 0.3 * axis)) < 1e-6  # the hinge stays put
    # a drawer: a straight pull (noise far below STRAIGHT_TOL) is a pure translation
    pull = c + np.outer(np.linspace(0.03, 0.3, 8), [0.0, -1.0, 0.0]) + rng.normal(0, 3e-4, (8, 3))
    M = arc_motions(c, pull)
    assert np.allclose(M[:, :3, :3], np.eye(3)) and np.abs(_apply(M, c) - pull).max() < 1e-9
    # the dishwasher's transferred path: a 42-degree drop about a horizontal hinge
    M = arc_motions(CONTACT, TRAJ)
    assert np.abs(_apply(M, CONTACT) - TRAJ).max() < 2e-3
    ang = np.degrees(np.arccos((np.trace(M[-1, :3, :3]) - 1) / 2))
    assert 38 < ang < 46


def test_self_motion_holds_the_tcp_and_moves_toward_the_preferred_posture():
    panda = thread_panda()
    T = panda.fk(Q_GRASP)
    pref = Q_GRASP.copy()
    pref[:7] = [-0.9, 0.4, 1.1, -1.5, -0.6, 2.4, -0.5]
    q = Q_GRASP.copy()
    for _ in range(40):
        nxt = self_motion(panda, q, T, pref)
        assert np.abs(nxt[:7] - q[:7]).max() <= SELF_MOTION_STEP + 0.01  # bounded step a call (+ the TCP's correction)
        q = nxt
        assert np.linalg.norm(panda.fk(q)[:3, 3] - T[:3, 3]) < 5e-4  # the TCP stays on the grasp pose
    assert np.abs(q[:7] - pref[:7]).max() < np.abs(Q_GRASP[:7] - pref[:7]).max() - 0.5
    assert np.array_equal(q[7:], Q_GRASP[7:])  # fingers untouched


def test_choose_posture_finds_an_elbow_that_keeps_the_dishwasher_arc_inside_the_joint_limits():
    panda = thread_panda()
    T = panda.fk(Q_GRASP)
    T[:3, 3] = CONTACT
    motions = arc_motions(CONTACT, TRAJ)
    reach, margin = follow(panda, panda.ik(T, Q_GRASP, restarts=0).q, T, motions)
    assert reach < 1.0 and margin == pytest.approx(0.0, abs=1e-3)  # the arm's own posture runs joint 6 into its limit
    ch = choose_posture(panda, Q_GRASP, T, motions)
    assert ch.baseline_reach == reach and ch.reach > ch.baseline_reach
    assert ch.reach == 1.0 and ch.margin >= MIN_MARGIN
    assert np.linalg.norm(panda.fk(ch.q)[:3, 3] - CONTACT) < 2e-3  # a member of the grasp pose's family
    assert follow(panda, ch.q, T, motions)[0] == 1.0
    again = choose_posture(panda, Q_GRASP, T, motions)
    assert np.array_equal(again.q, ch.q)  # deterministic


def test_tcp_actions_executed_with_a_posture_reach_every_commanded_pose():
    panda = thread_panda()
    T = panda.fk(Q_GRASP)
    A = np.zeros((12, 10))
    for t in range(12):  # a straight approach of 12 cm along the gripper's axis, fingers open
        A[t, :3] = T[:3, 3] - T[:3, 2] * (0.12 - 0.01 * t)
        A[t, 3:9] = rot6d(T[:3, :3])
        A[t, 9] = 0.08
    q0 = panda.ik(np.vstack([np.column_stack([T[:3, :3], A[0, :3]]), [0, 0, 0, 1]]), Q_GRASP, restarts=0).q
    pref = Q_GRASP.copy()
    pref[:7] = [-0.9, 0.4, 1.1, -1.5, -0.6, 2.4, -0.5]
    plain = joints_from_tcp_actions(A, q0, panda)
    pulled = joints_from_tcp_actions(A, q0, panda, q_pref=pref)
    for Q in (plain, pulled):
        reached = np.stack([panda.fk(q)[:3, 3] for q in Q])
        assert np.abs(reached - A[:, :3]).max() < 2e-3  # the TCP path is the commanded one either way
        assert np.allclose(Q[:, 7:], 0.04)
    d_plain = np.abs(plain[-1, :7] - pref[:7]).max()
    assert np.abs(pulled[-1, :7] - pref[:7]).max() < d_plain - 0.2  # only the elbow moved, toward the posture
    assert joint_margin(panda, pulled[-1]) >= 0.0


def test_arc_posture_chooses_near_the_handle_and_stops_pulling_once_the_gripper_closes():
    from afford_studio.eval.controllers import POSTURE_RADII, ArcPosture
    from afford_studio.robot.state import robot_state

    panda = thread_panda()
    T = panda.fk(Q_GRASP)
    aff = {"contact": CONTACT, "trajectory": TRAJ}
    A = np.zeros((16, 10))
    A[:, :3], A[:, 3:9] = T[:3, 3], rot6d(T[:3, :3])
    A[:, 9] = [0.08] * 6 + [0.0] * 10  # open, then closing on the handle
    post = ArcPosture()
    far = Q_GRASP.copy()
    far[:7] = [0.0, -0.5, 0.0, -2.4, 0.0, 1.9, 0.8]  # the TCP well beyond the first radius
    assert np.linalg.norm(panda.fk(far)[:3, 3] - CONTACT) > POSTURE_RADII[0]
    plain = joints_from_tcp_actions(A, far, panda)
    out, info = post.joints(A, robot_state(far, panda).astype(np.float64), aff, plain)
    assert out is plain and info == {} and post.choice is None  # too far: executed as it is
    out, info = post.joints(A, robot_state(Q_GRASP, panda).astype(np.float64), aff,
                            joints_from_tcp_actions(A, Q_GRASP, panda))
    assert post.stage == 2 and info["posture"]["reach"] == 1.0 and info["posture"]["margin"] >= MIN_MARGIN
    assert out.shape == (16, 9)
    reached = np.stack([panda.fk(q)[:3, 3] for q in out])
    assert np.abs(reached - A[:, :3]).max() < 2e-3
    assert np.abs(out[5, :7] - Q_GRASP[:7]).max() > 0.1  # the open prefix swung toward the posture
    # closed: plain chained IK from the last pulled target (no more null-space motion than IK's own)
    assert np.abs(out[6:, :7] - out[5, :7]).max() < 0.02
    post.reset()
    assert post.choice is None and post.stage == 0


def test_an_unknown_posture_is_refused_in_one_line(tmp_path):
    from afford_studio.errors import UsageError
    from afford_studio.eval.commands import resolve_source

    (tmp_path / "ckpt").mkdir()
    with pytest.raises(UsageError, match="unknown posture 'elbow'"):
        resolve_source("checkpoint", str(tmp_path / "ckpt"), "afforddp", "default", posture="elbow")
    assert resolve_source("checkpoint", str(tmp_path / "ckpt"), "afforddp", "default", posture="arc").posture == "arc"
