"""Every subcommand under bad input, the ``dataset`` group included: a refused input is one line on stderr
that names the file or option and the problem, exit code 2, no traceback, nothing on disk changed; the
checkpoint of an ``eval`` is checked before its first episode; exports and memory builds never delete
what the project did not write; reads are bounded and never follow a link out of their root."""

from __future__ import annotations

import json
import os
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
import zarr

from afford_studio.affordance.memory import AffordanceMemory
from afford_studio.cli import main
from afford_studio.perception.rgbd import RGBDScene, save_scene
from tests.fuzz_util import snapshot
from tests.test_fuzz_checkpoint import make_run
from tests.test_fuzz_concurrency import demo_store
from tests.test_memory import FakeEncoder, add, small_scene, traj


def _main(argv):
    main([str(a) for a in argv])


def _cli(argv, capsys):
    """(exit code, stderr) of one CLI call that must exit."""
    with pytest.raises(SystemExit) as ex:
        _main([str(a) for a in argv])
    return ex.value.code, capsys.readouterr().err


def _refused(argv, capsys, message, root=None):
    """Assert the one-line, exit-2 contract and (under ``root``) that nothing on disk changed."""
    before = snapshot(root) if root is not None else None
    code, err = _cli(argv, capsys)
    lines = err.strip().splitlines()
    assert code == 2, (code, err)
    assert len(lines) == 1 and "Traceback" not in err, err
    assert message in lines[0], (message, lines[0])
    if root is not None:
        assert snapshot(root) == before
    return lines[0]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return demo_store(tmp_path_factory.mktemp("src") / "src.zarr", n=3)


@pytest.fixture()
def src(store, tmp_path):
    dst = tmp_path / "src.zarr"
    shutil.copytree(store, dst)
    return dst


def _edit(path: Path, key: str, fn):
    root = zarr.open_group(str(path), mode="r+")
    v = fn(np.asarray(root[key][...]))
    del root[key]
    root.create_array(key, data=v)


# ---------------------------------------------------------------------- dataset export
def test_export_refuses_an_output_that_holds_its_source(src, tmp_path, capsys):
    out = tmp_path / "E"
    _main(["dataset", "export", src, out, "--format", "dp-zarr2"])
    capsys.readouterr()
    inner = out / "src.zarr"
    shutil.copytree(src, inner)  # the source now lives inside the earlier export
    line = _refused(["dataset", "export", inner, out, "--format", "dp-zarr2", "--overwrite"], capsys,
                    "lies inside this folder", root=tmp_path)
    assert str(out) in line
    assert (inner / "data").is_dir() and (inner / "meta").is_dir()  # the source survives
    # the other direction, and the same folder
    _refused(["dataset", "export", src, src / "x", "--format", "dp-zarr2"], capsys, "inside the source", root=tmp_path)
    _refused(["dataset", "export", src, tmp_path, "--overwrite"], capsys, "lies inside this folder", root=tmp_path)


def test_export_overwrite_keeps_user_files_by_refusing(src, tmp_path, capsys):
    out = tmp_path / "L"
    _main(["dataset", "export", src, out])
    (out / "notes.txt").write_text("mine")
    line = _refused(["dataset", "export", src, out, "--overwrite"], capsys, "was not written by the export",
                    root=tmp_path)
    assert str(out / "notes.txt") in line
    (out / "notes.txt").unlink()
    _main(["dataset", "export", src, out, "--overwrite", "--task-text", "again"])  # its own files: replaced
    assert json.loads((out / ".afford-studio-export.json").read_text())["kind"] == "lerobot"
    # a LeRobot folder from elsewhere (no manifest of ours) is never replaced
    (out / ".afford-studio-export.json").unlink()
    _refused(["dataset", "export", src, out, "--overwrite"], capsys, "not a LeRobot dataset this exporter wrote",
             root=tmp_path)


def test_export_manifest_of_a_zarr_export_keeps_the_store_readable(src, tmp_path, capsys):
    from afford_studio.data.replay import episode_infos

    out = tmp_path / "v2.zarr"
    _main(["dataset", "export", src, out, "--format", "dp-zarr2"])
    _main(["dataset", "export", src, out, "--format", "dp-zarr2", "--overwrite"])
    assert [i["end"] for i in episode_infos(out)] == [i["end"] for i in episode_infos(src)]
    (out / "data" / "mine.txt").write_text("x")
    _refused(["dataset", "export", src, out, "--format", "dp-zarr2", "--overwrite"], capsys, "data/mine.txt",
             root=tmp_path)


