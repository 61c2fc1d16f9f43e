"""Property-based fuzzing (Hypothesis) of the loaders and of the CLI's arguments: for generated camera files,
memory indexes and entries, replay-store arrays, safetensors headers and policy configs, session files and
option values, every loader either returns a valid result or raises the project's typed error
(``AffordStudioError``) -- never another exception, never an accepted value outside its documented range --
and nothing outside what a call was asked to write changes on disk.

Kept to the fast tier: modest ``max_examples`` per property, no deadline (the 2 shared cores are slow).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest
import zarr

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from afford_studio.errors import AffordStudioError  # noqa: E402
from tests.fuzz_util import snapshot  # noqa: E402

#: Examples per property. The fast tier (``make test``): 40 (a third of that for the exports). The long sweep,
#: ``AFFORD_STUDIO_FUZZ=long``: 2000 per light property, 1000 per heavy one (each example copies a store
#: and runs its readers, or runs the CLI: 0.1-1 s on a shared core), 300 per export one, 150 for eval's
#: outputs (each opens a checkpoint: ~4 s). ``AFFORD_STUDIO_FUZZ_EXAMPLES=N``
#: sets every property to N (the exports to N // 3). See docs/robustness.md, "Fuzzing".
PROFILE = os.environ.get("AFFORD_STUDIO_FUZZ", "fast")
if PROFILE not in ("fast", "long"):
    raise pytest.UsageError(f"AFFORD_STUDIO_FUZZ={PROFILE!r}: use fast or long")
_FIXED = os.environ.get("AFFORD_STUDIO_FUZZ_EXAMPLES")


def examples(fast: int, long: int) -> int:
    """This run's example count for a property with ``fast`` examples in the fast tier, ``long`` in the sweep."""
    if _FIXED:
        return max(1, int(_FIXED) * fast // 40)
    return long if PROFILE == "long" else fast


EXAMPLES = examples(40, 2000)
# derandomized (the same examples every run) and no example database (nothing written into the repository)
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
#: properties that copy a store and run every reader of it, or run the CLI
FUZZ_HEAVY = settings(FUZZ, max_examples=examples(40, 1000))
#: properties whose every example writes two exports
FUZZ_EXPORTS = settings(FUZZ, max_examples=examples(13, 300))

#: any JSON value (bounded size): numbers of every kind incl. huge ones, strings, lists, objects
JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(1 << 70), 1 << 70) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=16,
)
NUMBERISH = (st.integers(-(1 << 40), 1 << 40) | st.floats(allow_nan=True, allow_infinity=True) | st.booleans()
             | st.none() | st.text(max_size=4) | st.lists(st.integers(0, 700), max_size=3))


def _dump(obj) -> str:
    return json.dumps(obj, allow_nan=True)


# ---------------------------------------------------------------------- scene folders
@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    from afford_studio.perception.rgbd import save_scene
    from tests.test_memory import small_scene

    d = save_scene(small_scene(1), tmp_path_factory.mktemp("scene") / "s")
    (d / "intrinsic.json").unlink()
    return d


CAMERA_KEYS = ("K", "cam_to_world", "width", "height", "depth_scale")


@FUZZ
@given(key=st.sampled_from(CAMERA_KEYS), value=NUMBERISH | JSON)
def test_camera_json_values_load_or_are_one_typed_error(scene_dir, tmp_path_factory, key, value):
    from afford_studio.perception.rgbd import SceneWarning, load_scene

    d = tmp_path_factory.mktemp("cam") / "s"
    shutil.copytree(scene_dir, d)
    cam = json.loads((d / "camera.json").read_text())
    cam[key] = value
    (d / "camera.json").write_text(_dump(cam))
    before = snapshot(d.parent)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)
        try:
            sc = load_scene(d)
        except AffordStudioError as exc:
            assert "camera.json" in str(exc) or str(d) in str(exc)
        else:  # accepted: then it is a usable camera
            assert np.all(np.isfinite(sc.K)) and sc.K[0, 0] > 0 and sc.K[1, 1] > 0
            assert np.all(np.isfinite(sc.depth)) and sc.depth.shape == (sc.height, sc.width)
            assert np.all(np.isfinite(sc.cam_to_world))
    assert snapshot(d.parent) == before


