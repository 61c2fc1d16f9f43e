"""Cases of the robustness classes that earlier tests did not list, tried as a hostile user would: negative
seeds (numpy takes none), a training run whose ``checkpoints/`` links to another run (the trainer prunes
there), a user's folder given as a run, a memory entry whose scene links out of the memory, a user's
``features-*`` file in a memory that a build would replace, and ``render --overwrite`` aimed at a store,
a memory, a run or the working folder. Each is one line and exit 2 (or a skipped entry), nothing changed."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from afford_studio.affordance.memory import AffordanceMemory, EntryUnreadable
from tests.fuzz_util import refused, snapshot
from tests.test_memory import FakeEncoder, add


@pytest.mark.parametrize("argv, message", [
    (["collect", "--task", "PullDrawer", "--episodes", "1", "--seed", "-5", "--out", "{t}/c.zarr"],
     "--seed: must be an integer in [0, 2147483647], got -5"),
    (["render", "--category", "cabinet", "--seed", "-1", "--out", "{t}/r"], "--seed: must be an integer in [0, 2^63)"),
    (["render", "--category", "cabinet", "--noise-seed", "-1", "--out", "{t}/r"], "--noise-seed: must be an integer"),
    (["eval", "--task", "PullDrawer", "--controller", "oracle", "--affordance", "gt", "--render", "off", "--episodes",
      "1", "--seed", "-3", "--json", "{t}/e.json"], "--seed: must be an integer in [0, 2147483647], got -3"),
])
def test_negative_seeds_are_refused_before_any_work(tmp_path, capsys, monkeypatch, argv, message):
    """Before: a ``ValueError: expected non-negative integer`` traceback (render), eleven of them and exit 1
    (collect), every episode crashed (eval)."""
    import afford_studio.eval.runner as runner

    ran = []
    monkeypatch.setattr(runner, "run_episodes", lambda *a, **k: ran.append(1) or [])
    refused([a.format(t=tmp_path) for a in argv], capsys, message, tmp_path)
    assert ran == []


def test_get_asset_refuses_a_negative_instance_seed():
    from afford_studio.assets.cache import get_asset
    from afford_studio.errors import UsageError

    with pytest.raises(UsageError, match="instance seed -4: must be a non-negative integer"):
        get_asset("cabinet", -4)


# ---------------------------------------------------------------------- train --out
def _train(tmp_path, out):
    return ["train", "--data", tmp_path / "missing.zarr", "--out", out, "--steps", "2"]


def test_train_refuses_a_run_whose_checkpoints_link_to_another_run(tmp_path, capsys):
    """The trainer prunes old ``step_*`` folders in ``RUN/checkpoints``: through a link it deleted another
    run's checkpoints (from the code)."""
    other = tmp_path / "other" / "checkpoints"
    for s in (100, 200, 300):
        (other / f"step_{s:07d}").mkdir(parents=True)
        (other / f"step_{s:07d}" / "model.safetensors").write_bytes(b"weights")
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoints").symlink_to(other, target_is_directory=True)
    refused(_train(tmp_path, run), capsys, "checkpoints is a symlink; the trainer deletes old step folders", tmp_path)


def test_train_refuses_a_step_folder_that_is_a_link(tmp_path, capsys):
    away = tmp_path / "away"
    away.mkdir()
    (away / "keep.txt").write_text("keep")
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    (tmp_path / "run" / "checkpoints" / "step_0000002").symlink_to(away, target_is_directory=True)
    refused(_train(tmp_path, tmp_path / "run"), capsys, "step_0000002 is a symlink", tmp_path)


@pytest.mark.parametrize("kind, message", [("user-folder", "is a non-empty folder that is not a training run"),
                                           ("file", "exists and is not a folder"),
                                           ("dangling", "is a dangling symlink")])
def test_train_refuses_an_out_that_is_not_a_run(tmp_path, capsys, kind, message):
    out = tmp_path / "out"
    if kind == "user-folder":
        out.mkdir()
        (out / "thesis.tex").write_text("mine")
    elif kind == "file":
        out.write_text("mine")
    else:
        out.symlink_to(tmp_path / "nowhere")
    refused(_train(tmp_path, out), capsys, message, tmp_path)


# ---------------------------------------------------------------------- memory entries, memory build
@pytest.fixture()
def mem3(tmp_path):
    mem = AffordanceMemory(tmp_path / "M")
    for i in range(3):
        add(mem, i, encoder=FakeEncoder())
    return tmp_path / "M"


