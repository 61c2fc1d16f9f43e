"""Lens distortion in camera files: Brown-Conrady, RealSense's Inverse Brown-Conrady and Kannala-Brandt4
back-project through OpenCV's undistortion and round-trip against OpenCV's own projection, against
librealsense's documented formulas (implemented here independently) and, where it is installed, against
pyrealsense2 itself; refused models give one line; depth_scale is honoured in every camera format."""

from __future__ import annotations

import json
import math
import warnings

import cv2
import numpy as np
import pytest
from PIL import Image

from afford_studio.perception.rgbd import (
    Distortion,
    RGBDScene,
    SceneFileError,
    SceneWarning,
    load_scene,
    read_camera,
    save_scene,
)

W, H = 64, 48
FX, FY, CX, CY = 50.0, 51.0, 31.5, 23.0
K = np.array([[FX, 0, CX], [0, FY, CY], [0, 0, 1.0]])
BC = [0.12, -0.06, 0.0015, -0.002, 0.015]  # k1 k2 p1 p2 k3: a plausible wide-ish colour lens
KB4 = [0.05, -0.01, 0.004, -0.001]  # k1..k4 (OpenCV fisheye)


# ----------------------------------------------------------------------------- librealsense's formulas
# (rsutil.h's rs2_project_point_to_pixel / rs2_deproject_pixel_to_point, written out from its documentation)
def rs2_project(model: str, c, p: np.ndarray) -> np.ndarray:
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    r2 = x * x + y * y
    if model == "brown_conrady":
        f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2
        xd = x * f + 2 * c[2] * x * y + c[3] * (r2 + 2 * x * x)
        yd = y * f + 2 * c[3] * x * y + c[2] * (r2 + 2 * y * y)
    elif model == "inverse_brown_conrady":  # tangential terms on the radially scaled point
        f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2
        xs, ys = x * f, y * f
        xd = xs + 2 * c[2] * xs * ys + c[3] * (r2 + 2 * xs * xs)
        yd = ys + 2 * c[3] * xs * ys + c[2] * (r2 + 2 * ys * ys)
    else:  # kannala_brandt4
        r = np.sqrt(r2)
        theta = np.arctan(r)
        t2 = theta * theta
        rd = theta * (1 + t2 * (c[0] + t2 * (c[1] + t2 * (c[2] + t2 * c[3]))))
        s = np.where(r > 1e-12, rd / np.maximum(r, 1e-12), 1.0)
        xd, yd = x * s, y * s
    return np.stack([xd * FX + CX, yd * FY + CY], axis=1)


