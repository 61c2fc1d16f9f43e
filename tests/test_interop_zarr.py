"""Datasets other tools open: the replay store is zarr format 2 in Diffusion Policy's / DP3's exact layout,
and DP3-style stores (no attributes of ours, no affordance arrays, xyz+rgb clouds) train our dp3 variant."""

from __future__ import annotations

import json

import numcodecs
import numpy as np
import pytest
import torch
import zarr

from afford_studio.data import replay
from afford_studio.data.dataset import WindowDataset
from afford_studio.errors import DatasetError
from afford_studio.data.replay import Episode, ReplayFormatError, ReplayWriter, episode_infos, load_arrays, store_settings

N = 16


def _episode(i: int, T: int, rng, hw=None) -> Episode:
    H, W = 6, 8
    return Episode(
        point_cloud=rng.random((T, N, 3)).astype(np.float32),
        state=rng.random((T, 16)).astype(np.float32),
        action=rng.random((T, 9)).astype(np.float32),
        contact=np.array([i, 0.5, 0.3], dtype=np.float32),
        trajectory=rng.random((8, 3)).astype(np.float32),
        scene={"color": np.zeros((H, W, 3), np.uint8), "depth": np.ones((H, W), np.float32), "mask": None,
               "K": np.eye(3), "cam_to_world": np.eye(4), "meta": {}},
        info={"task": "PullDrawer", "attempt": i},
        img=None if hw is None else rng.integers(0, 255, (T,) + hw + (3,), dtype=np.uint8),
        depth=None if hw is None else rng.random((T,) + hw).astype(np.float32),
    )


def _write(path, lengths, hw=None):
    rng = np.random.default_rng(0)
    w = ReplayWriter(path, n_points=N, image_hw=hw, settings={"fps": 25.0, "camera_resolution": [640, 480]})
    eps = [_episode(i, T, rng, hw) for i, T in enumerate(lengths)]
    for e in eps:
        w.append(e)
    return eps


def test_store_has_dp_dp3_format2_layout(tmp_path):
    path = tmp_path / "d.zarr"
    eps = _write(path, [5, 7, 4])
    # the files zarr 2.x and Diffusion Policy's ReplayBuffer look for
    assert (path / ".zgroup").is_file() and not (path / "zarr.json").exists()
    assert json.loads((path / ".zgroup").read_text())["zarr_format"] == 2
    for key, shape, dtype in (("data/point_cloud", [16, N, 3], "<f4"), ("data/state", [16, 16], "<f4"),
                              ("data/action", [16, 9], "<f4"), ("data/contact", [16, 3], "<f4"),
                              ("data/trajectory", [16, 8, 3], "<f4"), ("meta/episode_ends", [3], "<i8")):
        meta = json.loads((path / key / ".zarray").read_text())
        assert meta["zarr_format"] == 2 and meta["shape"] == shape and meta["dtype"] == dtype, key
        assert meta["compressor"]["id"] == "blosc" and meta["chunks"][1:] == shape[1:], key  # chunked in time only
    root = zarr.open_group(str(path), mode="r", zarr_format=2)  # zarr's format-2 reader
    assert root["meta/episode_ends"][:].tolist() == [5, 12, 16]
    assert sorted(root["data"].array_keys()) == ["action", "contact", "point_cloud", "state", "trajectory"]
    assert isinstance(root["data/point_cloud"].compressors[0], numcodecs.Blosc)
    np.testing.assert_array_equal(root["data/action"][5:12], eps[1].action)
    # Diffusion Policy's copy_from_store loads every member of meta/ as an array: no groups there
    assert list(root["meta"].group_keys()) == []
    for _, a in root["meta"].arrays():
        assert a.shape[0] == 3
    # DP's ReplayBuffer check: every data/ array has exactly episode_ends[-1] rows
    assert all(a.shape[0] == 16 for _, a in root["data"].arrays())
    s = store_settings(root)
    assert s["fps"] == 25.0 and s["n_points"] == N and s["camera_resolution"] == [640, 480]


def test_store_images_are_per_step_arrays(tmp_path):
    path = tmp_path / "d.zarr"
    eps = _write(path, [3, 2], hw=(6, 8))
    root = zarr.open_group(str(path), mode="r", zarr_format=2)
    assert root["data/img"].shape == (5, 6, 8, 3) and root["data/img"].dtype == np.uint8
    assert root["data/depth"].shape == (5, 6, 8) and root["data/depth"].dtype == np.float32
    np.testing.assert_array_equal(root["data/img"][3:], eps[1].img)
    assert root.attrs["image_resolution"] == [8, 6]
    w = ReplayWriter(path)
    with pytest.raises(ValueError, match="has per-step images"):
        w.append(_episode(2, 3, np.random.default_rng(1)))
    with pytest.raises(ReplayFormatError, match="stores images"):
        ReplayWriter(path, image_hw=(12, 16))


