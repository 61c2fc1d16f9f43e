"""Handles of panels standing proud of the front (a pulled-out drawer), on ray-cast RGB-D frames.

A small drawer front pulled 0.2 m out of a large carcass is too small a share of the object's points for
``detect_handles``' plane search, and its handle lies further in front of the carcass than the handle search
reaches, so before ``proud_front_handles`` the pulled-out drawer had no candidate at all (the kitchen islands
of CloseDrawer's transfer bench). A closed front has no proud panel: its handles are the same, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from afford_studio.affordance.geometry import detect_handles, proud_front_handles, segment_planes
from afford_studio.perception.pointcloud import voxel_downsample
from tests.raycast_util import box_scene

CAM = np.array([-1.6, 0.0, 0.6])
SMALL_BAR_Y = (-0.05, 0.05)
SMALL_BAR_Z = 0.62


def _cabinet(pulled: float = 0.0, niche: bool = False):
    """A 1.0 x 0.8 m carcass front (x = 0) with two closed drawers' bars (3.5 cm proud) low on it and a small
    drawer (front 0.2 x 0.09 m, bar 10 cm) high on it, pulled out by ``pulled`` m toward the camera.
    ``niche``: an open niche 0.25 m deep in the carcass's right part with a door and its bar at its back."""
    boxes = [
        (np.array([0.0, -0.5, 0.1]), np.array([0.5, 0.5, 0.9]), True),  # the carcass
        (np.array([-0.055, -0.35, 0.29]), np.array([-0.02, -0.15, 0.31]), True),  # closed drawers' bars
        (np.array([-0.055, 0.15, 0.29]), np.array([-0.02, 0.35, 0.31]), True),
        (np.array([-pulled - 0.02, -0.1, SMALL_BAR_Z - 0.045]), np.array([-pulled, 0.1, SMALL_BAR_Z + 0.045]),
         True),  # the small drawer's front panel
        (np.array([-pulled - 0.055, SMALL_BAR_Y[0], SMALL_BAR_Z - 0.01]),
         np.array([-pulled - 0.02, SMALL_BAR_Y[1], SMALL_BAR_Z + 0.01]), True),  # its bar
    ]
    if niche:
        # the niche is carved by drawing its back first: the carcass box is split around it
        boxes[0] = (np.array([0.0, -0.5, 0.1]), np.array([0.5, 0.2, 0.9]), True)
        boxes += [(np.array([0.0, 0.45, 0.1]), np.array([0.5, 0.5, 0.9]), True),  # the carcass's right side
                  (np.array([0.0, 0.2, 0.1]), np.array([0.5, 0.45, 0.35]), True),  # below the niche
                  (np.array([0.0, 0.2, 0.75]), np.array([0.5, 0.45, 0.9]), True),  # above it
                  (np.array([0.25, 0.2, 0.35]), np.array([0.5, 0.45, 0.75]), True),  # its back: a door
                  (np.array([0.215, 0.24, 0.45]), np.array([0.25, 0.26, 0.65]), True)]  # the door's bar
    return box_scene(boxes, CAM, f=500.0)


def _near(hs, p, tol=0.02):
    return [h for h in hs if float(np.min(np.linalg.norm(h.points - p, axis=1))) < tol]


def _same(a, b) -> bool:
    return len(a) == len(b) and all(np.array_equal(x.points, y.points) and np.array_equal(x.face_center, y.face_center)
                                    and np.array_equal(x.axis, y.axis) and x.length == y.length
                                    and x.plane.d == y.plane.d and np.array_equal(x.plane.n, y.plane.n)
                                    for x, y in zip(a, b))


def test_pulled_out_small_drawer_is_found_by_the_proud_search():
    pulled = 0.2
    sc = _cabinet(pulled)
    pts = sc.point_cloud(sc.mask.astype(bool))
    cam = sc.cam_to_world[:3, 3]
    bar = np.array([-pulled - 0.055, 0.0, SMALL_BAR_Z])
    # the precondition: its panel is under the plane search's share, so the old search misses the handle
    vox = voxel_downsample(pts, 0.008)
    panel = np.abs(vox[:, 0] + pulled + 0.02) < 0.004
    assert panel.sum() < 0.03 * len(vox) and panel.sum() > 150, (panel.sum(), len(vox))
    old = detect_handles(pts, cam, proud=False)
    assert not _near(old, bar), [h.face_center for h in old]
    assert len(_near(old, np.array([-0.055, -0.25, 0.30]))) == 1  # the closed drawers are found either way
    new = detect_handles(pts, cam)
    got = _near(new, bar)
    assert len(got) == 1, [h.face_center for h in new]
    h = got[0]
    assert abs(h.length - (SMALL_BAR_Y[1] - SMALL_BAR_Y[0])) < 0.02, h.length
    assert abs(h.face_center[1]) < 0.01 and abs(h.face_center[2] - SMALL_BAR_Z) < 0.01, h.face_center
    # it protrudes from the drawer's own panel (x = -pulled - 0.02), not from the carcass
    assert abs(-h.plane.d / h.plane.n[0] - (-pulled - 0.02)) < 0.01, (h.plane.n, h.plane.d)
    assert abs(h.height - 0.035) < 0.01, h.height
    # the old handles are kept as they were, the new one after them
    assert _same(old, new[: len(old)])


@pytest.mark.parametrize("niche", [False, True])
def test_closed_front_handles_are_unchanged(niche):
    """The small drawer closed (flush with the carcass), with and without a handle-bearing niche 0.25 m
    behind the front: the proud search adds nothing and every handle is the one found without it."""
    sc = _cabinet(0.0, niche=niche)
    pts = sc.point_cloud(sc.mask.astype(bool))
    cam = sc.cam_to_world[:3, 3]
    old = detect_handles(pts, cam, proud=False)
    assert len(_near(old, np.array([-0.055, 0.0, SMALL_BAR_Z]))) == 1
    if niche:
        assert len(_near(old, np.array([0.215, 0.25, 0.55]))) == 1  # the niche door's bar, off its back
    assert _same(old, detect_handles(pts, cam))


def test_a_front_proud_of_a_niche_is_not_searched_again():
    """In front of the niche's back (a handle-bearing plane) the carcass front itself lies 0.25 m proud; it
    is a plane found already, so the search skips its points (``seen``): without that it would find the
    front's handles a second time, off a refitted plane."""
    sc = _cabinet(0.0, niche=True)
    pts = sc.point_cloud(sc.mask.astype(bool))
    cam = sc.cam_to_world[:3, 3]
    vox = voxel_downsample(pts, 0.008)
    hs = detect_handles(pts, cam, proud=False)
    back = _near(hs, np.array([0.215, 0.25, 0.55]))[0].plane
    seen = np.zeros(len(vox), dtype=bool)
    for _, _, inl in segment_planes(vox, n_planes=8, threshold=0.006, min_frac=0.03):
        seen |= inl
    assert proud_front_handles(pts, vox, [back], cam, seen=seen) == []
    again = proud_front_handles(pts, vox, [back], cam)
    assert _near(again, np.array([-0.055, 0.0, SMALL_BAR_Z])), [h.face_center for h in again]
