"""Geometric analysis of an articulated object's RGB-D points: front plane, handle candidates, part extents.

- ``front_plane``: the object's dominant planes (sequential RANSAC) that face the camera; the front is the one
  with the most handle-like protrusions in front of it (handles stick out of the front only), ties going to the
  larger plane.
- ``handle_candidates``: radius-connected clusters of points 1-10 cm in front of the front plane, each with its
  centre, outward-face centre (the bar's front: points within a few mm of its highest point), long axis.
- ``detect_handles``: the protrusions off every camera-facing plane, and (``proud_front_handles``) off panels
  standing proud of a handle-bearing front, too small for the plane search (a pulled-out drawer's front).
- ``edge_distance``: walking from a point on the front plane along a direction *in* the plane, the distance to
  the part's edge: where the observed surface leaves the plane backwards (a gap, the silhouette, a step) or an
  image edge (door gaps render as dark lines). The hinge of a door is at its far edge from the handle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from afford_studio.perception.pointcloud import connected_components, fit_plane_ransac, voxel_downsample
from afford_studio.perception.rgbd import RGBDScene


@dataclass
class Plane:
    n: np.ndarray  # unit normal, pointing toward the camera side
    d: float  # n . x + d = 0
    inliers: int
    protrusions: int = 0

    def height(self, p: np.ndarray) -> np.ndarray:
        return np.asarray(p) @ self.n + self.d

    def project(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=np.float64)
        return p - np.multiply.outer(self.height(p), self.n)


@dataclass
class Handle:
    points: np.ndarray  # (M, 3) cluster points
    center: np.ndarray  # (3,) centroid
    face_center: np.ndarray  # (3,) centre of the outward face (the bar's front)
    axis: np.ndarray  # (3,) unit long axis (in the front plane)
    length: float  # extent along the axis
    height: float  # max height above the front plane
    plane: "Plane | None" = None  # the plane it protrudes from

    def project_on_face(self, p: np.ndarray) -> np.ndarray:
        """The point of the bar's outward face line nearest ``p``."""
        t = float((np.asarray(p) - self.face_center) @ self.axis)
        t = float(np.clip(t, -self.length / 2, self.length / 2))
        return self.face_center + t * self.axis


def segment_planes(points: np.ndarray, n_planes: int = 4, threshold: float = 0.006, min_frac: float = 0.06,
                   iters: int = 200, seed: int = 0) -> list[tuple[np.ndarray, float, np.ndarray]]:
    """Sequential RANSAC: up to ``n_planes`` planes (n, d, inlier mask over ``points``), each holding at least
    ``min_frac`` of the points."""
    rest = np.ones(len(points), dtype=bool)
    out = []
    for k in range(n_planes):
        idx = np.nonzero(rest)[0]
        if len(idx) < max(30, min_frac * len(points)):
            break
        r = fit_plane_ransac(points[idx], threshold, iters=iters, seed=seed + k)
        if r is None:
            break
        n, d, inl = r
        if inl.sum() < min_frac * len(points):
            break
        full = np.abs(points @ n + d) < threshold
        out.append((n, d, full))
        rest &= ~full
    return out


