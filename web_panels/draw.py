"""Small drawing helpers shared by the panels (colours, polylines, subsampling)."""

from __future__ import annotations

import numpy as np

SOURCE_COLOR = (255, 140, 0)  # orange: the source entry (inset), its contact and trajectory
ALIGNED_COLOR = (190, 150, 255)  # light violet: the source part after ICP, drawn over the target part
TARGET_COLOR = (220, 30, 60)
TRAJ_COLOR = (255, 200, 0)
GUIDED_COLOR = (40, 180, 90)
UNGUIDED_COLOR = (90, 120, 255)
ACTIVE_COLOR = (255, 40, 200)  # magenta: guidance acted
CONTACT_COLOR = (0, 215, 255)  # cyan: the target contact, used by no other layer
CANDIDATE_COLOR = (150, 255, 60)  # lime: the other candidate parts of an ambiguous transfer (click: use it)
ROLLOUT_COLOR = (30, 30, 30)
OBS_COLOR = (150, 90, 40)  # brown: the policy's observation cloud the samples were conditioned on


def subsample(points: np.ndarray, colors: np.ndarray | None, n: int, seed: int = 0):
    """At most ``n`` points (random, deterministic)."""
    if len(points) <= n:
        return points, colors
    idx = np.random.default_rng(seed).choice(len(points), n, replace=False)
    return points[idx], (colors[idx] if colors is not None else None)


def polyline_segments(points: np.ndarray) -> np.ndarray:
    """(N, 3) polyline -> (N-1, 2, 3) segments for ``add_line_segments``."""
    p = np.asarray(points, dtype=np.float32)
    return np.stack([p[:-1], p[1:]], axis=1)


def rotation_wxyz(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])