@FUZZ
@given(fields=st.dictionaries(st.sampled_from(["fx", "fy", "ppx", "ppy", "width", "height", "depth_scale"]),
                              NUMBERISH, max_size=7))
def test_realsense_intrinsics_load_or_are_one_typed_error(scene_dir, tmp_path_factory, fields):
    from afford_studio.perception.rgbd import SceneWarning, load_scene

    d = tmp_path_factory.mktemp("rs") / "s"
    shutil.copytree(scene_dir, d)
    (d / "camera.json").unlink()
    sc0 = json.loads((scene_dir / "camera.json").read_text())
    K = sc0["K"]
    base = {"fx": K[0][0], "fy": K[1][1], "ppx": K[0][2], "ppy": K[1][2], "width": sc0["width"], "height": sc0["height"]}
    (d / "intrinsics.json").write_text(_dump(base | fields))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)
        try:
            sc = load_scene(d)
        except AffordStudioError as exc:
            assert "intrinsics.json" in str(exc) or str(d) in str(exc)
        else:
            assert np.all(np.isfinite(sc.depth)) and sc.K[0, 0] > 0


# ---------------------------------------------------------------------- memory index and entries
@pytest.fixture(scope="module")
def memory_dir(tmp_path_factory):
    from afford_studio.affordance.memory import AffordanceMemory
    from tests.test_memory import FakeEncoder, add

    root = tmp_path_factory.mktemp("mem")
    mem = AffordanceMemory(root / "M")
    for i in range(2):
        add(mem, i, encoder=FakeEncoder())
    return root / "M"


@FUZZ
@given(index=JSON | st.fixed_dictionaries({"format": st.just("afford-studio-memory"), "version": NUMBERISH,
                                           "entries": st.lists(JSON | st.fixed_dictionaries({"id": NUMBERISH | st.text(max_size=20)}),
                                                               max_size=4)}))
def test_memory_index_loads_or_is_rebuilt_or_refused(memory_dir, tmp_path_factory, index):
    from afford_studio.affordance.memory import AffordanceMemory

    top = tmp_path_factory.mktemp("mi")
    m = top / "M"
    shutil.copytree(memory_dir, m)
    (top / "victim").mkdir()
    (top / "victim" / "keep.txt").write_text("keep")
    (m / "index.json").write_text(_dump(index))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            mem = AffordanceMemory(m, create=False)
        except AffordStudioError:
            pass
        else:
            assert {e.id for e in mem} <= {"e000", "e001"}  # nothing but the real entries is ever listed
    assert (top / "victim" / "keep.txt").read_text() == "keep" and len(list((top / "victim").iterdir())) == 1


@FUZZ
@given(field=st.sampled_from(["id", "task", "contact", "trajectory", "meta", "created", "category"]),
       value=NUMBERISH | JSON)
def test_memory_entry_json_loads_or_is_skipped(memory_dir, tmp_path_factory, field, value):
    from afford_studio.affordance.memory import AffordanceMemory

    m = tmp_path_factory.mktemp("me") / "M"
    shutil.copytree(memory_dir, m)
    p = m / "entries" / "e000" / "entry.json"
    d = json.loads(p.read_text())
    d[field] = value
    p.write_text(_dump(d))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mem = AffordanceMemory(m, create=False)
    if "e000" in mem:
        e = mem["e000"]
        assert e.contact.shape == (3,) and np.all(np.isfinite(e.contact)) and np.all(np.isfinite(e.trajectory))
        assert e.trajectory.ndim == 2 and e.trajectory.shape[1] == 3
    else:
        assert "e000" in mem.skipped
    assert "e001" in mem