def test_crash_then_resume_in_format2(tmp_path):
    path = tmp_path / "d.zarr"
    _write(path, [4])
    root = zarr.open_group(str(path), mode="r+")
    root["data/state"].resize((10, 16))  # rows of an episode that never committed
    root["meta/episode_ends"].resize((2,))
    w = ReplayWriter(path)
    assert w.n_episodes == 1 and root["data/state"].shape[0] == 4 and root["meta/episode_ends"].shape == (1,)
    w.append(_episode(1, 3, np.random.default_rng(2)))
    assert [i["end"] for i in episode_infos(path)] == [4, 7]


def test_format3_store_still_reads_and_resumes(tmp_path, monkeypatch):
    path = tmp_path / "v3.zarr"
    monkeypatch.setattr(replay, "ZARR_FORMAT", 3)
    _write(path, [3, 2])
    assert (path / "zarr.json").is_file()
    monkeypatch.setattr(replay, "ZARR_FORMAT", 2)
    ReplayWriter(path).append(_episode(2, 4, np.random.default_rng(3)))
    assert [i["steps"] for i in episode_infos(path)] == [3, 2, 4]
    assert WindowDataset(path, 4, 2, 2).n_episodes == 3


def test_refuses_foreign_folder(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "notes.txt").write_text("mine")
    with pytest.raises(ReplayFormatError, match="non-empty folder"):
        ReplayWriter(tmp_path / "x", n_points=N)
    assert (tmp_path / "x" / "notes.txt").read_text() == "mine"


def _dp3_store(path, lengths, channels=6):
    """A store as DP3's generators write it: zarr 2, Blosc, xyz+rgb clouds, no contact/trajectory, no attrs."""
    rng = np.random.default_rng(0)
    T = sum(lengths)
    root = zarr.open_group(str(path), mode="w", zarr_format=2)
    c = numcodecs.Blosc(cname="zstd", clevel=3, shuffle=1)
    pc = rng.random((T, 32, channels)).astype(np.float32)
    for k, v in (("point_cloud", pc), ("state", rng.random((T, 16)).astype(np.float32)),
                 ("action", rng.uniform(-1, 1, (T, 9)).astype(np.float32))):
        root.create_array(f"data/{k}", shape=v.shape, chunks=(100,) + v.shape[1:], dtype=v.dtype, compressors=c)[...] = v
    ends = np.cumsum(lengths).astype(np.int64)
    root.create_array("meta/episode_ends", shape=ends.shape, dtype=ends.dtype, compressors=None)[...] = ends
    return pc


def test_dp3_style_store_reads_as_all_committed(tmp_path):
    path = tmp_path / "dp3.zarr"
    pc = _dp3_store(path, [10, 12, 9])
    infos = episode_infos(path)
    assert [(i["start"], i["end"]) for i in infos] == [(0, 10), (10, 22), (22, 31)]
    arrays, ends = load_arrays(path)
    assert sorted(arrays) == ["action", "point_cloud", "state"] and ends.tolist() == [10, 22, 31]
    ds = WindowDataset(path, horizon=8, n_obs=2, n_action=4, affordance=False)
    assert ds.n_episodes == 3 and ds.arrays["point_cloud"].shape == (31, 32, 3)  # xyz of DP3's xyzrgb
    np.testing.assert_array_equal(ds.arrays["point_cloud"].numpy(), pc[..., :3])
    assert ds[0]["affordance"] == {}
    with pytest.raises(DatasetError, match="data/contact"):
        WindowDataset(path, horizon=8, n_obs=2, n_action=4)


def test_dp3_style_store_trains_dp3_variant(tmp_path):
    from afford_studio.policy.config import DP3_RECIPE, tiny_config
    from afford_studio.policy.train import train_policy

    path = tmp_path / "dp3.zarr"
    _dp3_store(path, [20, 18])
    cfg = tiny_config("dp3", n_points=32, max_steps=3, checkpoint_every=3, batch_size=8, **DP3_RECIPE)
    torch.manual_seed(0)
    res = train_policy(cfg, path, tmp_path / "run", device="cpu", progress=False)
    assert res.step == 3 and len(res.losses) == 3 and all(np.isfinite(res.losses))
    assert res.policy_path is not None and res.policy_path.exists()
    from afford_studio.policy.checkpoint import load_policy

    pol = load_policy(res.policy_path, device="cpu")
    assert pol.cfg.train_timesteps == 100 and pol.cfg.prediction_type == "sample"
    assert pol.normalizer.is_fitted("point_cloud")
    lo = pol.normalizer.point_cloud.data_min
    assert torch.all(lo >= 0) and torch.all(pol.normalizer.point_cloud.data_max <= 1)  # fitted on xyz in [0, 1]


