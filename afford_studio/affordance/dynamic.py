"""Dynamic affordance transfer (how): rotation from part registration, translation from the contact points.

``register_parts`` runs open3d's legacy point-to-plane ICP between the source and target part clouds, each
centred on its centroid and scaled into the unit sphere (the release's normalisation, so parts of different
sizes register), from several starts (identity; the 4 proper PCA-axis alignments; optionally FPFH + RANSAC),
coarse to fine, and keeps the result with the best fitness (ties within ``tie_eps`` go to the smallest
rotation, since objects in one task are mostly in similar canonical poses).

``transfer_trajectory``: ``tau_T = c_T + s * R (tau_S - c_S)`` so waypoint 0 sits on c_T. ``s`` is the scale:
``"none"`` (1, the paper's formula), ``"part"`` (target/source part radius ratio: what the release's unit-sphere
ICP amounts to), or ``"arc"`` (for door-like arcs only: the ratio of hinge radii, the source radius from a
circle fit to tau_S, the target radius from the distance of c_T to the far edge of the target part along the
transferred hinge direction; linear paths keep s = 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from afford_studio.perception.pointcloud import normalize_unit_sphere, rotation_angle_deg


@dataclass
class RegistrationResult:
    R: np.ndarray  # (3, 3) source -> target rotation (world frame)
    fitness: float  # open3d fitness of the best start (fraction of source points with a correspondence)
    rmse: float  # inlier RMSE in normalised units
    init: str  # which start won
    scale_ratio: float  # target part radius / source part radius
    angle_deg: float
    candidates: list = field(default_factory=list)  # (init, fitness, rmse, angle) of every start


def _pcd(points: np.ndarray, normal_radius: float, max_nn: int = 30):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius, max_nn=max_nn))
    return pc


def _pca_starts(src: np.ndarray, tgt: np.ndarray) -> list[tuple[str, np.ndarray]]:
    def axes(p):
        _, _, vt = np.linalg.svd(p - p.mean(axis=0), full_matrices=False)
        return vt.T  # columns = principal axes

    A, B = axes(src), axes(tgt)
    out = []
    for sx in (1, -1):
        for sy in (1, -1):
            D = np.diag([sx, sy, 1.0])
            Bm = B @ D
            R = Bm @ A.T
            if np.linalg.det(R) < 0:
                Bm[:, 2] *= -1
                R = Bm @ A.T
            out.append((f"pca{sx:+d}{sy:+d}", R))
    return out


def register_parts(src_points: np.ndarray, tgt_points: np.ndarray, voxel: float = 0.03,
                   thresholds: tuple[float, ...] = (0.12, 0.05, 0.02), inits: tuple[str, ...] = ("identity", "pca"),
                   max_iter: int = 30, tie_eps: float = 0.02, max_points: int = 1500,
                   extra_starts: list[tuple[str, np.ndarray]] | None = None, lean: bool = False) -> RegistrationResult:
    """Point-to-plane ICP between unit-sphere-normalised part clouds (see module doc). ``voxel`` and
    ``thresholds`` are in normalised units (1 = the part radius).

    ``lean`` (a correction's registration): normals only where point-to-plane ICP reads them, on the
    downsampled target -- not on the full clouds before downsampling nor on the source. The normals' signs may
    differ from the default preparation's; point-to-plane residuals and their normal equations do not depend
    on the sign, so the same starts give the same registration. The source subsample (above ``max_points``) is
    seeded, so a lean registration is repeatable; the default one draws open3d's random subsample."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    S, _, ss = normalize_unit_sphere(np.asarray(src_points, dtype=np.float64))
    T, _, st = normalize_unit_sphere(np.asarray(tgt_points, dtype=np.float64))
    normals = o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel, max_nn=30)
    if lean and "fpfh" not in inits:  # FPFH features need the source's normals
        ps = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(S)).voxel_down_sample(voxel)
        pt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(T)).voxel_down_sample(voxel)
        pt.estimate_normals(normals)
    else:
        ps = _pcd(S, 2.5 * voxel).voxel_down_sample(voxel)
        pt = _pcd(T, 2.5 * voxel).voxel_down_sample(voxel)
        for p in (ps, pt):
            p.estimate_normals(normals)
    if len(ps.points) > max_points:
        if lean:  # a seeded subsample: the same correction gives the same registration
            keep = np.sort(np.random.default_rng(0).choice(len(ps.points), max_points, replace=False))
            ps = ps.select_by_index(keep.tolist())
        else:
            ps = ps.random_down_sample(max_points / len(ps.points))
    starts: list[tuple[str, np.ndarray]] = []
    if "identity" in inits:
        starts.append(("identity", np.eye(3)))
    if "pca" in inits:
        starts += _pca_starts(S, T)
    if "fpfh" in inits:
        rad = 5 * voxel
        fs = reg.compute_fpfh_feature(ps, o3d.geometry.KDTreeSearchParamHybrid(radius=rad, max_nn=100))
        ft = reg.compute_fpfh_feature(pt, o3d.geometry.KDTreeSearchParamHybrid(radius=rad, max_nn=100))
        r = reg.registration_ransac_based_on_feature_matching(
            ps, pt, fs, ft, True, 1.5 * voxel, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnDistance(1.5 * voxel)], reg.RANSACConvergenceCriteria(20000, 0.999))
        starts.append(("fpfh", np.asarray(r.transformation)[:3, :3].copy()))
    starts += list(extra_starts or [])
    est = reg.TransformationEstimationPointToPlane()
    crit = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=max_iter)
    cands = []
    for name, R0 in starts:
        M = np.eye(4)
        M[:3, :3] = R0
        for th in thresholds:
            r = reg.registration_icp(ps, pt, th, M, est, crit)
            M = np.asarray(r.transformation).copy()
        ev = reg.evaluate_registration(ps, pt, thresholds[-1], M)
        U, _, Vt = np.linalg.svd(M[:3, :3])  # re-orthonormalise
        R = U @ Vt
        cands.append((name, float(ev.fitness), float(ev.inlier_rmse), rotation_angle_deg(R), R))
    best_fit = max(c[1] for c in cands)
    close = [c for c in cands if c[1] >= best_fit - tie_eps]
    best = min(close, key=lambda c: c[3])
    return RegistrationResult(R=best[4], fitness=best[1], rmse=best[2], init=best[0], scale_ratio=st / ss,
                              angle_deg=best[3], candidates=[c[:4] for c in cands])


