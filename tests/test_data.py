"""Replay store round trip, crash safety, window sampler padding, and a resumed collection."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import zarr

from afford_studio.data.dataset import WindowDataset, select_episodes, split_episodes, window_indices
from afford_studio.data.replay import Episode, ReplayWriter, episode_infos, load_episode_scene

N = 32


def _episode(i: int, T: int, rng) -> Episode:
    H, W = 12, 16
    return Episode(
        point_cloud=rng.random((T, N, 3)).astype(np.float32),
        state=np.tile(np.arange(T, dtype=np.float32)[:, None], (1, 16)) + 100 * i,
        action=np.tile(np.arange(T, dtype=np.float32)[:, None], (1, 9)) + 100 * i,
        contact=np.array([i, i + 0.5, 0.3], dtype=np.float32),
        trajectory=rng.random((8, 3)).astype(np.float32),
        scene={"color": rng.integers(0, 255, (H, W, 3), dtype=np.uint8), "depth": rng.random((H, W)).astype(np.float32),
               "mask": (rng.random((H, W)) > 0.5).astype(np.uint8) * 255, "K": np.eye(3) * 10,
               "cam_to_world": np.eye(4), "meta": {"robot_qpos": [0.0] * 9}},
        info={"task": "PullDrawer", "category": "drawer_cabinet", "seed": i, "split": "seen_instance", "part": "drawer_0_0",
              "level": "easy", "object_id": f"drawer_cabinet-{i}", "noise_seed": i, "attempt": i},
    )


def test_round_trip_exact_keys(tmp_path):
    path = tmp_path / "d.zarr"
    rng = np.random.default_rng(0)
    eps = [_episode(i, T, rng) for i, T in enumerate([5, 9, 3])]
    w = ReplayWriter(path, n_points=N)
    for e in eps:
        w.append(e)
    root = zarr.open_group(str(path), mode="r")
    assert root["data/point_cloud"].shape == (17, N, 3) and root["data/point_cloud"].dtype == np.float32
    assert root["data/state"].shape == (17, 16) and root["data/action"].shape == (17, 9)
    assert root["data/contact"].shape == (17, 3) and root["data/trajectory"].shape == (17, 8, 3)
    for k in ("state", "action", "contact", "trajectory"):
        assert root[f"data/{k}"].dtype == np.float32
    assert root["meta/episode_ends"].dtype == np.int64
    assert root["meta/episode_ends"][:].tolist() == [5, 14, 17]
    assert root["meta/contact"].shape == (3, 3) and root["meta/trajectory"].shape == (3, 8, 3)
    assert np.allclose(root["data/point_cloud"][5:14], eps[1].point_cloud)
    assert np.allclose(root["data/contact"][5:14], eps[1].contact)  # repeated on every step
    assert np.allclose(root["data/trajectory"][14:17], eps[2].trajectory)
    g = root["scenes/ep_00001"]
    assert g["color"].dtype == np.uint8 and g["depth"].dtype == np.float32 and g["mask"].dtype == np.uint8
    for k in ("K", "cam_to_world", "task", "category", "seed", "split", "part", "level"):
        assert k in g.attrs
    sc = load_episode_scene(path, 1)
    assert np.array_equal(sc.color, eps[1].scene["color"]) and np.array_equal(sc.mask, eps[1].scene["mask"])
    assert np.allclose(sc.depth, eps[1].scene["depth"]) and sc.meta["seed"] == 1
    infos = episode_infos(path)
    assert [i["steps"] for i in infos] == [5, 9, 3] and infos[1]["start"] == 5 and infos[1]["end"] == 14
    assert infos[2]["object_id"] == "drawer_cabinet-2"


def test_crash_mid_append_loses_only_that_episode(tmp_path):
    path = tmp_path / "d.zarr"
    rng = np.random.default_rng(1)
    w = ReplayWriter(path, n_points=N)
    w.append(_episode(0, 4, rng))
    # simulate a crash after the step rows and part of the per-episode rows were written, before the commit
    root = zarr.open_group(str(path), mode="r+")
    for k, shape in (("data/point_cloud", (N, 3)), ("data/action", (9,))):
        a = root[k]
        a.resize((a.shape[0] + 6,) + shape)
    root["meta/episode_ends"].resize((2,))
    root["scenes"].create_group("ep_00001")
    w2 = ReplayWriter(path)
    assert w2.n_episodes == 1 and root["data/point_cloud"].shape[0] == 4 and root["data/action"].shape[0] == 4
    assert "ep_00001" not in root["scenes"]
    w2.append(_episode(1, 3, rng))
    assert episode_infos(path)[1]["end"] == 7
    assert zarr.open_group(str(path), mode="r")["meta/episode_ends"][:].tolist() == [4, 7]


def _reference_windows(ends, L, pb, pa):
    """Brute force: every window of L steps starting at -pb .. len-L+pa, indices clamped into the episode."""
    out = []
    start = 0
    for end in ends:
        n = end - start
        for s in range(-pb, n - L + pa + 1):
            out.append([start + min(max(t, 0), n - 1) for t in range(s, s + L)])
        start = end
    return out


@pytest.mark.parametrize("L,pb,pa", [(4, 1, 3), (16, 1, 7), (2, 0, 0), (6, 5, 5), (4, 9, 9)])
def test_windows_pad_like_sequence_sampler(L, pb, pa):
    ends = np.array([5, 12, 13, 30])
    ref = _reference_windows(ends.tolist(), L, min(pb, L - 1), min(pa, L - 1))
    assert window_indices(ends, L, pb, pa).tolist() == ref


def test_dataset_windows_and_episode_subsets(tmp_path):
    path = tmp_path / "d.zarr"
    rng = np.random.default_rng(2)
    w = ReplayWriter(path, n_points=N)
    for i, T in enumerate([10, 6, 7]):
        w.append(_episode(i, T, rng))
    ds = WindowDataset(path, horizon=4, n_obs=2, n_action=3)
    per_ep = [T - 4 + 1 + 1 + 2 for T in (10, 6, 7)]  # T - horizon + 1 + pad_before + pad_after
    assert len(ds) == sum(per_ep) and ds.n_episodes == 3
    first = ds[0]
    assert first["obs"]["point_cloud"].shape == (2, N, 3) and first["obs"]["state"].shape == (2, 16)
    assert first["action"].shape == (4, 9)
    assert first["affordance"]["contact"].shape == (3,) and first["affordance"]["trajectory"].shape == (8, 3)
    assert first["action"][:, 0].tolist() == [0, 0, 1, 2]  # padded with the first step
    assert first["obs"]["state"][:, 0].tolist() == [0, 0]
    last_of_1 = ds[per_ep[0] + per_ep[1] - 1]
    assert last_of_1["action"][:, 0].tolist() == [104, 105, 105, 105]  # padded with the last step of episode 1
    assert np.allclose(last_of_1["affordance"]["contact"], [1, 1.5, 0.3])
    b = ds.batch(torch.arange(5))
    assert b["obs"]["point_cloud"].shape == (5, 2, N, 3) and b["action"].shape == (5, 4, 9)

    train, val = split_episodes(3, val_ratio=0.34, seed=0)
    assert sorted(train + val) == [0, 1, 2] and len(val) == 1
    assert split_episodes(3, 0.34, seed=0) == (train, val)  # seeded
    assert split_episodes(1, 0.9) == ([0], [])  # never holds out the only episode
    t_ds, v_ds = WindowDataset(path, 4, 2, 3, episodes=train), WindowDataset(path, 4, 2, 3, episodes=val)
    assert len(t_ds) + len(v_ds) == len(ds)
    assert v_ds[0]["action"][0, 0] == 100 * val[0]  # the held-out episode's own frames

    sub = select_episodes(path, lambda info: info["object_id"] == "drawer_cabinet-1")
    assert sub == [1]
    one = WindowDataset(path, 4, 2, 3, episodes=sub)
    assert len(one) == per_ep[1] and float(one.arrays["action"][:, 0].min()) == 100
    with pytest.raises(ValueError, match=r"d\.zarr: episodes \[7\] not among its 3 committed episodes"):
        WindowDataset(path, 4, 2, 3, episodes=[0, 7])


@pytest.mark.render
@pytest.mark.slow  # ~25 s on 2 shared cores: three scripted demos with rendering
def test_collect_resumes_without_duplicates(tmp_path, render_ok):
    from afford_studio.data.collect import collect_demos

    out = tmp_path / "demos.zarr"
    kw = dict(task="PullDrawer", split="train", level="easy", out=str(out), seed=5, n_points=64, width=96, height=72,
              progress=False)
    s1 = collect_demos(episodes=3, stop_after=1, **kw)  # "interrupted" after one episode
    assert s1["new"] + s1["failures"] == 1
    s2 = collect_demos(episodes=2, **kw)
    infos = episode_infos(out)
    assert len(infos) == 2 and s2["collection_episodes"] == 2
    attempts = [i["attempt"] for i in infos]
    assert len(set(attempts)) == len(attempts)
    assert {i["object_id"] for i in infos} == {"drawer_cabinet-0", "drawer_cabinet-1"}
    s3 = collect_demos(episodes=2, **kw)  # already complete: nothing new
    assert s3["new"] == 0 and len(episode_infos(out)) == 2
    root = zarr.open_group(str(out), mode="r")
    E = root["meta/episode_ends"][:]
    T = int(E[-1])
    assert root["data/point_cloud"].shape == (T, 64, 3) and root["data/state"].shape == (T, 16)
    pc = root["data/point_cloud"][:]
    assert np.isfinite(pc).all() and pc[:, :, 2].min() >= 0.01
    tau, c = root["meta/trajectory"][:], root["meta/contact"][:]
    assert np.allclose(tau[:, 0], c, atol=1e-6)
    assert np.all(np.linalg.norm(tau[:, -1] - tau[:, 0], axis=1) > 0.15)  # the drawer came out >= 15 cm
    sc = load_episode_scene(out, 0)
    assert sc.mask.max() == 255 and sc.meta["split"] == "seen_instance"
    ds = WindowDataset(out, horizon=16, n_obs=2, n_action=8)
    assert len(ds) > 0 and ds[0]["obs"]["point_cloud"].shape == (2, 64, 3)
    # the store says which camera made the clouds and at what rate the actions run
    from afford_studio.data.collect import store_obs_resolution

    assert root.attrs["obs_resolution"] == [320, 240] and root.attrs["capture_resolution"] == [96, 72]
    assert root.attrs["control_hz"] == pytest.approx(25.0) and store_obs_resolution(out) == (320, 240)
    assert sc.color.shape == (72, 96, 3)  # the first frame comes from the capture camera
    # clouds of another camera are refused before anything is written
    with pytest.raises(ValueError, match=r"demos\.zarr: its 2 episodes have obs_resolution \[320, 240\]"):
        collect_demos(episodes=3, obs_width=160, obs_height=120, **kw)
    assert len(episode_infos(out)) == 2


def test_collect_object_filter_names_the_split_objects(tmp_path):
    from afford_studio.data.collect import CollectSpec, attempt_plan, spec_entries

    spec = CollectSpec("PullDrawer", "seen_instance", "easy", 0, 64, 96, 72, category="drawer_cabinet", instance=1)
    entries = spec_entries(spec)
    assert [(e.category, int(e.seed)) for e in entries] == [("drawer_cabinet", 1)]
    assert all(attempt_plan(spec, entries, a)[0].seed == 1 for a in range(4))  # every attempt on that object
    bad = CollectSpec("PullDrawer", "seen_instance", "easy", 0, 64, 96, 72, category="fridge", instance=0)
    with pytest.raises(ValueError, match=r"no PullDrawer object fridge-0 in split seen_instance.*drawer_cabinet-0"):
        spec_entries(bad)
