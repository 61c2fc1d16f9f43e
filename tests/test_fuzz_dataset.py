"""Demonstration datasets under bad input: the training loader (WindowDataset) and `memory build` raise one
DatasetError naming the store for a missing store, a folder that is no zarr store, missing keys, empty or
non-increasing episode_ends, NaN rows, too few points or unknown episodes, and change nothing on disk."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import zarr

from afford_studio.data.dataset import WindowDataset
from afford_studio.errors import AffordStudioError, DatasetError
from tests.fuzz_util import snapshot
from tests.test_fuzz_concurrency import demo_store


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return demo_store(tmp_path_factory.mktemp("ds") / "d.zarr", n=3)


def _copy(store, tmp_path):
    dst = tmp_path / "d.zarr"
    shutil.copytree(store, dst)
    return dst


def _set(key, fn):
    def f(p):
        root = zarr.open_group(str(p), mode="r+")
        a = root[key]
        v = np.asarray(a[...])
        a[...] = fn(v)
    return f


def _delete(key):
    def f(p):
        root = zarr.open_group(str(p), mode="r+")
        del root[key]
    return f


def _attrs(**kv):
    def f(p):
        zarr.open_group(str(p), mode="r+").attrs.update(kv)
    return f


def _nan_row(v):
    v = v.copy()
    v[1] = np.nan
    return v


CASES = [
    ("missing", lambda p: shutil.rmtree(p), "does not exist", {}),
    ("not-zarr", lambda p: (shutil.rmtree(p), p.mkdir(), (p / "x.txt").write_text("x")), "not a zarr group", {}),
    ("no-action", _delete("data/action"), "lacks ['data/action']", {}),
    ("no-episode-ends", _delete("meta/episode_ends"), "meta/episode_ends", {}),
    ("nothing-committed", _attrs(committed_episodes=0), "no (committed) episodes", {}),
    ("ends-decreasing", _set("meta/episode_ends", lambda v: v[::-1].copy()), "increase strictly", {}),
    ("ends-past-data", _set("meta/episode_ends", lambda v: v * 10), "frames but episode_ends", {}),
    ("nan-state", _set("data/state", _nan_row), "data/state holds NaN", {}),
    ("inf-action", _set("data/action", lambda v: np.full_like(v, np.inf)), "data/action holds NaN", {}),
    ("too-few-points", lambda p: None, "the policy needs 4096", {"n_points": 4096}),
    ("unknown-episode", lambda p: None, "not among its 3 committed episodes", {"episodes": [7]}),
    ("no-episodes", lambda p: None, "not among", {"episodes": []}),
]


@pytest.mark.parametrize("case, breakage, message, kw", CASES, ids=[c[0] for c in CASES])
def test_bad_dataset_is_one_typed_error_and_changes_nothing(store, tmp_path, case, breakage, message, kw):
    p = _copy(store, tmp_path)
    breakage(p)
    before = snapshot(tmp_path)
    with pytest.raises(DatasetError) as err:
        WindowDataset(p, horizon=4, n_obs=2, n_action=2, **kw)
    assert isinstance(err.value, AffordStudioError) and isinstance(err.value, ValueError)
    assert "d.zarr" in str(err.value) and message in str(err.value), str(err.value)
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("case, breakage, message", [
    ("missing", lambda p: shutil.rmtree(p), "does not exist"),
    ("not-zarr", lambda p: (shutil.rmtree(p), p.mkdir()), "not a readable replay store"),
    ("nothing-committed", _attrs(committed_episodes=0), "no committed episodes"),
])
def test_memory_build_refuses_a_bad_dataset_before_writing(store, tmp_path, monkeypatch, case, breakage, message):
    import afford_studio.perception.features as feats
    from afford_studio.affordance.commands import build_memory_from_demos
    from tests.test_memory import FakeEncoder

    monkeypatch.setattr(feats, "make_global_encoder", lambda spec=None: FakeEncoder())
    good = _copy(store, tmp_path)
    bad = tmp_path / "bad.zarr"
    shutil.copytree(store, bad)
    breakage(bad)
    before = snapshot(tmp_path)
    with pytest.raises(DatasetError, match=message):
        build_memory_from_demos([good, bad], tmp_path / "mem")  # one bad store: nothing is built
    assert snapshot(tmp_path) == before


def test_the_untouched_store_loads(store):
    ds = WindowDataset(store, horizon=4, n_obs=2, n_action=2)
    assert len(ds) > 0
