"""Outputs inside inputs (and inputs inside output folders), memory files linked out of the memory or
replaced by FIFOs, and an eval's memory that no transfer could use: each is refused before any work, one
line, exit 2, nothing on disk changed."""

from __future__ import annotations

import os
import shutil

import pytest

from afford_studio.affordance.memory import AffordanceMemory
from afford_studio.cli import main
from tests.fuzz_util import refused as _refused
from tests.test_fuzz_checkpoint import make_run
from tests.test_fuzz_concurrency import demo_store
from tests.test_memory import FakeEncoder, add


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return demo_store(tmp_path_factory.mktemp("src") / "src.zarr", n=3)


@pytest.fixture()
def src(store, tmp_path):
    shutil.copytree(store, tmp_path / "d.zarr")
    return tmp_path / "d.zarr"


@pytest.fixture()
def no_encoder(monkeypatch):
    import afford_studio.perception.features as feats

    monkeypatch.setattr(feats, "make_global_encoder", lambda spec=None: FakeEncoder())


def test_train_out_inside_its_data_or_holding_it(src, tmp_path, capsys):
    _refused(["train", "--data", src, "--out", src / "run"], capsys, "--out: ", tmp_path)
    line = _refused(["train", "--data", src, "--out", tmp_path], capsys, "lies inside", tmp_path)
    assert "refusing to write over an input" in line


def test_memory_build_out_inside_its_data(src, tmp_path, capsys, no_encoder):
    line = _refused(["memory", "build", "--data", src, "--out", src / "M"], capsys, "lies inside --data", tmp_path)
    assert str(src) in line
    # through a symlink: the same folder after resolving
    os.symlink(src, tmp_path / "alias")
    _refused(["memory", "build", "--data", src, "--out", tmp_path / "alias" / "M"], capsys, "lies inside --data",
             tmp_path)


def test_eval_reports_inside_the_checkpoint_are_refused_before_the_first_episode(tmp_path, capsys, monkeypatch):
    import afford_studio.eval.runner as runner

    run, _cfg, _sd = make_run(tmp_path / "run")
    ran = []
    monkeypatch.setattr(runner, "run_episodes", lambda *a, **k: ran.append(1) or [])
    base = ["eval", "--task", "PullDrawer", "--checkpoint", run, "--affordance", "gt", "--episodes", "1",
            "--backend", "serial", "--render", "off", "--no-progress"]
    _refused(base + ["--json", run / "policy.json"], capsys, "--json: ", tmp_path)
    _refused(base + ["--json", tmp_path / "e.json", "--markdown", run / "checkpoints" / "x.md"], capsys,
             "--markdown: ", tmp_path)
    _refused(base + ["--json", tmp_path / "e.json", "--rrd-dir", tmp_path], capsys,
             "--rrd-dir: --checkpoint", tmp_path)
    assert ran == []


@pytest.mark.parametrize("case", ["missing", "other-task", "index-fifo"])
def test_eval_checks_its_memory_before_the_first_episode(tmp_path, capsys, monkeypatch, case):
    import afford_studio.eval.runner as runner

    run, _cfg, _sd = make_run(tmp_path / "run")
    mem = AffordanceMemory(tmp_path / "M")
    add(mem, 0, encoder=FakeEncoder())  # an OpenDoor entry
    message = {"missing": "affordance memory does not exist", "other-task": "holds no entry of task PullDrawer",
               "index-fifo": "index.json: is a FIFO"}[case]
    if case == "missing":
        shutil.rmtree(tmp_path / "M")
    elif case == "index-fifo":
        (tmp_path / "M" / "index.json").unlink()
        os.mkfifo(tmp_path / "M" / "index.json")
    ran = []
    monkeypatch.setattr(runner, "run_episodes", lambda *a, **k: ran.append(1) or [])
    _refused(["eval", "--task", "PullDrawer", "--checkpoint", run, "--affordance", "transfer", "--memory",
              tmp_path / "M", "--episodes", "1", "--backend", "serial", "--render", "off", "--no-progress",
              "--json", tmp_path / "e.json"], capsys, message, tmp_path)
    assert ran == []


def test_transfer_json_inside_the_memory_is_refused(tmp_path, capsys):
    from afford_studio.perception.rgbd import save_scene
    from tests.test_memory import small_scene

    mem = AffordanceMemory(tmp_path / "M")
    add(mem, 0, encoder=FakeEncoder())
    save_scene(small_scene(3), tmp_path / "scene")
    _refused(["transfer", "--scene", tmp_path / "scene", "--task", "OpenDoor", "--memory", tmp_path / "M",
              "--json", tmp_path / "M" / "index.json"], capsys, "--json: ", tmp_path)


# ---------------------------------------------------------------------- memory files: confinement, FIFOs
@pytest.fixture()
def mem_dir(tmp_path):
    mem = AffordanceMemory(tmp_path / "M")
    for i in range(2):
        add(mem, i, encoder=FakeEncoder())
    return tmp_path / "M"


def test_an_entry_json_linked_out_of_the_memory_is_skipped_not_read(mem_dir, tmp_path, capsys):
    ej = mem_dir / "entries" / "e001" / "entry.json"
    shutil.move(ej, tmp_path / "outside.json")
    os.symlink(tmp_path / "outside.json", ej)
    main(["memory", "list", "--out", str(mem_dir)])
    out = capsys.readouterr().out
    assert "1 entries" in out and "1 unreadable (skipped)" in out and "e001" not in out.split("contact", 1)[1]


@pytest.mark.parametrize("kind", ["fifo", "outside", "huge"])
def test_entry_points_that_are_not_a_small_regular_file_inside_the_memory(mem_dir, tmp_path, kind):
    from afford_studio.affordance.memory import EntryUnreadable

    p = mem_dir / "entries" / "e000" / "points.npy"
    if kind == "fifo":
        p.unlink()
        os.mkfifo(p)
        message = "is a FIFO, not a file"
    elif kind == "outside":
        shutil.move(p, tmp_path / "pts.npy")
        os.symlink(tmp_path / "pts.npy", p)
        message = "outside"
    else:
        with open(p, "r+b") as f:
            f.truncate(1 << 30)  # sparse: no blocks on disk
        message = "larger than the 67108864 byte limit"
    e = AffordanceMemory(mem_dir, create=False)["e000"]
    with pytest.raises(EntryUnreadable, match=message):
        e.points


@pytest.mark.parametrize("kind", ["folder", "fifo", "parent-file"])
def test_eval_json_that_cannot_be_written_is_refused_first(tmp_path, capsys, monkeypatch, kind):
    import afford_studio.eval.runner as runner

    run, _cfg, _sd = make_run(tmp_path / "run")
    out = tmp_path / "e.json"
    if kind == "folder":
        out.mkdir()
        message = "is a folder; the output is written as a file there"
    elif kind == "fifo":
        os.mkfifo(out)
        message = "is a FIFO"
    else:
        (tmp_path / "plain").write_text("x")
        out = tmp_path / "plain" / "e.json"
        message = "is not a folder"
    ran = []
    monkeypatch.setattr(runner, "run_episodes", lambda *a, **k: ran.append(1) or [])
    line = _refused(["eval", "--task", "PullDrawer", "--checkpoint", run, "--affordance", "gt", "--episodes", "1",
                     "--backend", "serial", "--render", "off", "--no-progress", "--json", out], capsys,
                    f"--json: {out}", tmp_path)
    assert ran == [] and message in line