def fit_circle_3d(points: np.ndarray) -> tuple[np.ndarray, float, np.ndarray, float] | None:
    """Circle through 3D points: (centre, radius, axis, rms residual); None for (near-)straight paths."""
    P = np.asarray(points, dtype=np.float64)
    if len(P) < 3:
        return None
    m = P.mean(axis=0)
    _, s, vt = np.linalg.svd(P - m, full_matrices=False)
    if s[0] < 1e-6 or s[1] / s[0] < 0.08:  # straight
        return None
    e1, e2, axis = vt[0], vt[1], vt[2]
    x, y = (P - m) @ e1, (P - m) @ e2
    A = np.stack([2 * x, 2 * y, np.ones_like(x)], axis=1)
    sol, *_ = np.linalg.lstsq(A, x ** 2 + y ** 2, rcond=None)
    a, b, c = sol
    r = float(np.sqrt(max(c + a * a + b * b, 0.0)))
    centre = m + a * e1 + b * e2
    res = float(np.sqrt(np.mean((np.hypot(x - a, y - b) - r) ** 2)))
    return centre, r, axis, res


def arc_scale(tau_s: np.ndarray, c_s: np.ndarray, R: np.ndarray, c_t: np.ndarray, tgt_part: np.ndarray,
              max_ratio: float = 2.5) -> tuple[float, dict]:
    """Hinge-radius ratio for an arc trajectory (see module doc); (1, info) for straight ones."""
    fit = fit_circle_3d(tau_s)
    if fit is None:
        return 1.0, {"arc": False}
    centre, r_s, axis, res = fit
    if r_s < 0.03 or res > 0.2 * r_s or r_s > 3.0:
        return 1.0, {"arc": False, "radius_s": r_s}
    # direction from the contact to the hinge in the source, rotated into the target
    foot = centre + ((c_s - centre) @ axis) * axis
    to_hinge = R @ (foot - c_s)
    dist_s = float(np.linalg.norm(to_hinge))
    if dist_s < 1e-6:
        return 1.0, {"arc": False}
    dirn = to_hinge / dist_s
    ax_t = R @ axis
    rel = np.asarray(tgt_part) - c_t
    rel = rel - np.outer(rel @ ax_t, ax_t)  # perpendicular to the hinge axis
    along = rel @ dirn
    r_t = float(np.percentile(along, 99)) if len(along) else dist_s
    if r_t < 0.03:
        return 1.0, {"arc": True, "radius_s": dist_s, "radius_t": r_t, "rejected": True}
    s = float(np.clip(r_t / dist_s, 1 / max_ratio, max_ratio))
    return s, {"arc": True, "radius_s": dist_s, "radius_t": r_t}