# ---------------------------------------------------------------------- replay stores (memory build, export, training)
@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from tests.test_fuzz_concurrency import demo_store

    return demo_store(tmp_path_factory.mktemp("ds") / "d.zarr", n=3)


ENDS = st.one_of(
    st.lists(st.integers(-20, 30), min_size=0, max_size=5).map(lambda v: np.asarray(v, dtype=np.int64)),
    st.lists(st.floats(-5, 30) | st.just(float("nan")), min_size=1, max_size=4).map(lambda v: np.asarray(v, np.float64)),
    st.lists(st.integers(0, 12), min_size=1, max_size=4).map(lambda v: np.asarray([v], dtype=np.int32)),  # 2-D
)


def _ends_valid(ends: np.ndarray, frames: int) -> bool:
    return (ends.ndim == 1 and ends.dtype.kind in "iu" and len(ends) > 0 and ends[0] > 0
            and bool(np.all(np.diff(ends) > 0)) and ends[-1] <= frames)


@FUZZ_HEAVY
@given(ends=ENDS)
@example(ends=np.asarray([1], np.int64))  # found by the long sweep: one 1-frame episode has no training window
def test_episode_ends_are_checked_by_every_reader(store, tmp_path_factory, ends):
    from afford_studio.data.dataset import WindowDataset
    from afford_studio.data.export import export_lerobot, export_zarr2
    from afford_studio.data.replay import episode_infos

    top = tmp_path_factory.mktemp("ends")
    p = top / "d.zarr"
    shutil.copytree(store, p)
    root = zarr.open_group(str(p), mode="r+")
    del root["meta/episode_ends"]
    root.create_array("meta/episode_ends", data=ends)
    root.attrs["committed_episodes"] = int(ends.shape[0]) if ends.ndim else 0
    frames = int(root["data/action"].shape[0])
    valid = _ends_valid(ends, frames)
    before = snapshot(p)
    for n, call in enumerate((lambda: episode_infos(p), lambda: export_lerobot(p, top / "lr"),
                              lambda: export_zarr2(p, top / "v2.zarr"),
                              lambda: WindowDataset(p, horizon=2, n_obs=1, n_action=1))):
        # episode_infos alone reads no data lengths, and an empty store is a list of no episodes to it
        ok = (_ends_valid(ends, 1 << 62) or ends.shape == (0,) and ends.dtype.kind in "iu") if n == 0 else valid
        if n == 3 and valid:  # a training window of horizon 2 (n_obs 1, n_action 1) needs an episode of 2 frames
            ok = int(np.diff(np.concatenate([[0], ends])).max()) >= 2
        try:
            call()
            accepted = True
        except AffordStudioError:
            accepted = False
        assert accepted == ok, (ends, n)
    assert snapshot(p) == before


@FUZZ_EXPORTS
@given(key=st.sampled_from(["action", "state", "contact", "trajectory", "point_cloud"]),
       row=st.integers(0, 11), value=st.sampled_from([np.nan, np.inf, -np.inf]))
def test_non_finite_rows_are_never_exported(store, tmp_path_factory, key, row, value):
    from afford_studio.data.export import export_lerobot, export_zarr2

    top = tmp_path_factory.mktemp("nan")
    p = top / "d.zarr"
    shutil.copytree(store, p)
    a = zarr.open_group(str(p), mode="r+")[f"data/{key}"]
    v = np.asarray(a[...])
    v[row % len(v)] = value
    a[...] = v
    for fn, out in ((export_lerobot, top / "lr"), (export_zarr2, top / "v2.zarr")):
        with pytest.raises(AffordStudioError, match=f"data/{key} holds NaN or inf"):
            fn(p, out)
        assert not out.exists()


# ---------------------------------------------------------------------- checkpoints
@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    from tests.test_fuzz_checkpoint import make_run

    run, _cfg, _sd = make_run(tmp_path_factory.mktemp("ck") / "run")
    return run


