"""Affordance transfer inside the rollout runner: the first rendered frame goes through the memory's
TransferPipeline and the transferred (contact, trajectory) reach the controller and the result."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from afford_studio.eval.controllers import PlanController, hold_plan
from afford_studio.eval.episode import RunOptions
from afford_studio.eval.runner import make_specs, run_episode


@pytest.fixture(scope="module")
def memory_dir(tmp_path_factory, render_ok):
    from afford_studio.affordance.memory import AffordanceMemory
    from afford_studio.sim.tasks import render_task_scene

    root = tmp_path_factory.mktemp("mem") / "memory"
    mem = AffordanceMemory(root)
    ts = render_task_scene("PullDrawer", "drawer_cabinet", 0, level="easy", noise_seed=123)
    mem.add("PullDrawer", ts.contact, ts.trajectory, ts.scene, category="drawer_cabinet",
            object_id=ts.entry.object_id, split=ts.entry.split, part=ts.entry.part, origin="test", entry_id="src0")
    return root


@pytest.mark.slow  # two scene renders + the transfer models: ~40 s on 2 idle cores (~2 s with warm caches)
def test_transfer_feeds_the_controller(memory_dir):
    seen = {}

    class Probe(PlanController):
        def reset(self, env, affordance, seed):
            seen["affordance"] = affordance
            super().reset(env, affordance, seed)

    ctrl = Probe(hold_plan, 8, "probe", uses_affordance=True)
    spec = dataclasses.replace(make_specs("PullDrawer", "seen_instance", "easy", 1, seed=7)[0], max_steps=2)
    assert spec.affordance == "transfer" and spec.category == "drawer_cabinet" and spec.instance == 0
    r = run_episode(spec, ctrl, RunOptions(memory=str(memory_dir)))
    assert r.error is None, r.error
    assert r.affordance_source == "transfer" and r.transfer.get("source") == "src0"
    c = np.asarray(seen["affordance"]["contact"])
    np.testing.assert_allclose(r.contact, c)
    assert np.asarray(seen["affordance"]["trajectory"]).shape == (8, 3)
    # same object, 1 cm noise: the transferred contact lands near the true handle
    assert r.contact_error is not None and r.contact_error < 0.08, r.contact_error
    assert r.timings["affordance"] > 0, r.timings