def rs2_deproject_brown_conrady(c, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """librealsense's iterative Brown-Conrady deprojection, run to convergence."""
    xo, yo = (uv[:, 0] - CX) / FX, (uv[:, 1] - CY) / FY
    x, y = xo.copy(), yo.copy()
    for _ in range(50):
        r2 = x * x + y * y
        icd = 1 / (1 + ((c[4] * r2 + c[1]) * r2 + c[0]) * r2)
        dx = 2 * c[2] * x * y + c[3] * (r2 + 2 * x * x)
        dy = 2 * c[3] * x * y + c[2] * (r2 + 2 * y * y)
        x, y = (xo - dx) * icd, (yo - dy) * icd
    return np.stack([x * z, y * z, z], axis=1)


def _points(n=400, seed=0):
    """Points in front of the camera whose rays fill the image (to its corners)."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform([-CX / FX, -CY / FY], [(W - 1 - CX) / FX, (H - 1 - CY) / FY], (n, 2)) * 0.9
    z = rng.uniform(0.4, 2.0, n)
    return np.concatenate([xy * z[:, None], z[:, None]], axis=1)


def _cv_project(model: str, c, p: np.ndarray) -> np.ndarray:
    zero = np.zeros(3)
    if model == "kannala_brandt4":
        uv, _ = cv2.fisheye.projectPoints(p.reshape(-1, 1, 3), zero, zero, K, np.array(c, dtype=np.float64))
    else:
        uv, _ = cv2.projectPoints(p.reshape(-1, 1, 3), zero, zero, K, np.array(c, dtype=np.float64))
    return uv.reshape(-1, 2)


def _scene(dist: Distortion | None, depth=None) -> RGBDScene:
    depth = np.ones((H, W), np.float32) if depth is None else depth
    return RGBDScene(color=np.zeros((H, W, 3), np.uint8), depth=depth, K=K.copy(), cam_to_world=np.eye(4), dist=dist)


# ----------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("model, coeffs, oracle", [
    ("brown_conrady", BC, "opencv"),
    ("brown_conrady", BC, "rs2"),
    ("kannala_brandt4", KB4, "opencv"),
    ("kannala_brandt4", KB4, "rs2"),
    ("inverse_brown_conrady", BC, "rs2"),
])
def test_backprojection_inverts_the_reference_projection(model, coeffs, oracle):
    """Project known points with OpenCV's (or librealsense's) own formulas; back-projecting those pixels
    at the points' depths gives the points back."""
    p = _points()
    uv = _cv_project(model, coeffs, p) if oracle == "opencv" else rs2_project(model, coeffs, p)
    sc = _scene(Distortion(model, tuple(coeffs)))
    back = sc.camera_points(uv[:, 1], uv[:, 0], p[:, 2])
    np.testing.assert_allclose(back, p, atol=1e-9, rtol=0)
    np.testing.assert_allclose(sc.world_to_pixel(p), uv, atol=1e-7, rtol=0)  # and projection is theirs
    # the distortion matters: a pinhole back-projection of the same pixels is centimetres off
    pin = _scene(None).camera_points(uv[:, 1], uv[:, 0], p[:, 2])
    assert np.abs(pin - p).max() > 0.01


def test_opencv_and_rs2_brown_conrady_agree():
    """RealSense's Brown-Conrady is OpenCV's radial-tangential model: the same pixels and rays."""
    p = _points()
    np.testing.assert_allclose(rs2_project("brown_conrady", BC, p), _cv_project("brown_conrady", BC, p), atol=1e-9)
    uv = rs2_project("brown_conrady", BC, p)
    np.testing.assert_allclose(rs2_deproject_brown_conrady(BC, uv, p[:, 2]), p, atol=1e-9)


def _write_realsense(folder, model, coeffs, depth_mm: np.ndarray, depth_scale=0.001):
    folder.mkdir(exist_ok=True)
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(folder / "color.png")
    Image.fromarray(depth_mm.astype(np.uint16)).save(folder / "depth.png")
    cam = {"width": W, "height": H, "fx": FX, "fy": FY, "ppx": CX, "ppy": CY, "model": model, "coeffs": coeffs,
           "depth_scale": depth_scale}
    (folder / "intrinsics.json").write_text(json.dumps(cam))


def test_realsense_folder_cloud_projects_onto_its_pixels(tmp_path):
    """A RealSense folder (Brown-Conrady): every valid pixel's point projects, through OpenCV's
    projectPoints, back onto that pixel, and lies on the plane the depth was made from."""
    v, u = np.mgrid[0:H, 0:W]
    uv = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    rays = rs2_deproject_brown_conrady(BC, uv, np.ones(len(uv)))  # z = 1
    n, d = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0]), 0.9  # plane n.x = d
    z = d / (rays @ n)
    depth_mm = np.round(z * 1000).reshape(H, W)
    _write_realsense(tmp_path / "s", "Brown Conrady", BC, depth_mm)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)
        sc = load_scene(tmp_path / "s")
    assert sc.dist == Distortion("brown_conrady", tuple(BC))
    pts, pix = sc.points_camera()
    assert len(pts) == H * W
    np.testing.assert_allclose(_cv_project("brown_conrady", BC, pts), pix[:, ::-1].astype(float), atol=1e-6)
    np.testing.assert_allclose(pts, rays * (depth_mm.ravel() / 1000.0)[:, None], atol=1e-9)
    assert np.abs(pts @ n - d).max() < 1e-3  # on the plane up to the millimetre depth quantisation