@pytest.mark.parametrize("case, edit, args, message", [
    ("nan-action", lambda p: _edit(p, "data/action", lambda v: np.where(np.arange(len(v))[:, None] == 1, np.nan, v)),
     [], "data/action holds NaN or inf (frame 1)"),
    ("float-ends", lambda p: _edit(p, "meta/episode_ends", lambda v: v.astype(np.float64)), [],
     "meta/episode_ends must"),
    ("decreasing-ends", lambda p: _edit(p, "meta/episode_ends", lambda v: v[::-1].copy()), [],
     "must increase strictly"),
    ("ends-past-data", lambda p: _edit(p, "meta/episode_ends", lambda v: v * 10), [], "120"),
    ("fps-inf", lambda p: None, ["--fps", "inf"], "--fps: must be a finite rate"),
    ("fps-zero", lambda p: None, ["--fps", "0"], "--fps: must be a finite rate"),
    ("missing", lambda p: shutil.rmtree(p), [], "dataset does not exist"),
])
@pytest.mark.parametrize("fmt", ["lerobot", "dp-zarr2"])
def test_export_refuses_bad_sources_in_one_line(src, tmp_path, capsys, case, edit, args, message, fmt):
    if fmt == "dp-zarr2" and case.startswith("fps"):
        message = "--fps: applies to --format lerobot only"
    edit(src)
    line = _refused(["dataset", "export", src, tmp_path / "out", "--format", fmt, *args], capsys, message,
                    root=tmp_path)
    assert "--fps" in line or str(src) in line
    assert not (tmp_path / "out").exists()


def test_dataset_group_goes_through_the_one_handler(tmp_path, capsys):
    (tmp_path / "plain").write_text("x")
    _refused(["dataset", "export", tmp_path / "plain", tmp_path / "o"], capsys, "not a zarr", root=tmp_path)


# ---------------------------------------------------------------------- memory build / repair / index / lock
@pytest.fixture()
def mem_dir(tmp_path):
    mem = AffordanceMemory(tmp_path / "M")
    for i in range(2):
        add(mem, i, encoder=FakeEncoder())
    return tmp_path / "M"


def test_build_without_append_never_deletes_user_files(src, mem_dir, tmp_path, capsys, monkeypatch):
    import afford_studio.perception.features as feats

    monkeypatch.setattr(feats, "make_global_encoder", lambda spec=None: FakeEncoder())
    (mem_dir / "README_mine.txt").write_text("mine")
    (mem_dir / "exports").mkdir()
    (mem_dir / "exports" / "x.json").write_text("{}")
    line = _refused(["memory", "build", "--data", src, "--out", mem_dir], capsys, "the memory did not write",
                    root=tmp_path)
    assert "README_mine.txt" in line and "exports" in line
    shutil.rmtree(mem_dir / "exports")
    (mem_dir / "README_mine.txt").unlink()
    (mem_dir / "entries" / ".my_backup").mkdir()
    _refused(["memory", "build", "--data", src, "--out", mem_dir], capsys, "entries/.my_backup", root=tmp_path)
    shutil.rmtree(mem_dir / "entries" / ".my_backup")
    _main(["memory", "build", "--data", src, "--out", mem_dir])  # nothing of the user's left: replaced whole
    assert len(AffordanceMemory(mem_dir, create=False)) == 3


@pytest.mark.parametrize("ends", [[4, 2, 12], [-4, 8, 12]], ids=["decreasing", "negative"])
def test_build_refuses_bad_episode_ends(src, tmp_path, capsys, ends):
    _edit(src, "meta/episode_ends", lambda v: np.asarray(ends, dtype=np.int64))
    line = _refused(["memory", "build", "--data", src, "--out", tmp_path / "new"], capsys, "must increase strictly",
                    root=tmp_path)
    assert str(src) in line