def transfer_trajectory(tau_s: np.ndarray, c_s: np.ndarray, c_t: np.ndarray, R: np.ndarray,
                        scale: float = 1.0) -> np.ndarray:
    """tau_T = c_T + scale * R (tau_S - c_S): waypoint 0 (= c_S) lands on c_T."""
    tau_s = np.asarray(tau_s, dtype=np.float64)
    return np.asarray(c_t, dtype=np.float64) + scale * (tau_s - np.asarray(c_s, dtype=np.float64)) @ np.asarray(R).T


# ---------------------------------------------------------------------------------------------- part frames
def frame_rotation(src_frame: np.ndarray, tgt_frame: np.ndarray) -> np.ndarray:
    """Rotation taking the source part frame (columns a, b, n) onto the target's."""
    R = np.asarray(tgt_frame) @ np.asarray(src_frame).T
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    return R


def hinge_of(tau: np.ndarray, c: np.ndarray, frame: np.ndarray, fit=False):
    """Door hinge of a source trajectory in its part frame: (side along b (+1/-1), in-plane radius along b,
    offset along n, the angles of the waypoints, the axis in frame coordinates) or None for non-arcs.
    ``fit``: ``fit_circle_3d(tau)`` when the caller has it already (None included)."""
    fit = fit_circle_3d(tau) if fit is False else fit
    if fit is None:
        return None
    centre, r, axis, res = fit
    if r < 0.03 or r > 3.0 or res > 0.2 * r:
        return None
    foot = centre + ((c - centre) @ axis) * axis
    rho = foot - c  # contact -> hinge line
    a, b, n = frame.T
    rb, rn = float(rho @ b), float(rho @ n)
    # signed opening angle of every waypoint about the axis
    v0 = c - foot
    ang = []
    for p in tau:
        v = (p - ((p - foot) @ axis) * axis) - foot
        ang.append(float(np.arctan2(np.cross(v0, v) @ axis, v0 @ v)))
    return {"side": 1.0 if rb >= 0 else -1.0, "radius": abs(rb), "offset_n": rn, "angles": np.asarray(ang),
            "axis_local": frame.T @ axis, "along_a": float(rho @ a), "fit_radius": r}


