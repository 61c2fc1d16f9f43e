"""Replay stores that lost or damaged files: a missing chunk of a store we wrote, a truncated or oversized
chunk, a FIFO chunk, metadata linked to ``/dev/zero``, a group linked out of the store. Every reader of the
CLI (export, view, memory build, train) refuses each with one line naming the store and the array or file,
exit 2, and changes nothing on disk."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
import zarr

from afford_studio.cli import main
from tests.fuzz_util import refused as _refused
from tests.test_fuzz_concurrency import demo_store


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return demo_store(tmp_path_factory.mktemp("src") / "src.zarr", n=3)


@pytest.fixture()
def src(store, tmp_path):
    dst = tmp_path / "w" / "src.zarr"
    shutil.copytree(store, dst)
    return dst


def test_the_writer_stores_every_chunk_and_says_so(src):
    """The demo store's state and action are all zeros (zarr 3 would skip those chunks by default)."""
    assert zarr.open_group(str(src), mode="r").attrs["chunks"] == "complete"
    for k in ("state", "action", "contact", "trajectory", "point_cloud"):
        assert any(n[0].isdigit() for n in os.listdir(src / "data" / k)), k
    for k in ("color", "depth", "mask"):
        assert any(n[0].isdigit() for n in os.listdir(src / "scenes" / "ep_00000" / k)), k


