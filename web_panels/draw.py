"""Small drawing helpers shared by the panels (colours, polylines, subsampling)."""

from __future__ import annotations

import numpy as np

SOURCE_COLOR = (255, 140, 0)
TARGET_COLOR = (220, 30, 60)
TRAJ_COLOR = (255, 200, 0)
GUIDED_COLOR = (40, 180, 90)
UNGUIDED_COLOR = (90, 120, 255)
ACTIVE_COLOR = (255, 40, 200)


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


def ray_pick(points: np.ndarray, origin, direction, max_dist: float = 0.01) -> int | None:
    """Index of the point nearest the camera among those within ``max_dist`` of the ray, or None."""
    o = np.asarray(origin, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    rel = points - o
    t = rel @ d
    perp = np.linalg.norm(rel - t[:, None] * d, axis=1)
    ok = (t > 0) & (perp < max_dist)
    if not ok.any():
        ok = (t > 0) & (perp < 3 * max_dist)
        if not ok.any():
            return None
    idx = np.nonzero(ok)[0]
    # the first surface along the ray, then the point of it closest to the ray (grazing views)
    front = idx[t[idx] < t[idx].min() + 0.02]
    return int(front[np.argmin(perp[front])])