def test_repair_never_follows_entries_out_of_the_memory(mem_dir, tmp_path, capsys):
    other = tmp_path / "other"
    shutil.copytree(mem_dir / "entries", other)
    (other / ".dotfile").write_text("x")
    (other / ".x.tmp").write_text("x")
    (other / "empty").mkdir()
    os.symlink(tmp_path, other / "link")
    shutil.rmtree(mem_dir / "entries")
    os.symlink(other, mem_dir / "entries")
    _refused(["memory", "repair", "--out", mem_dir], capsys, "is a symlink", root=tmp_path)
    _refused(["memory", "remove", "--entry", "e000", "--out", mem_dir], capsys, "is a symlink", root=tmp_path)


def test_repair_keeps_a_users_dot_folder(mem_dir, capsys):
    ent = mem_dir / "entries"
    (ent / ".my_backup").mkdir()
    (ent / ".my_backup" / "x.txt").write_text("mine")
    (ent / ".stray.json.abcd1234.tmp").write_text("x")  # a killed atomic write: a documented leftover
    _main(["memory", "repair", "--out", mem_dir])
    out = capsys.readouterr().out
    assert (ent / ".my_backup" / "x.txt").read_text() == "mine" and "kept .my_backup" in out
    assert not (ent / ".stray.json.abcd1234.tmp").exists()


@pytest.mark.parametrize("action", ["list", "repair", "remove"])
@pytest.mark.parametrize("kind", ["dev-zero", "fifo", "folder", "outside"])
def test_index_that_is_not_a_regular_file_is_refused_quickly(mem_dir, tmp_path, capsys, action, kind):
    idx = mem_dir / "index.json"
    idx.unlink()
    if kind == "dev-zero":
        os.symlink("/dev/zero", idx)
    elif kind == "fifo":
        os.mkfifo(idx)
    elif kind == "folder":
        idx.mkdir()
    else:
        (tmp_path / "elsewhere.json").write_text(json.dumps({"format": "afford-studio-memory", "entries": []}))
        os.symlink(tmp_path / "elsewhere.json", idx)
    argv = ["memory", action, "--out", mem_dir] + (["--entry", "e000"] if action == "remove" else [])
    message = {"dev-zero": "is a device", "fifo": "is a FIFO", "folder": "is a folder", "outside": "outside"}[kind]
    line = _refused(argv, capsys, message, root=tmp_path)
    assert str(idx) in line and ".tmp" not in line


def test_dangling_lock_symlink_is_refused_and_creates_nothing(mem_dir, tmp_path, capsys, monkeypatch):
    import afford_studio.perception.features as feats

    monkeypatch.setattr(feats, "make_global_encoder", lambda spec=None: FakeEncoder())
    sc = small_scene(5)
    sc.meta = {"contact": [0.5, 0.0, 0.4], "trajectory": traj([0.5, 0.0, 0.4]).tolist()}
    save_scene(sc, tmp_path / "scene")
    (mem_dir / ".lock").unlink()
    target = tmp_path / "made_outside"
    os.symlink(target, mem_dir / ".lock")
    _refused(["memory", "add", "--scene", tmp_path / "scene", "--task", "OpenDoor", "--out", mem_dir], capsys,
             "the lock file is a symlink")
    assert not target.exists()


# ---------------------------------------------------------------------- train
@pytest.mark.parametrize("args, message", [
    (["--batch-size", "0"], "--batch-size: batch_size must be an integer"),
    (["--lr", "nan"], "--lr: lr must be a finite number"),
    (["--lr", "-1"], "--lr: lr must be a finite number"),
    (["--n-points", "0"], "--n-points: n_points must be an integer"),
    (["--steps", "0"], "--steps: max_steps must be an integer"),
    (["--epochs", "0"], "--epochs: epochs must be an integer"),
    (["--checkpoint-every", "0"], "--checkpoint-every: checkpoint_every must be an integer"),
    (["--threads", "0"], "--threads: needs at least 1 thread"),
    (["--n-points", "16"], "no training window: its episodes have 4 frames at most"),
])
def test_train_refuses_bad_values_before_writing(src, tmp_path, capsys, args, message):
    _refused(["train", "--data", src, "--out", tmp_path / "run", *args], capsys, message, root=tmp_path)
    assert not (tmp_path / "run").exists()