def _cut(p):
    b = p.read_bytes()
    p.write_bytes(b[: len(b) // 2])


def _sparse(p):
    with open(p, "r+b") as f:
        f.truncate(1 << 30)  # 1 GiB, no blocks on disk


def _fifo(p):
    p.unlink()
    os.mkfifo(p)


CASES = {
    "missing-zero-chunk": (lambda s: (s / "data/action/0.0").unlink(),
                           "data/action: chunk 0.0 (rows 0:12) is missing"),
    "missing-meta-chunk": (lambda s: (s / "meta/contact/0.0").unlink(), "meta/contact: chunk 0.0 (rows 0:3) is missing"),
    "truncated-chunk": (lambda s: _cut(s / "data/point_cloud/0.0.0"), "is a damaged chunk of data/point_cloud: its Blosc header"),
    "sparse-chunk": (lambda s: _sparse(s / "data/point_cloud/0.0.0"), "is 1073741824 bytes; a chunk of data/point_cloud"),
    "fifo-chunk": (lambda s: _fifo(s / "data/state/0.0"), "data/state/0.0: is a FIFO, not a file"),
    "zattrs-dev-zero": (lambda s: ((s / ".zattrs").unlink(), os.symlink("/dev/zero", s / ".zattrs")),
                        ".zattrs: is a symlink to /dev/zero, outside the store"),
    "meta-links-out": (lambda s: (shutil.move(s / "meta", s.parent / "meta_away"), os.symlink(s.parent / "meta_away", s / "meta")),
                       "meta: is a symlink to"),
}


@pytest.mark.parametrize("case", list(CASES))
@pytest.mark.parametrize("command", ["export", "export-zarr2", "view", "train", "memory-build"])
def test_a_damaged_store_is_one_line_for_every_reader(src, tmp_path, capsys, monkeypatch, case, command):
    import afford_studio.perception.features as feats
    from tests.test_memory import FakeEncoder

    monkeypatch.setattr(feats, "make_global_encoder", lambda spec=None: FakeEncoder())
    if command == "view" and case == "missing-meta-chunk":
        pytest.skip("dataset view reads no meta/contact")
    breakage, message = CASES[case]
    breakage(src)
    argv = {"export": ["dataset", "export", src, tmp_path / "out"],
            "export-zarr2": ["dataset", "export", src, tmp_path / "out", "--format", "dp-zarr2"],
            "view": ["dataset", "view", src, "--out", tmp_path / "v.rrd"],
            "train": ["train", "--data", src, "--out", tmp_path / "run"],
            "memory-build": ["memory", "build", "--data", src, "--out", tmp_path / "M"]}[command]
    line = _refused(argv, capsys, message, root=tmp_path)
    assert str(src) in line
    assert not any((tmp_path / n).exists() for n in ("out", "v.rrd", "run", "M"))


def test_a_missing_scene_chunk_is_refused_by_export_and_skipped_by_memory_build(src, tmp_path, capsys, monkeypatch):
    import afford_studio.perception.features as feats
    from afford_studio.affordance.memory import AffordanceMemory
    from tests.test_memory import FakeEncoder

    monkeypatch.setattr(feats, "make_global_encoder", lambda spec=None: FakeEncoder())
    (src / "scenes/ep_00001/mask/0.0").unlink()
    _refused(["dataset", "export", src, tmp_path / "out", "--format", "dp-zarr2"], capsys,
             "scenes/ep_00001/mask: chunk 0.0 (rows 0:48) is missing", root=tmp_path)
    main(["memory", "build", "--data", str(src), "--out", str(tmp_path / "M")])
    out = capsys.readouterr()
    assert "episode 1: ReplayFormatError" in out.out + out.err and "scenes/ep_00001/mask" in out.out + out.err
    assert len(AffordanceMemory(tmp_path / "M", create=False)) == 2  # the episode with the lost mask is left out


def test_a_dp_zarr2_export_keeps_every_chunk_and_reads_back(src, tmp_path, capsys):
    from afford_studio.data.replay import load_arrays

    out = tmp_path / "v2.zarr"
    main(["dataset", "export", str(src), str(out), "--format", "dp-zarr2"])
    assert zarr.open_group(str(out), mode="r").attrs["chunks"] == "complete"
    assert (out / "data/action/0.0").is_file()  # all zeros, written anyway
    a, ends = load_arrays(out)
    b, ends_src = load_arrays(src)
    assert ends.tolist() == ends_src.tolist() and all(np.array_equal(a[k], b[k]) for k in b)


def test_a_store_of_another_tool_may_skip_chunks_of_fill_values(tmp_path):
    """Without our ``chunks: complete`` attribute a missing chunk is the fill value, as zarr defines it."""
    from afford_studio.data.replay import episode_infos

    root = zarr.open_group(str(tmp_path / "dp.zarr"), mode="w", zarr_format=2)
    root.create_array("data/state", data=np.zeros((6, 4), np.float32))  # zarr writes no chunk for zeros
    root.create_array("data/action", data=np.ones((6, 2), np.float32))
    root.create_array("meta/episode_ends", data=np.array([3, 6], np.int64))
    assert not (tmp_path / "dp.zarr/data/state/0.0").exists()
    assert [i["end"] for i in episode_infos(tmp_path / "dp.zarr")] == [3, 6]


@pytest.mark.parametrize("lost", ["meta/contact/0.0", "meta/trajectory/0.0.0"])
def test_an_episode_scene_whose_contact_chunk_is_lost_is_refused(src, lost):
    """Found by the long fuzz sweep: ``load_episode_scene`` (the Demos tab, ``memory build``) read a lost
    contact chunk of our store as a contact at the origin."""
    from afford_studio.data.integrity import ReplayFormatError
    from afford_studio.data.replay import load_episode_scene

    assert load_episode_scene(src, 0).meta["contact"] != [0.0, 0.0, 0.0]
    (src / lost).unlink()
    with pytest.raises(ReplayFormatError, match=f"{lost.rsplit('/', 1)[0]}: chunk .* is missing"):
        load_episode_scene(src, 0)


def test_an_episode_scene_with_contacts_but_no_trajectories_is_refused(src):
    from afford_studio.data.integrity import ReplayFormatError
    from afford_studio.data.replay import load_episode_scene

    shutil.rmtree(src / "meta" / "trajectory")
    with pytest.raises(ReplayFormatError, match="has meta/contact but no meta/trajectory"):
        load_episode_scene(src, 0)
