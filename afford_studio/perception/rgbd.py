"""RGB-D scene folders: load, validate, save, back-project.

A scene folder holds ``color.png`` (8-bit RGB), ``depth.png`` (16-bit, millimetres by default), the camera
and optionally ``mask.png`` (8-bit object mask, 0 = background) and ``meta.json`` (a JSON object: task,
category, seed, robot joints ...). The camera is read from the first of:

* ``camera.json`` (native): ``K`` 3x3 row-major, ``cam_to_world`` 4x4 in the OpenCV convention (x right /
  y down / z forward), ``width``, ``height``, ``depth_scale`` = depth units per metre (default 1000);
* ``camera.json`` / ``intrinsic.json`` / ``camera_intrinsic.json`` in Open3D's format
  (``write_pinhole_camera_intrinsic``: ``intrinsic_matrix`` 9 numbers **column-major**, ``width``,
  ``height``; or ``PinholeCameraParameters`` with ``intrinsic`` and a world-to-camera ``extrinsic``);
* ``intrinsics.json`` as RealSense tools dump it (``fx, fy, ppx, ppy, width, height``, ``depth_scale`` in
  **metres per unit**, RealSense's convention, default 0.001; ``model`` / ``coeffs``: the stream's
  distortion, see below);
* any of these names holding an OpenCV ``cv2.FileStorage`` JSON: ``camera_matrix`` and
  ``distortion_coefficients`` (``{"rows", "cols", "data"}`` matrices), ``image_width``, ``image_height``,
  optionally ``distortion_model`` (``"fisheye"`` for ``cv2.fisheye``) and ``depth_scale``.

``depth_scale`` is read from every format: depth units per metre (default 1000) everywhere but in
RealSense files, where it is metres per unit (default 0.001; a value >= 1 there can only be units per metre and
reads as such).

Lens distortion (:class:`Distortion`) is read from the native ``camera.json`` (``dist_coeffs`` in OpenCV's
order k1 k2 p1 p2 [k3 [k4 k5 k6 ...]], ``distortion_model`` ``"brown_conrady"`` (default) or
``"kannala_brandt4"``), the OpenCV files and RealSense's ``model`` / ``coeffs``. Handled: Brown-Conrady
(OpenCV's radial-tangential model, undistorted with ``cv2.undistortPoints``), RealSense's Inverse
Brown-Conrady (undistorted by librealsense's own fixed-point iteration) and Kannala-Brandt4 (OpenCV's
fisheye model, ``cv2.fisheye.undistortPoints``). Modified Brown-Conrady and F-theta are refused with one
line (librealsense cannot deproject them either); all-zero coefficients mean no distortion, whatever the
model. The image stays as recorded: back-projection undistorts each pixel's ray, projection
(:meth:`RGBDScene.world_to_pixel`) distorts.

Without a pose (Open3D intrinsics, RealSense) ``cam_to_world`` is the identity, with a ``SceneWarning``.
:func:`save_scene` writes the native ``camera.json`` and an Open3D-readable ``intrinsic.json``.

Validation (every problem is a ``SceneFileError`` naming the file and what is wrong, raised before any
pixel is decoded where possible): numbers are JSON numbers (not strings or booleans), finite; width and
height positive integers matching the images; K is upper triangular with last row [0, 0, 1], positive
focal lengths within a sane field of view for the image size (see :data:`FX_RANGE`), negligible skew and
the principal point inside the image; distortion coefficients invert over the whole image (each
pixel's undistorted ray projects back onto it within :data:`DISTORTION_TOLERANCE_PX`); ``cam_to_world`` is rigid; ``depth_scale`` within
:data:`DEPTH_SCALE_RANGE`; images are at most :data:`afford_studio.errors.MAX_IMAGE_PIXELS` pixels
(read from the PNG header before decoding); JSON files within the size and nesting limits of
:mod:`afford_studio.errors`.
"""

from __future__ import annotations

import json
import math
import os
import warnings
from dataclasses import dataclass, field
from numbers import Real
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from afford_studio.errors import MAX_IMAGE_PIXELS, AffordStudioError, check_regular_file, load_json_file
from afford_studio.io import atomic_folder, atomic_write_json, json_default

#: plausible depth units per metre: from 1 unit = 1 m to 1 unit = 10 micrometres
DEPTH_SCALE_RANGE = (1.0, 1e5)
#: focal length in pixels as a multiple of the image width: field of view from ~170 deg down to ~0.6 deg
FX_RANGE = (0.04, 100.0)
#: how far (pixels) an image corner may land from itself after undistortion and re-distortion
DISTORTION_TOLERANCE_PX = 0.05
#: the camera files load_scene looks for, in order
CAMERA_FILES = ("camera.json", "intrinsic.json", "camera_intrinsic.json", "intrinsics.json")
#: every file a scene folder written by the project may hold (save_scene + capture's preview)
SCENE_FILES = frozenset({"color.png", "depth.png", "mask.png", "meta.json", "preview.png", *CAMERA_FILES})


