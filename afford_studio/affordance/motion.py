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


def motion_kind(trajectory: np.ndarray, contact: np.ndarray | None = None) -> MotionKind:
    """The kind of motion of a post-contact path ``trajectory`` (L, 3), world frame, starting at ``contact``
    (3,) when given (the path's first point otherwise). Raises ``ValueError`` for a path that is not (L >= 2, 3)
    of finite numbers."""
    P = np.asarray(trajectory, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2 or not np.isfinite(P).all():
        raise ValueError(f"a trajectory must be finite numbers of shape (L >= 2, 3), got shape {P.shape}")
    if contact is not None:
        c = np.asarray(contact, dtype=np.float64).reshape(3)
        P = np.vstack([c, P])
    chord = P[-1] - P[0]
    span = float(np.linalg.norm(chord))
    if span < 1e-9:
        return "straight"  # no motion at all: nothing turns
    u = chord / span
    rel = P - P[0]
    if np.linalg.norm(rel - np.outer(rel @ u, u), axis=1).max() < STRAIGHT_TOL:
        return "straight"
    n = np.linalg.svd(P - P.mean(0))[2][2]  # (3,) the plane's normal: the hinge axis
    return "vertical_hinge" if abs(n[2]) >= UPRIGHT_COS else "horizontal_hinge"
