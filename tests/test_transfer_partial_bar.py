"""Where the contact goes on a handle whose source bar is only partly seen, on ray-cast RGB-D frames (no
renderer). CloseDrawer's memory entries show the drawer pulled out under the robot's gripper, which hides
part of the handle: the detected bar is a piece, and the source contact's fraction of it
(``handle_relative``) put the target's contact up to 17 cm off its (wholly seen) handle. The rule
(``static.source_bar_relative``): a bar with an end hidden behind an occluder, or a contact off the bar, gives
the middle of the target's bar; a wholly seen bar (every closed drawer and door) keeps its fraction bit for
bit."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.affordance.geometry import detect_handles
from afford_studio.affordance.static import (OFF_BAR_REL, HandleRefiner, handle_relative, hidden_ends,
                                             source_bar_relative)
from afford_studio.perception.rgbd import RGBDScene
from tests.raycast_util import box_scene

H, W, F = 480, 640, 600.0
CAM = np.array([-1.2, 0.0, 0.6])
BAR_Y = (-0.08, 0.08)  # the handle bar's extent along world y (its centre at y = 0)
BAR_Z = 0.60


def _front(pulled: float = 0.0, occluder: bool = False, front_y: tuple[float, float] = (-0.3, 0.3),
           wall: bool = False) -> RGBDScene:
    """A cabinet front (the plane x = 0) with a drawer front 0.4 x 0.2 m and its 16 cm bar (3.5 cm proud),
    the drawer pulled out by ``pulled`` metres toward the camera; ``occluder``: a box between the camera and
    the bar's -y half (a gripper), outside the object's mask; ``wall``: a wall 0.5 m behind the front, outside
    the mask."""
    boxes = [  # (lo, hi, in the object's mask)
        (np.array([0.0, front_y[0], 0.1]), np.array([0.3, front_y[1], 0.8]), True),  # the carcass
        (np.array([-pulled - 0.02, -0.2, 0.5]), np.array([-pulled, 0.2, 0.7]), True),  # the drawer's front panel
        (np.array([-pulled - 0.055, BAR_Y[0], BAR_Z - 0.01]), np.array([-pulled - 0.02, BAR_Y[1], BAR_Z + 0.01]),
         True),  # the bar
    ]
    if wall:
        boxes.append((np.array([0.5, -3.0, -3.0]), np.array([0.6, 3.0, 3.0]), False))
    if occluder:
        boxes.append((np.array([-pulled - 0.30, -0.12, BAR_Z - 0.06]), np.array([-pulled - 0.25, -0.01, BAR_Z + 0.06]),
                      False))
    return box_scene(boxes, CAM, H, W, F)


def _bar(sc: RGBDScene, near: np.ndarray):
    """The detected handle bar nearest ``near`` (world), and the object's mask."""
    mask = sc.mask.astype(bool)
    hs = detect_handles(sc.point_cloud(mask), sc.cam_to_world[:3, 3])
    assert hs, "no handle detected"
    h = min(hs, key=lambda x: float(np.min(np.linalg.norm(x.points - near, axis=1))))
    assert float(np.min(np.linalg.norm(h.points - near, axis=1))) < 0.03, [x.face_center for x in hs]
    return h, mask


@pytest.mark.parametrize("pulled", [0.0, 0.2])
@pytest.mark.parametrize("along", [0.0, 0.05])
def test_wholly_seen_bar_keeps_its_fraction_bit_for_bit(pulled, along):
    """A closed drawer (and a pulled-out one nobody stands in front of): both ends seen, the contact on the
    bar; the fraction is ``handle_relative``'s exactly under either rule, and so is the placed contact."""
    sc = _front(pulled)
    c = np.array([-pulled - 0.055, along, BAR_Z])
    h, mask = _bar(sc, c)
    assert abs(h.length - (BAR_Y[1] - BAR_Y[0])) < 0.02, h.length
    assert hidden_ends(sc, mask, h) == []
    old = handle_relative(h, c)
    for rule in ("center", "relative"):
        rel, info = source_bar_relative(sc, mask, h, c, rule)
        assert rel == old and not info["partial"] and info["hidden_ends"] == [], (rule, rel, old, info)
    ref = HandleRefiner(select="structure")
    assert ref.partial_bar == "center"
    anchor = h.points[0]
    assert np.array_equal(ref.place_on(h, anchor, source_bar_relative(sc, mask, h, c)[0]),
                          ref.place_on(h, anchor, old))
    if along:
        assert abs(old - along / h.length) < 0.08  # the fraction is kept off the middle


