"""What kind of motion a transferred affordance describes: a straight pull, or a turn about a hinge standing
upright (a side-hinged door) or lying flat (a drop-down door: ovens, dishwashers, flaps).

The kind is read from the trajectory alone, the same way the arm-posture module reads its hinge: the
post-contact path of a door lies on a circle, and the normal of the plane through its points is the hinge
axis (``robot.posture.hinge_axis``). A path within ``STRAIGHT_TOL`` of its chord is a translation. A policy routed by motion kind
(``policy.routing``) therefore follows whatever the transfer, or the user's correction, says the part does.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np

from afford_studio.robot.posture import hinge_axis

MotionKind = Literal["straight", "vertical_hinge", "horizontal_hinge"]
MOTION_KINDS: tuple[str, ...] = get_args(MotionKind)
UPRIGHT_COS = float(np.cos(np.deg2rad(45.0)))
"""A hinge axis within 45 degrees of the world's up axis (|n_z| >= this) stands upright."""


def motion_kind(trajectory: np.ndarray, contact: np.ndarray | None = None) -> MotionKind:
    """The kind of motion of a post-contact path ``trajectory`` (L, 3) starting at ``contact`` (3,) when given
    (``hinge_axis``'s arguments and errors)."""
    n = hinge_axis(trajectory, contact)
    if n is None:
        return "straight"
    return "vertical_hinge" if abs(n[2]) >= UPRIGHT_COS else "horizontal_hinge"


MOTION_WORDS: dict[str, str] = {
    "straight": "a straight pull",
    "vertical_hinge": "a turn about an upright hinge (side-hinged door)",
    "horizontal_hinge": "a turn about a lying hinge (drop-down door)",
}
"""Each motion kind in words, as the studio shows it."""


def describe_motion(trajectory, contact=None) -> str:
    """``motion_kind`` in words (``MOTION_WORDS``); "unknown (...)" for a path it refuses."""
    try:
        return MOTION_WORDS[motion_kind(trajectory, contact)]
    except ValueError:
        return "unknown (the trajectory is not a finite (L, 3) path)"
