"""RGB-D scene folders: load, validate, save, back-project.

A scene folder holds ``color.png`` (8-bit RGB), ``depth.png`` (16-bit, millimetres by default),
``camera.json`` (``K`` 3x3, ``cam_to_world`` 4x4 in the OpenCV convention x right / y down / z forward,
``width``, ``height``, ``depth_scale`` = depth units per metre) and optionally ``mask.png`` (8-bit object
mask, 0 = background) and ``meta.json`` (free-form: task, category, seed, robot joints ...). This is what
RealSense-style capture tools already write. Every problem is reported as a ``SceneFileError`` naming the
file and what is wrong.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image


class SceneFileError(ValueError):
    """A scene folder or one of its files is missing or malformed."""

    def __init__(self, path: str | os.PathLike, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


@dataclass
class RGBDScene:
    """One RGB-D frame with its calibration (all arrays in image row-major order)."""

    color: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, 0 = invalid
    K: np.ndarray  # (3, 3) float64 intrinsics
    cam_to_world: np.ndarray  # (4, 4) float64, OpenCV camera axes
    mask: np.ndarray | None = None  # (H, W) uint8 object mask (0 = background) or label image
    meta: dict[str, Any] = field(default_factory=dict)
    segmentation: np.ndarray | None = None  # (H, W) int32 per-pixel ids (simulator only; not saved)

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])

    def points_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """Valid pixels back-projected in the camera frame: points (M, 3) and pixel indices (M, 2) as (v, u)."""
        v, u = np.nonzero(self.depth > 0)
        z = self.depth[v, u].astype(np.float64)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        x = (u - cx) * z / fx
        y = (v - cy) * z / fy
        return np.stack([x, y, z], axis=1), np.stack([v, u], axis=1)

    def point_cloud(self, mask: np.ndarray | None = None, with_color: bool = False):
        """World-frame points (M, 3) of valid depth pixels (optionally only where ``mask`` is true).

        With ``with_color`` also returns colours (M, 3) uint8 and pixel indices (M, 2)."""
        if mask is not None:  # back-project only the masked pixels (same result, much cheaper for objects)
            v, u = np.nonzero((self.depth > 0) & mask.astype(bool))
            z = self.depth[v, u].astype(np.float64)
            fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
            pts = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1)
            pix = np.stack([v, u], axis=1)
        else:
            pts, pix = self.points_camera()
        world = pts @ self.cam_to_world[:3, :3].T + self.cam_to_world[:3, 3]
        if with_color:
            return world, self.color[pix[:, 0], pix[:, 1]], pix
        return world

    def pixel_to_world(self, v: int, u: int) -> np.ndarray | None:
        """Back-project one pixel (row v, column u); None where depth is invalid."""
        z = float(self.depth[v, u])
        if z <= 0:
            return None
        p = np.array([(u - self.K[0, 2]) * z / self.K[0, 0], (v - self.K[1, 2]) * z / self.K[1, 1], z])
        return self.cam_to_world[:3, :3] @ p + self.cam_to_world[:3, 3]

    def world_to_pixel(self, p: np.ndarray) -> np.ndarray:
        """Project world points (..., 3) to pixel coordinates (..., 2) as (u, v) floats."""
        w2c = np.linalg.inv(self.cam_to_world)
        pc = np.asarray(p) @ w2c[:3, :3].T + w2c[:3, 3]
        uv = pc @ self.K.T
        return uv[..., :2] / np.maximum(uv[..., 2:3], 1e-9)


def _check_rigid(T: np.ndarray, where: Path) -> None:
    if T.shape != (4, 4):
        raise SceneFileError(where, f"cam_to_world must be 4x4, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise SceneFileError(where, "cam_to_world contains NaN or inf")
    R = T[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-4) or abs(np.linalg.det(R) - 1.0) > 1e-4:
        raise SceneFileError(where, "cam_to_world is not a rigid transform (rotation part not orthonormal with det +1)")
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
        raise SceneFileError(where, f"cam_to_world last row must be [0, 0, 0, 1], got {T[3].tolist()}")


def _read_image(path: Path) -> np.ndarray:
    if not path.is_file():
        raise SceneFileError(path, "file is missing")
    try:
        with Image.open(path) as im:
            im.load()
            return np.array(im)
    except Exception as exc:  # PIL raises many types for broken files
        raise SceneFileError(path, f"not a readable image ({exc.__class__.__name__}: {exc})") from None


def load_scene(folder: str | os.PathLike) -> RGBDScene:
    """Load and validate a scene folder; raises ``SceneFileError`` with the file and problem."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SceneFileError(folder, "scene folder does not exist" if not folder.exists() else "not a folder")
    cam_path = folder / "camera.json"
    if not cam_path.is_file():
        raise SceneFileError(cam_path, "file is missing")
    try:
        cam = json.loads(cam_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise SceneFileError(cam_path, f"not valid JSON ({exc})") from None
    if not isinstance(cam, dict):
        raise SceneFileError(cam_path, "must hold a JSON object")
    for key in ("K", "cam_to_world"):
        if key not in cam:
            raise SceneFileError(cam_path, f"missing key {key!r}")
    try:
        K = np.asarray(cam["K"], dtype=np.float64)
        T = np.asarray(cam["cam_to_world"], dtype=np.float64)
    except (TypeError, ValueError):
        raise SceneFileError(cam_path, "K and cam_to_world must be numeric matrices") from None
    if K.shape != (3, 3):
        raise SceneFileError(cam_path, f"K must be 3x3, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise SceneFileError(cam_path, "K contains NaN or inf")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise SceneFileError(cam_path, "K focal lengths must be positive")
    _check_rigid(T, cam_path)
    depth_scale = float(cam.get("depth_scale", 1000.0))
    if not np.isfinite(depth_scale) or depth_scale <= 0:
        raise SceneFileError(cam_path, f"depth_scale must be a positive number, got {cam.get('depth_scale')!r}")

    color_path, depth_path = folder / "color.png", folder / "depth.png"
    color = _read_image(color_path)
    if color.ndim == 3 and color.shape[2] == 4:
        color = color[..., :3]
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise SceneFileError(color_path, f"must be 8-bit RGB, got dtype {color.dtype} shape {color.shape}")
    depth_raw = _read_image(depth_path)
    if depth_raw.ndim != 2 or depth_raw.dtype not in (np.uint16, np.int32) or (
        depth_raw.dtype == np.int32 and depth_raw.max(initial=0) > 65535
    ):
        raise SceneFileError(depth_path, f"must be a 16-bit single-channel PNG, got dtype {depth_raw.dtype} shape {depth_raw.shape}")
    if depth_raw.dtype == np.uint8:
        raise SceneFileError(depth_path, "is 8-bit; depth must be 16-bit")
    if color.shape[:2] != depth_raw.shape:
        raise SceneFileError(depth_path, f"size {depth_raw.shape[::-1]} does not match color.png size {color.shape[1::-1]}")
    w, h = int(cam.get("width", color.shape[1])), int(cam.get("height", color.shape[0]))
    if (h, w) != color.shape[:2]:
        raise SceneFileError(cam_path, f"width x height {w}x{h} does not match the images ({color.shape[1]}x{color.shape[0]})")
    depth = depth_raw.astype(np.float32) / depth_scale

    mask = None
    mask_path = folder / "mask.png"
    if mask_path.exists():
        mask = _read_image(mask_path)
        if mask.ndim == 3:
            mask = mask[..., 0]
        if mask.shape != depth.shape:
            raise SceneFileError(mask_path, f"size {mask.shape[::-1]} does not match depth.png size {depth.shape[::-1]}")
        mask = mask.astype(np.uint8)
    meta = {}
    meta_path = folder / "meta.json"
    if meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise SceneFileError(meta_path, f"not valid JSON ({exc})") from None
    return RGBDScene(color=color, depth=depth, K=K, cam_to_world=T, mask=mask, meta=meta)


def save_scene(scene: RGBDScene, folder: str | os.PathLike, depth_scale: float = 1000.0) -> Path:
    """Write a scene folder atomically: into a temp sibling folder, then renamed over ``folder``."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    if not np.all(np.isfinite(scene.depth)):
        raise SceneFileError(folder, "depth contains NaN or inf")
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        Image.fromarray(np.ascontiguousarray(scene.color[..., :3]).astype(np.uint8)).save(tmp / "color.png")
        d = np.clip(np.round(scene.depth * depth_scale), 0, 65535).astype(np.uint16)
        Image.fromarray(d).save(tmp / "depth.png")
        if scene.mask is not None:
            Image.fromarray(scene.mask.astype(np.uint8)).save(tmp / "mask.png")
        cam = {
            "K": np.asarray(scene.K).tolist(),
            "cam_to_world": np.asarray(scene.cam_to_world).tolist(),
            "width": scene.width,
            "height": scene.height,
            "depth_scale": depth_scale,
        }
        (tmp / "camera.json").write_text(json.dumps(cam, indent=1))
        if scene.meta:
            (tmp / "meta.json").write_text(json.dumps(scene.meta, indent=1, default=_json_default))
        old = None
        if folder.exists():
            old = folder.with_name(f".{folder.name}.old-{os.getpid()}")
            os.replace(folder, old)
        os.replace(tmp, folder)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o)}")
