"""DP3's task config for a store (`dataset export --print-config` / `--format dp3`): every shape_meta field
is read from the store's arrays; stores DP3 cannot read are refused in one line; and, where a DP3
checkout and a zarr 2 install are given, DP3's own MetaworldDataset reads the store under that config."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import yaml
import zarr

from afford_studio.cli import main
from afford_studio.data.dp3_config import MARKER, dp3_task_config
from afford_studio.errors import DatasetError

from .test_dataset_view import _dp3_store
from .test_interop_zarr import _write


def _cli(args, capsys) -> tuple[int, str, str]:
    try:
        main(["dataset", "export", *args])
        code = 0
    except SystemExit as e:
        code = e.code
    out = capsys.readouterr()
    return code, out.out, out.err


def _meta_matches(cfg, store):
    root = zarr.open_group(str(store), mode="r")
    m = cfg["shape_meta"]
    assert m["obs"]["point_cloud"]["shape"] == list(root["data/point_cloud"].shape[1:])
    assert m["obs"]["agent_pos"]["shape"] == list(root["data/state"].shape[1:])
    assert m["action"]["shape"] == list(root["data/action"].shape[1:])
    assert m["obs"]["point_cloud"]["type"] == "point_cloud" and m["obs"]["agent_pos"]["type"] == "low_dim"


def test_print_config_of_our_store(tmp_path, capsys):
    store = tmp_path / "pull.zarr"
    _write(store, [5, 7])
    code, out, err = _cli([str(store), "--print-config"], capsys)
    assert code == 0, err
    assert out.startswith(MARKER + "\n") and "task=pull" in out
    cfg = yaml.safe_load(out)
    _meta_matches(cfg, store)
    assert cfg["shape_meta"]["obs"]["agent_pos"]["shape"] == [16] and cfg["shape_meta"]["action"]["shape"] == [9]
    d = cfg["dataset"]
    assert d["_target_"] == "diffusion_policy_3d.dataset.metaworld_dataset.MetaworldDataset"
    assert d["zarr_path"] == str(store.resolve()) and d["horizon"] == "${horizon}"
    assert d["pad_before"] == "${eval:'${n_obs_steps}-1'}" and d["pad_after"] == "${eval:'${n_action_steps}-1'}"
    assert cfg["env_runner"] is None and cfg["name"] == "pull" and cfg["task_name"] == "${name}"
    assert "shape: [16]" in out  # flow lists, as DP3's own task files write them
    assert list(tmp_path.iterdir()) == [store]  # printed, nothing written


def test_dp3_shaped_store_config(tmp_path):
    store = tmp_path / "dp3.zarr"
    _dp3_store(store, state_dim=9, action_dim=4, channels=6)
    cfg = dp3_task_config(store, name="drawer")
    _meta_matches(cfg, store)
    assert cfg["shape_meta"]["obs"]["point_cloud"]["shape"] == [20, 6] and cfg["name"] == "drawer"
    from afford_studio.data.dp3_config import config_yaml

    assert "policy.pointcloud_encoder_cfg.in_channels=6" in config_yaml(cfg)


def test_format_dp3_writes_store_and_config(tmp_path, capsys):
    src = tmp_path / "src.zarr"
    eps = _write(src, [4, 6])
    out = tmp_path / "exp" / "afford.zarr"
    (tmp_path / "exp").mkdir()
    code, stdout, err = _cli([str(src), str(out), "--format", "dp3", "--name", "afford_pull"], capsys)
    assert code == 0, err
    cfg = yaml.safe_load((tmp_path / "exp" / "afford.yaml").read_text())
    _meta_matches(cfg, out)
    assert cfg["dataset"]["zarr_path"] == str(out.resolve()) and cfg["name"] == "afford_pull"
    assert "point_cloud [16, 3], agent_pos [16], action [9]" in stdout
    root = zarr.open_group(str(out), mode="r", zarr_format=2)
    np.testing.assert_array_equal(root["data/action"][:], np.concatenate([e.action for e in eps]))
    # a second export refuses, then replaces its own files with --overwrite
    code, _, err = _cli([str(src), str(out), "--format", "dp3"], capsys)
    assert code == 2 and err.count("\n") == 1 and "afford.yaml: exists (pass --overwrite" in err
    code, _, err = _cli([str(src), str(out), "--format", "dp3", "--overwrite"], capsys)
    assert code == 0, err
    # a YAML of the user's own is never replaced
    (tmp_path / "exp" / "afford.yaml").write_text("mine: 1\n")
    code, _, err = _cli([str(src), str(out), "--format", "dp3", "--overwrite"], capsys)
    assert code == 2 and "is not a task config written by dataset export" in err
    assert (tmp_path / "exp" / "afford.yaml").read_text() == "mine: 1\n"


def test_refusals_are_one_line(tmp_path, capsys, monkeypatch):
    from afford_studio.data import replay

    v3 = tmp_path / "v3.zarr"
    monkeypatch.setattr(replay, "ZARR_FORMAT", 3)
    _write(v3, [3])
    monkeypatch.setattr(replay, "ZARR_FORMAT", 2)
    nopc = tmp_path / "nopc.zarr"
    _dp3_store(nopc)
    del zarr.open_group(str(nopc), mode="r+")["data/point_cloud"]
    cases = [
        ([str(v3), "--print-config"], "is a zarr format 3 store; DP3's ReplayBuffer reads format 2 only"),
        ([str(nopc), "--print-config"], "lacks data/point_cloud (has data/action, data/state)"),
        ([str(nopc), str(tmp_path / "o.zarr"), "--format", "dp3"], "lacks data/point_cloud"),
        ([str(v3), str(tmp_path / "o.zarr"), "--print-config"], "--print-config: prints the config of SRC"),
        ([str(v3)], "OUT: missing"),
        ([str(tmp_path / "none.zarr"), "--print-config"], "none.zarr: dataset does not exist"),
    ]
    for args, message in cases:
        code, out, err = _cli(args, capsys)
        assert code == 2 and err.count("\n") == 1 and message in err, (args, err)
        assert out == ""
    assert not (tmp_path / "o.zarr").exists() and not (tmp_path / "o.yaml").exists()
    with pytest.raises(DatasetError, match="format 3"):
        dp3_task_config(v3)


DP3_CHECK = r'''
import sys, yaml, numpy as np
from diffusion_policy_3d.dataset.metaworld_dataset import MetaworldDataset
cfg = yaml.safe_load(open(sys.argv[1]))
d = dict(cfg["dataset"])
assert d.pop("_target_") == "diffusion_policy_3d.dataset.metaworld_dataset.MetaworldDataset"
horizon, n_obs, n_act = 16, 2, 8  # dp3.yaml's values; its eval: interpolations resolved here
d.update(horizon=horizon, pad_before=n_obs - 1, pad_after=n_act - 1, val_ratio=0.0)
ds = MetaworldDataset(**d)
m = cfg["shape_meta"]
for i in range(len(ds)):
    it = ds[i]
    assert list(it["obs"]["point_cloud"].shape) == [horizon] + m["obs"]["point_cloud"]["shape"]
    assert list(it["obs"]["agent_pos"].shape) == [horizon] + m["obs"]["agent_pos"]["shape"]
    assert list(it["action"].shape) == [horizon] + m["action"]["shape"]
exp = np.load(sys.argv[2])
for k in ("state", "action", "point_cloud"):
    assert np.array_equal(ds.replay_buffer[k][:], exp[k]), k
ds.get_normalizer()
print("windows", len(ds))
'''


@pytest.mark.skipif(not os.environ.get("AFFORD_DP3_PYTHONPATH"),
                    reason="set AFFORD_DP3_PYTHONPATH to a DP3 checkout's 3D-Diffusion-Policy folder and a zarr 2 "
                           "site folder (os.pathsep-separated) to run DP3's own dataset code")
def test_dp3_metaworld_dataset_reads_store(tmp_path):
    store = tmp_path / "afford.zarr"
    _write(store, [20, 18])
    cfg_path = tmp_path / "afford.yaml"
    from afford_studio.data.dp3_config import write_config

    write_config(dp3_task_config(store), cfg_path)
    root = zarr.open_group(str(store), mode="r")
    np.savez(tmp_path / "expected.npz", **{k: root[f"data/{k}"][:] for k in ("state", "action", "point_cloud")})
    env = {**os.environ, "PYTHONPATH": os.environ["AFFORD_DP3_PYTHONPATH"]}
    r = subprocess.run([sys.executable, "-c", DP3_CHECK, str(cfg_path), str(tmp_path / "expected.npz")],
                       capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    from afford_studio.data.dataset import window_indices

    ours = len(window_indices(np.array([20, 38]), 16, 1, 7))  # our sampler's windows, same padding
    assert ours == (20 - 16 + 1 + 7 + 1) + (18 - 16 + 1 + 7 + 1) and f"windows {ours}\n" in r.stdout