def is_scene_folder(folder: str | os.PathLike) -> bool:
    """True when ``folder`` holds a scene (color.png and a camera file) and nothing but scene files, so
    replacing it whole loses nothing the project did not write."""
    folder = Path(folder)
    if not folder.is_dir() or folder.is_symlink():
        return False
    names = {p.name for p in folder.iterdir()}
    return "color.png" in names and bool(names & set(CAMERA_FILES)) and names <= SCENE_FILES


class SceneFileError(AffordStudioError, ValueError):
    """A scene folder or one of its files is missing or malformed (``.path`` the file, ``.problem`` what)."""

    def __init__(self, path: str | os.PathLike, problem: str):
        super().__init__(path, problem)


class SceneWarning(UserWarning):
    """A scene folder loaded with an assumption (no camera pose: identity)."""

#: distortion models handled, by the names RealSense (``rs2_distortion``), OpenCV and ROS give them
DISTORTION_ALIASES = {
    "none": None, "brown_conrady": "brown_conrady", "plumb_bob": "brown_conrady", "radtan": "brown_conrady",
    "opencv": "brown_conrady", "rational_polynomial": "brown_conrady",
    "inverse_brown_conrady": "inverse_brown_conrady",
    "kannala_brandt4": "kannala_brandt4", "kannala_brandt": "kannala_brandt4", "fisheye": "kannala_brandt4",
    "equidistant": "kannala_brandt4",
}
#: models that are named but cannot be back-projected (librealsense's rs2_deproject_pixel_to_point refuses them)
REFUSED_DISTORTIONS = {
    "modified_brown_conrady": "RealSense's Modified Brown-Conrady is a forward distortion that librealsense itself "
                              "cannot deproject",
    "ftheta": "the F-theta fisheye model is not handled",
}
#: rs2_distortion enum values (librealsense) -> names
RS2_DISTORTION_ENUM = {0: "none", 1: "modified_brown_conrady", 2: "inverse_brown_conrady", 3: "ftheta",
                       4: "brown_conrady", 5: "kannala_brandt4"}
#: OpenCV's accepted lengths of a radial-tangential coefficient vector
OPENCV_COEFF_COUNTS = (4, 5, 8, 12, 14)
#: fixed-point iterations for the Inverse Brown-Conrady deprojection (librealsense runs 10; more cost nothing)
INVERSE_BC_ITERATIONS = 20


def _cv2():
    import cv2

    return cv2


@dataclass(frozen=True)
class Distortion:
    """A lens distortion in normalized image coordinates (independent of K).

    ``model``: ``"brown_conrady"`` (OpenCV's radial-tangential model: ``coeffs`` k1 k2 p1 p2 [k3 [k4 k5 k6
    [s1..s4 [tx ty]]]]; RealSense's Brown-Conrady is this model with 5 coefficients), ``"kannala_brandt4"``
    (OpenCV's fisheye model, k1..k4) or ``"inverse_brown_conrady"`` (RealSense's: the image point is the ray
    radially scaled by 1 + k1 r^2 + k2 r^4 + k3 r^6, then shifted tangentially using the *scaled* point and
    the ray's r^2; coefficients k1 k2 p1 p2 k3).
    """

    model: str
    coeffs: tuple[float, ...]

    def undistort(self, uv: np.ndarray, K: np.ndarray) -> np.ndarray:
        """Pixels (M, 2) as (u, v) -> the normalized ray coordinates (M, 2) (x/z, y/z) they image."""
        cv2 = _cv2()
        uv = np.ascontiguousarray(np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2))
        K = np.asarray(K, dtype=np.float64)
        D = np.asarray(self.coeffs, dtype=np.float64)
        if len(uv) == 0:
            return np.zeros((0, 2))
        if self.model == "brown_conrady":  # iterate to convergence (OpenCV's default stops after 5 rounds)
            crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
            if hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x spells the criteria variant so
                return cv2.undistortPointsIter(uv, K, D, None, None, crit).reshape(-1, 2)
            return cv2.undistortPoints(uv, K, D, criteria=crit).reshape(-1, 2)
        if self.model == "kannala_brandt4":
            crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-14)
            return cv2.fisheye.undistortPoints(uv, K, D[:4], None, None, None, crit).reshape(-1, 2)
        # inverse Brown-Conrady: librealsense's fixed point (rs2_deproject_pixel_to_point), in float64
        k1, k2, p1, p2, k3 = D[:5]
        xo = (uv[:, 0, 0] - K[0, 2]) / K[0, 0]
        yo = (uv[:, 0, 1] - K[1, 2]) / K[1, 1]
        x, y = xo.copy(), yo.copy()
        for _ in range(INVERSE_BC_ITERATIONS):
            r2 = x * x + y * y
            icdist = 1.0 / (1.0 + ((k3 * r2 + k2) * r2 + k1) * r2)
            xq, yq = x / icdist, y / icdist
            x = (xo - (2 * p1 * xq * yq + p2 * (r2 + 2 * xq * xq))) * icdist
            y = (yo - (2 * p2 * xq * yq + p1 * (r2 + 2 * yq * yq))) * icdist
        return np.stack([x, y], axis=1)

    def distort(self, xy: np.ndarray, K: np.ndarray) -> np.ndarray:
        """Normalized ray coordinates (M, 2) -> pixels (M, 2) as (u, v) (the inverse of :meth:`undistort`)."""
        cv2 = _cv2()
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        K = np.asarray(K, dtype=np.float64)
        D = np.asarray(self.coeffs, dtype=np.float64)
        if len(xy) == 0:
            return np.zeros((0, 2))
        if self.model == "inverse_brown_conrady":  # librealsense's rs2_project_point_to_pixel
            k1, k2, p1, p2, k3 = D[:5]
            x, y = xy[:, 0], xy[:, 1]
            r2 = x * x + y * y
            f = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
            x, y = x * f, y * f
            xd = x + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
            yd = y + 2 * p2 * x * y + p1 * (r2 + 2 * y * y)
            return np.stack([xd * K[0, 0] + K[0, 2], yd * K[1, 1] + K[1, 2]], axis=1)
        pts = np.ascontiguousarray(np.concatenate([xy, np.ones((len(xy), 1))], axis=1).reshape(-1, 1, 3))
        zero = np.zeros(3)
        if self.model == "kannala_brandt4":
            uv, _ = cv2.fisheye.projectPoints(pts, zero, zero, K, D[:4])
        else:
            uv, _ = cv2.projectPoints(pts, zero, zero, K, D)
        return uv.reshape(-1, 2)

    def to_json(self) -> dict[str, Any]:
        """The native ``camera.json`` keys that store it."""
        return {"distortion_model": self.model, "dist_coeffs": [float(c) for c in self.coeffs]}