PORTRAIT_SIDE_HINGE = 1.55
"""A door with a horizontal bar turns about a side hinge (across its bar) only on a panel at least this many
times as tall (across the bar) as wide (along it), and under ``TALL_SIDE_HINGE`` only with its bar moved
toward one side. Below it a bar across the top is a drop-down door's, even off-centre: on dev, drop-down
doors (ovens, dishwashers, low flaps) measure at most 1.45, low flaps with off-centre bars (offset 0.2)
included. The panel is measured as the part description measures it (``parts.describe_parts``: edge walks
that also stop at image edges, so the seam between twin doors ends a panel)."""
TALL_SIDE_HINGE = 1.9
"""A panel at least this many times as tall as wide turns about a side hinge whatever the bar's place on it:
on dev, drop-down doors (ovens, dishwashers, low flaps, tilt-out fronts hinged at the floor) measure at most
1.78, and side-hinged doors whose bar sits near the middle of the top (sink doors) 1.99 and more."""
HORIZONTAL_BAR_Z = 0.5  # |bar . z| below this: the bar lies within 30 degrees of horizontal
SIDE_CLEAR_OFFSET = 0.1
"""How far off its panel's middle along the bar (``bar_offset``) a horizontal bar must sit for a portrait panel
under ``TALL_SIDE_HINGE`` to read as side-hinged. A side-hinged door's bar is moved toward its free edge, and
with the bar nearer the middle than this, which edge holds the hinge is a guess (dev sink 30015: 0.04, hinged
at the wrong edge), while a tall drop-down front's bar is centred: on dev, tilt-out fronts hinged at the
floor measure at most 0.04 and side-hinged sink doors between the two ratios 0.24-0.39. A door read as
side-hinged whose bar sits nearer the middle than this (a panel over the tall ratio, as the part segmentation
measures it) has the guess flagged (``TransferResult.warnings``)."""


def panel_ratio(extents: dict) -> float:
    """How many times as long the panel reaches across the handle bar (along b) as along it (along a)."""
    along = float(extents.get("+a", 0.0)) + float(extents.get("-a", 0.0))
    across = float(extents.get("+b", 0.0)) + float(extents.get("-b", 0.0))
    return across / along if along > 0.0 else float("inf")


def bar_offset(extents: dict) -> float:
    """How far off the panel's middle along the bar the handle sits: |(+a) - (-a)| / ((+a) + (-a)), 0..1."""
    pa, ma = float(extents.get("+a", 0.0)), float(extents.get("-a", 0.0))
    return abs(pa - ma) / (pa + ma) if pa + ma > 0.0 else 0.0


def hinge_across_bar(frame: np.ndarray, shape: dict) -> bool:
    """Whether the door whose handle frame is ``frame`` (3, 3; columns a = bar, b, n; world) turns about a hinge
    across its bar (a vertical hinge for a horizontal bar) rather than along it: a horizontal bar on a panel
    at least ``TALL_SIDE_HINGE`` times as tall as wide, or at least ``PORTRAIT_SIDE_HINGE`` times with
    the bar moved toward one side (``bar_offset`` at least ``SIDE_CLEAR_OFFSET``). ``shape``: the panel's edge
    distances ("+a", "-a", "+b", "-b" metres from the handle, as the part description walks them). Every
    other door is hinged along its bar (a vertical bar on a side-hinged door, a horizontal one on a drop-down
    door, a centred horizontal bar on a panel under the tall ratio: a tilt-out front hinged at the floor)."""
    a = np.asarray(frame, dtype=np.float64)[:, 0]
    ratio = panel_ratio(shape)
    if abs(a[2]) >= HORIZONTAL_BAR_Z or not np.isfinite(ratio):
        return False
    return ratio >= TALL_SIDE_HINGE or (ratio >= PORTRAIT_SIDE_HINGE and bar_offset(shape) >= SIDE_CLEAR_OFFSET)


def hinge_frame(frame: np.ndarray, extents: dict) -> tuple[np.ndarray, dict]:
    """The handle frame (3, 3) and panel extents turned a quarter about n, so that its first axis runs along
    the hinge of a door hinged across its bar (``hinge_across_bar``): a' = b, b' = -a, n' = n (still right
    handed), and the extents follow (+b' is -a)."""
    F = np.asarray(frame, dtype=np.float64)
    a, b, n = F.T
    ext = {"+a": extents.get("+b", 0.0), "-a": extents.get("-b", 0.0),
           "+b": extents.get("-a", 0.0), "-b": extents.get("+a", 0.0)}
    return np.column_stack([b, -a, n]), ext


def target_hinge_side(extents: dict) -> tuple[float, float]:
    """(side along b, radius) of the target door: its hinge is at its far edge from the handle."""
    pb, mb = float(extents.get("+b", 0.0)), float(extents.get("-b", 0.0))
    return (1.0, pb) if pb >= mb else (-1.0, mb)


