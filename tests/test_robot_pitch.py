"""The grasp turned about a handle bar parallel to the hinge (``robot.posture.choose_pitch``, ``eval --posture
pitch``): it follows a traced dishwasher's arc further than the policy's own grasp, leaves a grasp that already
follows alone, and the policy is shown exactly the state it would have seen without the turn."""

from __future__ import annotations

import numpy as np

from afford_studio.eval.controllers import GraspPitch
from afford_studio.robot.panda import thread_panda
from afford_studio.robot.posture import PITCHES_DEG, PitchChoice, arc_motions, choose_pitch, hinge_axis, rotation_about
from afford_studio.robot.state import quat_wxyz, rot6d

# a dev dishwasher (dishwasher-10006, seed 600002) with the shipped OpenDoor policy: the joints 15 cm before the
# grasp, the transferred contact and trajectory, and the gripper's orientation at the grasp. Its own grasp follows
# 75 % of the 42-degree arc before joint 6 reaches its limit (the episode lost the handle at 0.36 rad).
Q = [0.2249, 0.0693, -0.2046, -1.5394, -0.0286, 2.3986, -0.7702, 0.0399, 0.0399]
C = [0.7421, 0.0075, 0.5784]
TAU = [[0.7421, 0.0075, 0.5784], [0.6826, 0.0069, 0.5693], [0.6244, 0.0063, 0.5541], [0.5681, 0.0058, 0.5329],
       [0.5143, 0.0054, 0.5059], [0.4637, 0.005, 0.4734], [0.4167, 0.0047, 0.4358], [0.3739, 0.0045, 0.3935]]
R = [[-0.0256, 0.7, 0.7137], [0.999, 0.0435, -0.0068], [-0.0358, 0.7128, -0.7004]]


def _grasp(R, c):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = np.asarray(R), np.asarray(c)
    return T


def test_a_turned_grasp_follows_the_dishwasher_arc_further():
    c, tau = np.asarray(C), np.asarray(TAU)
    n = hinge_axis(tau, c)
    assert abs(n[1]) > 0.99  # the drop-down door's hinge lies along y
    ch = choose_pitch(thread_panda(), Q, _grasp(R, c), arc_motions(c, tau), n)
    assert ch.baseline_reach == 0.75
    assert ch.angle != 0.0 and round(np.degrees(ch.angle)) in PITCHES_DEG
    assert ch.reach > ch.baseline_reach


def test_a_grasp_that_follows_already_is_left_alone():
    panda = thread_panda()
    q = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.785, 0.04, 0.04])
    T = panda.fk(q)
    c = T[:3, 3]
    hinge = c + np.array([0.0, 0.3, 0.0])  # a small side-hinged door: 34 degrees of a 0.3 m arc
    tau = np.array([hinge + rotation_about([0, 0, 1], a) @ (c - hinge) for a in np.linspace(0.075, 0.6, 8)])
    ch = choose_pitch(panda, q, T, arc_motions(c, tau), hinge_axis(tau, c))
    assert ch.baseline_reach == 1.0 and ch.baseline_margin >= 0.05
    assert ch.angle == 0.0 and ch.reach == 1.0


def _state(p, Rm, width):
    s = np.zeros(16)
    s[7] = s[8] = width / 2
    s[9:12], s[12:16] = p, quat_wxyz(Rm)
    return s


def test_the_policy_is_shown_the_state_turned_back():
    g = GraspPitch()
    axis = np.array([0.0, 1.0, 0.0])
    g.choice = PitchChoice(angle=0.3, axis=axis, reach=1.0, margin=0.1, baseline_reach=0.5, baseline_margin=0.0)
    g.decided, g.c = True, np.asarray(C)
    Rt = rotation_about(axis, 0.3)
    Rm = rotation_about([1.0, 0.2, 0.0], 0.7)
    for width, p in ((0.08, np.asarray(C) + [-0.1, 0.02, 0.03]), (0.017, np.asarray(C) + [-0.05, 0.0, -0.01])):
        # what the executor commands for a policy target (p, Rm): turned about the bar's line through c while
        # open, about the TCP while holding
        p_exec = g.c + Rt @ (p - g.c) if width >= 0.04 else p
        shown = g.observed(_state(p_exec, Rt @ Rm, width))
        assert np.allclose(shown[9:12], p, atol=1e-9)
        assert np.allclose(shown[12:16], quat_wxyz(Rm), atol=1e-9)
    g.choice = None
    s = _state(np.asarray(C), Rm, 0.08)
    assert g.observed(s) is s  # nothing chosen: the state as it is


def test_the_turn_needs_a_handle_bar_along_the_hinge():
    c, tau = np.asarray(C), np.asarray(TAU)
    native = np.zeros((16, 10))
    native[:, :3], native[:, 3:9], native[:, 9] = c, rot6d(np.asarray(R)), 0.08
    for handle, why in ((None, "no detected handle bar"), ([0.0, 0.0, 1.0], "deg off the hinge axis")):
        g = GraspPitch()
        info = g._decide(native, np.asarray(Q), {"contact": c, "trajectory": tau, "handle_axis": handle})
        assert why in info["skipped"] and g.choice is None
    straight = np.linspace(c, c + [-0.3, 0, 0], 8)
    info = GraspPitch()._decide(native, np.asarray(Q), {"contact": c, "trajectory": straight, "handle_axis": [0, 1, 0]})
    assert info == {"skipped": "no hinge"}