def parse_distortion(model: Any, coeffs: Any, where: str | os.PathLike, model_key: str = "model",
                     coeffs_key: str = "coeffs") -> Distortion | None:
    """A distortion from a file's model name (or rs2 enum value) and coefficient list; ``None`` for no
    distortion (model "none" or all coefficients zero). Unknown or refused models are a ``SceneFileError``."""
    where = Path(where)
    if isinstance(model, bool):
        raise SceneFileError(where, f"{model_key} must be a name, got {model!r}")
    if isinstance(model, int):
        if model not in RS2_DISTORTION_ENUM:
            raise SceneFileError(where, f"{model_key} {model} is not an rs2_distortion value (0..5)")
        name = RS2_DISTORTION_ENUM[model]
    elif isinstance(model, str):
        name = model.strip().lower().replace(" ", "_").replace("-", "_")
        for prefix in ("rs2_distortion_", "distortion."):
            name = name.removeprefix(prefix)
    else:
        raise SceneFileError(where, f"{model_key} must be a name, got {type(model).__name__} {_short(model)}")
    if coeffs is None:
        coeffs = []
    if not isinstance(coeffs, list):
        raise SceneFileError(where, f"{coeffs_key} must list numbers, got {type(coeffs).__name__} {_short(coeffs)}")
    vals = tuple(_number(c, coeffs_key, where) for c in coeffs)
    known = sorted({k for k in DISTORTION_ALIASES} | set(REFUSED_DISTORTIONS))
    if name not in DISTORTION_ALIASES and name not in REFUSED_DISTORTIONS:
        raise SceneFileError(where, f"distortion {model_key} {model!r} is not handled (known: {', '.join(known)})")
    if not any(vals) or DISTORTION_ALIASES.get(name, "") is None:
        if any(vals):
            raise SceneFileError(where, f"{model_key} {model!r} says no distortion but {coeffs_key} are non-zero "
                                        f"{_short(list(vals))}")
        return None
    if name in REFUSED_DISTORTIONS:
        raise SceneFileError(where, f"distortion {model_key} {model!r} with non-zero {coeffs_key}: "
                                    f"{REFUSED_DISTORTIONS[name]}; undistort or align the images first")
    kind = DISTORTION_ALIASES[name]
    n = len(vals)
    if kind == "brown_conrady" and n not in OPENCV_COEFF_COUNTS:
        raise SceneFileError(where, f"{coeffs_key} of a Brown-Conrady model must hold 4, 5, 8, 12 or 14 numbers "
                                    f"(OpenCV's order k1 k2 p1 p2 k3 ...), got {n}")
    if kind == "inverse_brown_conrady" and n != 5:
        raise SceneFileError(where, f"{coeffs_key} of an Inverse Brown-Conrady model must hold 5 numbers "
                                    f"(k1 k2 p1 p2 k3), got {n}")
    if kind == "kannala_brandt4":
        if n not in (4, 5) or (n == 5 and vals[4] != 0):
            raise SceneFileError(where, f"{coeffs_key} of a Kannala-Brandt4 model must hold 4 numbers k1..k4 "
                                        f"(RealSense adds a fifth, 0), got {_short(list(vals))}")
        vals = vals[:4]
    return Distortion(kind, vals)