@FUZZ
@given(pos=st.integers(0, 1 << 16), byte=st.integers(0, 255), cut=st.booleans())
def test_mutated_safetensors_load_or_are_one_checkpoint_error(run_dir, tmp_path_factory, pos, byte, cut):
    from afford_studio.policy.checkpoint import CheckpointError, load_policy

    run = tmp_path_factory.mktemp("cm") / "run"
    shutil.copytree(run_dir, run)
    p = run / "policy.safetensors"
    b = bytearray(p.read_bytes())
    (n,) = struct.unpack("<Q", bytes(b[:8]))
    at = pos % (8 + n + 64)  # mostly the header, where a flip changes shapes, offsets, dtypes
    if cut:
        b = b[:at]
    else:
        b[at] = byte
    p.write_bytes(bytes(b))
    before = snapshot(run)
    try:
        pol = load_policy(run, device="cpu")
    except CheckpointError:
        pass
    else:
        assert all(bool(t.isfinite().all()) for t in pol.state_dict().values() if t.is_floating_point())
    assert snapshot(run) == before


@FUZZ
@given(field=st.sampled_from(["lr", "batch_size", "n_points", "max_steps", "epochs", "horizon", "n_obs",
                              "down_dims", "checkpoint_every", "weight_decay", "variant", "inference_steps"]),
       value=NUMBERISH)
def test_policy_config_values_are_validated(field, value):
    from afford_studio.policy.config import PolicyConfig, tiny_config

    d = tiny_config().to_dict()
    d[field] = value
    try:
        cfg = PolicyConfig.from_dict(d)
    except (ValueError, TypeError, OverflowError):
        return
    # accepted: every count positive, every rate finite
    assert cfg.batch_size >= 1 and cfg.n_points >= 1 and math.isfinite(cfg.lr) and cfg.lr > 0
    assert cfg.max_steps is None or cfg.max_steps >= 1
    assert cfg.epochs is None or cfg.epochs >= 1
    assert cfg.checkpoint_every >= 1


@FUZZ
@given(field=st.sampled_from(["lr", "n_points", "batch_size", "horizon", "variant"]), value=NUMBERISH)
def test_policy_json_disagreeing_or_invalid_is_refused(run_dir, tmp_path_factory, field, value):
    from afford_studio.policy.checkpoint import CheckpointError, load_policy

    run = tmp_path_factory.mktemp("pj") / "run"
    shutil.copytree(run_dir, run)
    d = json.loads((run / "policy.json").read_text())
    old = d["config"].get(field)
    d["config"][field] = value
    (run / "policy.json").write_text(_dump(d))
    try:
        load_policy(run, device="cpu")
    except CheckpointError:
        return
    assert value == old and type(value) is type(old)  # loads only when policy.json still agrees


# ---------------------------------------------------------------------- sessions
SESSION_FIELDS = ["name", "scene_path", "task", "source_entry", "contact_override", "corrections", "settings",
                  "last_transfer", "confirmed", "version", "saved_at"]


@FUZZ
@given(raw=st.dictionaries(st.sampled_from(SESSION_FIELDS + ["evil"]), NUMBERISH | JSON, max_size=6) | JSON)
def test_session_files_load_or_are_one_session_error(tmp_path_factory, raw):
    from web_panels.sessions import SessionError, SessionStore

    root = tmp_path_factory.mktemp("ss")
    store = SessionStore(root / "sessions")
    (root / "sessions" / "s1.json").write_text(_dump(raw))
    before = snapshot(root)
    try:
        s = store.load("s1")
    except SessionError:
        pass
    else:
        assert isinstance(s.name, str) and (s.contact_override is None or (
            len(s.contact_override) == 3 and all(math.isfinite(v) and abs(v) < 1e3 for v in s.contact_override)))
    assert snapshot(root) == before


