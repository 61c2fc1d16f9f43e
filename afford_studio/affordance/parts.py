"""Promptable part segmentation of an object's RGB-D points, prompted by a 3D contact point (stand-in for
Point-SAM).

A ``PartSegmenter`` is any callable ``(scene, object_mask, prompt (3,), **hints) -> PartSegmentation``.

- ``GeometricPartSegmenter`` (default, works on plain RGB-D): the part is the panel (door or drawer front) the
  prompted handle sits on, plus the handle. The handle is the detected protrusion nearest the prompt
  (``geometry.detect_handles``); the panel lies in the plane the handle protrudes from; its extent is found by
  walking from the handle's base along +-(handle axis) and +-(the in-plane perpendicular) until the surface
  leaves the plane backwards (a gap, a step, the silhouette) or crosses an image edge (door gaps render as
  dark lines): ``geometry.edge_distance``. Those four distances (``extents``) also tell where a door's hinge
  is (its far edge from the handle). Without a handle near the prompt it falls back to region growing:
  RANSAC plane around the prompt facing the camera, its radius-connected inliers near the prompt, plus the
  connected points in front of it near the prompt.
- ``SegmentationIdPartSegmenter``: the simulator's per-pixel link ids (``scene.segmentation``): the link under
  the prompt. Needs a simulator frame; falls back to the geometric segmenter otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.spatial import cKDTree

from afford_studio.affordance.geometry import Handle, Plane, detect_handles, edge_distance, image_gradient
from afford_studio.affordance.structure import FrontSlot, _levels, front_slots, reach_ranked
from afford_studio.perception.pointcloud import connected_components, fit_plane_ransac, voxel_groups
from afford_studio.perception.rgbd import RGBDScene


@dataclass
class PartSegmentation:
    mask: np.ndarray  # (H, W) bool part pixels
    points: np.ndarray  # (M, 3) world part points (voxel-downsampled)
    plane: Plane | None = None  # the panel's plane (normal toward the camera)
    handle: Handle | None = None  # the prompted handle
    frame: np.ndarray | None = None  # (3, 3) columns (a, b, n): handle axis, in-plane perpendicular, normal
    origin: np.ndarray | None = None  # (3,) the handle's base point on the plane (frame origin)
    extents: dict = field(default_factory=dict)  # edge distances along "+a", "-a", "+b", "-b" (m)
    info: dict = field(default_factory=dict)


class PartSegmenter(Protocol):
    def __call__(self, scene: RGBDScene, object_mask: np.ndarray, prompt: np.ndarray, **hints) -> PartSegmentation: ...


class GeometricPartSegmenter:
    """Handle + the panel it sits on (see module doc)."""

    name = "geometric"

    def __init__(self, voxel: float = 0.006, handle_radius: float = 0.06, plane_tol: float = 0.008,
                 max_extent: float = 1.2, grad_thresh: float | None = None, radius: float = 0.35):
        self.voxel, self.handle_radius, self.plane_tol = voxel, handle_radius, plane_tol
        self.max_extent, self.grad_thresh, self.radius = max_extent, grad_thresh, radius

    def __call__(self, scene: RGBDScene, object_mask: np.ndarray, prompt: np.ndarray,
                 handles: list[Handle] | None = None, cloud: tuple[np.ndarray, np.ndarray] | None = None,
                 grad: np.ndarray | None = None, **_) -> PartSegmentation:
        """``handles``: detected handles of the object (else detected here); ``cloud``: the object's
        (world points, pixel indices) if already computed."""
        prompt = np.asarray(prompt, dtype=np.float64)
        m = object_mask.astype(bool)
        if cloud is not None:
            world, pix = cloud
        else:
            world, _, pix = scene.point_cloud(m, with_color=True)
        if len(world) < 20:
            raise ValueError("object mask has too few valid depth pixels")
        if handles is None:
            handles = detect_handles(world, scene.cam_to_world[:3, 3])
        h = None
        if handles:
            d = [float(np.min(np.linalg.norm(x.points - prompt, axis=1))) for x in handles]
            k = int(np.argmin(d))
            if d[k] < self.handle_radius:
                h = handles[k]
        if h is None or h.plane is None:
            return self._region(scene, m, world, pix, prompt)
        ext, why, base = panel_extents(scene, m, h, handles, prompt, plane_tol=self.plane_tol,
                                       max_extent=self.max_extent, grad=grad, grad_thresh=self.grad_thresh)
        pl = h.plane
        a = h.axis
        b = np.cross(pl.n, a)
        rel = world - base
        ca, cb, cn = rel @ a, rel @ b, rel @ pl.n
        on = (np.abs(cn) < self.plane_tol) & (ca <= ext["+a"]) & (ca >= -ext["-a"]) & (cb <= ext["+b"]) & (cb >= -ext["-b"])
        tree = cKDTree(h.points)
        near_h = tree.query(world, distance_upper_bound=0.006)[0] < np.inf
        sel = on | near_h
        mask = np.zeros(scene.depth.shape, dtype=bool)
        mask[pix[sel, 0], pix[sel, 1]] = True
        first, _ = voxel_groups(world[sel], self.voxel)
        return PartSegmentation(mask=mask, points=world[sel][first], plane=pl, handle=h,
                                frame=np.stack([a, b, pl.n], axis=1), origin=base, extents=ext,
                                info={"method": "handle-panel", "stops": dict(zip(ext, why))})

    def _region(self, scene, m, world, pix, prompt) -> PartSegmentation:
        first, inv = voxel_groups(world, self.voxel)
        vox = world[first]
        local = np.nonzero(np.linalg.norm(vox - prompt, axis=1) < self.radius)[0]
        if len(local) < 20:
            local = np.argsort(np.linalg.norm(vox - prompt, axis=1))[: min(len(vox), 400)]
        toward = scene.cam_to_world[:3, 3] - prompt
        toward /= np.linalg.norm(toward)
        plane = fit_plane_ransac(vox[local], self.plane_tol, iters=250, normal_hint=toward, max_angle_deg=70.0)
        sel = np.zeros(len(vox), dtype=bool)
        info: dict = {"method": "region"}
        pl = None
        if plane is None:
            sel[local] = True
        else:
            n, d, _ = plane
            pl = Plane(n=n, d=float(d), inliers=0)
            hgt = vox[local] @ n + d
            face = local[np.abs(hgt) < self.plane_tol]
            front = local[(hgt >= self.plane_tol) & (hgt < 0.12)]
            if len(face):
                lab = connected_components(vox[face], 2.5 * self.voxel)
                k = lab[int(np.argmin(np.linalg.norm(vox[face] - pl.project(prompt), axis=1)))]
                sel[face[lab == k]] = True
            if len(front):
                lab = connected_components(vox[front], 2.5 * self.voxel)
                dist = np.linalg.norm(vox[front] - prompt, axis=1)
                j = int(np.argmin(dist))
                if dist[j] < self.handle_radius:
                    sel[front[lab == lab[j]]] = True
            if not sel.any():
                sel[local] = True
        mask = np.zeros(scene.depth.shape, dtype=bool)
        pm = sel[inv]
        mask[pix[pm, 0], pix[pm, 1]] = True
        return PartSegmentation(mask=mask, points=vox[sel], plane=pl, info=info)


class SegmentationIdPartSegmenter:
    """The simulator link under the prompt (``scene.segmentation`` ids); geometric fallback without them."""

    name = "segid"

    def __init__(self, voxel: float = 0.006, fallback: PartSegmenter | None = None):
        self.voxel = voxel
        self.fallback = fallback or GeometricPartSegmenter()

    def __call__(self, scene: RGBDScene, object_mask: np.ndarray, prompt: np.ndarray, **hints) -> PartSegmentation:
        base = self.fallback(scene, object_mask, prompt, **hints)
        if scene.segmentation is None:
            return base
        world, _, pix = scene.point_cloud(object_mask.astype(bool), with_color=True)
        j = int(cKDTree(world).query(prompt)[1])
        sid = scene.segmentation[pix[j, 0], pix[j, 1]]
        mask = (scene.segmentation == sid) & object_mask.astype(bool) & (scene.depth > 0)
        pts = scene.point_cloud(mask)
        first, _ = voxel_groups(pts, self.voxel)
        base.mask, base.points = mask, pts[first]
        base.info = {**base.info, "segmentation_id": int(sid)}
        return base


def panel_extents(scene: RGBDScene, m: np.ndarray, h: Handle, handles: list[Handle], prompt: np.ndarray | None = None,
                  plane_tol: float = 0.008, max_extent: float = 1.2, grad: np.ndarray | None = None,
                  grad_thresh: float | None = None) -> tuple[dict, list, np.ndarray]:
    """Edge distances of the panel holding handle ``h`` along +-a (handle axis) and +-b (in-plane
    perpendicular), the stop reasons, and the walk origin (the handle base on the plane)."""
    prompt = h.face_center if prompt is None else np.asarray(prompt, dtype=np.float64)
    pl = h.plane
    a = h.axis
    b = np.cross(pl.n, a)
    base = pl.project(h.face_center + ((prompt - h.face_center) @ a) * a)
    ignore = None
    if grad_thresh is not None:
        if grad is None:
            grad = image_gradient(scene.color)
        ignore = _footprint(scene, h)
    hb = (h.points - base) @ b
    ext, why = {}, []
    for name, dirn, skip in (("+a", a, h.length / 2 + 0.006), ("-a", -a, h.length / 2 + 0.006),
                             ("+b", b, max(float(hb.max()), 0.0) + 0.006), ("-b", -b, max(float(-hb.min()), 0.0) + 0.006)):
        ext[name] = edge_distance(scene, m, pl, base, dirn, max_dist=max_extent, skip=skip,
                                  tol=plane_tol, grad=grad if grad_thresh is not None else None,
                                  grad_thresh=grad_thresh or 0.0, ignore=ignore, why=why)
    # other handles beside this one (double doors, drawer rows and columns, a door under a drawer): one part
    # boundary lies between the two, whatever the walk saw -- the strongest image edge on the plane there,
    # else halfway
    own = {"+a": h.length / 2, "-a": h.length / 2, "+b": max(float(hb.max()), 0.0), "-b": max(float(-hb.min()), 0.0)}
    neighbours: dict[str, float] = {}
    for g in handles:
        if g is h:
            continue
        rel = g.points - base
        ga, gb = rel @ a, rel @ b
        for side, coord, other, span in (("+b", gb, ga, h.length / 2 + 0.1), ("-b", -gb, ga, h.length / 2 + 0.1),
                                         ("+a", ga, gb, 0.1), ("-a", -ga, gb, 0.1)):
            sel = np.abs(other) < span
            if not sel.any():
                continue
            near = float(coord[sel].min())
            if near > own[side] + 0.03 and near < 0.6 and (side not in neighbours or near < neighbours[side]):
                neighbours[side] = near
    g_img = grad if (grad is not None or not neighbours) else image_gradient(scene.color)
    dirs = {"+a": a, "-a": -a, "+b": b, "-b": -b}
    for side, dist in neighbours.items():
        lo = own[side]
        if ext[side] <= lo + 0.5 * (dist - lo):
            continue
        ts = np.arange(lo + 0.1 * (dist - lo), lo + 0.9 * (dist - lo), 0.003)
        P = pl.project(base) + ts[:, None] * dirs[side]
        uv = np.round(scene.world_to_pixel(P)).astype(int)
        H, W = scene.depth.shape
        okp = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        gv = np.zeros(len(ts))
        gv[okp] = g_img[uv[okp, 1], uv[okp, 0]]
        if ignore is None:
            ignore = _footprint(scene, h)
        gv[okp] *= ~ignore[uv[okp, 1], uv[okp, 0]]
        k = int(np.argmax(gv)) if len(gv) else 0
        idx = list(ext).index(side)
        if len(gv) and gv[k] > 0.12:
            ext[side] = float(ts[k])
            why[idx] = f"edge between handles {gv[k]:.2f}"
        else:
            ext[side] = lo + 0.5 * (dist - lo)
            why[idx] = "neighbour handle"
    return ext, why, base


def _footprint(scene: RGBDScene, h: Handle, grow_px: int = 5) -> np.ndarray:
    """Image pixels of the handle, grown by ``grow_px``: its outline is no part boundary."""
    import cv2

    H, W = scene.depth.shape
    uv = np.round(scene.world_to_pixel(h.points)).astype(int)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    fp = np.zeros((H, W), np.uint8)
    fp[uv[ok, 1], uv[ok, 0]] = 1
    k = 2 * grow_px + 1
    return cv2.dilate(fp, np.ones((k, k), np.uint8)) > 0


def layout_descriptor(ext: dict) -> np.ndarray:
    """Where the handle sits on its panel and the panel's size: (asymmetry along b, asymmetry along a,
    log width along b, log width along a); asymmetry 0 = centred (drawers), 1 = at an edge (doors)."""
    def asym(p, q):
        return abs(p - q) / max(p + q, 1e-6)

    return np.array([asym(ext["+b"], ext["-b"]), asym(ext["+a"], ext["-a"]),
                     np.log(max(ext["+b"] + ext["-b"], 1e-3)), np.log(max(ext["+a"] + ext["-a"], 1e-3))])


def layout_similarity(d1: np.ndarray, d2: np.ndarray, w_asym: float = 0.5, w_size: float = 1.0) -> float:
    """1 for the same layout; minus ``w_asym`` x the mean asymmetry difference and ``w_size`` x the mean
    |log size ratio| (capped at 1): parts that do the same job have similar sizes (a drawer front is not an
    oven door)."""
    da = np.abs(d1[:2] - d2[:2]).mean()
    ds = np.minimum(np.abs(d1[2:] - d2[2:]), 1.0).mean()
    return float(1.0 - w_asym * da - w_size * ds)


# ----------------------------------------------------------------------------- part-level choice
UP = np.array([0.0, 0.0, 1.0])


@dataclass
class PartDescription:
    """What a candidate movable part looks like, from RGB-D alone (see ``describe_parts``).

    ``pos`` is the handle's place in the object's front box (0..1 left -> right as seen from the camera,
    0..1 bottom -> top); ``rank`` its row / column in the front's layout, normalised to 0..1 (0.5 when
    alone in its row or column; rows counted from the top); ``size`` the panel's width and height (m);
    ``kind`` "door" when the handle sits at an edge of its panel, else "drawer"; ``hinge`` the panel side
    opposite the handle for doors ("left", "right", "bottom", "top"), "" for drawers."""

    handle: Handle
    kind: str
    pos: np.ndarray  # (2,)
    rank: np.ndarray  # (2,) (row from the top, column from the left), each in 0..1
    size: np.ndarray  # (2,) panel (width, height), m
    hinge: str
    world: np.ndarray  # (3,) handle face centre, world
    asym: np.ndarray  # (2,) handle offset from the panel centre / half size, horizontal and vertical (0..1)
    # the part's slot in the front's structure (``structure.front_slots``): row from the top / bottom, its
    # column within that row from the left / right, and the counts; None when described without them
    slot: "FrontSlot | None" = None
    orientation: str = ""  # the handle bar along the front's "horizontal" or "vertical"
    height: float = 0.0  # handle face centre above the floor (world z), m
    reach_rank: int = 0  # 0 = the part of its kind whose handle is nearest the arm's comfortable height, 1 next...
    hinge_side: str = ""  # ``hinge``, with a handle near a corner decided by the bar's orientation (structure)

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "pos": [round(float(x), 3) for x in self.pos],
             "rank": [round(float(x), 3) for x in self.rank], "size": [round(float(x), 3) for x in self.size],
             "hinge": self.hinge, "asym": [round(float(x), 3) for x in self.asym],
             "world": [round(float(x), 4) for x in self.world], "orientation": self.orientation,
             "height": round(float(self.height), 4), "reach_rank": int(self.reach_rank),
             "hinge_side": self.hinge_side}
        if self.slot is not None:
            d["slot"] = self.slot.to_dict()
        return d


def front_axes(handles: list[Handle], cam_pos: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(horizontal, outward normal) unit axes of the object's front: the handles' planes' mean normal made
    horizontal (objects stand upright); horizontal = up x normal (left -> right as seen from the camera)."""
    ns = [h.plane.n for h in handles if h.plane is not None]
    if ns:
        n = np.mean(ns, axis=0)
    else:
        n = cam_pos - np.mean(points, axis=0)
    n = n - (n @ UP) * UP
    if np.linalg.norm(n) < 1e-6:
        n = np.array([1.0, 0.0, 0.0])
    n = n / np.linalg.norm(n)
    e = np.cross(UP, n)
    return e / np.linalg.norm(e), n


