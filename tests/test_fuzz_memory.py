"""The affordance memory under bad input: entry ids cannot reach outside entries/, malformed entry.json /
index.json / points / features are skipped or rebuilt with a warning naming them and never delete an
entry, a missing mask.png skips one entry instead of breaking every transfer, NaN feature rows are
recomputed, `memory build` validates before touching its output and never deletes a folder that is not a
memory, and repair never deletes an entry that is complete on disk."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from afford_studio.affordance import memory as memmod
from afford_studio.affordance.memory import (
    AffordanceMemory,
    EntryUnreadable,
    MemoryEntryWarning,
    MemoryFolderError,
    check_entry_id,
    is_memory_folder,
)
from afford_studio.errors import AffordStudioError, DatasetError, UsageError
from tests.fuzz_util import snapshot
from tests.test_memory import FakeEncoder, add, small_scene, traj


@pytest.fixture()
def mem3(tmp_path):
    mem = AffordanceMemory(tmp_path / "m")
    for i in range(3):
        add(mem, i, encoder=FakeEncoder())
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "precious.txt").write_text("not the memory's")
    return tmp_path, mem


BAD_IDS = ["..", ".", "../victim", "../../victim", "/etc", "a/b", ".hidden", "-x", "", "x" * 200, "a\x00b",
           "e000/../../victim", "é"]


@pytest.mark.parametrize("bad", BAD_IDS, ids=[repr(b)[:20] for b in BAD_IDS])
def test_remove_refuses_bad_entry_ids_and_changes_nothing(mem3, bad):
    tmp, mem = mem3
    before = snapshot(tmp)
    with pytest.raises(MemoryFolderError) as err:
        mem.remove(bad)
    assert isinstance(err.value, AffordStudioError) and "entry id" in str(err.value)
    assert snapshot(tmp) == before
    assert len(AffordanceMemory(tmp / "m", create=False)) == 3


def test_check_entry_id_accepts_what_the_project_writes():
    for ok in ("e000", "OpenDoor-cabinet_3-demos-00012", "a.b-c_d", "X" * 128):
        assert check_entry_id(ok) == ok


def test_remove_unknown_entry_and_symlinked_entry(mem3):
    tmp, mem = mem3
    with pytest.raises(MemoryFolderError, match="no entry 'nope'"):
        mem.remove("nope")
    os.symlink(tmp / "victim", tmp / "m" / "entries" / "evil")
    with pytest.raises(MemoryFolderError, match="no entry 'evil'"):
        mem.remove("evil")  # a link is no entry of ours
    assert "deleted symlink evil" in mem.repair()  # repair removes the link, never its target
    assert (tmp / "victim" / "precious.txt").read_text() == "not the memory's"
    assert not (tmp / "m" / "entries" / "evil").is_symlink()


def _entry_json(tmp, eid="e001"):
    return tmp / "m" / "entries" / eid / "entry.json"


def _edit_entry(**kv):
    def f(p):
        d = json.loads(p.read_text())
        d.update(kv)
        p.write_text(json.dumps(d))
    return f


ENTRY_CASES = [
    ("not-json", lambda p: p.write_text("{oops"), "not valid JSON"),
    ("empty", lambda p: p.write_text(""), "not valid JSON"),
    ("list", lambda p: p.write_text("[]"), "unreadable"),
    ("missing", lambda p: p.unlink(), "entry.json is missing"),
    ("contact-nan", _edit_entry(contact=[float("nan"), 0, 0]), "NaN or inf"),
    ("contact-1e300", _edit_entry(contact=[1e300, 0, 0]), "1 km"),
    ("contact-short", _edit_entry(contact=[1, 2]), "contact must be (3,)"),
    ("contact-string", _edit_entry(contact="here"), "unreadable"),
    ("trajectory-empty", _edit_entry(trajectory=[]), "trajectory"),
    ("trajectory-inf", _edit_entry(trajectory=[[float("inf"), 0, 0]]), "NaN or inf"),
    ("id-mismatch", _edit_entry(id="e002"), "names id"),
    ("id-escape", _edit_entry(id="../victim"), "entry id"),
    ("task-number", _edit_entry(task=3), "task must be a string"),
    ("meta-list", _edit_entry(meta=[1]), "meta must be an object"),
    ("missing-key", lambda p: p.write_text(json.dumps({k: v for k, v in json.loads(p.read_text()).items() if k != "trajectory"})), "unreadable"),
    ("deep", lambda p: p.write_text("[" * 50_000 + "]" * 50_000), "nested deeper"),
    ("not-utf8", lambda p: p.write_bytes(b"\xff\xff"), "not UTF-8"),
]


@pytest.mark.parametrize("case, breakage, message", ENTRY_CASES, ids=[c[0] for c in ENTRY_CASES])
def test_bad_entry_json_skips_that_entry_with_a_warning_and_changes_nothing(mem3, case, breakage, message):
    tmp, _ = mem3
    breakage(_entry_json(tmp))
    before = snapshot(tmp)
    with pytest.warns(MemoryEntryWarning, match="e001") as rec:
        m = AffordanceMemory(tmp / "m", create=False)
    assert sorted(e.id for e in m) == ["e000", "e002"]
    assert message in m.skipped["e001"], m.skipped
    assert any(message in str(w.message) for w in rec)
    assert snapshot(tmp) == before  # loading never writes or deletes


INDEX_CASES = [
    ("not-json", "{oops"),
    ("list", "[]"),
    ("other-format", json.dumps({"format": "something-else", "entries": []})),
    ("entries-not-list", json.dumps({"format": memmod.FORMAT, "entries": {"id": "e000"}})),
    ("deep", "[" * 100_000 + "]" * 100_000),
    ("not-utf8", b"\xff\xfe\x00"),
]


@pytest.mark.parametrize("case, text", INDEX_CASES, ids=[c[0] for c in INDEX_CASES])
def test_bad_index_is_rebuilt_from_the_entries_and_deletes_nothing(mem3, case, text):
    tmp, _ = mem3
    p = tmp / "m" / "index.json"
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    entries_before = snapshot(tmp / "m" / "entries")
    with pytest.warns(MemoryEntryWarning, match="rebuilding"):
        m = AffordanceMemory(tmp / "m", create=False)
    assert sorted(e.id for e in m) == ["e000", "e001", "e002"]
    assert snapshot(tmp / "m" / "entries") == entries_before
    assert json.loads(p.read_text())["format"] == memmod.FORMAT


def test_index_listing_an_escaping_id_skips_it_and_touches_nothing_outside(mem3):
    tmp, _ = mem3
    p = tmp / "m" / "index.json"
    idx = json.loads(p.read_text())
    idx["entries"].append({"id": "../victim"})
    idx["entries"].append({"id": 12})
    p.write_text(json.dumps(idx))
    with pytest.warns(MemoryEntryWarning, match="victim"):
        m = AffordanceMemory(tmp / "m", create=False)
    assert sorted(e.id for e in m) == ["e000", "e001", "e002"]
    m.repair()
    assert (tmp / "victim" / "precious.txt").exists()


def test_unreadable_points_and_pickled_points_raise_entry_unreadable(mem3):
    tmp, _ = mem3
    pts = tmp / "m" / "entries" / "e001" / "points.npy"
    np.save(pts, np.array([{"evil": 1}], dtype=object), allow_pickle=True)
    m = AffordanceMemory(tmp / "m", create=False)
    with pytest.raises(EntryUnreadable, match="e001"):
        m["e001"].points
    np.save(pts, np.full((4, 3), np.nan, np.float32))
    m = AffordanceMemory(tmp / "m", create=False)
    with pytest.raises(EntryUnreadable, match="finite"):
        m["e001"].points


def test_missing_mask_skips_only_that_entry_every_time(mem3):
    tmp, _ = mem3
    (tmp / "m" / "entries" / "e001" / "scene" / "mask.png").unlink()
    (tmp / "m" / "entries" / "e001" / "feat-fake.npy").unlink()
    (tmp / "m" / "features-fake.npz").unlink(missing_ok=True)
    m = AffordanceMemory(tmp / "m", create=False)
    for _ in range(2):  # the second access must fail the same typed way (it was a TypeError)
        with pytest.raises(EntryUnreadable, match="mask.png is missing"):
            m["e001"].mask
    from afford_studio.affordance.retrieval import retrieve

    m = AffordanceMemory(tmp / "m", create=False)
    with pytest.warns(MemoryEntryWarning, match="e001"):
        hits = retrieve(m, "OpenDoor", FakeEncoder().embed([small_scene(0).color])[0], FakeEncoder(), k=5)
    assert sorted(h.id for h in hits) == ["e000", "e002"]
    assert all(np.isfinite(h.score) for h in hits)


def test_nan_feature_rows_are_recomputed_not_scored(mem3):
    tmp, mem = mem3
    enc = FakeEncoder()
    ids, Z = [e.id for e in mem], np.stack([mem.entry_feature(e, enc) for e in mem])
    Z[1] = np.nan
    np.savez(tmp / "m" / "features-fake.npz", ids=np.array(ids, dtype=str), Z=Z)
    (tmp / "m" / "entries" / ids[1] / "feat-fake.npy").unlink()
    m = AffordanceMemory(tmp / "m", create=False)
    entries, Z2 = m.features(enc)
    assert len(entries) == 3 and np.all(np.isfinite(Z2))
    with np.load(tmp / "m" / "features-fake.npz") as z:
        assert np.all(np.isfinite(z["Z"]))


@pytest.mark.parametrize("contact, trajectory, message", [
    ([1e300, 0, 0], None, "outside the scene's bounds"),
    ([np.nan, 0, 0], None, "finite"),
    ([0.5, 0.0, 0.4], [[0.5, 0.0, 0.4], [50.0, 0, 0]], "trajectory reaches"),
    ([0.5, 0.0, 0.4], [], "trajectory must be (N, 3)"),
    ("abc", None, "contact must be 3 numbers"),
])
def test_add_refuses_unphysical_affordances_and_writes_nothing(mem3, contact, trajectory, message):
    tmp, mem = mem3
    before = snapshot(tmp)
    tau = traj([0.5, 0.0, 0.4]) if trajectory is None else trajectory
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        mem.add("OpenDoor", contact, tau, small_scene(9), entry_id="bad")
    assert snapshot(tmp) == before


def test_repair_recovers_complete_entries_and_cleans_only_leftovers(mem3):
    tmp, mem = mem3
    ent = tmp / "m" / "entries"
    # a complete entry missing from the index (a concurrent writer's index write lost, a crash)
    idx = json.loads((tmp / "m" / "index.json").read_text())
    idx["entries"] = [e for e in idx["entries"] if e["id"] != "e002"]
    (tmp / "m" / "index.json").write_text(json.dumps(idx))
    # leftovers: a dead process's temp entry, a live process's temp entry, an old folder, an incomplete entry
    dead = ent / ".tmp-e009-999999999-abcd"
    dead.mkdir()
    live = ent / f".tmp-e010-{os.getppid()}-abcd"
    live.mkdir()
    (ent / ".old-e003-1-ab").mkdir()
    (ent / "half").mkdir()
    (ent / "half" / "points.npy").write_bytes(b"x")
    out = AffordanceMemory(tmp / "m", create=False).repair()
    assert "recovered e002" in out
    assert not dead.exists() and live.exists() and not (ent / ".old-e003-1-ab").exists()
    assert (ent / "half").exists() and any("kept incomplete half" in o for o in out)
    m = AffordanceMemory(tmp / "m", create=False)
    assert sorted(e.id for e in m) == ["e000", "e001", "e002"]
    assert AffordanceMemory(tmp / "m", create=False).repair() == [l for l in out if l.startswith("kept")]


def test_memory_folder_detection(tmp_path, mem3):
    tmp, _ = mem3
    assert is_memory_folder(tmp / "m")
    assert not is_memory_folder(tmp / "victim")
    with pytest.raises(MemoryFolderError, match="not an afford-studio memory"):
        AffordanceMemory(tmp / "victim", create=False)
    with pytest.raises(MemoryFolderError, match="does not exist"):
        AffordanceMemory(tmp / "nope", create=False)
    (tmp / "file").write_text("x")
    with pytest.raises(MemoryFolderError, match="not a folder"):
        AffordanceMemory(tmp / "file")


# ---------------------------------------------------------------------- memory build
def _demo_store(path, n=3, seed=0):
    from tests.test_fuzz_concurrency import demo_store

    return demo_store(path, n=n, seed=seed)


@pytest.fixture()
def fake_encoder(monkeypatch):
    import afford_studio.perception.features as feats

    monkeypatch.setattr(feats, "make_global_encoder", lambda spec=None: FakeEncoder())


def test_build_with_missing_data_leaves_the_output_alone(tmp_path, fake_encoder):
    from afford_studio.affordance.commands import build_memory_from_demos

    out = tmp_path / "DIR"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    before = snapshot(tmp_path)
    with pytest.raises(DatasetError, match="does not exist"):
        build_memory_from_demos([tmp_path / "missing.zarr"], out)
    (tmp_path / "not.zarr").mkdir()
    (tmp_path / "not.zarr" / "x").write_text("x")
    before = snapshot(tmp_path)
    with pytest.raises(DatasetError, match="not a readable replay store"):
        build_memory_from_demos([tmp_path / "not.zarr"], out)
    assert snapshot(tmp_path) == before


def test_build_never_replaces_a_folder_that_is_not_a_memory(tmp_path, fake_encoder):
    from afford_studio.affordance.commands import build_memory_from_demos

    data = _demo_store(tmp_path / "d.zarr")
    out = tmp_path / "DIR"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    before = snapshot(tmp_path)
    for append in (False, True):
        with pytest.raises(UsageError, match="not an afford-studio memory"):
            build_memory_from_demos([data], out, append=append)
    assert snapshot(tmp_path) == before
    # an existing memory is replaced whole; an empty folder is fine
    n, problems = build_memory_from_demos([data], tmp_path / "mem")
    assert n == 3 and not problems
    n, _ = build_memory_from_demos([data], tmp_path / "mem")
    assert len(AffordanceMemory(tmp_path / "mem", create=False)) == 3
    (tmp_path / "empty").mkdir()
    assert build_memory_from_demos([data], tmp_path / "empty")[0] == 3
