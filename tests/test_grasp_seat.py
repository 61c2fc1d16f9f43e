"""The executor's deeper grasp of a drop-down door's bar (``eval.controllers.GraspSeat``, ``held="seat"``)."""

import numpy as np
import pytest

from afford_studio.eval.controllers import SEAT_DEPTH, SEAT_MAX, GraspSeat
from afford_studio.robot.state import quat_wxyz, rot6d, tcp_from_state

HINGE = np.array([0.7, 0.0, 0.2])  # a drop-down door's hinge line passes here, along y


def drop_door(radius=0.5):
    c = HINGE + np.array([0.0, 0.0, radius])
    ang = np.linspace(0.1, np.pi / 4, 8)
    return c, np.stack([HINGE + radius * np.array([-np.sin(a), 0.0, np.cos(a)]) for a in ang])


def side_door(radius=0.4):
    """A door hinged about a vertical axis at x = 0.7, y = radius; the handle at y = 0."""
    h = np.array([0.7, radius, 0.5])
    c = np.array([0.7, 0.0, 0.5])
    ang = np.linspace(0.1, np.pi / 4, 8)
    return c, np.stack([h + radius * np.array([-np.sin(a), -np.cos(a), 0.0]) for a in ang])


def approach_down(pitch_deg=58.0):
    """A TCP whose approach z points into the door (+x) and down by ``pitch_deg``; fingers (y) across the bar."""
    p = np.radians(pitch_deg)
    z = np.array([np.cos(p), 0.0, -np.sin(p)])
    y = np.array([np.sin(p), 0.0, np.cos(p)])
    return np.stack([np.cross(y, z), y, z], axis=1)


def state_at(p, R, width):
    return np.concatenate([np.zeros(7), [width / 2, width / 2], p, quat_wxyz(R)])


def rows(points, R, widths):
    return np.stack([np.concatenate([p, rot6d(R[None])[0], [w]]) for p, w in zip(points, widths)])


def test_closing_targets_move_along_their_approach_and_the_state_is_shown_back():
    c, tau = drop_door()
    seat = GraspSeat()
    seat.reset({"contact": c, "trajectory": tau})
    R = approach_down()
    z = R[:, 2]
    # the policy reaches the bar's outer face (the contact 0.3 cm ahead of the TCP) and closes there
    short = c - 0.003 * z
    native = rows([short - 0.05 * z, short, short, short], R, [0.08, 0.08, 0.0, 0.0])
    out, rec = seat.seat(native, state_at(short - 0.05 * z, R, 0.08))
    delta = 0.003 + SEAT_DEPTH
    assert rec == {"held": {"seat": {"depth_cm": pytest.approx(0.3, abs=1e-6), "delta_cm": pytest.approx(100 * delta)}}}
    np.testing.assert_allclose(out[:2], native[:2])  # open rows untouched
    np.testing.assert_allclose(out[2:, :3], native[2:, :3] + delta * z, atol=1e-9)
    np.testing.assert_allclose(out[:, 3:], native[:, 3:])  # orientations and widths untouched
    assert (c - out[2, :3]) @ z == pytest.approx(-SEAT_DEPTH)  # the contact now 1 cm behind the TCP
    # open fingers are shown as they are; closed ones with the TCP moved back by the seat
    open_state = state_at(short + delta * z, R, 0.08)
    np.testing.assert_allclose(seat.observed(open_state), open_state)
    shown = seat.observed(state_at(short + delta * z, R, 0.02))
    np.testing.assert_allclose(tcp_from_state(shown)[:3, 3], short, atol=1e-6)
    # later chunks keep the same depth while closed; opening every target ends the seat
    out2, rec2 = seat.seat(native[2:], state_at(short + delta * z, R, 0.02))
    assert rec2 == {} and np.allclose(out2[:, :3], native[2:, :3] + delta * z)
    assert seat.seat(rows([short], R, [0.08]), state_at(short, R, 0.08)) == (None, {})
    assert seat.delta is None


def test_the_seat_is_bounded_and_only_for_drop_down_doors():
    c, tau = drop_door()
    R = approach_down()
    z = R[:, 2]
    seat = GraspSeat()
    seat.reset({"contact": c, "trajectory": tau})
    far = c - 0.05 * z  # a grasp closing 5 cm short: moved at most SEAT_MAX
    out, _ = seat.seat(rows([far], R, [0.0]), state_at(far, R, 0.08))
    np.testing.assert_allclose(out[0, :3], far + SEAT_MAX * z)
    deep = GraspSeat()  # already deeper than the seat: nothing moves
    deep.reset({"contact": c, "trajectory": tau})
    assert deep.seat(rows([c + 0.02 * z], R, [0.0]), state_at(c, R, 0.08)) == (None, {}) and deep.delta == 0.0
    away = GraspSeat()  # closing far from the contact is no grasp of this bar
    away.reset({"contact": c, "trajectory": tau})
    assert away.seat(rows([c + np.array([0.0, 0.2, 0.0])], R, [0.0]), state_at(c, R, 0.08)) == (None, {})
    assert away.delta is None
    cs, taus = side_door()
    side = GraspSeat()
    side.reset({"contact": cs, "trajectory": taus})
    assert not side.active and side.seat(rows([cs], R, [0.0]), state_at(cs, R, 0.08)) == (None, {})
    drawer = GraspSeat()
    drawer.reset({"contact": c, "trajectory": c + np.linspace(0.02, 0.2, 8)[:, None] * np.array([-1.0, 0.0, 0.0])})
    assert not drawer.active


def test_the_studio_says_when_a_grasp_was_seated():
    from web_panels.rollout_panel import seat_line

    assert seat_line({"held": {"step": 56, "seat": {"depth_cm": 0.26, "delta_cm": 1.26}}}) == (
        "  \nthe grasp was seated 1.3 cm deeper on the drop-down door's bar (the policy closed at its outer face)")
    assert seat_line({"held": {"step": 56, "seat": {"depth_cm": -2.0, "delta_cm": 0.0}}}) == ""
    assert seat_line({"held": {}}) == "" and seat_line({}) == ""
