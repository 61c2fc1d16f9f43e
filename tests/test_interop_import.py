"""`dataset import`: LeRobot v3.0 datasets (our exporter's and a LeRobot-style writer's with other feature
names) and DP / DP3 zarr stores of other shapes into our store layout, with --map; the results train the
dp3 recipe; unmappable inputs are one line and exit 2."""

from __future__ import annotations

import json

import numcodecs
import numpy as np
import pytest
import torch
import zarr

from afford_studio.cli import main
from afford_studio.data.dataset import WindowDataset
from afford_studio.data.export import export_lerobot
from afford_studio.data.importer import import_dataset
from afford_studio.data.replay import FORMAT, Episode, ReplayWriter, episode_infos

from .test_dataset_view import _dp3_store
from .test_interop_zarr import _write


def _cli(args, capsys) -> tuple[int, str, str]:
    try:
        main(["dataset", "import", *args])
        code = 0
    except SystemExit as e:
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err


def _train_dp3(store, tmp_path, n_points):
    from afford_studio.policy.config import DP3_RECIPE, tiny_config
    from afford_studio.policy.train import train_policy

    cfg = tiny_config("dp3", n_points=n_points, max_steps=3, checkpoint_every=3, batch_size=8, **DP3_RECIPE)
    torch.manual_seed(0)
    res = train_policy(cfg, store, tmp_path / "run", device="cpu", progress=False)
    assert res.step == 3 and all(np.isfinite(res.losses))
    from afford_studio.policy.checkpoint import load_policy

    return load_policy(res.policy_path, device="cpu")


def test_our_export_round_trips(tmp_path, capsys):
    src = tmp_path / "src.zarr"
    eps = _write(src, [9, 11, 10])
    lr = export_lerobot(src, tmp_path / "lr").out
    code, out, err = _cli([str(lr), str(tmp_path / "back.zarr")], capsys)
    assert code == 0, err
    assert "3 episodes, 30 frames from lerobot" in out and "an afford-studio store" in out
    back = tmp_path / "back.zarr"
    a, b = zarr.open_group(str(src), mode="r"), zarr.open_group(str(back), mode="r", zarr_format=2)
    for k in ("state", "action", "point_cloud", "contact", "trajectory"):
        np.testing.assert_array_equal(b[f"data/{k}"][:], a[f"data/{k}"][:], err_msg=k)
    assert b["meta/episode_ends"][:].tolist() == [9, 20, 30]
    np.testing.assert_array_equal(b["meta/contact"][:], np.stack([e.contact for e in eps]))
    assert b.attrs["format"] == FORMAT and b.attrs["fps"] == 25.0 and b.attrs["committed_episodes"] == 3
    assert [i["task"] for i in episode_infos(back)] == ["pull the drawer open"] * 3
    assert b.attrs["imported_from"]["mapping"]["state"] == "observation.state"
    ds = WindowDataset(back, horizon=8, n_obs=2, n_action=4)  # the affordance variants' arrays are there
    assert ds.n_episodes == 3
    # ours in full: the collector can append to it
    rng = np.random.default_rng(1)
    w = ReplayWriter(back)
    w.append(Episode(point_cloud=rng.random((4, 16, 3)).astype(np.float32), state=rng.random((4, 16)).astype(np.float32),
                     action=rng.random((4, 9)).astype(np.float32), contact=np.zeros(3, np.float32),
                     trajectory=np.zeros((8, 3), np.float32),
                     scene={"color": np.zeros((6, 8, 3), np.uint8), "depth": np.ones((6, 8), np.float32), "mask": None,
                            "K": np.eye(3), "cam_to_world": np.eye(4), "meta": {}}, info={"task": "PullDrawer"}))
    assert [i["end"] for i in episode_infos(back)] == [9, 20, 30, 34]
    pol = _train_dp3(back, tmp_path, n_points=16)
    assert (pol.cfg.state_dim, pol.cfg.action_dim) == (16, 9)


