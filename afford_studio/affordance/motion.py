"""What kind of motion a transferred affordance describes: a straight pull, or a turn about a hinge standing
upright (a side-hinged door) or lying flat (a drop-down door: ovens, dishwashers, flaps).

The kind is read from the trajectory alone, the same way the arm-posture module reads its hinge: the
post-contact path of a door lies on a circle, and the normal of the plane through its points is the hinge
axis. A path within ``STRAIGHT_TOL`` of its chord is a translation. A policy routed by motion kind
(``policy.routing``) therefore follows whatever the transfer, or the user's correction, says the part does.
"""

from __future__ import annotations

from typing import Literal, get_args

import numpy as np

from afford_studio.robot.posture import STRAIGHT_TOL

MotionKind = Literal["straight", "vertical_hinge", "horizontal_hinge"]
MOTION_KINDS: tuple[str, ...] = get_args(MotionKind)
UPRIGHT_COS = float(np.cos(np.deg2rad(45.0)))
"""A hinge axis within 45 degrees of the world's up axis (|n_z| >= this) stands upright."""


def hinge_axis(trajectory: np.ndarray, contact: np.ndarray | None = None) -> np.ndarray | None:
    """The unit axis (3,) a post-contact path ``trajectory`` (L, 3), world frame, turns about (the normal of
    the plane through its points; its sign is arbitrary), or None for a straight path (within
    ``STRAIGHT_TOL`` of its chord, or no motion). ``contact`` (3,), when given, is the path's first point.
    Raises ``ValueError`` for a path that is not (L >= 2, 3) of finite numbers."""
    P = np.asarray(trajectory, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2 or not np.isfinite(P).all():
        raise ValueError(f"a trajectory must be finite numbers of shape (L >= 2, 3), got shape {P.shape}")
    if contact is not None:
        P = np.vstack([np.asarray(contact, dtype=np.float64).reshape(3), P])
    chord = P[-1] - P[0]
    span = float(np.linalg.norm(chord))
    if span < 1e-9:
        return None  # no motion at all: nothing turns
    u = chord / span
    rel = P - P[0]
    if np.linalg.norm(rel - np.outer(rel @ u, u), axis=1).max() < STRAIGHT_TOL:
        return None
    return np.linalg.svd(P - P.mean(0))[2][2]


def motion_kind(trajectory: np.ndarray, contact: np.ndarray | None = None) -> MotionKind:
    """The kind of motion of a post-contact path ``trajectory`` (L, 3) starting at ``contact`` (3,) when given
    (``hinge_axis``'s arguments and errors)."""
    n = hinge_axis(trajectory, contact)
    if n is None:
        return "straight"
    return "vertical_hinge" if abs(n[2]) >= UPRIGHT_COS else "horizontal_hinge"