def front_plane(points: np.ndarray, cam_pos: np.ndarray, voxel: float = 0.008, threshold: float = 0.006,
                hmin: float = 0.012, hmax: float = 0.10, max_length: float = 0.5) -> Plane | None:
    """The object's front plane (see module doc). ``points`` world (M, 3)."""
    pts = voxel_downsample(np.asarray(points, dtype=np.float64), voxel)
    if len(pts) < 50:
        return None
    planes = segment_planes(pts, threshold=threshold)
    best = None
    for n, d, inl in planes:
        c = pts[inl].mean(axis=0)
        if n @ (cam_pos - c) < 0:
            n, d = -n, -d
        if n @ (cam_pos - c) <= 0.05 * np.linalg.norm(cam_pos - c):
            continue  # seen edge-on or from behind
        # protrusions must lie over the plane's footprint (not points of other faces beside it)
        q = pts[inl]
        e1 = np.cross(n, [0.0, 0.0, 1.0])
        if np.linalg.norm(e1) < 1e-6:
            e1 = np.cross(n, [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        lo1, hi1 = np.percentile(q @ e1, [1, 99])
        lo2, hi2 = np.percentile(q @ e2, [1, 99])
        p1, p2 = pts @ e1, pts @ e2
        over = (p1 > lo1 - 0.01) & (p1 < hi1 + 0.01) & (p2 > lo2 - 0.01) & (p2 < hi2 + 0.01)
        cand = Plane(n=n, d=float(d), inliers=int(inl.sum()))
        # score: points in handle-sized protrusion clusters over the plane's footprint
        hs = handle_candidates(pts[over], cand, voxel=voxel, hmin=hmin, hmax=hmax, radius=1.6 * voxel,
                               min_points=4, max_length=max_length)
        cand.protrusions = int(sum(len(x.points) for x in hs))
        if best is None or (cand.protrusions, cand.inliers) > (best.protrusions, best.inliers):
            best = cand
    return best


def handle_candidates(points: np.ndarray, plane: Plane, voxel: float = 0.004, hmin: float = 0.012,
                      hmax: float = 0.10, radius: float = 0.012, min_points: int = 10,
                      max_length: float = 0.5, max_width: float = 0.08, face_tol: float = 0.006,
                      min_peak: float = 0.025, footprint: bool = False) -> list[Handle]:
    """Protrusion clusters in front of ``plane`` (see module doc), largest first."""
    pts = np.asarray(points, dtype=np.float64)
    h = plane.height(pts)
    cand = voxel_downsample(pts[(h > hmin) & (h < hmax)], voxel)
    out: list[Handle] = []
    if len(cand) < min_points:
        return out
    lab = connected_components(cand, radius)
    for k in range(lab.max() + 1):
        c = cand[lab == k]
        if len(c) < min_points:
            break
        hc = plane.height(c)
        if hc.max() < min_peak:  # fingers need a grip that stands out: trims, seams and lips are not handles
            continue
        top = c[hc >= hc.max() - face_tol]
        flat = plane.project(c)
        m = flat.mean(axis=0)
        _, _, vt = np.linalg.svd(flat - m, full_matrices=False)
        a = vt[0] - (vt[0] @ plane.n) * plane.n
        a /= np.linalg.norm(a)
        t = (c - m) @ a
        length = float(t.max() - t.min())
        b = np.cross(plane.n, a)
        w = (c - m) @ b
        if length > max_length or float(w.max() - w.min()) > max_width:
            continue
        fc = top.mean(axis=0)
        out.append(Handle(points=c, center=c.mean(axis=0), face_center=fc, axis=a, length=length,
                          height=float(hc.max()), plane=plane))
    return out


def edge_distance(scene: RGBDScene, mask: np.ndarray, plane: Plane, start: np.ndarray, direction: np.ndarray,
                  max_dist: float = 1.2, step: float = 0.003, skip: float = 0.02, tol: float = 0.008,
                  grad: np.ndarray | None = None, grad_thresh: float = 1.0, min_recess: float = 0.03,
                  min_on: int = 4, ignore: np.ndarray | None = None, why: list | None = None) -> float:
    """Distance from ``start`` (on the plane) along ``direction`` (in the plane) to the part's edge.

    The walk stops at an image edge on the plane (gradient above ``grad_thresh``: door gaps render as dark
    lines) or where the surface leaves the plane backwards (or the mask ends) and does not come back: a
    narrow break (< ``min_recess``) followed by the plane again is a gap between two parts (stop at it); a
    wide one followed by the plane is a recess inside the panel (an oven window: keep going)."""
    d = np.asarray(direction, dtype=np.float64)
    d = d - (d @ plane.n) * plane.n
    d /= np.linalg.norm(d)
    p0 = plane.project(np.asarray(start, dtype=np.float64))
    ts = np.arange(skip, max_dist, step)
    P = p0 + ts[:, None] * d
    uv = scene.world_to_pixel(P)
    u = np.round(uv[:, 0]).astype(int)
    v = np.round(uv[:, 1]).astype(int)
    H, W = scene.depth.shape
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    n_in = int(np.argmin(inside)) if not inside.all() else len(ts)
    u, v, ts = u[:n_in], v[:n_in], ts[:n_in]
    if len(ts) == 0:
        if why is not None:
            why.append("image border")
        return float(skip)
    ok = mask[v, u] & (scene.depth[v, u] > 0)
    # heights of the observed surface at the walked pixels
    z = scene.depth[v, u].astype(np.float64)
    pc = scene.camera_points(v, u, z)  # pinhole or through the camera's distortion
    q = pc @ scene.cam_to_world[:3, :3].T + scene.cam_to_world[:3, 3]
    hq = np.where(ok, plane.height(q), -np.inf)
    on = np.abs(hq) <= tol
    back = hq < -tol
    edge = on & (grad[v, u] > grad_thresh) if grad is not None else np.zeros_like(on)
    if ignore is not None:  # e.g. the handle's silhouette: its outline is no part boundary
        edge &= ~ignore[v, u]
    last_on = skip
    reason = "max"
    i = 0
    n_on = 0
    while i < len(ts):
        if edge[i]:
            reason = f"edge {grad[v[i], u[i]]:.2f}"
            break
        if back[i]:
            j = i
            while j < len(ts) and not on[j]:
                j += 1
            width = (ts[j] if j < len(ts) else ts[-1]) - ts[i]
            if n_on < min_on and j < len(ts):
                i = j  # still beside the handle (silhouette pixels, occlusion): not a part boundary yet
                continue
            if j >= len(ts) or width < min_recess:
                reason = "step back" if j < len(ts) else "end"
                break
            i = j  # a recess inside the panel: continue after it
            continue
        if on[i]:
            last_on = ts[i]
            n_on += 1
        i += 1
    else:
        reason = "image border" if n_in < len(inside) else "max"
    if why is not None:
        why.append(reason)
    return float(last_on)


def image_gradient(color: np.ndarray) -> np.ndarray:
    """Normalised grey-level gradient magnitude (0..~1) used by ``edge_distance``."""
    import cv2

    g = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    return np.sqrt(gx * gx + gy * gy)


def facing_plane(n: np.ndarray, d: float, inliers: np.ndarray, cam_pos: np.ndarray) -> Plane | None:
    """The plane ``n . x + d = 0`` through ``inliers`` (N, 3) with its normal turned towards the camera, or None
    when the camera sees it too edge-on (the normal within about 6 degrees of perpendicular to the view)."""
    c = inliers.mean(axis=0)
    if n @ (cam_pos - c) < 0:
        n, d = -n, -d
    if n @ (cam_pos - c) <= 0.1 * np.linalg.norm(cam_pos - c):
        return None
    return Plane(n=n, d=float(d), inliers=len(inliers))


def _add_handle(found: list[Handle], h: Handle) -> None:
    """Add ``h`` to ``found`` unless it duplicates one there (face centres within 3 cm, axes within ~37
    degrees); of two duplicates the one off the nearer base plane is kept (it describes the handle better)."""
    for j, g in enumerate(found):
        if np.linalg.norm(g.face_center - h.face_center) < 0.03 and abs(float(g.axis @ h.axis)) > 0.8:
            if h.height < g.height:
                found[j] = h
            return
    found.append(h)


# A part standing proud of its front (a pulled-out drawer): its panel is a plane parallel to a handle-bearing
# front (normals within PROUD_PARALLEL_COS), more than the handle search's reach (``hmax``) in front of it, with
# at least PROUD_MIN_POINTS voxels (8 mm: 0.01 m^2, a third of a small drawer front). Too small a share of the
# object for ``detect_handles``' plane search (``min_frac``), and its handle too far in front of the carcass to
# be found off that, so it is looked for among the points in front of the front alone.
PROUD_PARALLEL_COS = 0.97
PROUD_MIN_POINTS = 150


def proud_front_handles(pts: np.ndarray, vox: np.ndarray, fronts: list[Plane], cam_pos: np.ndarray,
                        threshold: float = 0.006, hmax: float = 0.10, n_planes: int = 3,
                        min_points: int = PROUD_MIN_POINTS, seen: np.ndarray | None = None, **kw) -> list[Handle]:
    """Handles off panels that stand proud of a handle-bearing front (``PROUD_PARALLEL_COS``): for each plane
    in ``fronts``, the planes among the voxels ``vox`` more than ``hmax`` in front of it (and not on a plane
    found before: ``seen``, a mask over ``vox``), parallel to it, facing the camera, with at least
    ``min_points`` inliers; ``handle_candidates`` (``kw``) off each, among ``pts``. A closed front has no such
    panel, so this finds nothing there."""
    out: list[Handle] = []
    free = np.ones(len(vox), dtype=bool) if seen is None else ~np.asarray(seen, dtype=bool)
    for fr in fronts:
        proud = vox[free & (fr.height(vox) > hmax)]
        if len(proud) < min_points:
            continue
        for n, d, inl in segment_planes(proud, n_planes=n_planes, threshold=threshold,
                                        min_frac=min_points / len(proud)):
            if abs(float(n @ fr.n)) < PROUD_PARALLEL_COS:
                continue
            pl = facing_plane(n, d, proud[inl], cam_pos)
            if pl is None:
                continue
            for h in handle_candidates(pts, pl, hmax=hmax, **kw):
                _add_handle(out, h)
    return out


def detect_handles(points: np.ndarray, cam_pos: np.ndarray, voxel: float = 0.008, threshold: float = 0.006,
                   n_planes: int = 8, min_frac: float = 0.03, proud: bool = True, **kw) -> list[Handle]:
    """Handle-like protrusions off *any* camera-facing plane of the object (each handle keeps the plane it
    protrudes from). Overlay doors stick out of the cabinet frame; their handles are found relative to the
    door plane, not merged into the door as seen from the frame plane. ``proud``: also the handles of panels
    standing proud of a handle-bearing front (``proud_front_handles``: a pulled-out drawer), after the others."""
    pts = np.asarray(points, dtype=np.float64)
    vox = voxel_downsample(pts, voxel)
    if len(vox) < 50:
        return []
    found: list[Handle] = []
    fronts: list[Plane] = []
    seen = np.zeros(len(vox), dtype=bool)  # voxels on the planes found here
    for n, d, inl in segment_planes(vox, n_planes=n_planes, threshold=threshold, min_frac=min_frac):
        seen |= inl
        pl = facing_plane(n, d, vox[inl], cam_pos)
        if pl is None:
            continue
        hs = handle_candidates(pts, pl, **kw)
        if hs:
            fronts.append(pl)
        for h in hs:
            _add_handle(found, h)
    if proud and fronts:
        for h in proud_front_handles(pts, vox, fronts, cam_pos, threshold=threshold, seen=seen, **kw):
            _add_handle(found, h)
    return found
