"""Parallel backends: the spawn process pool and Ray return the same per-episode results as a serial run.

The Ray test starts its own small local instance (2 CPUs, no dashboard) and shuts it down."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import pytest

from afford_studio.errors import UsageError
from afford_studio.eval.episode import PolicySource, RunOptions
from afford_studio.eval.parallel import Progress, run_many
from afford_studio.eval.runner import make_specs, run_episodes

PHYS = RunOptions(render="off", keep_trace=True)


def _specs():
    # two tasks: a full oracle episode (succeeds) and a short one with hard noise
    a = make_specs("PullDrawer", "seen_instance", "median", 1, seed=11, affordance="gt")
    b = make_specs("OpenDoor", "unseen_instance", "hard", 1, seed=4, affordance="gt", max_steps=40)
    return a + b


def test_run_many_orders_results_and_reports_progress():
    seen: list[Progress] = []
    out = run_many(abs, [-3, 2, -1], backend="serial", progress=False, callback=seen.append,
                   success_of=lambda r: r > 1)
    assert out == [3, 2, 1]
    assert [p.done for p in seen] == [1, 2, 3] and seen[-1].successes == 2 and seen[-1].total == 3
    with pytest.raises(ValueError):
        run_many(abs, [1], backend="nope")


@pytest.fixture(scope="module")
def serial_results():
    return run_episodes(_specs(), PolicySource(kind="oracle"), dataclasses.replace(PHYS, threads=1),
                        backend="serial", progress=False)


def _same(res, ref):
    for a, b in zip(res, ref):
        assert a.error is None, a.error
        assert a.outcome() == b.outcome(), (a.outcome(), b.outcome())
        assert a.joints == b.joints, f"{a.spec.key()}: joint traces differ"
    assert len(res) == len(ref)


def test_sub_scenes_match_one_episode_at_a_time(serial_results):
    """Scripted controllers in sub-scenes (two per worker, lock step): the same outcomes and joints as
    one episode at a time (their plans use no network, so nothing is batched or rounded differently)."""
    res = run_episodes(_specs(), PolicySource(kind="oracle"), dataclasses.replace(PHYS, threads=1),
                       backend="serial", progress=False, slots=2)
    _same(res, serial_results)
    with pytest.raises(ValueError, match="fast path"):
        run_episodes(_specs(), PolicySource(kind="oracle"), RunOptions(fast=False), backend="serial", slots=2)


def test_group_specs_is_deterministic_and_covers_every_spec():
    from afford_studio.eval.runner import group_specs

    specs = make_specs("PullDrawer", "seen_instance", "easy", 19, seed=0, affordance="gt")
    groups = group_specs(specs, slots=2, workers=2)
    assert [s for g in groups for s in g] == specs and all(len(g) == 8 for g in groups[:-1])
    assert group_specs(specs[:5], slots=2, workers=2) == [tuple(specs[:3]), tuple(specs[3:5])]
    assert group_specs(specs, slots=2, workers=2) == groups


@pytest.mark.slow  # ~10 s: spawns a process pool (torch + sapien imports per worker)
def test_process_pool_with_sub_scenes_matches_serial(serial_results):
    res = run_episodes(_specs(), PolicySource(kind="oracle"), PHYS, workers=2, backend="process", progress=False,
                       slots=2)
    _same(res, serial_results)


@pytest.mark.slow  # ~10 s: spawns a process pool (torch + sapien imports per worker)
def test_process_pool_matches_serial(serial_results):
    res = run_episodes(_specs(), PolicySource(kind="oracle"), PHYS, workers=2, backend="process", progress=False)
    _same(res, serial_results)
    assert res[0].success  # the oracle on a PullDrawer seen instance


@pytest.mark.slow  # ~18 s: starts a local Ray
def test_ray_matches_process(serial_results):
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        res = run_episodes(_specs(), PolicySource(kind="oracle"), PHYS, workers=2, backend="ray", progress=False)
        # another driver joins the same cluster by address (what `--backend ray --address ...` does)
        addr = ray.get_runtime_context().gcs_address
        code = ("from afford_studio.eval.parallel import run_many; "
                f"print(run_many(abs, [-1, -2, 3], backend='ray', address={addr!r}, progress=False))")
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=240)
        assert out.returncode == 0 and "[1, 2, 3]" in out.stdout, out.stderr[-2000:]
    finally:
        ray.shutdown()
    _same(res, serial_results)


def test_object_filter_keeps_one_object_and_distinct_seeds():
    from afford_studio.eval.commands import parse_object

    specs = make_specs("PullDrawer", "seen_instance", "easy", 4, seed=100, objects=[parse_object("drawer_cabinet-1")])
    assert {(s.category, s.instance) for s in specs} == {("drawer_cabinet", 1)}
    assert [s.seed for s in specs] == [100, 101, 102, 103]
    with pytest.raises(UsageError, match="CATEGORY-INSTANCE"):
        parse_object("drawer_cabinet")
    with pytest.raises(ValueError, match="no objects"):
        make_specs("PullDrawer", "seen_instance", "easy", 1, objects=[("oven", 0)])