def test_dp3_recipe_preset_and_checkpoint_compatibility():
    from afford_studio.policy.config import DP3_RECIPE, preset
    from afford_studio.policy.policy import AffordancePolicy

    for name in ("cpu", "paper"):
        cfg = preset(name, "dp3", recipe="dp3")
        assert (cfg.train_timesteps, cfg.prediction_type, cfg.normalize_point_cloud) == (100, "sample", True)
        base = preset(name, "dp3")
        assert not base.normalize_point_cloud and base.train_timesteps == 500
        # the recipe changes only its three fields; sizes and optimizer stay the preset's
        assert {k for k, v in cfg.to_dict().items() if base.to_dict()[k] != v} <= set(DP3_RECIPE)
    assert preset("cpu", "dp3", recipe="dp3", train_timesteps=50).train_timesteps == 50  # overrides win
    with pytest.raises(ValueError, match="unknown recipe"):
        preset("cpu", "dp3", recipe="dp4")
    # default-recipe policies keep their state_dict keys (older checkpoints load), the recipe adds one key
    from afford_studio.policy.config import tiny_config

    plain = set(AffordancePolicy(tiny_config("dp3")).state_dict())
    dp3 = set(AffordancePolicy(tiny_config("dp3", **DP3_RECIPE)).state_dict())
    assert not any(k.startswith("normalizer.point_cloud") for k in plain)
    assert dp3 - plain == {f"normalizer.point_cloud.{b}" for b in ("scale", "offset", "data_min", "data_max", "fitted")}


def test_dp3_recipe_normalizes_the_cloud_into_the_encoder():
    """With the recipe the encoder sees the cloud mapped to [-1, 1] per axis: a cloud shifted and scaled in
    the world gives the same condition once each normalizer is fitted on its own data."""
    from afford_studio.policy.config import DP3_RECIPE, tiny_config
    from afford_studio.policy.policy import AffordancePolicy

    cfg = tiny_config("dp3", n_points=32, **DP3_RECIPE)
    g = torch.Generator().manual_seed(0)
    pc = torch.rand(20, 32, 3, generator=g)
    arrays = {"point_cloud": pc, "state": torch.rand(20, 16, generator=g), "action": torch.rand(20, 9, generator=g)}
    a = AffordancePolicy(cfg)
    a.fit_normalizer(arrays)
    b = AffordancePolicy(cfg)
    b.load_state_dict(a.state_dict())
    b.fit_normalizer({**arrays, "point_cloud": pc * 3.0 + torch.tensor([1.0, -2.0, 0.5])})
    obs_a = {"point_cloud": pc[None, :2], "state": arrays["state"][None, :2]}
    obs_b = {"point_cloud": (pc * 3.0 + torch.tensor([1.0, -2.0, 0.5]))[None, :2], "state": arrays["state"][None, :2]}
    a.eval(), b.eval()
    with torch.no_grad():
        torch.testing.assert_close(a.encode(obs_a, None), b.encode(obs_b, None), atol=1e-5, rtol=1e-5)
        plain = AffordancePolicy(tiny_config("dp3", n_points=32))
        plain.load_state_dict({k: v for k, v in a.state_dict().items() if "point_cloud" not in k})
        plain.fit_normalizer(arrays)
        plain.eval()
        assert not torch.allclose(plain.encode(obs_a, None), plain.encode(obs_b, None), atol=1e-3)


def test_recorder_keeps_small_per_step_frames():
    """--store-images: each control step renders one frame, kept at (h, w) by nearest-pixel sampling."""
    from types import SimpleNamespace

    from afford_studio.data.recorder import EpisodeRecorder, downsample, image_size

    assert image_size(84, (480, 640)) == (84, 112)
    img = np.arange(48 * 64).reshape(48, 64)
    small = downsample(img, (12, 16))  # every 4th pixel, centred
    assert small.shape == (12, 16) and small[0, 0] == img[2, 2] and small[-1, -1] == img[46, 62]

    class Env:
        calls = 0

        def capture(self, with_meta=True):
            Env.calls += 1
            color = np.full((48, 64, 3), Env.calls, np.uint8)
            return SimpleNamespace(color=color, depth=np.full((48, 64), 0.5 * Env.calls, np.float32))

    rec = EpisodeRecorder(Env(), (12, 16))
    for t in range(3):
        rec.on_step(t, SimpleNamespace(point_cloud=np.zeros((N, 3)), state=np.zeros(16)), np.zeros(9))
    assert np.stack(rec.img).shape == (3, 12, 16, 3) and [int(i[0, 0, 0]) for i in rec.img] == [1, 2, 3]
    assert [float(d[0, 0]) for d in rec.depth] == [0.5, 1.0, 1.5]
    with pytest.raises(ValueError, match="need the env"):
        EpisodeRecorder(None, (12, 16))