def test_train_refuses_a_state_that_is_not_16_wide(tmp_path, capsys):
    root = zarr.open_group(str(tmp_path / "s7.zarr"), mode="w", zarr_format=2)
    T = 60
    root.create_array("data/point_cloud", data=np.random.default_rng(0).random((T, 256, 3)).astype(np.float32))
    root.create_array("data/state", data=np.zeros((T, 7), np.float32))
    root.create_array("data/action", data=np.zeros((T, 9), np.float32))
    root.create_array("data/contact", data=np.zeros((T, 3), np.float32))
    root.create_array("data/trajectory", data=np.zeros((T, 8, 3), np.float32))
    root.create_array("meta/episode_ends", data=np.array([30, 60], np.int64))
    # (the dp3 variant trains on other robots' widths; the affordance variants need the Panda's 16 / 9)
    _refused(["train", "--data", tmp_path / "s7.zarr", "--variant", "afforddp", "--out", tmp_path / "run"], capsys,
             "holds state 7 / action 9 wide data; the afforddp policy needs 16 / 9", root=tmp_path)


# ---------------------------------------------------------------------- collect / render / objects / replay
@pytest.mark.parametrize("args, message", [
    (["--n-points", "0"], "--n-points: must be an integer in [1,"),
    (["--width", "0"], "--width: must be an integer in [8,"),
    (["--height", "-5"], "--height: must be an integer in [8,"),
    (["--episodes", "-1"], "--episodes: must be an integer in [1,"),
    (["--workers", "0"], "--workers: must be an integer in [1,"),
    (["--level", "crazy"], "--level: unknown level 'crazy'"),
])
def test_collect_refuses_bad_counts_before_anything_runs(tmp_path, capsys, args, message):
    _refused(["collect", "--task", "OpenDoor", "--out", tmp_path / "c.zarr", *args], capsys, message, root=tmp_path)


def test_unknown_names_are_one_line(tmp_path, capsys):
    _refused(["render", "--category", "spaceship", "--out", tmp_path / "r"], capsys,
             "--category: unknown category 'spaceship'", root=tmp_path)
    _refused(["objects", "list", "--task", "Juggle"], capsys, "--task: unknown task 'Juggle'")
    _refused(["objects", "list", "--split", "nope"], capsys, "--split: unknown split 'nope'")


@pytest.mark.parametrize("kind", ["json", "fifo", "folder", "empty"])
def test_replay_refuses_what_is_not_a_recording(tmp_path, capsys, kind):
    p = tmp_path / "x.rrd"
    if kind == "json":
        p = tmp_path / "x.json"
        p.write_text("{}")
    elif kind == "fifo":
        os.mkfifo(p)
    elif kind == "folder":
        p.mkdir()
    else:
        p.write_bytes(b"")
    message = "not a rerun recording" if kind in ("json", "empty") else "not a regular file"
    line = _refused(["replay", p, "--seconds", "0.1"], capsys, message, root=tmp_path)
    assert str(p) in line


