"""The on-disk caches under damage: the memory's consolidated feature cache (``features-<enc>.npz``), an
entry's own feature file (``feat-<enc>.npy``) and the catalog's asset cache (``instance.json``). A cache is
only a speed-up: a damaged, cut, linked-out, FIFO, folder or huge cache file is refused and rebuilt (or
left alone when it cannot be replaced), never a traceback, never read past its size checks, and a file
outside the memory it links to is never read or changed."""

from __future__ import annotations

import io
import logging
import os
import threading
import zipfile

import numpy as np
import pytest

from afford_studio.affordance.memory import AffordanceMemory
from afford_studio.errors import AffordStudioError
from tests.fuzz_util import snapshot
from tests.test_memory import FakeEncoder, add


@pytest.fixture()
def mem3(tmp_path):
    mem = AffordanceMemory(tmp_path / "M")
    for i in range(3):
        add(mem, i, encoder=FakeEncoder())
    ents, Z = mem.features(FakeEncoder())  # writes features-fake.npz
    assert (tmp_path / "M" / "features-fake.npz").is_file() and Z.shape == (3, 8)
    return tmp_path / "M", Z


def _features(root):
    """A fresh memory's features (no in-process cache); a hang guard unblocks a FIFO reader and fails."""
    out: dict = {}

    def go():
        try:
            out["r"] = AffordanceMemory(root, create=False).features(FakeEncoder())
        except BaseException as exc:  # noqa: BLE001 -- reported below
            out["exc"] = exc

    t = threading.Thread(target=go, daemon=True)
    t.start()
    t.join(120)
    if t.is_alive():  # blocked on a FIFO: open its other end so the thread can finish, then fail
        for p in root.rglob("*"):
            if p.is_fifo():
                fd = os.open(p, os.O_WRONLY | os.O_NONBLOCK)
                os.close(fd)
        t.join(30)
        pytest.fail("features() blocked reading the cache")
    if "exc" in out:
        raise out["exc"]
    return out["r"]


