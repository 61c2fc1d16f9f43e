"""The executor's pull of a held door along the transferred hinge (``eval.controllers.HeldCarry``) and the
hinge fit it rests on (``robot.posture.hinge_circle``, ``turn_angle``, ``rotation_motion``)."""

import numpy as np
import pytest

from afford_studio.eval.controllers import HELD_WIDTH, GraspSeat, HeldCarry
from afford_studio.robot.posture import hinge_circle, rotation_about, rotation_motion, turn_angle
from afford_studio.robot.state import quat_wxyz, rot6d, rot_from_6d

HINGE = np.array([0.7, 0.0, 0.2])  # a drop-down door's hinge line passes here, along y
RADIUS = 0.5


def drop_door(radius=RADIUS):
    """Contact and path of a drop-down door: the handle ``radius`` above a hinge along y, turning outward
    (toward -x, the robot) by up to 45 degrees."""
    c = HINGE + np.array([0.0, 0.0, radius])
    ang = np.linspace(0.1, np.pi / 4, 8)
    tau = np.stack([HINGE + radius * np.array([-np.sin(a), 0.0, np.cos(a)]) for a in ang])
    return c, tau


def test_hinge_circle_finds_the_axis_turning_the_path_positively():
    c, tau = drop_door()
    centre, axis = hinge_circle(c, tau)
    np.testing.assert_allclose(abs(axis @ np.array([0.0, 1.0, 0.0])), 1.0, atol=1e-6)
    np.testing.assert_allclose(centre, HINGE, atol=1e-6)  # on the hinge line, in the path's plane
    assert turn_angle(centre, axis, c, tau[-1]) == pytest.approx(np.pi / 4, abs=1e-6)
    M = rotation_motion(centre, axis, np.pi / 4)
    np.testing.assert_allclose((M @ np.append(c, 1.0))[:3], tau[-1], atol=1e-6)
    drawer = c + np.linspace(0.02, 0.2, 8)[:, None] * np.array([-1.0, 0.0, 0.0])
    assert hinge_circle(c, drawer) is None


def state_at(p, R, width):
    """The raw state (16,): arm joints (unused here), the two fingers, TCP position and quaternion."""
    return np.concatenate([np.zeros(7), [width / 2, width / 2], p, quat_wxyz(R)])


def grasp_rotation():
    """A TCP pointing into the door (+x), fingers across the horizontal bar (along z)."""
    z = np.array([1.0, 0.0, 0.0])
    y = np.array([0.0, 0.0, 1.0])
    return np.stack([np.cross(y, z), y, z], axis=1)


def test_closed_rows_are_carried_about_the_hinge_by_their_angle():
    c, tau = drop_door()
    carry = HeldCarry()
    carry.reset({"contact": c, "trajectory": tau})
    Rg = grasp_rotation()
    # the policy pulls straight back and turns its gripper far too fast; the last row opens the fingers
    p = c + np.outer([0.0, 0.02, 0.05, 0.08], [-1.0, 0.0, -0.02])
    R = [rotation_about(np.array([0.0, 1.0, 0.0]), -a) @ Rg for a in (0.0, 0.2, 0.4, 0.6)]
    native = np.stack([np.concatenate([p[t], rot6d(R[t][None])[0], [0.0 if t < 3 else 0.08]]) for t in range(4)])
    assert carry.carry(native, state_at(c, Rg, 0.08)) == (None, {})  # fingers open: nothing is held
    out, rec = carry.carry(native, state_at(c + 0.01, Rg, 0.01))  # closed on the bar, 1.7 cm from c
    assert rec == {"held": {"radius": pytest.approx(np.linalg.norm((c + 0.01 - HINGE)[[0, 2]]), abs=1e-3)}}
    centre, axis = hinge_circle(c, tau)
    g = c + 0.01
    for t in range(3):
        ang = turn_angle(centre, axis, g, p[t])
        M = rotation_motion(centre, axis, ang)
        np.testing.assert_allclose(out[t, :3], (M @ np.append(g, 1.0))[:3], atol=1e-9)  # on the circle
        np.testing.assert_allclose(rot_from_6d(out[t, 3:9][None])[0], M[:3, :3] @ Rg, atol=1e-6)  # door's turn
        assert out[t, 9] == native[t, 9]  # the width is the policy's
    np.testing.assert_allclose(out[3], native[3])  # an opening row is the policy's own
    assert carry.carry(native, state_at(c + 0.01, Rg, 0.01))[1] == {}  # the record comes once
    assert carry.carry(native, state_at(c, Rg, 0.08))[0] is None  # the fingers opened: the carry ends


def test_no_carry_without_a_hinge_or_far_from_the_contact():
    c, tau = drop_door()
    Rg = grasp_rotation()
    native = np.tile(np.concatenate([c, rot6d(Rg[None])[0], [0.0]]), (3, 1))
    carry = HeldCarry()
    carry.reset({"contact": c, "trajectory": tau})
    assert carry.carry(native, state_at(c + np.array([-0.1, 0.0, 0.0]), Rg, 0.0))[0] is None  # closed, 10 cm off
    drawer = c + np.linspace(0.02, 0.2, 8)[:, None] * np.array([-1.0, 0.0, 0.0])
    carry.reset({"contact": c, "trajectory": drawer})
    assert carry.carry(native, state_at(c, Rg, 0.0))[0] is None  # a drawer slides: nothing to carry
    carry.reset(None)
    assert carry.carry(native, state_at(c, Rg, 0.0))[0] is None
    assert HELD_WIDTH == pytest.approx(0.04)


def test_only_tcp_checkpoints_carry_and_the_cli_refuses_joint_ones(tmp_path):
    from afford_studio.errors import UsageError
    from afford_studio.eval.commands import resolve_source
    from afford_studio.eval.controllers import PolicyController
    import json
    from afford_studio.policy.config import PolicyConfig
    from afford_studio.policy.policy import AffordancePolicy

    def policy(space):
        cfg = PolicyConfig(variant="afforddp", action_space=space, frame="aligned" if space == "tcp" else "world",
                           n_points=64, scene_points=128, down_dims=(16, 32), horizon=16, n_obs=2, n_action=8)
        return AffordancePolicy(cfg)

    assert isinstance(PolicyController(policy("tcp"), held="carry").held, HeldCarry)
    assert isinstance(PolicyController(policy("tcp")).held, GraspSeat)  # auto: drop-down grasps seated
    assert PolicyController(policy("tcp"), held="policy").held is None
    assert PolicyController(policy("joint"), held="carry").held is None
    assert PolicyController(policy("joint")).held is None
    ck = tmp_path / "joint"  # what the CLI reads of a checkpoint before loading it: its stored config
    ck.mkdir()
    (ck / "policy.json").write_text(json.dumps({"config": {"variant": "afforddp", "action_space": "joint"}}))
    for mode in ("carry", "seat"):
        with pytest.raises(UsageError, match=f"--held {mode} moves the TCP targets of a grasp; this checkpoint predicts joint targets"):
            resolve_source("checkpoint", str(ck), "afforddp", "default", held=mode)
    with pytest.raises(UsageError, match="unknown held mode"):
        resolve_source("checkpoint", str(ck), "afforddp", "default", held="grip")
    assert resolve_source("checkpoint", str(ck), "afforddp", "default").held == "auto"
    assert resolve_source("checkpoint", str(ck), "afforddp", "default", held="policy").held == "policy"
