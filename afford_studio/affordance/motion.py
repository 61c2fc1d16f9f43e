"""What kind of motion a transferred affordance describes: a straight pull, or a turn about a hinge standing
upright (a side-hinged door) or lying flat (a drop-down door: ovens, dishwashers, flaps), and among those a
lying hinge near the floor (a drop-down door whose handle the arm must follow down to the ground).

The kind is read from the trajectory alone, the same way the arm-posture module reads its hinge: the
post-contact path of a door lies on a circle, and the normal of the plane through its points is the hinge
axis (``robot.posture.hinge_axis``). A path within ``STRAIGHT_TOL`` of its chord is a translation. A policy routed by motion kind
(``policy.routing``) therefore follows whatever the transfer, or the user's correction, says the part does.

A lying hinge is a ``floor_hinge`` when the fitted circle's centre (``robot.posture.hinge_circle``) lies less
than ``FLOOR_HINGE_HEIGHT`` above the robot base's plane (the floor the arm stands on). The kinds nest: a
``floor_hinge`` is a ``horizontal_hinge`` too (``MOTION_PARENT``), so a routed checkpoint without a
``floor_hinge`` member runs its ``horizontal_hinge`` member (or its default) on such doors, as before.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np

from afford_studio.robot.posture import hinge_axis, hinge_circle

MotionKind = Literal["straight", "vertical_hinge", "horizontal_hinge", "floor_hinge"]
MOTION_KINDS: tuple[str, ...] = get_args(MotionKind)
MOTION_PARENT: dict[str, str] = {"floor_hinge": "horizontal_hinge"}
"""The broader kind each narrower kind also is (a routed checkpoint falls back along it)."""
UPRIGHT_COS = float(np.cos(np.deg2rad(45.0)))
"""A hinge axis within 45 degrees of the world's up axis (|n_z| >= this) stands upright."""
FLOOR_HINGE_HEIGHT = 0.10
"""A lying hinge whose centre is less than this (m) above the robot base's plane is a floor hinge."""


def motion_kind(trajectory: np.ndarray, contact: np.ndarray | None = None,
                base_pose: np.ndarray | None = None) -> MotionKind:
    """The kind of motion of a post-contact path ``trajectory`` (L, 3, world) starting at ``contact`` (3,) when
    given (``hinge_axis``'s arguments and errors); ``base_pose`` (4, 4): the robot base in the world (default
    identity), whose x-y plane is the floor a ``floor_hinge`` is measured from."""
    n = hinge_axis(trajectory, contact)
    if n is None:
        return "straight"
    if abs(n[2]) >= UPRIGHT_COS:
        return "vertical_hinge"
    return "floor_hinge" if hinge_height(trajectory, contact, base_pose) < FLOOR_HINGE_HEIGHT else "horizontal_hinge"


def hinge_height(trajectory: np.ndarray, contact: np.ndarray | None = None,
                 base_pose: np.ndarray | None = None) -> float:
    """Height (m) of the centre of the circle a turning path ``trajectory`` (L, 3) from ``contact`` (3; the
    path's first point when None) lies on, above the x-y plane of ``base_pose`` (4, 4; default identity);
    inf for a straight path."""
    P = np.asarray(trajectory, dtype=np.float64).reshape(-1, 3)
    c, P = (P[0], P[1:]) if contact is None else (np.asarray(contact, dtype=np.float64).reshape(3), P)
    fit = hinge_circle(c, P)
    if fit is None:
        return float("inf")
    centre = fit[0]
    if base_pose is not None:
        T = np.asarray(base_pose, dtype=np.float64).reshape(4, 4)
        centre = T[:3, :3].T @ (centre - T[:3, 3])
    return float(centre[2])


def route_kinds(kind: str) -> list[str]:
    """``kind`` and the broader kinds it also is, narrowest first (``MOTION_PARENT``)."""
    out = [kind]
    while out[-1] in MOTION_PARENT:
        out.append(MOTION_PARENT[out[-1]])
    return out


MOTION_WORDS: dict[str, str] = {
    "straight": "a straight pull",
    "vertical_hinge": "a turn about an upright hinge (side-hinged door)",
    "horizontal_hinge": "a turn about a lying hinge (drop-down door)",
    "floor_hinge": "a turn about a lying hinge near the floor (drop-down door hinged low)",
}
"""Each motion kind in words, as the studio shows it."""


def describe_motion(trajectory, contact=None) -> str:
    """``motion_kind`` in words (``MOTION_WORDS``); "unknown (...)" for a path it refuses."""
    try:
        return MOTION_WORDS[motion_kind(trajectory, contact)]
    except ValueError:
        return "unknown (the trajectory is not a finite (L, 3) path)"
