"""Point-cloud helpers shared by segmentation and affordance transfer (numpy + scipy; open3d only where noted).

All functions take and return plain numpy arrays (N, 3) float64 in metres, in whatever frame the caller uses.
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Int
from scipy.spatial import cKDTree

from afford_studio.shapes import Indices, Mask, Normals, Points, Rotation, Vec3

Labels = Int[np.ndarray, "n"]  # one component label per point, 0 = the largest


def voxel_keys(points: Points, voxel: float) -> Int[np.ndarray, "n"]:
    """One int64 key per point identifying its voxel (21 bits per axis, ~2 km range at 1 mm)."""
    q = np.floor(np.asarray(points) / voxel).astype(np.int64) + (1 << 20)
    q = np.clip(q, 0, (1 << 21) - 1)
    return (q[:, 0] << 42) | (q[:, 1] << 21) | q[:, 2]


def voxel_downsample(points: Points, voxel: float, return_index: bool = False) -> Points | tuple[Points, Indices]:
    """Keep one point per voxel (the first seen; deterministic). With ``return_index`` also the kept indices."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) == 0 or voxel <= 0:
        idx = np.arange(len(points))
        return (points, idx) if return_index else points
    _, idx = np.unique(voxel_keys(points, voxel), return_index=True)
    idx = np.sort(idx)
    return (points[idx], idx) if return_index else points[idx]


def voxel_groups(points: Points, voxel: float) -> tuple[Int[np.ndarray, "k"], Int[np.ndarray, "n"]]:
    """(index of one representative point per voxel, voxel id of every point)."""
    _, first, inv = np.unique(voxel_keys(points, voxel), return_index=True, return_inverse=True)
    return first, inv.reshape(-1)


def farthest_point_sample(points: Points, n: int, seed: int = 0) -> Int[np.ndarray, "m"]:
    """Indices of ``n`` farthest-point samples (all indices when there are fewer points)."""
    m = len(points)
    if m <= n:
        return np.arange(m)
    rng = np.random.default_rng(seed)
    idx = np.empty(n, dtype=np.int64)
    idx[0] = rng.integers(m)
    d = np.full(m, np.inf)
    for i in range(1, n):
        d = np.minimum(d, np.sum((points - points[idx[i - 1]]) ** 2, axis=1))
        idx[i] = int(np.argmax(d))
    return idx


def estimate_normals(points: Points, radius: float = 0.03, max_nn: int = 30,
                     toward: Vec3 | None = None) -> Normals:
    """Unit normals by open3d's hybrid KD-tree PCA; oriented toward the point ``toward`` (e.g. the camera)."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    n = np.asarray(pc.normals).copy()
    if toward is not None and len(n):
        flip = np.sum(n * (np.asarray(toward) - points), axis=1) < 0
        n[flip] *= -1
    return n


def fit_plane_ransac(points: Points, threshold: float = 0.005, iters: int = 200, seed: int = 0,
                     normal_hint: Vec3 | None = None, max_angle_deg: float = 90.0, sample: int = 3000
                     ) -> tuple[Vec3, float, Mask] | None:
    """RANSAC plane ``n . x + d = 0`` with the most inliers; refined by least squares on the inliers.

    ``normal_hint``/``max_angle_deg`` restrict candidate planes to normals within that angle of the hint.
    Returns (n (3,), d, inlier mask) or None when no plane is found. ``n`` points toward ``normal_hint``
    when given."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 3:
        return None
    rng = np.random.default_rng(seed)
    best, best_cnt = None, -1
    cos_max = np.cos(np.deg2rad(max_angle_deg))
    sub = pts if len(pts) <= sample else pts[rng.choice(len(pts), sample, replace=False)]
    tri = rng.integers(0, len(sub), size=(iters, 3))
    N = np.cross(sub[tri[:, 1]] - sub[tri[:, 0]], sub[tri[:, 2]] - sub[tri[:, 0]])
    nn = np.linalg.norm(N, axis=1)
    ok = nn > 1e-9
    N = N[ok] / nn[ok, None]
    A = sub[tri[ok, 0]]
    if normal_hint is not None:
        keep = np.abs(N @ normal_hint) >= cos_max
        N, A = N[keep], A[keep]
    if len(N):
        D = -np.sum(N * A, axis=1)
        cnt = np.zeros(len(N), dtype=np.int64)
        for i0 in range(0, len(N), 64):  # (chunk, sample) residuals
            cnt[i0:i0 + 64] = np.count_nonzero(np.abs(sub @ N[i0:i0 + 64].T + D[i0:i0 + 64]) < threshold, axis=0)
        k = int(np.argmax(cnt))
        best, best_cnt = (N[k], float(D[k])), int(cnt[k])
    if best is None:
        return None
    n, d = best
    inl = np.abs(pts @ n + d) < threshold
    if inl.sum() >= 3:  # least-squares refinement
        q = pts[inl]
        c = q.mean(axis=0)
        _, _, vt = np.linalg.svd(q - c, full_matrices=False)
        n2 = vt[2]
        if n2 @ n < 0:
            n2 = -n2
        n, d = n2, -float(n2 @ c)
        inl = np.abs(pts @ n + d) < threshold
    if normal_hint is not None and n @ normal_hint < 0:
        n, d = -n, -d
    return n, d, inl