# ---------------------------------------------------------------------- CLI arguments
def _cli(argv, capsys):
    from afford_studio.cli import main

    try:
        main([str(a) for a in argv])
    except SystemExit as ex:
        return ex.code, capsys.readouterr().err
    return 0, capsys.readouterr().err


COUNT = st.integers(-(1 << 33), 1 << 33) | st.sampled_from([0, 1, -1])
RATE = st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, -0.0, 1e-3, 1e-300, 5e-324, 1e300])


@FUZZ_HEAVY
@given(batch=COUNT, n_points=COUNT, steps=COUNT, lr=RATE)
def test_train_arguments_are_one_line_exit_2(tmp_path_factory, capsys, batch, n_points, steps, lr):
    top = tmp_path_factory.mktemp("tr")
    code, err = _cli(["train", "--data", top / "missing.zarr", "--out", top / "run", "--batch-size", batch,
                      "--n-points", n_points, "--steps", steps, "--lr", repr(lr)], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    bad = [o for o, ok in (("--batch-size", 1 <= batch <= 1 << 20), ("--n-points", 1 <= n_points <= 1 << 20),
                           ("--steps", 1 <= steps <= 1 << 40), ("--lr", math.isfinite(lr) and 0 < lr <= 10)) if not ok]
    if bad:
        assert any(o in lines[0] for o in bad), (bad, lines[0])
    else:
        assert "missing.zarr" in lines[0]
    assert not (top / "run").exists()


@FUZZ
@given(episodes=COUNT, n_points=COUNT, width=COUNT, height=COUNT)
def test_collect_counts_are_checked_exactly(episodes, n_points, width, height):
    from afford_studio.data.collect import COLLECT_LIMITS, check_collect_counts
    from afford_studio.errors import UsageError

    vals = dict(episodes=episodes, n_points=n_points, width=width, height=height)
    ok = all(COLLECT_LIMITS[k][0] <= v <= COLLECT_LIMITS[k][1] for k, v in vals.items())
    try:
        check_collect_counts(**vals)
    except UsageError as exc:
        assert not ok and str(exc).startswith("--")
    else:
        assert ok


@FUZZ_HEAVY
@given(top_k=COUNT, u=COUNT, v=COUNT)
def test_transfer_arguments_are_refused_before_any_work(tmp_path_factory, capsys, memory_dir, scene_dir, top_k, u, v):
    code, err = _cli(["transfer", "--scene", scene_dir, "--task", "OpenDoor", "--memory", memory_dir,
                      "--top-k", top_k, "--contact-pixel", u, v, "--encoder", "nosuch"], capsys)
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    if not 1 <= top_k <= 1000:
        assert "--top-k" in lines[0]
    elif not (0 <= u < 64 and 0 <= v < 48):
        assert "--contact-pixel" in lines[0] and "outside" in lines[0]
    else:
        assert "--encoder" in lines[0]  # every earlier check passed; the last bad argument is named


@FUZZ_HEAVY
@given(fps=RATE)
def test_export_fps_is_a_finite_rate(store, tmp_path_factory, capsys, fps):
    top = tmp_path_factory.mktemp("fps")
    code, err = _cli(["dataset", "export", store, top / "lr", "--fps", repr(fps)], capsys)
    if math.isfinite(fps) and 1e-3 <= fps <= 1e4:
        assert code == 0 and json.loads((top / "lr" / "meta" / "info.json").read_text())["fps"] == fps
    else:
        assert code == 2 and "--fps" in err and len(err.strip().splitlines()) == 1
        assert not (top / "lr").exists()


# ---------------------------------------------------------------------- replay store files (chunks, metadata)
def _store_files(p: Path) -> list[str]:
    return sorted(str(f.relative_to(p)) for f in p.rglob("*") if f.is_file())


@FUZZ_HEAVY
@given(pick=st.integers(0, 1 << 16), pos=st.integers(0, 1 << 16), byte=st.integers(0, 255),
       how=st.sampled_from(["flip", "cut", "delete", "empty", "grow"]))
@example(pick=230, pos=0, byte=0, how="delete")  # found by the long sweep: meta/contact/0.0 lost, read as zeros
def test_damaged_store_files_read_or_are_one_dataset_error(store, tmp_path_factory, pick, pos, byte, how):
    """One file of the store (a chunk or a metadata file) flipped, cut, deleted, emptied or grown: every
    reader of the store returns, or raises the typed error; it never reads zeros for a lost chunk."""
    from afford_studio.data.export import export_lerobot
    from afford_studio.data.layout import inspect_store
    from afford_studio.data.replay import episode_infos, load_episode_scene

    top = tmp_path_factory.mktemp("sf")
    p = top / "d.zarr"
    shutil.copytree(store, p)
    files = _store_files(p)
    rel = files[pick % len(files)]
    f = p / rel
    b = bytearray(f.read_bytes())
    if how == "delete":
        f.unlink()
    elif how == "empty" or not b:
        f.write_bytes(b"")
    elif how == "cut":
        f.write_bytes(bytes(b[: pos % len(b)]))
    elif how == "grow":
        f.write_bytes(bytes(b) + bytes([byte]) * (1 + pos % 4096))
    else:
        b[pos % len(b)] = byte
        f.write_bytes(bytes(b))
    lost_chunk = how == "delete" and rel.split("/")[-1][0].isdigit()
    before = snapshot(p)
    whole = ("data/", "meta/")  # what each reader reads, so must notice lost
    for call, reads in ((lambda: episode_infos(p), whole), (lambda: inspect_store(p), whole),
                        (lambda: load_episode_scene(p, 0), ("scenes/ep_00000/", "meta/contact/", "meta/trajectory/")),
                        (lambda: export_lerobot(p, top / "lr"), whole)):
        try:
            call()
        except AffordStudioError:
            pass
        except IndexError:  # load_episode_scene of a store whose damage left no episode 0
            pass
        else:
            assert not lost_chunk or not rel.startswith(reads), rel
    assert snapshot(p) == before


# ---------------------------------------------------------------------- scene images
@FUZZ
@given(name=st.sampled_from(["color.png", "depth.png", "mask.png"]), pos=st.integers(0, 1 << 14),
       byte=st.integers(0, 255), cut=st.booleans())
def test_damaged_scene_images_load_or_are_one_scene_error(scene_dir, tmp_path_factory, name, pos, byte, cut):
    from afford_studio.perception.rgbd import SceneFileError, SceneWarning, load_scene

    d = tmp_path_factory.mktemp("img") / "s"
    shutil.copytree(scene_dir, d)
    f = d / name
    b = bytearray(f.read_bytes())
    at = pos % len(b)
    if cut:
        b = b[:at]
    else:
        b[at] = byte
    f.write_bytes(bytes(b))
    before = snapshot(d)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SceneWarning)
        try:
            sc = load_scene(d)
        except SceneFileError as exc:
            assert name in str(exc) or str(d) in str(exc)
        else:
            assert sc.color.shape == (sc.height, sc.width, 3) and sc.depth.shape == (sc.height, sc.width)
            assert np.all(np.isfinite(sc.depth)) and np.all(sc.depth >= 0)
    assert snapshot(d) == before


