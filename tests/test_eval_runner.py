"""The rollout runner, proven with scripted controllers (independent of any learning).

The oracle replays the scripted expert through ``run_episode`` and must pass the task's success test;
a deliberately wrong controller (the expert aiming 25 cm beside the handle) and a frozen one must fail.
Physics only (render off): a few seconds per episode.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from afford_studio.eval.episode import EpisodeResult, EpisodeSpec, PolicySource, RunOptions
from afford_studio.eval.runner import StepUpdate, make_specs, run_episode

PHYS = RunOptions(render="off")


def _spec(task="PullDrawer", split="seen_instance", level="easy", seed=0, **kw) -> EpisodeSpec:
    return dataclasses.replace(make_specs(task, split, level, 1, seed=seed, affordance="gt")[0], **kw)


@pytest.mark.parametrize("task", ["PullDrawer", "OpenDoor"])
def test_oracle_succeeds_and_records_per_step(task):
    updates: list[StepUpdate] = []
    r = run_episode(_spec(task), PolicySource(kind="oracle"), PHYS, progress=updates.append)
    assert r.error is None, r.error
    assert r.success, f"oracle failed: opening {r.final_opening:.3f} grasped {r.grasped}"
    assert r.success_step == r.steps and 50 < r.steps < 300
    # per-step traces: initial state + one entry per control step
    assert len(r.joints) == len(r.opening) == len(r.success_flags) == len(r.tcp) == r.steps + 1
    assert len(r.targets) == r.steps
    assert r.success_flags[-1] and not any(r.success_flags[:-1])
    assert r.opening[-1] >= (0.15 if task == "PullDrawer" else np.deg2rad(30)) - 1e-9
    assert np.all(np.isfinite(np.asarray(r.joints)))
    # chunks as TCP paths: n_action = 8 by default
    assert r.n_chunks == len(r.chunks) == int(np.ceil(r.steps / 8))
    assert all(np.asarray(c.tcp).shape == (8, 3) for c in r.chunks)
    # progress: one rollout update per step, then done with the result
    roll = [u for u in updates if u.phase == "rollout"]
    assert [u.step for u in roll] == list(range(1, r.steps + 1))
    assert sum(u.chunk is not None for u in roll) == r.n_chunks
    assert updates[-1].phase == "done" and updates[-1].result is r
    # ground truth is reported; the oracle gets no affordance
    assert np.asarray(r.gt_trajectory).shape == (8, 3) and r.affordance_source == "none"


@pytest.mark.parametrize("kind", ["wrong", "hold"])
def test_wrong_controllers_fail(kind):
    r = run_episode(_spec(max_steps=200), PolicySource(kind=kind), PHYS)
    assert r.error is None, r.error
    assert not r.success and r.success_step is None and r.steps == 200
    assert r.final_opening < 0.05 and not r.grasped


def test_deterministic_and_json_roundtrip():
    s = _spec("OpenDoor", level="hard", seed=5, max_steps=60)
    a = run_episode(s, PolicySource(kind="oracle"), PHYS)
    b = run_episode(s, PolicySource(kind="oracle"), PHYS)
    assert a.outcome() == b.outcome()
    assert a.joints == b.joints
    d = json.loads(json.dumps(a.to_dict(trace=True)))
    back = EpisodeResult.from_dict(d)
    assert back.spec == s and back.success == a.success and back.joints == a.joints
    assert len(back.chunks) == len(a.chunks)
    other = run_episode(dataclasses.replace(s, seed=6), PolicySource(kind="oracle"), PHYS)
    assert other.joints[0] != a.joints[0]  # a different seed draws different robot noise


def test_object_position_override_and_given_affordance():
    s = _spec(max_steps=8)
    base = run_episode(s, PolicySource(kind="hold"), PHYS)
    moved = run_episode(dataclasses.replace(s, object_xy=(1.0, 0.3)), PolicySource(kind="hold"), PHYS)
    shift = np.asarray(moved.gt_contact) - np.asarray(base.gt_contact)
    assert abs(shift[2]) < 1e-9 and np.linalg.norm(shift[:2]) > 0.2  # the object really moved
    # a given (user-corrected) affordance reaches the result unchanged; the error vs ground truth is reported
    c = np.asarray(base.gt_contact) + [0.0, 0.02, 0.0]
    t = np.asarray(base.gt_trajectory) + [0.0, 0.02, 0.0]
    from afford_studio.eval.controllers import PlanController, hold_plan

    ctrl = PlanController(hold_plan, 8, "hold-aff", uses_affordance=True)
    r = run_episode(s.with_affordance(c, t), ctrl, PHYS)
    assert r.error is None, r.error
    assert r.affordance_source == "given"
    np.testing.assert_allclose(r.contact, c)
    assert r.contact_error == pytest.approx(0.02, abs=1e-9)


def test_should_stop_and_errors_become_results():
    n = {"k": 0}

    def stop():
        n["k"] += 1
        return n["k"] >= 5

    r = run_episode(_spec(), PolicySource(kind="oracle"), PHYS, should_stop=stop)
    assert r.steps == 5 and not r.success and r.error == "stopped by the caller"
    bad = run_episode(_spec(affordance="given"), PolicySource(kind="hold"), PHYS)  # hold ignores affordances
    assert bad.error is None
    r2 = run_episode(dataclasses.replace(_spec(), category="no_such_category"), PolicySource(kind="oracle"), PHYS)
    assert r2.error and not r2.success
    r3 = run_episode(_spec(), PolicySource(kind="checkpoint", path="/nonexistent/run"), PHYS)
    assert r3.error and "/nonexistent/run" in r3.error and not r3.success and r3.steps == 0


@pytest.mark.render
def test_fast_path_gives_the_reference_paths_oracle_outcomes_and_joints(render_ok):
    """For fixed seeds the fast path (scenes on one kept renderer, run back to back on different objects and
    tasks) gives exactly the reference path's outcomes and joint traces (each episode there builds its
    scene from nothing and observes through the capture camera)."""
    from afford_studio.eval.resources import RolloutResources

    specs = [_spec("PullDrawer", level="median", seed=3), _spec("OpenDoor", split="unseen_instance", level="hard", seed=4),
             _spec("PullDrawer", split="unseen_category", level="easy", seed=5)]
    fast, ref = RunOptions(), RunOptions(fast=False)
    with RolloutResources() as res:
        got = [run_episode(s, PolicySource(kind="oracle"), fast, resources=res) for s in specs]
        assert res.scenes.built == 1 and res.scenes.reused == len(specs) - 1  # one renderer for all
    want = [run_episode(s, PolicySource(kind="oracle"), ref, resources=RolloutResources()) for s in specs]
    for a, b in zip(got, want):
        assert a.error is None and b.error is None, (a.error, b.error)
        assert a.outcome() == b.outcome()
        assert a.joints == b.joints and a.targets == b.targets
    assert got[0].success and got[1].success


def test_observation_resolution_follows_the_checkpoint_config():
    """A checkpoint says which camera made its training clouds; one that says nothing was trained on 640x480
    (the only camera then); RunOptions can override it; the scripted controllers need no clouds."""
    from afford_studio.eval.controllers import PlanController, checkpoint_obs_resolution, hold_plan
    from afford_studio.eval.runner import observation_resolution
    from afford_studio.policy.config import PolicyConfig

    legacy = PolicyConfig.from_dict({k: v for k, v in PolicyConfig().to_dict().items() if k != "obs_resolution"})
    assert legacy.obs_resolution is None and checkpoint_obs_resolution(legacy) == (640, 480)
    cfg = PolicyConfig.from_dict({**PolicyConfig().to_dict(), "obs_resolution": [320, 240]})
    assert checkpoint_obs_resolution(cfg) == (320, 240)

    class Ctrl:
        obs_resolution = (320, 240)

    assert observation_resolution(Ctrl(), RunOptions()) == (320, 240)
    assert observation_resolution(Ctrl(), RunOptions(obs_resolution=(640, 480))) == (640, 480)
    assert PlanController(hold_plan).needs_points is False


def test_shipped_checkpoints_record_no_resolution_and_are_observed_at_640x480():
    import json
    from pathlib import Path

    from afford_studio.eval.controllers import checkpoint_obs_resolution
    from afford_studio.policy.config import PolicyConfig

    for task in ("PullDrawer", "OpenDoor"):
        d = json.loads((Path(__file__).resolve().parents[1] / "checkpoints" / task / "policy.json").read_text())
        assert checkpoint_obs_resolution(PolicyConfig.from_dict(d["config"])) == (640, 480)