def test_pyrealsense2_deprojection_matches():
    """librealsense's own rs2_deproject_pixel_to_point (pyrealsense2 2.59) gives our points to float32 precision."""
    rs = pytest.importorskip("pyrealsense2")
    intr = rs.intrinsics()
    intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = W, H, FX, FY, CX, CY
    models = {"brown_conrady": (rs.distortion.brown_conrady, BC),
              "inverse_brown_conrady": (rs.distortion.inverse_brown_conrady, BC),
              "kannala_brandt4": (rs.distortion.kannala_brandt4, KB4 + [0.0])}
    rng = np.random.default_rng(1)
    uv = rng.uniform([0, 0], [W - 1, H - 1], (100, 2))
    z = rng.uniform(0.3, 2.0, 100)
    for name, (model, coeffs) in models.items():
        intr.model, intr.coeffs = model, coeffs
        theirs = np.array([rs.rs2_deproject_pixel_to_point(intr, [float(a), float(b)], float(c))
                           for (a, b), c in zip(uv, z)])
        ours = _scene(Distortion(name, tuple(coeffs[:4] if name == "kannala_brandt4" else coeffs))).camera_points(
            uv[:, 1], uv[:, 0], z)
        np.testing.assert_allclose(ours, theirs, atol=2e-6, err_msg=name)
        back = np.array([rs.rs2_project_point_to_pixel(intr, list(map(float, q))) for q in ours])
        np.testing.assert_allclose(back, uv, atol=2e-3, err_msg=name)


def test_save_and_load_keep_the_distortion(tmp_path):
    sc = _scene(Distortion("kannala_brandt4", tuple(KB4)), depth=np.full((H, W), 1.5, np.float32))
    save_scene(sc, tmp_path / "s")
    assert not (tmp_path / "s" / "intrinsic.json").exists()  # Open3D's format cannot say it
    cam = json.loads((tmp_path / "s" / "camera.json").read_text())
    assert cam["distortion_model"] == "kannala_brandt4" and cam["dist_coeffs"] == KB4
    r = load_scene(tmp_path / "s")
    assert r.dist == sc.dist
    np.testing.assert_allclose(r.point_cloud(), sc.point_cloud(), atol=1e-6)


def test_opencv_filestorage_calibration(tmp_path):
    """A calibration written by cv2.FileStorage (camera_matrix, distortion_coefficients) loads as written."""
    for model, coeffs in (("brown_conrady", BC), ("fisheye", KB4)):
        folder = tmp_path / model
        folder.mkdir()
        Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(folder / "color.png")
        Image.fromarray(np.full((H, W), 500, np.uint16)).save(folder / "depth.png")
        fs = cv2.FileStorage(str(folder / "camera.json"), cv2.FILE_STORAGE_WRITE)
        fs.write("image_width", W)
        fs.write("image_height", H)
        fs.write("camera_matrix", K)
        fs.write("distortion_coefficients", np.array([coeffs], dtype=np.float64))
        if model == "fisheye":
            fs.write("distortion_model", "fisheye")
        fs.write("depth_scale", 250.0)
        fs.release()
        with pytest.warns(SceneWarning, match="no pose"):
            sc = load_scene(folder)
        kind = "kannala_brandt4" if model == "fisheye" else model
        assert sc.dist == Distortion(kind, tuple(coeffs)) and np.array_equal(sc.K, K)
        assert np.allclose(sc.depth, 2.0)  # 500 units at 250 units per metre
        p = sc.points_camera()[0]
        np.testing.assert_allclose(_cv_project(kind, coeffs, p), sc.points_camera()[1][:, ::-1], atol=1e-6)


# ----------------------------------------------------------------------------- refusals
def _rs_error(tmp_path, model, coeffs) -> str:
    _write_realsense(tmp_path / "s", model, coeffs, np.full((H, W), 1000))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)
        with pytest.raises(SceneFileError) as e:
            load_scene(tmp_path / "s")
    msg = str(e.value)
    assert "\n" not in msg and str(tmp_path / "s" / "intrinsics.json") in msg
    return msg