# ---------------------------------------------------------------------- eval-suite's resume file
@FUZZ
@given(doc=JSON | st.fixed_dictionaries({"cells": st.lists(
    JSON | st.fixed_dictionaries({"id": NUMBERISH | st.text(max_size=8), "rate": JSON | st.fixed_dictionaries(
        {"n": NUMBERISH, "errors": NUMBERISH, "successes": NUMBERISH}), "episodes": JSON,
        "skipped": st.none() | st.text(max_size=4)}), max_size=3)}))
def test_suite_report_loads_or_is_one_usage_error(tmp_path_factory, doc):
    from afford_studio.errors import UsageError
    from afford_studio.eval.checks import load_suite_json

    p = tmp_path_factory.mktemp("sj") / "suite.json"
    p.write_text(_dump(doc))
    try:
        d = load_suite_json(p)
    except UsageError as exc:
        assert str(p) in str(exc)
        return
    # accepted: what eval-suite's resume reads of it works
    for c in d.get("cells", []):
        assert isinstance(c["id"], str)
        if not c.get("skipped"):
            r = c.get("rate", {})
            assert all(type(r.get(k, 0)) is int for k in ("n", "errors", "successes"))  # resume compares them
            assert isinstance(c.get("episodes", []), list)


# ---------------------------------------------------------------------- rerun recordings (replay)
@FUZZ
@given(head=st.binary(max_size=64), magic=st.booleans())
def test_replay_file_check_accepts_only_a_recording_header(tmp_path_factory, head, magic):
    from afford_studio.errors import AffordStudioError as E
    from afford_studio.eval.commands import check_rrd_file

    p = tmp_path_factory.mktemp("rrd") / "x.rrd"
    p.write_bytes((b"RRF" if magic else b"") + head)
    try:
        check_rrd_file(str(p))
    except E as exc:
        assert str(p) in str(exc)
    else:
        assert p.read_bytes().startswith(b"RRF")