def articulated_transfer(tau_s: np.ndarray, c_s: np.ndarray, src_frame: np.ndarray, c_t: np.ndarray,
                         tgt_frame: np.ndarray, tgt_extents: dict, mode: str = "arc",
                         max_ratio: float = 2.5, tgt_shape: dict | None = None) -> tuple[np.ndarray, np.ndarray, float, dict]:
    """Trajectory transfer through the handle frames (see module doc).

    The target frame's sign (a, b) -> (-a, -b) is chosen so that the door hinge lies on the same frame side
    as in the source (the target hinge is at the panel's far edge from the handle); R maps the source frame
    onto it. ``mode="rigid"``: tau_T = c_T + R (tau_S - c_S). ``mode="arc"``: the source arc is rebuilt about
    the target's hinge (its radius from the panel extent, the source's out-of-plane offset and opening
    angles). A door hinged across its bar (``hinge_across_bar``: a horizontal bar on a tall panel, the panel's
    shape from ``tgt_shape``, the part description's walk, else ``tgt_extents``), target or source, is handled
    in its ``hinge_frame``, whose first axis runs along the hinge (``info["hinge"]`` is then "across_bar" for
    the target). Linear paths (drawers) are always rigid. Returns (tau_T, R, scale, info)."""
    tau_s = np.asarray(tau_s, dtype=np.float64)
    c_s, c_t = np.asarray(c_s, dtype=np.float64), np.asarray(c_t, dtype=np.float64)
    Fs, Ft = np.asarray(src_frame, dtype=np.float64), np.asarray(tgt_frame, dtype=np.float64).copy()
    fit = fit_circle_3d(tau_s)
    if fit is not None and abs(fit[2] @ Fs[:, 1]) > abs(fit[2] @ Fs[:, 0]):
        Fs = hinge_frame(Fs, {})[0]  # a source door hinged across its bar: its frame's a along the hinge
    hs = hinge_of(tau_s, c_s, Fs, fit)
    info: dict = {"arc": hs is not None}
    shape = tgt_extents if tgt_shape is None else tgt_shape
    if abs(Ft[2, 0]) < HORIZONTAL_BAR_Z:
        info["panel_ratio"] = round(panel_ratio(shape), 3)
        info["bar_offset"] = round(bar_offset(shape), 3)
    if hs is not None and hinge_across_bar(Ft, shape):
        info["side_offset"] = round(bar_offset(tgt_extents), 3)  # what places the hinge at the far edge
        Ft, tgt_extents = hinge_frame(Ft, tgt_extents)
        info["hinge"] = "across_bar"
    if hs is None:
        # linear: align normals; of the two handle-axis signs keep the smaller rotation
        cands = [frame_rotation(Fs, Ft), frame_rotation(Fs, Ft @ np.diag([-1.0, -1.0, 1.0]))]
        R = min(cands, key=lambda M: np.arccos(np.clip((np.trace(M) - 1) / 2, -1, 1)))
        return c_t + (tau_s - c_s) @ R.T, R, 1.0, info
    side_t, r_t = target_hinge_side(tgt_extents)
    if side_t != hs["side"]:
        Ft = Ft @ np.diag([-1.0, -1.0, 1.0])
    R = frame_rotation(Fs, Ft)
    info.update(source_radius=hs["radius"], target_radius=r_t, source_side=hs["side"], target_side=side_t)
    if mode == "rigid" or r_t < 0.03:
        return c_t + (tau_s - c_s) @ R.T, R, 1.0, info
    s = float(np.clip(r_t / max(hs["radius"], 1e-6), 1.0 / max_ratio, max_ratio))
    a, b, n = Ft.T
    foot = c_t + hs["side"] * s * hs["radius"] * b + hs["offset_n"] * n + hs["along_a"] * a
    axis = Ft @ hs["axis_local"]
    axis /= np.linalg.norm(axis)
    from afford_studio.perception.pointcloud import rotation_about

    v0 = c_t - foot
    tau = np.stack([foot + rotation_about(axis, th) @ v0 for th in hs["angles"]])
    info["scale"] = s
    return tau, R, s, info