def _ranks(x: np.ndarray, tol: float) -> np.ndarray:
    """Rank of each value among the distinct levels of ``x`` (levels closer than ``tol`` merge), 0..1."""
    lv, n = _levels(x, tol)
    return lv / (n - 1) if n > 1 else np.full(len(x), 0.5)


# Image-gradient level at which the part-description edge walks stop (``geometry.image_gradient`` units, on
# the panel's plane, the handle's own outline ignored). The seams between parts (door / control panel, door /
# drawer) render as thin lines of ~0.2-0.3; without this stop the walks of a range's oven door ran on into the
# control panel and its lower boundary fell on the window's edge, so the door read as a drawer-like panel
# (chosen on the dev set: PullDrawer unseen categories 17/90 -> 0/90 wrong parts, the other cells unchanged).
DESCRIBE_GRAD_THRESH = 0.15


def description_extents(scene: RGBDScene, mask: np.ndarray, h: Handle, handles: list[Handle],
                        grad: np.ndarray | None = None) -> dict:
    """The edge distances ("+a", "-a", "+b", "-b", m) of handle ``h``'s panel as ``describe_parts`` walks them:
    from the handle's centre, stopping also at image edges stronger than ``DESCRIBE_GRAD_THRESH`` (the seam
    between twin doors, which share one plane). The panel's shape, for reading which way its door turns."""
    grad = image_gradient(scene.color) if grad is None else grad
    return panel_extents(scene, mask, h, handles, grad=grad, grad_thresh=DESCRIBE_GRAD_THRESH)[0]


