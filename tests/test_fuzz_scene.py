"""Scene folders under bad input: every malformed camera / image / meta file is one typed SceneFileError
naming the file and the problem, nothing on disk changes; Open3D and RealSense camera files load and match
the same scene saved natively; back-projection equals Open3D's create_from_rgbd_image."""

from __future__ import annotations

import json
import struct
import warnings
import zlib

import numpy as np
import pytest
from PIL import Image

from afford_studio.errors import MAX_IMAGE_PIXELS, AffordStudioError
from afford_studio.perception.rgbd import (
    RGBDScene,
    SceneFileError,
    SceneWarning,
    is_scene_folder,
    load_scene,
    save_scene,
)
from tests.fuzz_util import snapshot

H, W = 48, 64


def _scene(cam_to_world=None) -> RGBDScene:
    rng = np.random.default_rng(3)
    K = np.array([[58.0, 0, 31.5], [0, 59.0, 24.25], [0, 0, 1]])
    if cam_to_world is None:
        a = 0.3
        cam_to_world = np.eye(4)
        cam_to_world[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
        cam_to_world[:3, 3] = [0.1, -0.2, 0.9]
    depth = np.round(rng.uniform(0.4, 2.0, (H, W)) * 1000).astype(np.float32) / 1000  # exact in mm
    depth[:3] = 0.0
    color = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
    mask = np.zeros((H, W), np.uint8)
    mask[10:30, 15:40] = 255
    return RGBDScene(color=color, depth=depth, K=K, cam_to_world=cam_to_world, mask=mask, meta={"task": "OpenDoor"})


def _edit_json(name, **kv):
    def f(d):
        obj = json.loads((d / name).read_text())
        obj.update(kv)
        (d / name).write_text(json.dumps(obj))
    return f


def _write(name, text):
    def f(d):
        (d / name).write_bytes(text if isinstance(text, bytes) else text.encode())
    return f


def _png_header_only(w: int, h: int) -> bytes:
    """A tiny PNG claiming w x h pixels (IHDR only, no pixel data): decoding it would fail, so a pixel-limit
    error proves the size was checked from the header first."""
    def chunk(t, data):
        return struct.pack(">I", len(data)) + t + data + struct.pack(">I", zlib.crc32(t + data) & 0xFFFFFFFF)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)) + chunk(b"IEND", b"")


K_OK = [[58.0, 0, 31.5], [0, 59.0, 24.25], [0, 0, 1]]