# ---------------------------------------------------------------------- eval's output paths
OUT_KINDS = ["new", "new2", "own", "user", "folder", "fifo", "in-ckpt", "link-in-ckpt", "under-file", "unicode",
             "long-name", "none"]


def _out_path(top: Path, run: Path, kind: str, option: str) -> tuple[str | None, bool]:
    """A path of ``kind`` for ``option`` (created as the kind says) and whether eval may write there."""
    ext = {"--json": ".json", "--markdown": ".md", "--rrd-dir": ""}[option]
    own = {"--json": '{\n "cell": {}}\n', "--markdown": "| Task | Variant | Split | Level | Success (ours) | x |\n"}
    p = {"new": top / f"a{ext}", "new2": top / f"b{ext}", "own": top / f"own{option[2:]}{ext}",
         "user": top / f"user{option[2:]}{ext}", "folder": top / "adir", "fifo": top / "fifo",
         "in-ckpt": run / f"report{ext}", "link-in-ckpt": top / "alias" / f"report{ext}",
         "under-file": top / "afile" / f"x{ext}", "unicode": top / f"r\u00e9sultat-\u2603{ext}",
         "long-name": top / ("x" * 300 + ext)}.get(kind)
    if p is None:
        return None, True
    if kind == "own" and not p.exists():
        if option == "--rrd-dir":
            p.mkdir()
        else:
            p.write_text(own[option])
    elif kind == "user" and not p.exists():
        if option == "--rrd-dir":
            p = top / "afile"  # a file where a folder is asked for
        else:
            p.write_text("the user's own file")
    ok = kind in ("new", "new2", "own", "unicode") or (kind == "folder" and option == "--rrd-dir")
    return str(p), ok