def describe_parts(scene: RGBDScene, mask: np.ndarray, handles: list[Handle], points: np.ndarray,
                   grad: np.ndarray | None = None, door_asym: float = 0.45,
                   grad_thresh: float | None = None) -> list[PartDescription]:
    """One ``PartDescription`` per detected handle (candidate movable part) of the object.

    ``points``: the object's world points (front box). Panel sizes and the handle's place on its panel
    come from ``panel_extents`` (edge walks + the boundary between neighbouring handles); the walks stop
    where the surface leaves the panel's plane or at an image edge on it stronger than ``grad_thresh``
    (None: ``DESCRIBE_GRAD_THRESH``; ``math.inf``: never, the behaviour before that stop existed)."""
    if not handles:
        return []
    cam = scene.cam_to_world[:3, 3]
    e, n = front_axes(handles, cam, points)
    pu, pv = points @ e, points[:, 2]
    u0, u1 = np.percentile(pu, [1, 99])
    v0, v1 = np.percentile(pv, [1, 99])
    fc = np.array([h.face_center for h in handles])
    hu, hv = fc @ e, fc[:, 2]
    row = 1.0 - _ranks(hv, 0.06)  # from the top
    col = _ranks(hu, 0.08)
    slots = front_slots(hu, hv)
    if grad is None:
        grad = image_gradient(scene.color)
    thresh = DESCRIBE_GRAD_THRESH if grad_thresh is None else grad_thresh
    thresh = None if not np.isfinite(thresh) else float(thresh)
    out = []
    for i, h in enumerate(handles):
        ext = None
        if h.plane is not None:
            try:
                ext, _, _ = panel_extents(scene, mask, h, handles, grad=grad, grad_thresh=thresh)
            except Exception:  # a walk off the image: no panel description
                ext = None
        a, b = h.axis, np.cross(h.plane.n if h.plane is not None else n, h.axis)
        if ext is not None:
            # extents along the front's horizontal / vertical, whichever of (a, b) is which
            if abs(a @ e) >= abs(b @ e):
                sa = 1.0 if a @ e >= 0 else -1.0
                right, left = (ext["+a"], ext["-a"]) if sa > 0 else (ext["-a"], ext["+a"])
                sb = 1.0 if b[2] >= 0 else -1.0
                top, bottom = (ext["+b"], ext["-b"]) if sb > 0 else (ext["-b"], ext["+b"])
            else:
                sb = 1.0 if b @ e >= 0 else -1.0
                right, left = (ext["+b"], ext["-b"]) if sb > 0 else (ext["-b"], ext["+b"])
                sa = 1.0 if a[2] >= 0 else -1.0
                top, bottom = (ext["+a"], ext["-a"]) if sa > 0 else (ext["-a"], ext["+a"])
            size = np.array([left + right, bottom + top])
            asym = np.array([(right - left) / max(left + right, 1e-6), (top - bottom) / max(top + bottom, 1e-6)])
        else:
            size = np.array([h.length, h.length])
            asym = np.zeros(2)
        if np.max(np.abs(asym)) > door_asym:
            kind = "door"
            if abs(asym[0]) >= abs(asym[1]):
                # asym > 0: more panel to the right of / above the handle, i.e. the handle sits at the left /
                # bottom edge and the hinge on the opposite (right / top) side
                hinge = "right" if asym[0] > 0 else "left"
            else:
                hinge = "top" if asym[1] > 0 else "bottom"
        else:
            kind, hinge = "drawer", ""
        pos = np.array([(hu[i] - u0) / max(u1 - u0, 1e-6), (hv[i] - v0) / max(v1 - v0, 1e-6)])
        orient = "horizontal" if abs(h.axis @ e) >= abs(h.axis[2]) else "vertical"
        side = hinge
        if kind == "door" and np.min(np.abs(asym)) > door_asym:
            # the handle sits near a corner: the larger offset is a toss-up between two edges, but a bar runs
            # along its door's hinge (vertical bars on side-hinged doors, horizontal on drop-down ones)
            side = (("right" if asym[0] > 0 else "left") if orient == "vertical"
                    else ("top" if asym[1] > 0 else "bottom"))
        out.append(PartDescription(handle=h, kind=kind, pos=np.clip(pos, 0, 1), rank=np.array([row[i], col[i]]),
                                   size=size, hinge=hinge, world=h.face_center.copy(), asym=np.abs(asym),
                                   slot=slots[i], orientation=orient, height=float(h.face_center[2]),
                                   hinge_side=side))
    return reach_ranked(out)