def _lerobot_style(folder, T_per_ep=(12, 10, 11)):
    """A dataset as LeRobot's own writer lays it out (v3.0): variable-length list columns, two data files,
    a video feature (frames not in the parquet), tasks.parquet with a task column, other feature names."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rng = np.random.default_rng(2)
    T = sum(T_per_ep)
    arrays = {"observation.joint_pos": rng.random((T, 9)).astype(np.float32),
              "actions": rng.uniform(-1, 1, (T, 4)).astype(np.float32),
              "observation.pcd": rng.random((T, 24, 6)).astype(np.float32)}
    ep = np.repeat(np.arange(len(T_per_ep)), T_per_ep)
    frame = np.concatenate([np.arange(n) for n in T_per_ep])
    feats = {"observation.joint_pos": {"dtype": "float32", "shape": [9], "names": None},
             "actions": {"dtype": "float32", "shape": [4], "names": None},
             "observation.pcd": {"dtype": "float32", "shape": [24, 6], "names": None},
             "observation.images.cam": {"dtype": "video", "shape": [48, 64, 3], "names": ["h", "w", "c"]},
             "timestamp": {"dtype": "float32", "shape": [1]}, "frame_index": {"dtype": "int64", "shape": [1]},
             "episode_index": {"dtype": "int64", "shape": [1]}, "index": {"dtype": "int64", "shape": [1]},
             "task_index": {"dtype": "int64", "shape": [1]}}
    (folder / "meta").mkdir(parents=True)
    info = {"codebase_version": "v3.0", "robot_type": "sawyer", "fps": 10, "features": feats,
            "total_episodes": len(T_per_ep), "total_frames": T}
    (folder / "meta" / "info.json").write_text(json.dumps(info))
    pq.write_table(pa.table({"task_index": [0, 1], "task": ["open the drawer", "close the drawer"]}),
                   folder / "meta" / "tasks.parquet")
    split = T_per_ep[0]  # episode 0 in file-000, the rest in file-001, rows of file-001 reversed
    for f, rows in enumerate((np.arange(split), np.arange(split, T)[::-1])):
        cols = {k: pa.array([r.tolist() for r in v[rows]]) for k, v in arrays.items()}
        cols.update(timestamp=pa.array((frame[rows] / 10).astype(np.float32)), frame_index=pa.array(frame[rows]),
                    episode_index=pa.array(ep[rows]), index=pa.array(rows.astype(np.int64)),
                    task_index=pa.array((ep[rows] > 0).astype(np.int64)))
        path = folder / "data" / "chunk-000" / f"file-{f:03d}.parquet"
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(cols), path)
    return arrays


MAPS = ["--map", "state=observation.joint_pos", "--map", "action=actions", "--map", "point_cloud=observation.pcd"]


def test_lerobot_style_dataset_with_other_names(tmp_path, capsys):
    src = tmp_path / "lr"
    arrays = _lerobot_style(src)
    out = tmp_path / "imp.zarr"
    code, _, err = _cli([str(src), str(out)], capsys)
    assert code == 2 and err.count("\n") == 1
    assert "has no feature 'observation.state' for state; map one with --map state=FEATURE" in err
    code, stdout, err = _cli([str(src), str(out), *MAPS], capsys)
    assert code == 0, err
    assert "state [9] <- observation.joint_pos, action [4] <- actions, point_cloud [24, 6] <- observation.pcd" in stdout
    root = zarr.open_group(str(out), mode="r")
    for t, s in (("state", "observation.joint_pos"), ("action", "actions"), ("point_cloud", "observation.pcd")):
        np.testing.assert_array_equal(root[f"data/{t}"][:], arrays[s], err_msg=t)  # rows back in index order
    assert root["meta/episode_ends"][:].tolist() == [12, 22, 33] and "format" not in root.attrs
    assert [i["task"] for i in episode_infos(out)] == ["open the drawer", "close the drawer", "close the drawer"]
    assert root.attrs["fps"] == 10
    pol = _train_dp3(out, tmp_path, n_points=24)
    assert (pol.cfg.state_dim, pol.cfg.action_dim) == (9, 4)  # the store's widths, taken by the trainer
    ds = WindowDataset(out, horizon=pol.cfg.horizon, n_obs=pol.cfg.n_obs, n_action=pol.cfg.n_action,
                       n_points=24, affordance=False)
    b = ds.batch(torch.tensor([0]))
    with torch.no_grad():
        pred = pol.predict(b["obs"])
    assert tuple(pred.action.shape) == (1, pol.cfg.n_action, 4) and torch.all(torch.isfinite(pred.action))


def test_dp3_store_imports_as_is_and_renamed(tmp_path, capsys):
    src = tmp_path / "dp3.zarr"
    arrays = _dp3_store(src, lengths=(20, 18), state_dim=9, action_dim=4, channels=6)
    code, stdout, err = _cli([str(src), str(tmp_path / "a.zarr")], capsys)
    assert code == 0, err
    assert "state [9] <- state, action [4] <- action, point_cloud [20, 6] <- point_cloud" in stdout
    root = zarr.open_group(str(tmp_path / "a.zarr"), mode="r")
    np.testing.assert_array_equal(root["data/point_cloud"][:], arrays["point_cloud"])
    # a DP-style store with other key names, mapped
    other = tmp_path / "dp.zarr"
    g = zarr.open_group(str(other), mode="w", zarr_format=2)
    c = numcodecs.Blosc(cname="zstd", clevel=3, shuffle=1)
    for k, v in (("agent_pos", arrays["state"]), ("act", arrays["action"]), ("pcd", arrays["point_cloud"])):
        g.create_array(f"data/{k}", shape=v.shape, dtype=v.dtype, compressors=c)[...] = v
    g.create_array("meta/episode_ends", shape=(2,), dtype="int64")[...] = np.array([20, 38])
    code, _, err = _cli([str(other), str(tmp_path / "b.zarr")], capsys)
    assert code == 2 and "has no data/state; map an array with --map state=KEY (arrays: act, agent_pos, pcd)" in err
    code, _, err = _cli([str(other), str(tmp_path / "b.zarr"), "--map", "state=agent_pos", "--map", "action=act",
                         "--map", "point_cloud=pcd"], capsys)
    assert code == 0, err
    b = zarr.open_group(str(tmp_path / "b.zarr"), mode="r")
    np.testing.assert_array_equal(b["data/state"][:], arrays["state"])
    # an earlier import is replaced with --overwrite only
    code, _, err = _cli([str(src), str(tmp_path / "b.zarr")], capsys)
    assert code == 2 and "exists (pass --overwrite" in err
    code, _, err = _cli([str(src), str(tmp_path / "b.zarr"), "--overwrite"], capsys)
    assert code == 0, err
    pol = _train_dp3(tmp_path / "b.zarr", tmp_path, n_points=20)
    assert (pol.cfg.state_dim, pol.cfg.action_dim) == (9, 4)


def _lr_features(folder, **changes):
    info = json.loads((folder / "meta" / "info.json").read_text())
    for k, v in changes.items():
        info[k] = v
    (folder / "meta" / "info.json").write_text(json.dumps(info))


def test_refusals_are_one_line(tmp_path, capsys):
    lr = tmp_path / "lr"
    _lerobot_style(lr)
    dp3 = tmp_path / "dp3.zarr"
    _dp3_store(dp3)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    old = tmp_path / "old"
    _lerobot_style(old)
    _lr_features(old, codebase_version="v2.1")
    nan = tmp_path / "nan.zarr"
    a = _dp3_store(nan)
    g = zarr.open_group(str(nan), mode="r+")
    s = a["state"].copy()
    s[3, 2] = np.nan
    g["data/state"][...] = s
    cases = [
        ([str(lr), "o.zarr", "--map", "state"], "--map: 'state' must be TARGET=SOURCE"),
        ([str(lr), "o.zarr", "--map", "pose=observation.joint_pos"], "unknown target 'pose'"),
        ([str(lr), "o.zarr", *MAPS, "--map", "state=actions"], "state mapped twice"),
        ([str(lr), "o.zarr", *MAPS[:4], "--map", "point_cloud=observation.images.cam"],
         "feature 'observation.images.cam' is a video feature; point_cloud needs numbers"),
        ([str(lr), "o.zarr", *MAPS[:4], "--map", "point_cloud=observation.joint_pos"],
         "'observation.joint_pos' has per-frame shape [9]; point_cloud must be (T, N, 3 + C) (a flattened cloud?"),
        ([str(lr), "o.zarr", *MAPS, "--map", "contact=actions"], "'actions' has per-frame shape [4]; contact must be (T, 3)"),
        ([str(lr), "o.zarr", *MAPS[:4], "--map", "point_cloud=observation.nope"], "has no feature 'observation.nope'"),
        ([str(old), "o.zarr", *MAPS], "codebase_version 'v2.1': only LeRobot v3.0 datasets are read"),
        ([str(nan), "o.zarr"], "'state' (mapped to state) holds NaN or inf"),
        ([str(dp3), "o.zarr", "--map", "state=point_cloud"], "'point_cloud' has per-frame shape [20, 6]; state must be (T, D)"),
        ([str(tmp_path / "none"), "o.zarr"], "none: does not exist"),
        ([str(tmp_path / "mine"), "o.zarr"], "is neither a LeRobot v3.0 dataset (meta/info.json) nor a zarr replay store"),
        ([str(dp3), str(dp3 / "data" / "x.zarr")], "the output must not overlap the source"),
        ([str(dp3), str(tmp_path / "mine")], "mine: exists (pass --overwrite"),
        ([str(dp3), str(tmp_path / "mine"), "--overwrite"], "exists and is not an earlier dataset import"),
    ]
    for args, message in cases:
        args = [str(tmp_path / a) if a == "o.zarr" else a for a in args]
        code, out, err = _cli(args, capsys)
        assert code == 2 and err.count("\n") == 1 and message in err, (args, err)
        assert err.startswith("afford-studio dataset import: ") and out == ""
    assert not (tmp_path / "o.zarr").exists() and (tmp_path / "mine" / "notes.txt").read_text() == "mine"
    with pytest.raises(Exception, match="does not exist"):
        import_dataset(tmp_path / "none", tmp_path / "o.zarr")


def test_other_robots_data_trains_only_the_plain_dp3_variant(tmp_path):
    from afford_studio.errors import DatasetError
    from afford_studio.policy.config import tiny_config
    from afford_studio.policy.train import train_policy

    with pytest.raises(ValueError, match="trains only the dp3 variant in the world frame"):
        tiny_config("afforddp", state_dim=9, action_dim=4).validate()
    with pytest.raises(ValueError, match="trains only the dp3 variant"):
        tiny_config("dp3", state_dim=9, action_dim=4, frame="contact").validate()
    src = tmp_path / "dp3.zarr"
    _dp3_store(src, lengths=(20, 18))
    cfg = tiny_config("dp3", n_points=20, max_steps=1, state_dim=9, action_dim=5)
    with pytest.raises(DatasetError, match="holds state 9 / action 4 wide data; the dp3 policy needs 9 / 5"):
        train_policy(cfg, src, tmp_path / "run", device="cpu", progress=False)


def test_dp3_store_round_trips_through_our_lerobot_export(tmp_path, capsys):
    """Another robot's widths survive LeRobot export (no joint names forced on them) and import back."""
    src = tmp_path / "dp3.zarr"
    arrays = _dp3_store(src, lengths=(6, 5), state_dim=9, action_dim=4, channels=6)
    lr = export_lerobot(src, tmp_path / "lr", fps=10).out
    info = json.loads((lr / "meta" / "info.json").read_text())
    assert info["features"]["action"]["shape"] == [4] and info["features"]["action"]["names"] is None
    s = import_dataset(lr, tmp_path / "back.zarr")
    assert (s.episodes, s.frames, s.ours) == (2, 11, False)
    root = zarr.open_group(str(tmp_path / "back.zarr"), mode="r")
    for k in ("state", "action", "point_cloud"):
        np.testing.assert_array_equal(root[f"data/{k}"][:], arrays[k], err_msg=k)
    code = 0
    try:
        main(["dataset", "export", str(tmp_path / "missing.zarr"), str(tmp_path / "x")])
    except SystemExit as e:
        code = e.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "missing.zarr: dataset does not exist" in err