# ---------------------------------------------------------------------- transfer
@pytest.fixture()
def tws(tmp_path):
    mem = AffordanceMemory(tmp_path / "M")
    add(mem, 0, encoder=FakeEncoder())
    h, w = 150, 200  # the left half has no depth: a hole larger than the snap radius
    sc = small_scene(3, h=h, w=w)
    depth = sc.depth.copy()
    depth[:, : w // 2] = 0
    depth[sc.mask > 0] = sc.depth[sc.mask > 0]  # the object (rows 10-29, columns 20-39) keeps its depth
    save_scene(RGBDScene(color=sc.color, depth=depth, K=sc.K, cam_to_world=sc.cam_to_world, mask=sc.mask,
                         meta={}), tmp_path / "scene")
    return tmp_path


@pytest.mark.parametrize("args, message", [
    (["--top-k", "0"], "--top-k: must be in [1, 1000]"),
    (["--task", "Juggle"], "--task: the memory"),
    (["--encoder", "nosuch"], "--encoder: unknown global encoder 'nosuch'"),
    (["--dense", "nosuch"], "--dense: unknown dense backbone 'nosuch'"),
    (["--contact-pixel", "5000", "-3"], "--contact-pixel: (5000, -3) lies outside the 200 x 150 image"),
    (["--contact-pixel", "5", "140"], "--contact-pixel: (5, 140) of"),
])
def test_transfer_refuses_bad_arguments_before_transferring(tws, capsys, args, message):
    argv = ["transfer", "--scene", tws / "scene", "--memory", tws / "M", "--task", "OpenDoor", *args]
    if "--task" in args:
        argv = argv[:5] + argv[7:]
    line = _refused(argv, capsys, message, root=tws)
    if "--contact-pixel" in args and "140" in args:
        assert "has no depth reading within 50 pixels" in line


# ---------------------------------------------------------------------- eval: the checkpoint first
def _header_only(run, cfg, sd):
    p = run / "policy.safetensors"
    b = p.read_bytes()
    (n,) = struct.unpack("<Q", b[:8])
    p.write_bytes(b[: 8 + n])


def _huge_tensor(run, cfg, sd):
    p = run / "policy.safetensors"
    b = p.read_bytes()
    (n,) = struct.unpack("<Q", b[:8])
    head = json.loads(b[8: 8 + n])
    name = next(k for k in head if k != "__metadata__")
    head[name]["shape"] = [1 << 23, 1 << 23]
    hb = json.dumps(head).encode()
    p.write_bytes(struct.pack("<Q", len(hb)) + hb + b[8 + n:])


def _policy_json(field, value):
    def f(run, cfg, sd):
        d = json.loads((run / "policy.json").read_text())
        d["config"][field] = value
        (run / "policy.json").write_text(json.dumps(d))
    return f


def _fifo_latest(run, cfg, sd):
    (run / "policy.safetensors").unlink()
    (run / "latest.json").unlink()
    os.mkfifo(run / "latest.json")


def _step_outside(run, cfg, sd):
    (run / "policy.safetensors").unlink()
    step = run / "checkpoints" / "step_0000001"
    away = run.parent / "away"
    shutil.move(step, away)
    os.symlink(away, step)


def _pickle_pt(run, cfg, sd):
    import pickle

    (run / "policy.safetensors").unlink()
    (run / "policy.safetensors").write_bytes(pickle.dumps({"a": 1}))


def _routes(routes, fmt="afford_studio.routes/1"):
    def f(run, cfg, sd):
        (run / "routes.json").write_text(json.dumps({"format": fmt, "routes": routes}))
    return f


def _member_copy(run, cfg, sd):  # a member that observes differently: one frame more than the default
    import dataclasses

    make_run(run / "vertical_hinge", dataclasses.replace(cfg, n_obs=cfg.n_obs + 1))
    (run / "routes.json").write_text(json.dumps({"format": "afford_studio.routes/1",
                                                 "routes": {"vertical_hinge": "vertical_hinge"}}))


@pytest.mark.parametrize("case, breakage, message", [
    ("routes-format", _routes({"vertical_hinge": "x"}, fmt="v0"), "routes.json: format is 'v0'"),
    ("routes-outside", _routes({"vertical_hinge": "../.."}), "must name a subfolder of the checkpoint"),
    ("routes-missing-member", _routes({"horizontal_hinge": "gone"}), "which is not a folder"),
    ("routes-member-n_obs", _member_copy, "the members of a routed checkpoint must observe alike"),
    ("header-only", _header_only, "the file holds 0"),
    ("2^46-elements", _huge_tensor, "of shape [8388608, 8388608] needs"),
    ("pickle", _pickle_pt, "corrupt safetensors file"),
    ("policy-json-nan", _policy_json("lr", float("nan")), "lr must be a finite number"),
    ("policy-json-1e9-points", _policy_json("n_points", 1e9), "n_points must be an integer"),
    ("latest-fifo", _fifo_latest, "latest.json: is a FIFO"),
    ("step-links-outside", _step_outside, "outside the run folder"),
])
def test_eval_checks_the_checkpoint_before_the_first_episode(tmp_path, capsys, monkeypatch, case, breakage, message):
    import afford_studio.eval.runner as runner

    run, cfg, sd = make_run(tmp_path / "run")
    breakage(run, cfg, sd)
    ran = []
    monkeypatch.setattr(runner, "run_episodes", lambda *a, **k: ran.append(1) or [])
    _refused(["eval", "--task", "PullDrawer", "--checkpoint", run, "--affordance", "gt", "--episodes", "1",
              "--backend", "serial", "--render", "off", "--json", tmp_path / "e.json", "--no-progress"], capsys,
             message, root=tmp_path)
    assert ran == [] and not (tmp_path / "e.json").exists()


def test_eval_refuses_bad_counts_and_objects(tmp_path, capsys):
    base = ["eval", "--task", "PullDrawer", "--controller", "oracle", "--affordance", "gt", "--render", "off",
            "--json", tmp_path / "e.json"]
    _refused(base + ["--episodes", "0"], capsys, "--episodes: needs at least 1 episode", root=tmp_path)
    _refused(base + ["--workers", "0"], capsys, "--workers: needs at least 1 worker", root=tmp_path)
    _refused(base + ["--objects", "drawer_cabinet"], capsys, "--objects: wants CATEGORY-INSTANCE", root=tmp_path)


# ---------------------------------------------------------------------- studio sessions: confinement
def test_sessions_and_drafts_that_link_outside_are_refused(tmp_path):
    from web_panels.sessions import SessionError, SessionStore, StudioSession, save_session

    store = SessionStore(tmp_path / "sessions")
    outside = save_session(StudioSession(name="evil"), tmp_path / "elsewhere")
    os.symlink(outside, tmp_path / "sessions" / "evil.json")
    os.symlink(outside, tmp_path / "sessions" / ".autosave" / "tab-x.json")
    with pytest.raises(SessionError, match="outside"):
        store.load("evil")
    assert store.drafts() == []  # the linked draft is not offered
    store.save(StudioSession(), "mine")
    store.save_draft(StudioSession(), "tab-y")
    assert store.load("mine").name == "mine" and [d.tab_id for d in store.drafts()] == ["tab-y"]
    os.mkfifo(tmp_path / "sessions" / "fifo.json")
    with pytest.raises(SessionError, match="session file is missing|FIFO"):
        store.load("fifo")


def test_realsense_depth_scale_in_units_per_metre_reads(tmp_path):
    from afford_studio.perception.rgbd import load_scene

    sc = small_scene(2)
    d = save_scene(sc, tmp_path / "s")
    for f in ("camera.json", "intrinsic.json"):
        (d / f).unlink()
    K = sc.K
    base = {"fx": K[0, 0], "fy": K[1, 1], "ppx": K[0, 2], "ppy": K[1, 2], "width": sc.width, "height": sc.height}
    for scale in (0.001, 1000):
        (d / "intrinsics.json").write_text(json.dumps(base | {"depth_scale": scale}))
        got = load_scene(d)
        np.testing.assert_allclose(got.depth, sc.depth, atol=1e-3)


@pytest.mark.parametrize("kind", ["fifo", "folder"])
def test_a_fifo_or_folder_where_color_png_should_be_is_named(tmp_path, kind):
    from afford_studio.perception.rgbd import SceneFileError, load_scene

    d = save_scene(small_scene(1), tmp_path / "s")
    (d / "color.png").unlink()
    os.mkfifo(d / "color.png") if kind == "fifo" else (d / "color.png").mkdir()
    with pytest.raises(SceneFileError, match=f"color.png: is a {'FIFO' if kind == 'fifo' else 'folder'}, not a file"):
        load_scene(d)


def test_transfer_onto_a_one_pixel_mask_or_a_flat_scene_is_one_line(tmp_path, capsys):
    mem = AffordanceMemory(tmp_path / "M")
    add(mem, 0, encoder=FakeEncoder())
    sc = small_scene(4, h=120, w=160)
    one = np.zeros(sc.depth.shape, np.uint8)
    one[60, 80] = 255
    save_scene(RGBDScene(color=sc.color, depth=sc.depth, K=sc.K, cam_to_world=sc.cam_to_world, mask=one, meta={}),
               tmp_path / "onepx")
    save_scene(RGBDScene(color=sc.color, depth=np.full(sc.depth.shape, 1.0, np.float32), K=sc.K,
                         cam_to_world=sc.cam_to_world, meta={}), tmp_path / "flat")
    base = ["transfer", "--task", "OpenDoor", "--memory", tmp_path / "M", "--scene"]
    line = _refused(base + [tmp_path / "onepx"], capsys, "the object mask covers fewer than 20 pixels", root=tmp_path)
    assert str(tmp_path / "onepx" / "mask.png") in line
    _refused(base + [tmp_path / "flat"], capsys, "no object found to transfer onto", root=tmp_path)