DESCRIPTION_WEIGHTS = {"kind": 1.0, "hinge": 0.5, "pos": 0.25, "rank": 0.25, "size": 2.0}


def description_similarity(t: PartDescription, s: PartDescription,
                           weights: dict[str, float] | None = None) -> tuple[float, dict[str, float]]:
    """Similarity (<= 1, 1 = the same description) of a target candidate ``t`` to the source part ``s``:
    1 minus the weighted mean of the per-cue distances (each in 0..1): kind differs, hinge side differs
    (doors), |pos difference| (mean over the two axes), |rank difference|, |log size ratio| (capped at 1)."""
    w = {**DESCRIPTION_WEIGHTS, **(weights or {})}
    d = {
        "kind": float(t.kind != s.kind),
        "hinge": float(t.hinge != s.hinge) if (t.kind == "door" and s.kind == "door") else 0.0,
        "pos": float(np.mean(np.abs(t.pos - s.pos))),
        "rank": float(np.mean(np.abs(t.rank - s.rank))),
        "size": float(np.mean(np.minimum(np.abs(np.log(np.maximum(t.size, 1e-3) / np.maximum(s.size, 1e-3))), 1.0))),
    }
    tot = sum(w.values())
    return 1.0 - sum(w[k] * d[k] for k in d) / max(tot, 1e-9), d