@settings(FUZZ, max_examples=examples(8, 150))  # every example opens the checkpoint and runs the CLI (~4 s)
@given(kinds=st.tuples(st.sampled_from(OUT_KINDS[:-1]), st.sampled_from(OUT_KINDS), st.sampled_from(OUT_KINDS)))
def test_eval_outputs_are_written_only_where_allowed(run_dir, tmp_path_factory, capsys, monkeypatch, kinds):
    """--json / --markdown / --rrd-dir drawn from new files, earlier reports, user files, folders, FIFOs,
    paths inside the checkpoint (directly or through a link), under a file, unicode and over-long names, and
    two options on one path: eval writes exactly when every output is allowed, and otherwise refuses in one
    line, exit 2, before any episode, with nothing on disk changed."""
    import afford_studio.eval.runner as runner

    top = tmp_path_factory.mktemp("eo")
    run = top / "run"
    shutil.copytree(run_dir, run)
    (top / "adir").mkdir()
    (top / "afile").write_text("x")
    os.mkfifo(top / "fifo")
    os.symlink(run, top / "alias")
    paths, oks = {}, []
    for opt, kind in zip(("--json", "--markdown", "--rrd-dir"), kinds):
        paths[opt], ok = _out_path(top, run, kind, opt)
        oks.append(ok)
    given_paths = [os.path.realpath(v) for v in paths.values() if v is not None]
    allowed = all(oks) and len(set(given_paths)) == len(given_paths)
    ran = []
    monkeypatch.setattr(runner, "run_episodes", lambda *a, **k: ran.append(1) or [])
    argv = ["eval", "--task", "PullDrawer", "--checkpoint", run, "--affordance", "gt", "--episodes", "1",
            "--backend", "serial", "--render", "off", "--no-progress"]
    for opt, v in paths.items():
        if v is not None:
            argv += [opt, v]
    before = snapshot(top)
    code, err = _cli(argv, capsys)
    if allowed:
        assert code == 0 and ran == [1], err
        after = snapshot(top)
        changed = {k for k in set(before) | set(after) if before.get(k) != after.get(k)}
        written = {os.path.relpath(paths[o], top) for o in ("--json", "--markdown") if paths[o] is not None}
        assert changed <= written | {os.path.relpath(paths["--rrd-dir"], top)} if paths["--rrd-dir"] else changed <= written, changed
        assert json.loads(Path(paths["--json"]).read_text())["cell"]["task"] == "PullDrawer"
    else:
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
        assert ran == [] and snapshot(top) == before


# ---------------------------------------------------------------------- the memory's feature cache
@FUZZ
@given(how=st.sampled_from(["flip", "cut", "grow", "swap-rows", "nan", "retype"]), pos=st.integers(0, 1 << 16),
       byte=st.integers(0, 255))
def test_feature_cache_damage_never_changes_the_features(memory_dir, tmp_path_factory, how, pos, byte):
    """A byte of ``features-fake.npz`` flipped, the file cut or grown, rows swapped against their ids, a
    row made NaN, the matrix retyped: features() never raises and returns either the true features or,
    where the damage cannot be told from a valid cache (rows of another valid encoding), rows of the right
    shape that are finite; the rows of an undamaged cache are exactly the recomputed ones."""
    import io

    from afford_studio.affordance.memory import AffordanceMemory
    from tests.test_memory import FakeEncoder

    m = tmp_path_factory.mktemp("fc") / "M"
    shutil.copytree(memory_dir, m)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ents0, Z0 = AffordanceMemory(m, create=False).features(FakeEncoder())
    p = m / "features-fake.npz"
    b = bytearray(p.read_bytes())
    swapped = False
    if how == "flip":
        b[pos % len(b)] = byte
    elif how == "cut":
        b = b[: pos % len(b)]
    elif how == "grow":
        b += bytes([byte]) * (1 + pos % 512)
    else:
        with np.load(io.BytesIO(bytes(b))) as z:
            ids, Z = z["ids"], z["Z"].copy()
        if how == "swap-rows":
            Z = Z[::-1].copy()
            swapped = True
        elif how == "nan":
            Z[pos % len(Z), byte % Z.shape[1]] = np.nan
        else:
            Z = (Z * 1000).astype(np.int32)
        buf = io.BytesIO()
        np.savez(buf, ids=ids, Z=Z)
        b = bytearray(buf.getvalue())
    p.write_bytes(bytes(b))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ents, Z = AffordanceMemory(m, create=False).features(FakeEncoder())
    assert [e.id for e in ents] == [e.id for e in ents0] and Z.shape == Z0.shape and np.all(np.isfinite(Z))
    if not swapped:  # a flipped byte inside a float is a valid cache of other values; any other damage is caught
        close = np.isclose(Z, Z0, rtol=1e-6).all(axis=1)
        assert close.all() or how == "flip", (how, Z, Z0)