def check_distortion(dist: Distortion, K: np.ndarray, width: int, height: int, where: str | os.PathLike) -> None:
    """Refuse coefficients that do not invert over the image: the border pixels' undistorted rays must
    project back onto them within :data:`DISTORTION_TOLERANCE_PX` (a diverging iteration or a lens model
    that folds over inside the image fails)."""
    us = np.linspace(0.0, width - 1.0, 9)
    vs = np.linspace(0.0, height - 1.0, 9)
    uv = np.array([(u, v) for u in us for v in vs if u in (us[0], us[-1]) or v in (vs[0], vs[-1])])
    with np.errstate(all="ignore"):
        xy = dist.undistort(uv, K)
        back = dist.distort(xy, K) if np.all(np.isfinite(xy)) else np.full_like(uv, np.nan)
    err = np.linalg.norm(back - uv, axis=1)
    if not np.all(np.isfinite(err)) or err.max() > DISTORTION_TOLERANCE_PX:
        worst = int(np.nanargmax(np.where(np.isfinite(err), err, np.inf)))
        raise SceneFileError(Path(where), f"{dist.model} coefficients {_short(list(dist.coeffs))} do not invert "
                                          f"over the {width}x{height} image (pixel {uv[worst].round(1).tolist()} "
                                          f"comes back {err[worst]:.3g} px off)")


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
    dist: Distortion | None = None  # lens distortion of the recorded images (None: pinhole)

    @property
    def height(self) -> int:
        return int(self.depth.shape[0])

    @property
    def width(self) -> int:
        return int(self.depth.shape[1])

    def rays(self, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Normalized ray coordinates (M, 2) (x/z, y/z in the camera frame) of pixels at rows ``v``, columns
        ``u`` (M,): pinhole, or undistorted through :attr:`dist`."""
        v = np.asarray(v, dtype=np.float64).reshape(-1)
        u = np.asarray(u, dtype=np.float64).reshape(-1)
        if self.dist is None:
            K = self.K
            return np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]], axis=1)
        return self.dist.undistort(np.stack([u, v], axis=1), self.K)

    def camera_points(self, v: np.ndarray, u: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Camera-frame points (M, 3) of pixels (v, u) (M,) at depths ``z`` (M,) metres along the optical axis."""
        z = np.asarray(z, dtype=np.float64).reshape(-1)
        xy = self.rays(v, u)
        return np.stack([xy[:, 0] * z, xy[:, 1] * z, z], axis=1)

    def points_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """Valid pixels back-projected in the camera frame: points (M, 3) and pixel indices (M, 2) as (v, u)."""
        v, u = np.nonzero(self.depth > 0)
        return self.camera_points(v, u, self.depth[v, u]), np.stack([v, u], axis=1)

    def point_cloud(self, mask: np.ndarray | None = None, with_color: bool = False):
        """World-frame points (M, 3) of valid depth pixels (optionally only where ``mask`` is true).

        With ``with_color`` also returns colours (M, 3) uint8 and pixel indices (M, 2)."""
        if mask is not None:  # back-project only the masked pixels (same result, much cheaper for objects)
            v, u = np.nonzero((self.depth > 0) & mask.astype(bool))
            pts = self.camera_points(v, u, self.depth[v, u])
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
        p = self.camera_points(np.array([v]), np.array([u]), np.array([z]))[0]
        return self.cam_to_world[:3, :3] @ p + self.cam_to_world[:3, 3]

    def world_to_pixel(self, p: np.ndarray) -> np.ndarray:
        """Project world points (..., 3) to pixel coordinates (..., 2) as (u, v) floats (distorted through
        :attr:`dist` when the camera has one)."""
        w2c = np.linalg.inv(self.cam_to_world)
        pc = np.asarray(p) @ w2c[:3, :3].T + w2c[:3, 3]
        if self.dist is None:
            uv = pc @ self.K.T
            return uv[..., :2] / np.maximum(uv[..., 2:3], 1e-9)
        xy = pc[..., :2] / np.maximum(pc[..., 2:3], 1e-9)
        return self.dist.distort(xy.reshape(-1, 2), self.K).reshape(xy.shape)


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
    if np.linalg.norm(T[:3, 3]) > 1e4:
        raise SceneFileError(where, f"cam_to_world places the camera {np.linalg.norm(T[:3, 3]):.3g} m from the origin")


def _number(v: Any, name: str, where: Path) -> float:
    """A JSON number (int or float, not bool or string), finite."""
    if isinstance(v, bool) or not isinstance(v, Real):
        raise SceneFileError(where, f"{name} must be a number, got {type(v).__name__} {_short(v)}")
    try:
        f = float(v)
    except OverflowError:
        raise SceneFileError(where, f"{name} is too large ({len(str(v))} digits)") from None
    if not math.isfinite(f):
        raise SceneFileError(where, f"{name} contains NaN or inf (must be finite, got {f})")
    return f


def _int(v: Any, name: str, where: Path, lo: int = 1, hi: int = 1 << 20) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise SceneFileError(where, f"{name} must be an integer, got {type(v).__name__} {_short(v)}")
    if not lo <= v <= hi:
        raise SceneFileError(where, f"{name} must be in [{lo}, {hi}], got {v}")
    return int(v)


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 40 else r[:37] + "..."


def _matrix(v: Any, rows: int, cols: int, name: str, where: Path) -> np.ndarray:
    """A ``rows`` x ``cols`` nested list of JSON numbers -> float64 array (typed error otherwise)."""
    if not isinstance(v, list) or len(v) != rows or not all(isinstance(r, list) and len(r) == cols for r in v):
        shape = ([len(r) if isinstance(r, list) else type(r).__name__ for r in v[:5]] if isinstance(v, list)
                 else type(v).__name__)
        raise SceneFileError(where, f"{name} must be {rows}x{cols}, got {shape}")
    return np.array([[_number(x, name, where) for x in r] for r in v], dtype=np.float64)


def check_intrinsics(K: np.ndarray, width: int, height: int, where: str | os.PathLike) -> None:
    """Refuse intrinsics that cannot be a pinhole camera of a ``width`` x ``height`` image."""
    where = Path(where)
    if K.shape != (3, 3):
        raise SceneFileError(where, f"K must be 3x3, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise SceneFileError(where, "K contains NaN or inf")
    if not np.array_equal(K[2], [0.0, 0.0, 1.0]):
        raise SceneFileError(where, f"K's last row must be [0, 0, 1], got {K[2].tolist()} (a transposed or "
                                    "column-major matrix read as row-major?)")
    if K[1, 0] != 0.0:
        raise SceneFileError(where, f"K[1][0] must be 0, got {K[1, 0]} (K is upper triangular)")
    fx, fy, cx, cy, skew = K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]
    if fx <= 0 or fy <= 0:
        raise SceneFileError(where, f"K focal lengths must be positive, got fx={fx} fy={fy}")
    lo, hi = FX_RANGE
    for n, f in (("fx", fx), ("fy", fy)):
        if not lo * width <= f <= hi * width:
            raise SceneFileError(where, f"{n}={f:.6g} px is implausible for a {width} px wide image "
                                        f"(expected {lo * width:.4g}..{hi * width:.4g})")
    if not 0.2 <= fx / fy <= 5.0:
        raise SceneFileError(where, f"fx/fy = {fx / fy:.3g}: pixels that far from square are not supported")
    if abs(skew) > 1e-6 * fx:
        raise SceneFileError(where, f"K has skew {skew}; back-projection assumes none")
    if not (0.0 <= cx <= width and 0.0 <= cy <= height):
        raise SceneFileError(where, f"principal point ({cx:.6g}, {cy:.6g}) lies outside the {width}x{height} image")
    if np.linalg.cond(K) > 1e12:
        raise SceneFileError(where, "K is singular")


@dataclass
class Camera:
    """What a camera file says: K (3, 3), cam_to_world (4, 4), image size, depth units per metre."""

    K: np.ndarray
    cam_to_world: np.ndarray
    width: int | None
    height: int | None
    depth_scale: float
    path: Path
    kind: str  # "native", "open3d", "realsense", "opencv"
    dist: Distortion | None = None


def _identity_pose(path: Path, kind: str) -> np.ndarray:
    warnings.warn(f"{path}: {kind} camera file carries no pose; using cam_to_world = identity "
                  "(points stay in the camera frame)", SceneWarning, stacklevel=4)
    return np.eye(4)


def _o3d_intrinsic(d: Any, path: Path, name: str = "intrinsic_matrix") -> tuple[np.ndarray, int, int]:
    if not isinstance(d, dict):
        raise SceneFileError(path, "intrinsic must be a JSON object")
    for key in ("width", "height", name):
        if key not in d:
            raise SceneFileError(path, f"missing key {key!r} (Open3D intrinsic format)")
    m = d[name]
    if not isinstance(m, list) or len(m) != 9:
        raise SceneFileError(path, f"{name} must list 9 numbers (column-major 3x3), got {_short(m)}")
    vals = [_number(x, name, path) for x in m]
    K = np.array(vals, dtype=np.float64).reshape(3, 3).T  # Open3D stores the matrix column-major
    return K, _int(d["width"], "width", path), _int(d["height"], "height", path)


def _cv_matrix(d: Any, name: str, path: Path) -> np.ndarray:
    """An OpenCV ``FileStorage`` matrix (``{"type_id": "opencv-matrix", "rows", "cols", "data"}``)."""
    if not isinstance(d, dict) or not {"rows", "cols", "data"} <= set(d):
        raise SceneFileError(path, f"{name} must be an OpenCV matrix object with rows, cols and data")
    rows, cols = _int(d["rows"], f"{name}.rows", path, 1, 64), _int(d["cols"], f"{name}.cols", path, 1, 64)
    data = d["data"]
    if not isinstance(data, list) or len(data) != rows * cols:
        raise SceneFileError(path, f"{name}.data must list rows x cols = {rows * cols} numbers, got {_short(data)}")
    return np.array([_number(x, name, path) for x in data], dtype=np.float64).reshape(rows, cols)


def _units_per_metre(cam: dict, path: Path) -> float:
    return _number(cam.get("depth_scale", 1000.0), "depth_scale", path)


# Each camera-file format's reader: (cam dict, path, width, height) -> (K, cam_to_world, depth units per metre,
# width, height, distortion or None); width / height come in as the file's top-level values (or None).
def _camera_opencv(cam: dict, path: Path, width, height):
    """OpenCV cv2.FileStorage JSON (a calibration's output)."""
    for key in ("image_width", "image_height"):
        if key not in cam:
            raise SceneFileError(path, f"missing key {key!r} (OpenCV calibration format)")
    K = _cv_matrix(cam["camera_matrix"], "camera_matrix", path)
    if K.shape != (3, 3):
        raise SceneFileError(path, f"camera_matrix must be 3x3, got {K.shape[0]}x{K.shape[1]}")
    width = _int(cam["image_width"], "image_width", path)
    height = _int(cam["image_height"], "image_height", path)
    dist = None
    if "distortion_coefficients" in cam:
        D = _cv_matrix(cam["distortion_coefficients"], "distortion_coefficients", path).reshape(-1)
        dist = parse_distortion(cam.get("distortion_model", "brown_conrady"), D.tolist(), path,
                                "distortion_model", "distortion_coefficients")
    T = _identity_pose(path, "OpenCV calibration")
    return K, T, _units_per_metre(cam, path), width, height, dist


def _camera_native(cam: dict, path: Path, width, height):
    """Our own camera.json: K, cam_to_world, optional distortion."""
    for key in ("K", "cam_to_world"):
        if key not in cam:
            raise SceneFileError(path, f"missing key {key!r}")
    K = _matrix(cam["K"], 3, 3, "K", path)
    T = _matrix(cam["cam_to_world"], 4, 4, "cam_to_world", path)
    ds = _units_per_metre(cam, path)
    dist = None
    if "dist_coeffs" in cam:
        dist = parse_distortion(cam.get("distortion_model", "brown_conrady"), cam["dist_coeffs"], path,
                                "distortion_model", "dist_coeffs")
    elif "distortion_model" in cam:
        raise SceneFileError(path, "distortion_model without dist_coeffs")
    return K, T, ds, width, height, dist


def _camera_open3d_intrinsic(cam: dict, path: Path, width, height):
    """Open3D PinholeCameraIntrinsic."""
    K, width, height = _o3d_intrinsic(cam, path)
    return K, _identity_pose(path, "Open3D intrinsic"), _units_per_metre(cam, path), width, height, None


def _camera_open3d_parameters(cam: dict, path: Path, width, height):
    """Open3D PinholeCameraParameters (intrinsic + world-to-camera extrinsic)."""
    K, width, height = _o3d_intrinsic(cam["intrinsic"], path)
    if "extrinsic" in cam:
        e = cam["extrinsic"]
        if not isinstance(e, list) or len(e) != 16:
            raise SceneFileError(path, "extrinsic must list 16 numbers (column-major 4x4)")
        W2C = np.array([_number(x, "extrinsic", path) for x in e]).reshape(4, 4).T
        _check_rigid(W2C, path)
        T = np.linalg.inv(W2C)
    else:
        T = _identity_pose(path, "Open3D camera parameters")
    return K, T, _units_per_metre(cam, path), width, height, None


def _camera_realsense(cam: dict, path: Path, width, height):
    """RealSense rs2_intrinsics as JSON (depth_scale in metres per unit, or depth units per metre)."""
    for key in ("fx", "fy", "ppx", "ppy", "width", "height"):
        if key not in cam:
            raise SceneFileError(path, f"missing key {key!r} (RealSense intrinsics format)")
    fx, fy, ppx, ppy = (_number(cam[k], k, path) for k in ("fx", "fy", "ppx", "ppy"))
    K = np.array([[fx, 0.0, ppx], [0.0, fy, ppy], [0.0, 0.0, 1.0]])
    T = _identity_pose(path, "RealSense intrinsics")
    m_per_unit = _number(cam.get("depth_scale", 0.001), "depth_scale", path)
    if m_per_unit <= 0:
        raise SceneFileError(path, f"depth_scale must be a positive number (metres per unit, or depth units "
                                   f"per metre), got {m_per_unit}")
    # RealSense writes metres per unit (0.001); a value >= 1 can only mean depth units per metre (1000)
    ds = m_per_unit if m_per_unit >= 1.0 else 1.0 / m_per_unit
    dist = None
    if "coeffs" in cam or "model" in cam:
        if "model" not in cam:
            raise SceneFileError(path, "coeffs without model (RealSense's rs2_distortion)")
        dist = parse_distortion(cam["model"], cam.get("coeffs"), path)
    return K, T, ds, width, height, dist


def _camera_format(cam: dict) -> str | None:
    """Which format a camera file is in (the first that fits, in this order), or None."""
    if "camera_matrix" in cam:
        return "opencv"
    if "K" in cam or not {"intrinsic_matrix", "intrinsic", "fx"} & set(cam):
        return "native"
    if "intrinsic_matrix" in cam:
        return "open3d_intrinsic"
    if "intrinsic" in cam:
        return "open3d_parameters"
    if "fx" in cam:
        return "realsense"
    return None


_CAMERA_READERS = {"opencv": ("opencv", _camera_opencv), "native": ("native", _camera_native),
                   "open3d_intrinsic": ("open3d", _camera_open3d_intrinsic),
                   "open3d_parameters": ("open3d", _camera_open3d_parameters),
                   "realsense": ("realsense", _camera_realsense)}


def read_camera(folder: str | os.PathLike) -> Camera:
    """The camera of a scene folder from the first file of :data:`CAMERA_FILES` present (see module doc)."""
    folder = Path(folder)
    path = next((folder / n for n in CAMERA_FILES if (folder / n).exists()), None)
    if path is None:
        raise SceneFileError(folder / "camera.json", "file is missing (also looked for intrinsic.json, "
                                                     "camera_intrinsic.json, intrinsics.json)")
    cam = load_json_file(path, SceneFileError)
    if not isinstance(cam, dict):
        raise SceneFileError(path, "must hold a JSON object")
    width = _int(cam["width"], "width", path) if "width" in cam else None
    height = _int(cam["height"], "height", path) if "height" in cam else None
    fmt = _camera_format(cam)
    if fmt is None:
        raise SceneFileError(path, "missing key 'K' (nor Open3D 'intrinsic_matrix' nor RealSense 'fx' nor "
                                   "OpenCV 'camera_matrix')")
    kind, reader = _CAMERA_READERS[fmt]
    K, T, ds, width, height, dist = reader(cam, path, width, height)
    _check_rigid(T, path)
    lo, hi = DEPTH_SCALE_RANGE
    if not lo <= ds <= hi:
        raise SceneFileError(path, f"depth_scale must be a positive number of depth units per metre in "
                                   f"[{lo:g}, {hi:g}], got {cam.get('depth_scale')!r}")
    return Camera(K=K, cam_to_world=T, width=width, height=height, depth_scale=ds, path=path, kind=kind, dist=dist)


def _open_image(path: Path) -> Image.Image:
    """Open (header only) and check the pixel count before anything is decoded."""
    if not path.is_file():
        check_regular_file(path, SceneFileError)  # a folder / FIFO / device there is named as such
        raise SceneFileError(path, "file is missing")
    try:
        im = Image.open(path)
    except Image.DecompressionBombError as exc:  # PIL's own guard (> 2x its limit) fires while opening
        raise SceneFileError(path, f"image is larger than the {MAX_IMAGE_PIXELS} pixel limit (checked from the "
                                   f"header; nothing was decoded: {exc})") from None
    except Exception as exc:  # PIL raises many types for broken files
        raise SceneFileError(path, f"not a readable image ({exc.__class__.__name__}: {exc})") from None
    w, h = im.size
    if w * h > MAX_IMAGE_PIXELS:
        im.close()
        raise SceneFileError(path, f"image is {w}x{h} = {w * h} pixels, more than the {MAX_IMAGE_PIXELS} pixel "
                                   "limit (checked from the header; nothing was decoded)")
    return im


def _decode(im: Image.Image, path: Path) -> np.ndarray:
    try:
        with im:
            im.load()
            return np.array(im)
    except Exception as exc:
        raise SceneFileError(path, f"not a readable image ({exc.__class__.__name__}: {exc})") from None


def _read_image(path: Path) -> np.ndarray:
    return _decode(_open_image(path), path)


def load_scene(folder: str | os.PathLike) -> RGBDScene:
    """Load and validate a scene folder; raises ``SceneFileError`` with the file and problem.

    Everything small (camera, image headers) is checked before any image is decoded."""
    folder = Path(folder)
    if len(os.fspath(folder)) > 4096:
        raise SceneFileError(os.fspath(folder)[:80] + "...", "path is too long")
    if not folder.is_dir():
        raise SceneFileError(folder, "scene folder does not exist" if not folder.exists() else "not a folder")
    cam = read_camera(folder)
    cam_path = cam.path

    color_path, depth_path = folder / "color.png", folder / "depth.png"
    mask_path, meta_path = folder / "mask.png", folder / "meta.json"
    cim, dim = _open_image(color_path), _open_image(depth_path)
    mim = _open_image(mask_path) if mask_path.exists() else None
    w, h = cim.size
    if dim.size != (w, h):
        raise SceneFileError(depth_path, f"size {dim.size} does not match color.png size {(w, h)}")
    if dim.mode in ("1", "L", "P", "LA", "RGB", "RGBA"):
        raise SceneFileError(depth_path, f"is 8-bit ({dim.mode}); depth must be a 16-bit single-channel PNG")
    if mim is not None and mim.size != (w, h):
        raise SceneFileError(mask_path, f"size {mim.size} does not match depth.png size {(w, h)}")
    if (cam.width is not None and cam.width != w) or (cam.height is not None and cam.height != h):
        raise SceneFileError(cam_path, f"width x height {cam.width}x{cam.height} does not match the images ({w}x{h})")
    check_intrinsics(cam.K, w, h, cam_path)
    if cam.dist is not None:
        check_distortion(cam.dist, cam.K, w, h, cam_path)
    meta: dict[str, Any] = {}
    if meta_path.exists():
        meta = load_json_file(meta_path, SceneFileError)
        if not isinstance(meta, dict):
            raise SceneFileError(meta_path, "must hold a JSON object")

    color = _decode(cim, color_path)
    if color.ndim == 3 and color.shape[2] == 4:
        color = color[..., :3]
    if color.ndim != 3 or color.shape[2] != 3 or color.dtype != np.uint8:
        raise SceneFileError(color_path, f"must be 8-bit RGB, got dtype {color.dtype} shape {color.shape}")
    depth_raw = _decode(dim, depth_path)
    if depth_raw.ndim != 2 or depth_raw.dtype not in (np.uint16, np.int32) or (
        depth_raw.dtype == np.int32 and (depth_raw.max(initial=0) > 65535 or depth_raw.min(initial=0) < 0)
    ):
        raise SceneFileError(depth_path, f"must be a 16-bit single-channel PNG, got dtype {depth_raw.dtype} shape {depth_raw.shape}")
    depth = depth_raw.astype(np.float32) / np.float32(cam.depth_scale)

    mask = None
    if mim is not None:
        mask = _decode(mim, mask_path)
        if mask.ndim == 3:
            mask = mask[..., 0]
        if mask.shape != depth.shape:
            raise SceneFileError(mask_path, f"size {mask.shape[::-1]} does not match depth.png size {depth.shape[::-1]}")
        if mask.dtype not in (np.uint8, np.bool_) and (mask.max(initial=0) > 255 or mask.min(initial=0) < 0):
            raise SceneFileError(mask_path, f"must be an 8-bit mask, got values up to {mask.max()}")
        mask = mask.astype(np.uint8)
    return RGBDScene(color=color, depth=depth, K=cam.K.copy(), cam_to_world=cam.cam_to_world, mask=mask, meta=meta,
                     dist=cam.dist)


def open3d_intrinsic(K: np.ndarray, width: int, height: int) -> dict[str, Any]:
    """Open3D's ``PinholeCameraIntrinsic`` JSON (what ``read_pinhole_camera_intrinsic`` reads): column-major."""
    return {"width": int(width), "height": int(height),
            "intrinsic_matrix": np.asarray(K, dtype=np.float64).T.reshape(-1).tolist()}


def save_scene(scene: RGBDScene, folder: str | os.PathLike, depth_scale: float = 1000.0) -> Path:
    """Write a scene folder atomically (built under a temp name, swapped in whole): color/depth/mask PNGs,
    ``camera.json`` (with the distortion, if any) and Open3D's ``intrinsic.json`` (only for an undistorted
    camera: Open3D's format cannot hold a distortion, and a reader would silently get a wrong cloud). The
    scene is validated first: nothing is written for a scene that :func:`load_scene` would refuse."""
    folder = Path(folder)
    h, w = scene.depth.shape[:2]
    K = np.asarray(scene.K, dtype=np.float64)
    T = np.asarray(scene.cam_to_world, dtype=np.float64)
    if not np.all(np.isfinite(scene.depth)):
        raise SceneFileError(folder, "depth contains NaN or inf")
    if scene.color.shape[:2] != (h, w):
        raise SceneFileError(folder, f"color size {scene.color.shape[1::-1]} does not match depth size {(w, h)}")
    if scene.mask is not None and scene.mask.shape[:2] != (h, w):
        raise SceneFileError(folder, f"mask size {scene.mask.shape[1::-1]} does not match depth size {(w, h)}")
    if not DEPTH_SCALE_RANGE[0] <= depth_scale <= DEPTH_SCALE_RANGE[1]:
        raise SceneFileError(folder, f"depth_scale {depth_scale} outside {DEPTH_SCALE_RANGE}")
    check_intrinsics(K, w, h, folder / "camera.json")
    if scene.dist is not None:
        check_distortion(scene.dist, K, w, h, folder / "camera.json")
    _check_rigid(T, folder / "camera.json")
    with atomic_folder(folder) as tmp:
        Image.fromarray(np.ascontiguousarray(scene.color[..., :3]).astype(np.uint8)).save(tmp / "color.png")
        d = np.clip(np.round(scene.depth * depth_scale), 0, 65535).astype(np.uint16)
        Image.fromarray(d).save(tmp / "depth.png")
        if scene.mask is not None:
            Image.fromarray(scene.mask.astype(np.uint8)).save(tmp / "mask.png")
        cam = {"K": K.tolist(), "cam_to_world": T.tolist(), "width": w, "height": h, "depth_scale": depth_scale}
        if scene.dist is not None:
            cam.update(scene.dist.to_json())
        atomic_write_json(tmp / "camera.json", cam)
        if scene.dist is None:
            atomic_write_json(tmp / "intrinsic.json", open3d_intrinsic(K, w, h))
        if scene.meta:
            (tmp / "meta.json").write_text(json.dumps(scene.meta, indent=1, default=json_default))
    return folder