@pytest.mark.parametrize("what", ["folder", "file"])
def test_an_entry_scene_linked_out_of_the_memory_is_skipped_unread(mem3, tmp_path, what):
    """Before: the scene (or its color.png) behind the link was read as the entry's."""
    sc = mem3 / "entries" / "e001" / "scene"
    away = tmp_path / "away"
    shutil.copytree(sc, away)
    if what == "folder":
        shutil.rmtree(sc)
        sc.symlink_to(away, target_is_directory=True)
        bad = sc
    else:
        (sc / "color.png").unlink()
        (sc / "color.png").symlink_to(away / "color.png")
        bad = sc / "color.png"
    (mem3 / "features-fake.npz").unlink(missing_ok=True)
    for f in (mem3 / "entries" / "e001").glob("feat-*.npy"):
        f.unlink()
    m = AffordanceMemory(mem3, create=False)
    with pytest.raises(EntryUnreadable, match=f"{bad}\\): resolves to .*outside the memory"):
        m["e001"].scene
    with pytest.warns(UserWarning, match="e001"):
        ents, Z = AffordanceMemory(mem3, create=False).features(FakeEncoder())
    assert [e.id for e in ents] == ["e000", "e002"] and np.all(np.isfinite(Z))


def test_memory_build_keeps_a_users_features_file(mem3):
    """``features-<anything>`` counted as the memory's own cache, so a rebuild without --append deleted
    a user's ``features-notes.txt``; only ``features-*.npz`` is ours."""
    from afford_studio.affordance.memory import check_memory_output
    from afford_studio.errors import UsageError

    (mem3 / "features-notes.txt").write_text("my notes")
    before = snapshot(mem3)
    with pytest.raises(UsageError, match=r"holds 1 file\(s\) the memory did not write \(features-notes.txt\)"):
        check_memory_output(mem3, append=False)
    check_memory_output(mem3, append=True)  # appending deletes nothing: allowed
    assert snapshot(mem3) == before


# ---------------------------------------------------------------------- render --overwrite
@pytest.mark.parametrize("kind, message", [("store", "--out is a replay store"), ("memory", "--out is an affordance memory"),
                                           ("run", "--out is a training run"), ("cwd", "the current folder or one above it")])
def test_render_overwrite_never_replaces_a_store_memory_run_or_working_folder(tmp_path, capsys, monkeypatch, kind, message):
    out = tmp_path / "target"
    if kind == "store":
        from tests.test_fuzz_concurrency import demo_store

        demo_store(out, n=1)
    elif kind == "memory":
        add(AffordanceMemory(out), 0, encoder=FakeEncoder())
    elif kind == "run":
        out.mkdir()
        (out / "latest.json").write_text('{"checkpoint": "checkpoints/step_0000001", "step": 1}')
        (out / "notes.txt").write_text("mine")
    else:
        (out / "work").mkdir(parents=True)
        (out / "thesis.tex").write_text("mine")
        monkeypatch.chdir(out / "work")
    refused(["render", "--category", "cabinet", "--out", out, "--overwrite"], capsys, message, tmp_path)


def test_render_overwrite_still_replaces_a_folder_of_loose_files(tmp_path):
    from afford_studio.sim.commands import check_scene_output

    (tmp_path / "loose").mkdir()
    (tmp_path / "loose" / "old.txt").write_text("x")
    check_scene_output(tmp_path / "loose", overwrite=True)  # allowed: the documented --overwrite


