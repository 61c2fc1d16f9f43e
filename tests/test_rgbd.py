"""RGB-D scene folders: round trip, back-projection, and clear errors on bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from afford_studio.perception.rgbd import RGBDScene, SceneFileError, load_scene, save_scene


def _scene(h=48, w=64):
    K = np.array([[60.0, 0, w / 2], [0, 60.0, h / 2], [0, 0, 1]])
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    depth = np.full((h, w), 1.25, np.float32)
    depth[:5] = 0.0
    color = np.random.default_rng(0).integers(0, 255, (h, w, 3), dtype=np.uint8)
    mask = np.zeros((h, w), np.uint8)
    mask[10:20, 10:30] = 255
    return RGBDScene(color=color, depth=depth, K=K, cam_to_world=T, mask=mask, meta={"task": "OpenDoor"})


def test_round_trip(tmp_path):
    s = _scene()
    save_scene(s, tmp_path / "s")
    r = load_scene(tmp_path / "s")
    assert np.array_equal(r.color, s.color)
    assert np.allclose(r.depth, s.depth, atol=5e-4)
    assert np.array_equal(r.mask, s.mask) and r.meta == {"task": "OpenDoor"}
    assert np.allclose(r.K, s.K) and np.allclose(r.cam_to_world, s.cam_to_world)


def test_backprojection_is_inverse_of_projection():
    s = _scene()
    pts, pix = s.points_camera()
    assert len(pts) == (48 - 5) * 64
    world = s.point_cloud()
    uv = s.world_to_pixel(world)
    assert np.allclose(uv[:, 0], pix[:, 1], atol=1e-6) and np.allclose(uv[:, 1], pix[:, 0], atol=1e-6)
    assert s.pixel_to_world(0, 0) is None
    assert np.allclose(s.pixel_to_world(24, 32), [0.1, 0.2, 0.3 + 1.25])


def test_overwrite_is_atomic_and_keeps_old_on_failure(tmp_path, monkeypatch):
    s = _scene()
    save_scene(s, tmp_path / "s")
    bad = _scene()
    bad.depth[0, 0] = np.nan
    with pytest.raises(SceneFileError, match="NaN"):
        save_scene(bad, tmp_path / "s")
    assert load_scene(tmp_path / "s").meta == {"task": "OpenDoor"}
    assert [p.name for p in tmp_path.iterdir()] == ["s"]


@pytest.mark.parametrize(
    "breakage, file, message",
    [
        (lambda d: (d / "depth.png").unlink(), "depth.png", "missing"),
        (lambda d: (d / "camera.json").write_text("{not json"), "camera.json", "not valid JSON"),
        (lambda d: _edit_cam(d, K=[[1, 0], [0, 1]]), "camera.json", "K must be 3x3"),
        (lambda d: _edit_cam(d, K=[[float("nan"), 0, 1], [0, 1, 1], [0, 0, 1]]), "camera.json", "NaN"),
        (lambda d: _edit_cam(d, cam_to_world=[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "camera.json", "not a rigid"),
        (lambda d: Image.fromarray(np.zeros((48, 64), np.uint8)).save(d / "depth.png"), "depth.png", "16-bit"),
        (lambda d: Image.fromarray(np.zeros((40, 64), np.uint16)).save(d / "depth.png"), "depth.png", "does not match"),
        (lambda d: (d / "color.png").write_bytes(b"garbage"), "color.png", "not a readable image"),
        (lambda d: _edit_cam(d, depth_scale=-1), "camera.json", "depth_scale"),
    ],
)
def test_bad_input_names_file_and_problem(tmp_path, breakage, file, message):
    d = save_scene(_scene(), tmp_path / "s")
    breakage(d)
    with pytest.raises(SceneFileError) as err:
        load_scene(d)
    assert err.value.path.endswith(file) and message in str(err.value)


def test_missing_folder(tmp_path):
    with pytest.raises(SceneFileError, match="does not exist"):
        load_scene(tmp_path / "nope")


def _edit_cam(d, **kv):
    cam = json.loads((d / "camera.json").read_text())
    cam.update(kv)
    (d / "camera.json").write_text(json.dumps(cam))