def test_bar_end_at_the_silhouette_is_not_hidden():
    """A bar ending where the object ends (a wall behind it): the background is no occluder."""
    sc = _front(0.0, front_y=(-0.3, 0.3), wall=True)
    c = np.array([-0.055, 0.0, BAR_Z])
    h, mask = _bar(sc, c)
    # move the probe past the carcass's side: beyond y = 0.3 the wall, further from the camera, is seen
    far = h.__class__(points=h.points, center=h.center, face_center=h.face_center + np.array([0.0, 0.25, 0.0]),
                      axis=h.axis, length=h.length, height=h.height, plane=h.plane)
    assert hidden_ends(sc, mask, far) == []


def test_gripper_over_a_pulled_out_handle_hides_one_end():
    """The CloseDrawer memory case: the gripper hides the bar's -y half; the detected piece is about half the
    bar, its -y end hidden, and the contact (the bar's middle, behind the gripper's edge) lies off the piece's
    middle. The fraction of the piece would put a whole target bar's contact far off its middle; the rule
    puts it at the middle."""
    pulled = 0.2
    sc = _front(pulled, occluder=True)
    c = np.array([-pulled - 0.055, 0.0, BAR_Z])  # the true contact: the bar's middle
    h, mask = _bar(sc, np.array([-pulled - 0.055, 0.04, BAR_Z]))
    assert h.length < 0.11, h.length  # a piece of the 16 cm bar
    ends = hidden_ends(sc, mask, h)
    assert len(ends) == 1, ends
    hidden_dir = h.axis if ends == ["+"] else -h.axis
    assert hidden_dir[1] < -0.9, (ends, h.axis)  # the hidden end is the -y one, under the gripper
    old = handle_relative(h, c)
    assert abs(old) > 0.3, old
    rel, info = source_bar_relative(sc, mask, h, c, "center")
    assert rel == 0.0 and info["partial"] and info["hidden_ends"] == ends
    assert info["relative_seen"] == round(old, 4)
    assert source_bar_relative(sc, mask, h, c, "relative")[0] == old  # the earlier rule, kept as a variant
    # placed on a wholly seen target bar of the same size: the middle, against |old| x 16 cm off it
    tgt_sc = _front(0.15)
    tgt, _ = _bar(tgt_sc, np.array([-0.205, 0.0, BAR_Z]))
    ref = HandleRefiner(select="structure")
    mid = ref.place_on(tgt, tgt.points[0], rel)
    assert np.array_equal(mid, tgt.face_center)
    assert abs(mid[1]) < 0.01, mid
    before = ref.place_on(tgt, tgt.points[0], old)
    assert abs(before[1]) > 0.04, before


def test_contact_off_the_bar_counts_as_partial():
    """No occluder, but the source contact lies beyond the detected bar's end (|fraction| > OFF_BAR_REL):
    the bar is not the whole handle, so the middle is used."""
    sc = _front(0.0)
    h, mask = _bar(sc, np.array([-0.055, 0.0, BAR_Z]))
    c = h.face_center + (OFF_BAR_REL + 0.1) * h.length * h.axis
    rel, info = source_bar_relative(sc, mask, h, c)
    assert rel == 0.0 and info["contact_off_bar"] and info["hidden_ends"] == []
    c_in = h.face_center + 0.45 * h.length * h.axis  # near the end but on the bar: kept
    rel, info = source_bar_relative(sc, mask, h, c_in)
    assert rel == handle_relative(h, c_in) and not info["partial"]


def test_unknown_rule_is_refused():
    sc = _front(0.0)
    h, mask = _bar(sc, np.array([-0.055, 0.0, BAR_Z]))
    with pytest.raises(ValueError, match="partial_bar must be one of center, relative, got 'middle'"):
        source_bar_relative(sc, mask, h, h.face_center, "middle")
    with pytest.raises(ValueError, match="partial_bar must be one of center, relative, got 'x'"):
        HandleRefiner(partial_bar="x")