# ---------------------------------------------------------------------- memory add: messages name the source
@pytest.mark.parametrize("traj, extra, message", [
    ("[[NaN, 0, 0.4], [0.5, -0.1, 0.4]]", [], "{t}/traj.json: the trajectory holds NaN or inf"),
    ("[[0.5, 0], [1, 2]]", [], "{t}/traj.json: the trajectory must be an (N, 3) list of numbers"),
    ("[[0.5, 0, 0.4], [0.5, -0.1, 0.4]]", ["--contact", "nan", "0", "0.4"], "--contact: the contact holds NaN or inf"),
])
def test_memory_add_names_the_file_of_a_bad_affordance_before_loading_the_encoder(tmp_path, capsys, monkeypatch, traj,
                                                                                  extra, message):
    """Before: the message named the scene folder, not the trajectory file the NaN came from, and came
    after the image encoder had loaded."""
    import afford_studio.perception.features as feats
    from afford_studio.perception.rgbd import save_scene
    from tests.test_memory import small_scene

    monkeypatch.setattr(feats, "make_global_encoder", lambda *a, **k: pytest.fail("encoder loaded before the checks"))
    sc = small_scene(3)
    sc.meta = {"contact": [0.5, 0.0, 0.4]}
    save_scene(sc, tmp_path / "scene")
    (tmp_path / "traj.json").write_text(traj)
    refused(["memory", "add", "--scene", tmp_path / "scene", "--task", "OpenDoor", "--out", tmp_path / "M",
             "--trajectory", tmp_path / "traj.json", *extra], capsys, message.format(t=tmp_path), tmp_path)


# ---------------------------------------------------------------------- leftovers of a killed atomic_folder
def test_only_the_temp_folder_of_a_dead_owner_is_removed(tmp_path):
    import subprocess
    import sys

    from afford_studio.io import remove_dead_partials

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead_pid = int(dead.stdout)
    for name, pid in (("dead", dead_pid), ("alive", os.getpid())):
        (tmp_path / f".M.{name}.tmp").mkdir()
        (tmp_path / f".M.{name}.tmp" / "x").write_text("x")
        (tmp_path / f".M.{name}.tmp.pid").write_text(str(pid))
    away = tmp_path / "away"
    away.mkdir()
    (away / "keep.txt").write_text("keep")
    (tmp_path / ".M.link.tmp").symlink_to(away, target_is_directory=True)
    (tmp_path / ".M.link.tmp.pid").write_text(str(dead_pid))
    (tmp_path / ".M.garbage.tmp").mkdir()
    (tmp_path / ".M.garbage.tmp.pid").write_text("not a pid")
    assert remove_dead_partials(tmp_path / "M") == [".M.dead.tmp"]
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == [".M.alive.tmp", ".M.alive.tmp.pid", ".M.garbage.tmp", ".M.garbage.tmp.pid", ".M.link.tmp", "away"]
    assert (away / "keep.txt").read_text() == "keep"


# ---------------------------------------------------------------------- serve, eval-suite's checkpoint root
@pytest.mark.parametrize("argv, message", [
    (["serve", "--port", "99999", "--no-prepare"], "--port: must be an integer in [1, 65535], got 99999"),
    (["serve", "--port", "-1", "--no-prepare"], "--port: must be an integer in [1, 65535], got -1"),
    (["serve", "--host", "999.1.1.1", "--no-prepare"], "--host: '999.1.1.1' cannot be bound"),
])
def test_serve_refuses_an_address_it_cannot_bind(tmp_path, capsys, monkeypatch, argv, message):
    """Before: the web server's thread died with a traceback and the command hung."""
    import web_panels.app as app

    monkeypatch.setattr(app, "serve_forever", lambda studio: pytest.fail("started"))
    refused(argv + ["--workspace", tmp_path / "ws"], capsys, message, tmp_path)


def _suite(root, out):
    return ["eval-suite", "--checkpoints", root, "--out", out, "--tables", "unified", "--tasks", "OpenDoor",
            "--episodes", "1", "--render", "off", "--backend", "serial", "--no-progress", "--affordance", "gt"]


@pytest.mark.parametrize("kind, message", [("missing", "does not exist"), ("file", "is not a folder")])
def test_eval_suite_refuses_a_checkpoint_root_that_is_not_a_folder(tmp_path, capsys, kind, message):
    """Before: every cell listed as "no checkpoint", a report of nothing, exit 0."""
    root = tmp_path / "runs"
    if kind == "file":
        root.write_text("x")
    refused(_suite(root, tmp_path / "out"), capsys, f"--checkpoints: {root} {message}", tmp_path)


def test_eval_suite_that_found_no_checkpoint_exits_1(tmp_path, capsys):
    from afford_studio.cli import main

    (tmp_path / "runs").mkdir()
    with pytest.raises(SystemExit) as ex:
        main([str(a) for a in _suite(tmp_path / "runs", tmp_path / "out")])
    assert ex.value.code == 1 and "nothing was evaluated" in capsys.readouterr().err
    assert (tmp_path / "out" / "suite.json").is_file()  # the report (every cell skipped) is still written