# (case id, breakage, file named by the error, message fragment)
CASES = [
    ("width-list", _edit_json("camera.json", width=[64]), "camera.json", "width must be an integer"),
    ("width-fraction", _edit_json("camera.json", width=64.5), "camera.json", "width must be an integer"),
    ("width-string", _edit_json("camera.json", width="64"), "camera.json", "width must be an integer"),
    ("height-bool", _edit_json("camera.json", height=True), "camera.json", "height must be an integer"),
    ("height-negative", _edit_json("camera.json", height=-48), "camera.json", "height must be in"),
    ("width-mismatch", _edit_json("camera.json", width=65), "camera.json", "does not match the images"),
    ("depth-scale-null", _edit_json("camera.json", depth_scale=None), "camera.json", "depth_scale must be a number"),
    ("depth-scale-true", _edit_json("camera.json", depth_scale=True), "camera.json", "depth_scale must be a number"),
    ("depth-scale-tiny", _edit_json("camera.json", depth_scale=1e-300), "camera.json", "depth units per metre"),
    ("depth-scale-huge", _edit_json("camera.json", depth_scale=1e308), "camera.json", "depth units per metre"),
    ("depth-scale-negative", _edit_json("camera.json", depth_scale=-1), "camera.json", "depth_scale"),
    ("depth-scale-string", _edit_json("camera.json", depth_scale="1000"), "camera.json", "depth_scale must be a number"),
    ("K-400-digits", _edit_json("camera.json", K=[[10 ** 400, 0, 32], [0, 60, 24], [0, 0, 1]]), "camera.json", "too large"),
    ("K-rank-1", _edit_json("camera.json", K=[[1, 1, 1], [1, 1, 1], [0, 0, 1]]), "camera.json", "K[1][0] must be 0"),
    ("K-singular", _edit_json("camera.json", K=[[0, 0, 32], [0, 60, 24], [0, 0, 1]]), "camera.json", "focal lengths must be positive"),
    ("K-zero", _edit_json("camera.json", K=[[0, 0, 0], [0, 0, 0], [0, 0, 0]]), "camera.json", "last row"),
    ("K-last-row", _edit_json("camera.json", K=[[58, 0, 31.5], [0, 59, 24.25], [0, 0, 2]]), "camera.json", "last row must be [0, 0, 1]"),
    ("K-transposed", _edit_json("camera.json", K=np.array(K_OK).T.tolist()), "camera.json", "last row must be [0, 0, 1]"),
    ("K-fx-1e308", _edit_json("camera.json", K=[[1e308, 0, 31.5], [0, 59, 24.25], [0, 0, 1]]), "camera.json", "implausible"),
    ("K-fx-tiny", _edit_json("camera.json", K=[[0.5, 0, 31.5], [0, 0.5, 24.25], [0, 0, 1]]), "camera.json", "implausible"),
    ("K-fy-negative", _edit_json("camera.json", K=[[58, 0, 31.5], [0, -59, 24.25], [0, 0, 1]]), "camera.json", "focal lengths must be positive"),
    ("K-aspect", _edit_json("camera.json", K=[[58, 0, 31.5], [0, 5.9, 24.25], [0, 0, 1]]), "camera.json", "far from square"),
    ("K-principal-outside", _edit_json("camera.json", K=[[58, 0, 1000], [0, 59, 24.25], [0, 0, 1]]), "camera.json", "principal point"),
    ("K-principal-negative", _edit_json("camera.json", K=[[58, 0, 31.5], [0, 59, -3], [0, 0, 1]]), "camera.json", "principal point"),
    ("K-skew", _edit_json("camera.json", K=[[58, 5, 31.5], [0, 59, 24.25], [0, 0, 1]]), "camera.json", "skew"),
    ("K-string", _edit_json("camera.json", K="eye(3)"), "camera.json", "K must be 3x3"),
    ("K-2x2", _edit_json("camera.json", K=[[1, 0], [0, 1]]), "camera.json", "K must be 3x3"),
    ("K-ragged", _edit_json("camera.json", K=[[58, 0, 31.5], [0, 59], [0, 0, 1]]), "camera.json", "K must be 3x3"),
    ("K-string-element", _edit_json("camera.json", K=[["58", 0, 31.5], [0, 59, 24.25], [0, 0, 1]]), "camera.json", "K must be a number"),
    ("K-bool-element", _edit_json("camera.json", K=[[True, 0, 31.5], [0, 59, 24.25], [0, 0, 1]]), "camera.json", "K must be a number"),
    ("K-nan", _write("camera.json", '{"K": [[NaN, 0, 31.5], [0, 59, 24.25], [0, 0, 1]], "cam_to_world": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}'), "camera.json", "NaN"),
    ("K-inf", _write("camera.json", '{"K": [[1e400, 0, 31.5], [0, 59, 24.25], [0, 0, 1]], "cam_to_world": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}'), "camera.json", "NaN or inf"),
    ("pose-not-rigid", _edit_json("camera.json", cam_to_world=[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "camera.json", "not a rigid"),
    ("pose-mirror", _edit_json("camera.json", cam_to_world=[[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "camera.json", "not a rigid"),
    ("pose-last-row", _edit_json("camera.json", cam_to_world=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]), "camera.json", "last row must be [0, 0, 0, 1]"),
    ("pose-far", _edit_json("camera.json", cam_to_world=[[1, 0, 0, 1e300], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "camera.json", "from the origin"),
    ("pose-3x4", _edit_json("camera.json", cam_to_world=[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]), "camera.json", "cam_to_world must be 4x4"),
    ("camera-missing-K", _write("camera.json", '{"cam_to_world": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}'), "camera.json", "missing key 'K'"),
    ("camera-missing-pose", _write("camera.json", json.dumps({"K": K_OK})), "camera.json", "missing key 'cam_to_world'"),
    ("camera-not-json", _write("camera.json", "{not json"), "camera.json", "not valid JSON"),
    ("camera-empty", _write("camera.json", ""), "camera.json", "not valid JSON"),
    ("camera-list", _write("camera.json", "[1, 2, 3]"), "camera.json", "must hold a JSON object"),
    ("camera-not-utf8", _write("camera.json", b"\xff\xfe{\x00}"), "camera.json", "not UTF-8"),
    ("camera-deep", _write("camera.json", "[" * 100_000 + "]" * 100_000), "camera.json", "nested deeper"),
    ("camera-huge", _write("camera.json", '{"K": [' + " " * (17 * 1024 * 1024) + "]}"), "camera.json", "byte limit"),
    ("camera-folder", lambda d: ((d / "camera.json").unlink(), (d / "camera.json").mkdir()), "camera.json", "not a file"),
    ("meta-deep", _write("meta.json", '{"a": ' + "[" * 5000 + "]" * 5000 + "}"), "meta.json", "nested deeper"),
    ("meta-list", _write("meta.json", "[]"), "meta.json", "must hold a JSON object"),
    ("meta-not-json", _write("meta.json", "task: OpenDoor"), "meta.json", "not valid JSON"),
    ("color-garbage", _write("color.png", b"garbage"), "color.png", "not a readable image"),
    ("color-truncated", lambda d: (d / "color.png").write_bytes((d / "color.png").read_bytes()[:200]), "color.png", "not a readable image"),
    ("color-16bit", lambda d: Image.fromarray(np.zeros((H, W), np.uint16)).save(d / "color.png"), "color.png", "8-bit RGB"),
    ("color-bomb", _write("color.png", _png_header_only(13000, 13000)), "color.png", "pixel limit"),
    ("depth-bomb", _write("depth.png", _png_header_only(20000, 20000)), "depth.png", "pixel limit"),
    ("depth-missing", lambda d: (d / "depth.png").unlink(), "depth.png", "missing"),
    ("depth-8bit", lambda d: Image.fromarray(np.zeros((H, W), np.uint8)).save(d / "depth.png"), "depth.png", "16-bit"),
    ("depth-rgb", lambda d: Image.fromarray(np.zeros((H, W, 3), np.uint8)).save(d / "depth.png"), "depth.png", "16-bit"),
    ("depth-size", lambda d: Image.fromarray(np.zeros((40, W), np.uint16)).save(d / "depth.png"), "depth.png", "does not match"),
    ("mask-size", lambda d: Image.fromarray(np.zeros((H, 10), np.uint8)).save(d / "mask.png"), "mask.png", "does not match"),
    ("mask-garbage", _write("mask.png", b"\x89PNG\r\n\x1a\nxx"), "mask.png", "not a readable image"),
    ("open3d-8-values", _write("camera.json", json.dumps({"width": W, "height": H, "intrinsic_matrix": [58, 0, 0, 0, 59, 0, 31.5, 24.25]})), "camera.json", "9 numbers"),
    ("open3d-row-major", _write("camera.json", json.dumps({"width": W, "height": H, "intrinsic_matrix": [58, 0, 31.5, 0, 59, 24.25, 0, 0, 1]})), "camera.json", "last row must be [0, 0, 1]"),
    ("open3d-no-width", _write("camera.json", json.dumps({"height": H, "intrinsic_matrix": [58, 0, 0, 0, 59, 0, 31.5, 24.25, 1]})), "camera.json", "missing key 'width'"),
    ("realsense-no-ppy", lambda d: ((d / "camera.json").unlink(), (d / "intrinsics.json").write_text(json.dumps({"fx": 58, "fy": 59, "ppx": 31.5, "width": W, "height": H}))), "intrinsics.json", "missing key 'ppy'"),
    ("realsense-zero-scale", lambda d: ((d / "camera.json").unlink(), (d / "intrinsics.json").write_text(json.dumps({"fx": 58, "fy": 59, "ppx": 31.5, "ppy": 24.25, "width": W, "height": H, "depth_scale": 0}))), "intrinsics.json", "depth_scale"),
    ("no-camera-file", lambda d: (d / "camera.json").unlink(), "camera.json", "file is missing"),
]


@pytest.mark.parametrize("case, breakage, file, message", CASES, ids=[c[0] for c in CASES])
def test_bad_scene_file_is_one_typed_error_and_changes_nothing(tmp_path, case, breakage, file, message):
    d = save_scene(_scene(), tmp_path / "s")
    (d / "intrinsic.json").unlink()  # so camera.json is the file read (and broken)
    breakage(d)
    before = snapshot(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)
        with pytest.raises(SceneFileError) as err:
            load_scene(d)
    assert isinstance(err.value, AffordStudioError)
    assert err.value.path.endswith(file), (err.value.path, file)
    assert message in str(err.value), str(err.value)
    assert "\n" not in str(err.value) and len(str(err.value)) < 600
    assert snapshot(tmp_path) == before


def test_pixel_limit_is_documented_and_large_enough_for_real_cameras():
    assert 1920 * 1080 < 4096 * 3072 < MAX_IMAGE_PIXELS < 13000 * 13000


def test_long_and_odd_paths(tmp_path):
    with pytest.raises(SceneFileError, match="too long"):
        load_scene("x" * 10_000)
    with pytest.raises(SceneFileError, match="does not exist"):
        load_scene(tmp_path / "nope")
    (tmp_path / "f").write_text("x")
    with pytest.raises(SceneFileError, match="not a folder"):
        load_scene(tmp_path / "f")


@pytest.mark.parametrize("bad", [
    dict(K=np.array([[58.0, 0, 31.5], [0, 59, 24.25], [0, 0, 2]])),
    dict(K=np.array([[1e308, 0, 31.5], [0, 59, 24.25], [0, 0, 1]])),
    dict(cam_to_world=np.diag([2.0, 1, 1, 1])),
])
def test_save_refuses_a_bad_camera_and_writes_nothing(tmp_path, bad):
    good = save_scene(_scene(), tmp_path / "s")
    before = snapshot(tmp_path)
    sc = _scene()
    for k, v in bad.items():
        setattr(sc, k, v)
    with pytest.raises(SceneFileError):
        save_scene(sc, good)
    with pytest.raises(SceneFileError):
        save_scene(sc, tmp_path / "new")
    assert snapshot(tmp_path) == before


# ---------------------------------------------------------------------- Open3D / RealSense interop
def _raw_images(src, dst):
    dst.mkdir()
    for n in ("color.png", "depth.png"):
        (dst / n).write_bytes((src / n).read_bytes())


def test_open3d_and_realsense_folders_match_the_native_scene(tmp_path):
    o3d = pytest.importorskip("open3d")
    native = save_scene(_scene(cam_to_world=np.eye(4)), tmp_path / "native")
    ref = load_scene(native)
    K = ref.K

    # an Open3D folder: the intrinsic written by Open3D's own writer (column-major), no pose
    of = tmp_path / "o3d"
    _raw_images(native, of)
    intr = o3d.camera.PinholeCameraIntrinsic(W, H, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    assert o3d.io.write_pinhole_camera_intrinsic(str(of / "camera_intrinsic.json"), intr)
    # a RealSense dump: rs2_intrinsics fields, depth_scale in metres per unit
    rs = tmp_path / "rs"
    _raw_images(native, rs)
    (rs / "intrinsics.json").write_text(json.dumps({"width": W, "height": H, "fx": K[0, 0], "fy": K[1, 1], "ppx": K[0, 2],
                                                    "ppy": K[1, 2], "model": "brown_conrady", "coeffs": [0] * 5,
                                                    "depth_scale": 0.001}))
    for folder in (of, rs):
        with pytest.warns(SceneWarning, match="identity"):
            sc = load_scene(folder)
        np.testing.assert_array_equal(sc.K, ref.K)
        np.testing.assert_array_equal(sc.cam_to_world, np.eye(4))
        np.testing.assert_array_equal(sc.depth, ref.depth)
        np.testing.assert_array_equal(sc.color, ref.color)
        np.testing.assert_allclose(sc.point_cloud(), ref.point_cloud(), atol=1e-12)

    # Open3D's reader reads the intrinsic file save_scene writes
    back = o3d.io.read_pinhole_camera_intrinsic(str(native / "intrinsic.json"))
    assert (back.width, back.height) == (W, H)
    np.testing.assert_allclose(np.asarray(back.intrinsic_matrix), K)
    # ... and camera.json removed, the folder still loads from it (same K)
    (native / "camera.json").unlink()
    with pytest.warns(SceneWarning):
        np.testing.assert_array_equal(load_scene(native).K, K)


def test_open3d_camera_parameters_with_extrinsic_give_the_pose(tmp_path):
    o3d = pytest.importorskip("open3d")
    src = _scene()
    native = save_scene(src, tmp_path / "native")
    (native / "camera.json").unlink()
    (native / "intrinsic.json").unlink()
    params = o3d.camera.PinholeCameraParameters()
    params.intrinsic = o3d.camera.PinholeCameraIntrinsic(W, H, src.K[0, 0], src.K[1, 1], src.K[0, 2], src.K[1, 2])
    params.extrinsic = np.linalg.inv(src.cam_to_world)  # Open3D's extrinsic is world-to-camera
    assert o3d.io.write_pinhole_camera_parameters(str(native / "camera.json"), params)
    sc = load_scene(native)
    np.testing.assert_allclose(sc.cam_to_world, src.cam_to_world, atol=1e-9)
    np.testing.assert_allclose(sc.K, src.K)


def test_backprojection_equals_open3d_create_from_rgbd_image(tmp_path):
    o3d = pytest.importorskip("open3d")
    sc = load_scene(save_scene(_scene(), tmp_path / "s"))
    raw = np.asarray(Image.open(tmp_path / "s" / "depth.png"))
    rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
        o3d.geometry.Image(np.ascontiguousarray(sc.color)), o3d.geometry.Image(raw.astype(np.uint16)),
        depth_scale=1000.0, depth_trunc=1e6, convert_rgb_to_intensity=False)
    intr = o3d.camera.PinholeCameraIntrinsic(W, H, sc.K[0, 0], sc.K[1, 1], sc.K[0, 2], sc.K[1, 2])
    pcd = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, intr, extrinsic=np.linalg.inv(sc.cam_to_world))
    ours, cols, _ = sc.point_cloud(with_color=True)
    theirs = np.asarray(pcd.points)
    assert theirs.shape == ours.shape  # same valid pixels, same (row-major) order
    np.testing.assert_allclose(theirs, ours, atol=1e-5)
    np.testing.assert_allclose(np.asarray(pcd.colors), cols / 255.0, atol=1e-6)


def test_is_scene_folder(tmp_path):
    d = save_scene(_scene(), tmp_path / "s")
    assert is_scene_folder(d)
    (d / "notes.txt").write_text("mine")
    assert not is_scene_folder(d)
    assert not is_scene_folder(tmp_path / "missing")