def _npz(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _outside(tmp_path):
    """A valid feature cache outside the memory whose rows are wrong (all 7): never to be used."""
    o = tmp_path / "elsewhere" / "features-fake.npz"
    o.parent.mkdir()
    o.write_bytes(_npz(ids=np.array(["e000", "e001", "e002"]), Z=np.full((3, 8), 7.0, np.float32)))
    return o


CASES = ["fifo", "dev-zero", "link-out", "dangling", "folder", "empty", "cut", "flipped", "garbage",
         "sparse-huge", "rows-mismatch", "one-dim", "pickled", "extra-member", "int-matrix", "nan-row"]


@pytest.mark.parametrize("case", CASES)
def test_damaged_feature_cache_is_recomputed_never_a_traceback(mem3, tmp_path, caplog, case):
    root, Z0 = mem3
    p = root / "features-fake.npz"
    good = p.read_bytes()
    out = _outside(tmp_path)
    p.unlink()
    if case == "fifo":
        os.mkfifo(p)
    elif case == "dev-zero":
        p.symlink_to("/dev/zero")
    elif case == "link-out":
        p.symlink_to(out)
    elif case == "dangling":
        p.symlink_to(tmp_path / "nowhere.npz")
    elif case == "folder":
        p.mkdir()
        (p / "keep.txt").write_text("keep")
    elif case == "empty":
        p.write_bytes(b"")
    elif case == "cut":
        p.write_bytes(good[: len(good) // 2])
    elif case == "flipped":
        b = bytearray(good)
        b[len(b) - 30] ^= 0xFF  # inside the zip's central directory
        p.write_bytes(bytes(b))
    elif case == "garbage":
        p.write_bytes(b"\x89PNG not a zip at all" * 10)
    elif case == "sparse-huge":
        with open(p, "wb") as f:
            f.truncate(1 << 40)  # 1 TiB, sparse: refused from its size
    elif case == "rows-mismatch":
        p.write_bytes(_npz(ids=np.array(["e000", "e001", "e002"]), Z=np.full((2, 8), 7.0, np.float32)))
    elif case == "one-dim":
        p.write_bytes(_npz(ids=np.array(["e000"]), Z=np.full(8, 7.0, np.float32)))
    elif case == "pickled":
        p.write_bytes(_npz(ids=np.array(["e000", {"x": 1}], dtype=object), Z=np.full((2, 8), 7.0, np.float32)))
    elif case == "extra-member":
        p.write_bytes(_npz(ids=np.array(["e000"]), Z=np.full((1, 8), 7.0, np.float32), evil=np.zeros(3)))
    elif case == "int-matrix":
        p.write_bytes(_npz(ids=np.array(["e000", "e001", "e002"]), Z=np.full((3, 8), 7, np.int64)))
    elif case == "nan-row":
        Z = Z0.copy()
        Z[1] = np.nan
        p.write_bytes(_npz(ids=np.array(["e000", "e001", "e002"]), Z=Z))
    before_out = snapshot(tmp_path / "elsewhere")
    with caplog.at_level(logging.WARNING, logger="afford_studio.affordance.memory"):
        ents, Z = _features(root)
    assert [e.id for e in ents] == ["e000", "e001", "e002"]
    np.testing.assert_allclose(Z, Z0, rtol=1e-6)  # the recomputed features, never the linked or damaged rows
    assert snapshot(tmp_path / "elsewhere") == before_out
    assert any("features-fake.npz" in r.getMessage() for r in caplog.records), [r.getMessage() for r in caplog.records]
    if case == "folder":  # cannot be replaced by the rewrite: left alone, with the user's file in it
        assert (p / "keep.txt").read_text() == "keep"
    else:  # rewritten as a valid cache (a link is replaced, its target untouched)
        assert p.is_file() and not p.is_symlink()
        from afford_studio.affordance.memory import load_feature_cache

        np.testing.assert_allclose(load_feature_cache(p, root)["e001"], Z0[1], rtol=1e-6)


def test_feature_cache_that_inflates_past_the_limit_is_refused_unread(mem3, monkeypatch):
    import afford_studio.affordance.memory as memory
    from afford_studio.affordance.memory import load_feature_cache

    root, Z0 = mem3
    p = root / "features-fake.npz"
    monkeypatch.setattr(memory, "MAX_FEATURE_CACHE_BYTES", 1 << 20)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:  # 8 MiB of zeros deflate to ~8 KiB
        for name, arr in (("ids.npy", np.array(["e000"])), ("Z.npy", np.zeros((1 << 18, 8), np.float32))):
            b = io.BytesIO()
            np.save(b, arr)
            zf.writestr(name, b.getvalue())
    p.write_bytes(buf.getvalue())
    assert p.stat().st_size < 1 << 20
    with pytest.raises(AffordStudioError, match=r"features-fake.npz: inflates to \d+ bytes, larger than the 1048576"):
        load_feature_cache(p, root)
    ents, Z = _features(root)
    np.testing.assert_allclose(Z, Z0, rtol=1e-6)


@pytest.mark.parametrize("case", ["fifo", "link-out", "dev-zero", "folder", "garbage", "wrong-shape"])
def test_damaged_entry_feature_file_is_recomputed(mem3, tmp_path, case):
    root, Z0 = mem3
    (root / "features-fake.npz").unlink()
    p = root / "entries" / "e001" / "feat-fake.npy"
    assert p.is_file()
    p.unlink()
    out = tmp_path / "elsewhere.npy"
    np.save(out, np.full(8, 7.0, np.float32))
    if case == "fifo":
        os.mkfifo(p)
    elif case == "link-out":
        p.symlink_to(out)
    elif case == "dev-zero":
        p.symlink_to("/dev/zero")
    elif case == "folder":
        p.mkdir()
    elif case == "garbage":
        p.write_bytes(b"\x93NUMPY garbage")
    else:
        np.save(p, np.zeros(5, np.float32))
    before = out.read_bytes()
    ents, Z = _features(root)
    np.testing.assert_allclose(Z, Z0, rtol=1e-6)
    assert out.read_bytes() == before


# ---------------------------------------------------------------------- the catalog's asset cache
@pytest.fixture(scope="module")
def asset_cache(tmp_path_factory):
    """A cache root holding one built instance (cabinet seed 1), to copy per test."""
    import shutil

    root = tmp_path_factory.mktemp("assetcache")
    old = os.environ.get("AFFORD_STUDIO_CACHE")
    os.environ["AFFORD_STUDIO_CACHE"] = str(root)
    try:
        from afford_studio.assets.cache import get_asset

        get_asset.cache_clear()
        inst = get_asset("cabinet", 1)
    finally:
        get_asset.cache_clear()
        if old is None:
            os.environ.pop("AFFORD_STUDIO_CACHE")
        else:
            os.environ["AFFORD_STUDIO_CACHE"] = old
    folder = root / "assets" / "cabinet" / "1-v8"
    assert folder.is_dir() and (folder / "instance.json").is_file()
    return folder, sorted(inst.parts), inst.default_part, shutil


ASSET_CASES = ["garbage", "empty", "fifo", "dev-zero", "link-out", "missing", "folder", "no-fields", "list",
               "urdf-link-out", "urdf-missing", "instance-folder-link-out", "bad-default-part"]


@pytest.mark.parametrize("case", ASSET_CASES)
def test_damaged_asset_cache_is_built_again_and_set_aside(asset_cache, tmp_path, monkeypatch, caplog, case):
    import json

    from afford_studio.assets.cache import get_asset

    good, parts, default, shutil = asset_cache
    root = tmp_path / "cache"
    final = root / "assets" / "cabinet" / "1-v8"
    shutil.copytree(good, final)
    outside = tmp_path / "outside"
    shutil.copytree(good, outside / "1-v8")
    rec = json.loads((good / "instance.json").read_text())
    (outside / "1-v8" / "instance.json").write_text(json.dumps(rec | {"default_part": "evil"}))
    meta = final / "instance.json"
    if case in ("garbage", "empty", "no-fields", "list", "bad-default-part"):
        meta.write_text({"garbage": "{\"parts\": [1, ", "empty": "", "no-fields": "{}", "list": "[1, 2]",
                         "bad-default-part": json.dumps(rec | {"default_part": "nope"})}[case])
    elif case == "fifo":
        meta.unlink()
        os.mkfifo(meta)
    elif case == "dev-zero":
        meta.unlink()
        meta.symlink_to("/dev/zero")
    elif case == "link-out":
        meta.unlink()
        meta.symlink_to(outside / "1-v8" / "instance.json")
    elif case == "missing":
        meta.unlink()
    elif case == "folder":
        meta.unlink()
        meta.mkdir()
    elif case == "urdf-link-out":
        (final / "object.urdf").unlink()
        (final / "object.urdf").symlink_to(outside / "1-v8" / "object.urdf")
    elif case == "urdf-missing":
        (final / "object.urdf").unlink()
    elif case == "instance-folder-link-out":
        shutil.rmtree(final)
        final.symlink_to(outside / "1-v8", target_is_directory=True)
    damaged_before = snapshot(final)
    outside_before = snapshot(outside)
    monkeypatch.setenv("AFFORD_STUDIO_CACHE", str(root))
    get_asset.cache_clear()
    try:
        with caplog.at_level(logging.WARNING, logger="afford_studio.assets.cache"):
            inst = get_asset("cabinet", 1)
    finally:
        get_asset.cache_clear()
    assert sorted(inst.parts) == parts and inst.default_part == default
    assert inst.urdf == str(final / "object.urdf") and final.is_dir() and not final.is_symlink()
    assert any("is damaged" in r.getMessage() and "1-v8" in r.getMessage() for r in caplog.records)
    aside = [p for p in final.parent.iterdir() if p.name.startswith(".damaged-1-v8-")]
    assert len(aside) == 1 and snapshot(aside[0]) == damaged_before  # set aside whole, nothing deleted
    assert snapshot(outside) == outside_before


def test_asset_cache_root_that_is_a_file_is_one_error(tmp_path, monkeypatch):
    from afford_studio.assets.cache import AssetCacheError, get_asset

    (tmp_path / "cache").write_text("a file")
    monkeypatch.setenv("AFFORD_STUDIO_CACHE", str(tmp_path / "cache"))
    get_asset.cache_clear()
    try:
        with pytest.raises(AssetCacheError, match=r"assets/cabinet: cannot write the asset cache .*AFFORD_STUDIO_CACHE"):
            get_asset("cabinet", 1)
    finally:
        get_asset.cache_clear()
    assert (tmp_path / "cache").read_text() == "a file"