def connected_components(points: Points, radius: float) -> Labels:
    """Labels (N,) of the radius-graph connected components (0..k-1, largest first)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as cc

    n = len(points)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, lab = cc(g, directed=False)
    counts = np.bincount(lab)
    order = np.argsort(-counts, kind="stable")
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    return remap[lab]


def voxel_components(points: Points, voxel: float, reach: float) -> Labels:
    """Connected components of points seen as occupied voxels, linked when their voxel centres are within
    ``reach`` (hash lookups of neighbour offsets: much cheaper than radius queries on dense clouds). Labels
    per point, 0..k-1 largest (in voxels) first."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as cc

    pts = np.asarray(points, dtype=np.float64)
    if len(pts) == 0:
        return np.zeros(0, dtype=np.int64)
    q = np.floor(pts / voxel).astype(np.int64)
    keys = voxel_keys(pts, voxel)
    uk, first, inv = np.unique(keys, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    qv = q[first]
    r = int(np.ceil(reach / voxel))
    offs = [(i, j, k) for i in range(-r, r + 1) for j in range(-r, r + 1) for k in range(-r, r + 1)
            if (i, j, k) > (0, 0, 0) and (i * i + j * j + k * k) * voxel * voxel <= reach * reach + 1e-12]
    rows, cols = [], []
    base = qv + (1 << 20)
    for o in offs:
        nb = np.clip(base + np.asarray(o), 0, (1 << 21) - 1)
        nk = (nb[:, 0] << 42) | (nb[:, 1] << 21) | nb[:, 2]
        pos = np.searchsorted(uk, nk)
        pos = np.minimum(pos, len(uk) - 1)
        hit = uk[pos] == nk
        rows.append(np.nonzero(hit)[0])
        cols.append(pos[hit])
    rows_a = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    cols_a = np.concatenate(cols) if cols else np.zeros(0, np.int64)
    n = len(uk)
    g = coo_matrix((np.ones(len(rows_a)), (rows_a, cols_a)), shape=(n, n))
    _, lab = cc(g, directed=False)
    counts = np.bincount(lab)
    order = np.argsort(-counts, kind="stable")
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    return remap[lab][inv]


def component_of(points: Points, seed_index: int, radius: float) -> Mask:
    """Boolean mask of the radius-connected component holding ``points[seed_index]``."""
    lab = connected_components(points, radius)
    return lab == lab[seed_index]


def normalize_unit_sphere(points: Points) -> tuple[Points, Vec3, float]:
    """Centre on the centroid and scale into the unit sphere: (normalised points, centroid, scale)."""
    c = points.mean(axis=0)
    s = float(np.max(np.linalg.norm(points - c, axis=1))) or 1.0
    return (points - c) / s, c, s


def rotation_angle_deg(R: Rotation) -> float:
    """Angle of a rotation matrix in degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def rotation_about(axis: Vec3, angle_rad: float) -> Rotation:
    """Rodrigues rotation matrix about a unit ``axis``."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle_rad) * K + (1 - np.cos(angle_rad)) * K @ K


def align_vectors(a: Vec3, b: Vec3) -> Rotation:
    """Smallest rotation taking unit vector ``a`` onto unit vector ``b``."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    s, c = np.linalg.norm(v), float(a @ b)
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0, 0])
        if np.linalg.norm(perp) < 1e-6:
            perp = np.cross(a, [0, 1.0, 0])
        return rotation_about(perp, np.pi)
    return rotation_about(v / s, float(np.arctan2(s, c)))


def ray_pick(points: Points, origin: Vec3, direction: Vec3, max_dist: float = 0.01) -> int | None:
    """Index of the cloud point a click ray hits: the first surface along the ray (points within ``max_dist``
    of it, widened 3x when none is), then its point closest to the ray; None when the ray misses the cloud."""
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