@pytest.mark.parametrize("model, coeffs, message", [
    ("Modified Brown Conrady", BC, "Modified Brown-Conrady is a forward distortion that librealsense itself cannot"),
    ("distortion.ftheta", [0.9, 0, 0, 0, 0], "F-theta fisheye model is not handled"),
    (3, [0.9, 0, 0, 0, 0], "F-theta"),
    ("wavy", BC, "distortion model 'wavy' is not handled (known: brown_conrady,"),
    (9, BC, "model 9 is not an rs2_distortion value"),
    ("Brown Conrady", [0.1, 0.2, 0.3], "must hold 4, 5, 8, 12 or 14 numbers"),
    ("Inverse Brown Conrady", [0.1, 0.2, 0.0, 0.0], "must hold 5 numbers"),
    ("Kannala Brandt4", [0.1, 0.0, 0.0, 0.0, 0.3], "must hold 4 numbers k1..k4"),
    ("None", [0.1, 0, 0, 0, 0], "says no distortion but coeffs are non-zero"),
    ("Brown Conrady", [0.1, "0", 0, 0, 0], "coeffs must be a number, got str"),
    ("Brown Conrady", [float("nan"), 0, 0, 0, 0], "NaN"),
    ("Brown Conrady", [-3.0, 0, 0, 0, 0], "do not invert over the 64x48 image"),
])
def test_refused_distortions(tmp_path, model, coeffs, message):
    assert message in _rs_error(tmp_path, model, coeffs)


def test_zero_coefficients_are_no_distortion(tmp_path):
    for model in ("Modified Brown Conrady", "Inverse Brown Conrady", "None", 4):
        _write_realsense(tmp_path / "s", model, [0.0] * 5, np.full((H, W), 1000))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SceneWarning)
            assert load_scene(tmp_path / "s").dist is None


# ----------------------------------------------------------------------------- depth_scale in every format
def _o3d_matrix():
    return K.T.reshape(-1).tolist()


@pytest.mark.parametrize("name, cam, units_per_m", [
    ("camera.json", {"K": K.tolist(), "cam_to_world": np.eye(4).tolist(), "depth_scale": 4000.0}, 4000.0),
    ("camera.json", {"K": K.tolist(), "cam_to_world": np.eye(4).tolist()}, 1000.0),
    ("intrinsic.json", {"width": W, "height": H, "intrinsic_matrix": None, "depth_scale": 5000.0}, 5000.0),
    ("camera.json", {"intrinsic": {"width": W, "height": H, "intrinsic_matrix": None},
                     "extrinsic": np.eye(4).reshape(-1).tolist(), "depth_scale": 4000.0}, 4000.0),
    ("camera.json", {"intrinsic": {"width": W, "height": H, "intrinsic_matrix": None},
                     "extrinsic": np.eye(4).reshape(-1).tolist()}, 1000.0),
    ("intrinsics.json", {"width": W, "height": H, "fx": FX, "fy": FY, "ppx": CX, "ppy": CY,
                         "depth_scale": 0.0001}, 10000.0),
    ("camera.json", {"image_width": W, "image_height": H,
                     "camera_matrix": {"rows": 3, "cols": 3, "data": K.reshape(-1).tolist()},
                     "depth_scale": 2000.0}, 2000.0),
])
def test_depth_scale_in_every_format(tmp_path, name, cam, units_per_m):
    cam = json.loads(json.dumps(cam).replace("null", json.dumps(_o3d_matrix())))
    folder = tmp_path / "s"
    folder.mkdir()
    Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(folder / "color.png")
    Image.fromarray(np.full((H, W), 3000, np.uint16)).save(folder / "depth.png")
    (folder / name).write_text(json.dumps(cam))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)
        assert read_camera(folder).depth_scale == units_per_m
        sc = load_scene(folder)
    assert math.isclose(float(sc.depth[0, 0]), 3000 / units_per_m, rel_tol=1e-6)
    np.testing.assert_allclose(sc.K, K)
