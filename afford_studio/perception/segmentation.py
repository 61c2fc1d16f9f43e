"""Object segmentation for the affordance pipeline: the stand-in for Grounded-SAM.

An ``ObjectSegmenter`` is any callable ``scene -> (H, W) bool mask`` of the object to manipulate.

- ``MaskSegmenter``: the scene's own mask (simulator ground truth, a studio-painted mask, ``mask.png``).
- ``GeometricSegmenter``: plain RGB-D, no learning: back-project, remove the dominant support plane (the floor
  or table) and what lies below it, cluster the rest (radius connectivity on a voxel grid), drop clusters that
  are small or far, and keep the cluster with the most points near the optical axis ("the object in front of
  the camera"). Robust on the project's scenes (one articulated object on the floor, robot at the side).
- ``AutoSegmenter`` (the default): the scene's mask when it has one, else the geometric segmenter.

Plug in a learned model by passing any callable with the same signature.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from afford_studio.perception.pointcloud import fit_plane_ransac, voxel_components, voxel_groups
from afford_studio.perception.rgbd import RGBDScene
from afford_studio.errors import AffordStudioError

log = logging.getLogger(__name__)


class ObjectSegmenter(Protocol):
    def __call__(self, scene: RGBDScene) -> np.ndarray: ...


class SegmentationError(AffordStudioError, RuntimeError):
    """No object could be segmented in the scene (a refused input: the scene shows no object)."""


class MaskSegmenter:
    """Uses ``scene.mask`` (non-zero = object); ``label`` picks one id of a label image."""

    name = "mask"

    def __init__(self, label: int | None = None):
        self.label = label

    def __call__(self, scene: RGBDScene) -> np.ndarray:
        if scene.mask is None:
            raise SegmentationError("scene has no mask")
        m = scene.mask == self.label if self.label is not None else scene.mask > 0
        m = m & (scene.depth > 0)
        if not m.any():
            raise SegmentationError("scene mask is empty (or has no valid depth)")
        return m


@dataclass
class GeometricSegmenter:
    """Support-plane removal + clustering + the cluster in front of the camera (see module doc)."""

    voxel: float = 0.01
    max_depth: float = 3.0
    plane_threshold: float = 0.012
    cluster_radius: float = 0.025
    min_points: int = 150  # voxels
    center_sigma: float = 0.25  # fraction of the image diagonal for the "in front of the camera" weight
    merge_radius: float = 0.06
    name: str = "geometric"

    def __call__(self, scene: RGBDScene) -> np.ndarray:
        H, W = scene.depth.shape
        pc_cam, pix = scene.points_camera()
        keep = pc_cam[:, 2] < self.max_depth
        pc_cam, pix = pc_cam[keep], pix[keep]
        if len(pc_cam) < 100:
            raise SegmentationError("too few valid depth pixels")
        world = pc_cam @ scene.cam_to_world[:3, :3].T + scene.cam_to_world[:3, 3]
        # voxelise: every pixel gets its voxel's label
        first, inv = voxel_groups(world, self.voxel)
        vox = world[first]
        # support plane: the largest plane whose normal is near the world up axis, else the largest plane
        up = np.array([0.0, 0.0, 1.0])
        plane = fit_plane_ransac(vox, self.plane_threshold, iters=300, normal_hint=up, max_angle_deg=30.0)
        if plane is None or plane[2].sum() < 0.05 * len(vox):
            plane = fit_plane_ransac(vox, self.plane_threshold, iters=300)
        if plane is not None and abs(plane[0] @ up) > 0.85:
            # a table top or counter can out-vote the floor: take the lowest large horizontal plane
            n0, d0, _ = plane
            if n0 @ up < 0:
                n0, d0 = -n0, -d0
            below = (vox @ n0 + d0) < -0.05
            if below.sum() > 0.03 * len(vox):
                p2 = fit_plane_ransac(vox[below], self.plane_threshold, iters=300, normal_hint=up, max_angle_deg=30.0)
                if p2 is not None and p2[2].sum() > 0.03 * len(vox):
                    plane = p2
        fg = np.ones(len(vox), dtype=bool)
        if plane is not None:
            n, d, _ = plane
            cam_c = scene.cam_to_world[:3, 3]
            if n @ cam_c + d < 0:  # orient the normal toward the camera side
                n, d = -n, -d
            fg = (vox @ n + d) > self.plane_threshold
        idx = np.nonzero(fg)[0]
        if len(idx) < self.min_points:
            raise SegmentationError("nothing above the support plane")
        lab = voxel_components(vox[idx], self.voxel, self.cluster_radius)
        # score each cluster: size weighted by closeness of its pixels to the image centre
        vlab = np.full(len(vox), -1)
        vlab[idx] = lab
        plab = vlab[inv]
        centre = np.array([H / 2.0, W / 2.0])
        diag = float(np.hypot(H, W))
        nl = int(lab.max()) + 1
        cnt = np.bincount(lab, minlength=nl)
        pk = plab >= 0
        npx = np.bincount(plab[pk], minlength=nl).astype(np.float64)
        cv = np.bincount(plab[pk], weights=pix[pk, 0], minlength=nl) / np.maximum(npx, 1)
        cu = np.bincount(plab[pk], weights=pix[pk, 1], minlength=nl) / np.maximum(npx, 1)
        dc = np.hypot(cv - centre[0], cu - centre[1]) / diag
        score = np.where(cnt >= self.min_points, cnt * np.exp(-0.5 * (dc / self.center_sigma) ** 2), 0.0)
        best = int(np.argmax(score)) if score.max() > 0 else -1
        if best < 0:
            raise SegmentationError("no cluster large enough in front of the camera")
        # parts of one object can be split by depth gaps (a counter top overhanging the front): merge the
        # large clusters that come within ``merge_radius`` of the chosen one
        from scipy.spatial import cKDTree

        chosen = {best}
        sub = vox[idx]
        tree = cKDTree(sub[lab == best])
        big = [k for k in np.nonzero(cnt >= self.min_points)[0] if k != best]
        if big:
            cand = np.isin(lab, big)
            d, _ = tree.query(sub[cand], distance_upper_bound=self.merge_radius)
            near = np.unique(lab[cand][d < self.merge_radius])
            chosen.update(int(k) for k in near)
        mask = np.zeros((H, W), dtype=bool)
        sel = np.isin(plab, list(chosen))
        mask[pix[sel, 0], pix[sel, 1]] = True
        return _clean_mask(mask)


def _clean_mask(mask: np.ndarray) -> np.ndarray:
    import cv2

    m = mask.astype(np.uint8)
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    return m.astype(bool)


class AutoSegmenter:
    """The scene's mask when present, otherwise ``fallback`` (geometric by default)."""

    name = "auto"

    def __init__(self, fallback: Callable[[RGBDScene], np.ndarray] | None = None):
        self.fallback = fallback or GeometricSegmenter()

    def __call__(self, scene: RGBDScene) -> np.ndarray:
        if scene.mask is not None and np.any((scene.mask > 0) & (scene.depth > 0)):
            return MaskSegmenter()(scene)
        return self.fallback(scene)


def mask_bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(v0, u0, v1, u1) inclusive-exclusive bounding box of a non-empty mask."""
    vs, us = np.nonzero(mask)
    return int(vs.min()), int(us.min()), int(vs.max()) + 1, int(us.max()) + 1


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a.astype(bool), b.astype(bool)
    u = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / u) if u else 0.0
