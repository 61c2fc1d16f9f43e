"""LeRobot v3.0 export: the on-disk layout LeRobot's loaders read, and a lossless round trip."""

from __future__ import annotations

import json

import numpy as np
import pytest
import zarr

from afford_studio.data.export import ExportError, export_lerobot, export_zarr2, read_lerobot
from afford_studio.data.replay import episode_infos

from .test_interop_zarr import _dp3_store, _write


@pytest.fixture()
def store(tmp_path):
    path = tmp_path / "d.zarr"
    eps = _write(path, [5, 7, 4], hw=(6, 8))
    return path, eps


def test_lerobot_layout(store, tmp_path):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    src, _ = store
    out = tmp_path / "lr"
    s = export_lerobot(src, out)
    assert (s.episodes, s.frames, s.fps) == (3, 16, 25.0)
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["total_episodes"] == 3 and info["total_frames"] == 16
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["splits"] == {"train": "0:3"} and info["fps"] == 25.0 and info["total_tasks"] == 1
    f = info["features"]
    assert f["observation.state"]["shape"] == [16] and f["action"]["shape"] == [9]
    assert f["observation.point_cloud"]["shape"] == [16, 3] and f["observation.trajectory"]["shape"] == [8, 3]
    assert f["observation.image"] == {"dtype": "image", "shape": [6, 8, 3], "names": ["height", "width", "channel"]}
    for k in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert f[k]["shape"] == [1]
    data = pq.read_table(out / "data/chunk-000/file-000.parquet")
    assert data.num_rows == 16 and set(data.column_names) == set(f)
    assert data.schema.field("observation.state").type == pa.list_(pa.float32(), 16)
    assert data.schema.field("observation.point_cloud").type == pa.list_(pa.list_(pa.float32(), 3), 16)
    assert data.column("frame_index").to_pylist()[:7] == [0, 1, 2, 3, 4, 0, 1]
    np.testing.assert_allclose(data.column("timestamp").to_numpy()[5:8], [0.0, 0.04, 0.08], atol=1e-7)
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    assert eps["dataset_from_index"] == [0, 5, 12] and eps["dataset_to_index"] == [5, 12, 16]
    assert eps["length"] == [5, 7, 4] and eps["tasks"] == [["pull the drawer open"]] * 3
    assert eps["data/chunk_index"] == [0, 0, 0] and eps["data/file_index"] == [0, 0, 0]
    assert eps["info/task"] == ["PullDrawer"] * 3 and "stats/action/mean" in eps
    tasks = pq.read_table(out / "meta/tasks.parquet")
    meta = json.loads(tasks.schema.metadata[b"pandas"])
    assert meta["index_columns"] == ["__index_level_0__"]  # pandas restores the task text as the index
    assert tasks.column("__index_level_0__").to_pylist() == ["pull the drawer open"]
    stats = json.loads((out / "meta/stats.json").read_text())
    assert len(stats["action"]["mean"]) == 9 and stats["action"]["count"] == [16]
    assert np.array(stats["observation.image"]["mean"]).shape == (3, 1, 1)


def test_lerobot_round_trip(store, tmp_path):
    src, eps = store
    out = tmp_path / "lr"
    export_lerobot(src, out, task_text="open it")
    arrays, ends, info, tasks = read_lerobot(out)
    root = zarr.open_group(str(src), mode="r")
    assert ends.tolist() == [5, 12, 16] and tasks == ["open it"] * 3
    for name, key in (("observation.state", "state"), ("action", "action"), ("observation.point_cloud", "point_cloud"),
                      ("observation.contact", "contact"), ("observation.trajectory", "trajectory"),
                      ("observation.image", "img")):
        np.testing.assert_array_equal(arrays[name], root[f"data/{key}"][:], err_msg=name)
    assert arrays["episode_index"].tolist() == [0] * 5 + [1] * 7 + [2] * 4
    assert arrays["index"].tolist() == list(range(16))


def test_lerobot_refuses_to_clobber(store, tmp_path):
    src, _ = store
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "keep.txt").write_text("x")
    with pytest.raises(ExportError, match="exists"):
        export_lerobot(src, mine)
    with pytest.raises(ExportError, match="not a LeRobot dataset"):
        export_lerobot(src, mine, overwrite=True)
    assert (mine / "keep.txt").read_text() == "x"
    with pytest.raises(ExportError, match="inside the source"):
        export_lerobot(src, src / "lr")
    out = tmp_path / "lr"
    export_lerobot(src, out)
    export_lerobot(src, out, overwrite=True, task_text="again")
    assert read_lerobot(out)[3] == ["again"] * 3


def test_lerobot_export_of_foreign_store(tmp_path):
    src = tmp_path / "dp3.zarr"
    _dp3_store(src, [4, 6])
    arrays, ends, info, tasks = read_lerobot(export_lerobot(src, tmp_path / "lr", fps=10).out)
    assert ends.tolist() == [4, 10] and tasks == ["demonstration"] * 2 and info["fps"] == 10
    assert arrays["observation.point_cloud"].shape == (10, 32, 6) and "observation.contact" not in arrays


def test_dp_zarr2_export_of_format3_store(tmp_path, monkeypatch):
    from afford_studio.data import replay

    src = tmp_path / "v3.zarr"
    monkeypatch.setattr(replay, "ZARR_FORMAT", 3)
    eps = _write(src, [3, 4])
    monkeypatch.setattr(replay, "ZARR_FORMAT", 2)
    out = export_zarr2(src, tmp_path / "v2.zarr").out
    assert (out / ".zgroup").is_file() and (out / "data/action/.zarray").is_file()
    root = zarr.open_group(str(out), mode="r", zarr_format=2)
    np.testing.assert_array_equal(root["data/action"][:], np.concatenate([e.action for e in eps]))
    assert root["meta/episode_ends"][:].tolist() == [3, 7] and root.attrs["committed_episodes"] == 2
    assert [i["steps"] for i in episode_infos(out)] == [3, 4]


def test_lerobot_dataset_reads_export(store, tmp_path):
    """With the lerobot package (not installable beside our pins; see data/export.py) its own loader."""
    lrd = pytest.importorskip("lerobot.datasets.lerobot_dataset")
    src, eps = store
    out = export_lerobot(src, tmp_path / "lr").out
    ds = lrd.LeRobotDataset("local/afford", root=out)
    assert len(ds) == 16 and ds.num_episodes == 3 and ds.fps == 25
    np.testing.assert_array_equal(ds[6]["action"].numpy(), eps[1].action[1])
    assert ds[6]["task"] == "pull the drawer open"


def test_cli_dataset_export_and_view(store, tmp_path, capsys):
    from afford_studio.cli import main

    src, _ = store
    main(["dataset", "export", str(src), str(tmp_path / "lr"), "--format", "lerobot"])
    assert "3 episodes, 16 frames" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        main(["dataset", "export", str(src), str(tmp_path / "lr")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1 and "exists (pass --overwrite" in err
    with pytest.raises(SystemExit):
        main(["dataset", "nope"])
