"""Ray-cast RGB-D frames of axis-aligned boxes (no renderer), for tests of the geometric part analysis.

The camera looks along world +x with z up (OpenCV axes: x_cam = -y, y_cam = -z, z_cam = +x); each box is
(lo (3,), hi (3,), in the object's mask); the nearest box along each pixel's ray sets its depth, colour and
whether the pixel is the object's."""

from __future__ import annotations

import numpy as np

from afford_studio.perception.rgbd import RGBDScene

R_CW = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def box_scene(boxes: list[tuple[np.ndarray, np.ndarray, bool]], cam: np.ndarray, h: int = 480, w: int = 640,
              f: float = 600.0) -> RGBDScene:
    """The frame of ``boxes`` seen from ``cam`` (world (3,)), focal length ``f`` pixels."""
    cam = np.asarray(cam, dtype=np.float64)
    v, u = np.mgrid[0:h, 0:w]
    rays_c = np.stack([(u - w / 2) / f, (v - h / 2) / f, np.ones_like(u, dtype=float)], axis=-1)
    d = rays_c @ R_CW.T  # world directions, the camera-z component 1 = depth per unit t
    depth = np.zeros((h, w))
    obj = np.zeros((h, w), dtype=bool)
    color = np.zeros((h, w), dtype=np.uint8)
    for k, (lo, hi, in_obj) in enumerate(boxes):
        with np.errstate(divide="ignore", invalid="ignore"):
            t0, t1 = (np.asarray(lo) - cam) / d, (np.asarray(hi) - cam) / d
        tn = np.nanmax(np.minimum(t0, t1), axis=-1)
        tf = np.nanmin(np.maximum(t0, t1), axis=-1)
        hit = (tn <= tf) & (tn > 0) & ((depth == 0) | (tn < depth))
        depth[hit] = tn[hit]
        obj[hit] = in_obj
        color[hit] = 80 + (40 * k) % 160
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3], cam_to_world[:3, 3] = R_CW, cam
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    return RGBDScene(color=np.repeat(color[..., None], 3, axis=-1), depth=depth.astype(np.float32), K=K,
                     cam_to_world=cam_to_world, mask=obj.astype(np.uint8))
