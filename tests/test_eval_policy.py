"""A trained (tiny, synthetic-data) policy checkpoint through the rollout runner and the eval CLI:
loading, n_obs history, n_action chunks, guidance activity recorded per chunk and in the .rrd,
reproducibility from the spec seed."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from afford_studio.eval.episode import PolicySource, RunOptions
from afford_studio.eval.rerun_log import ENTITY, read_rrd, read_scalars
from afford_studio.eval.runner import make_specs, run_episode


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    import torch

    from afford_studio.policy.config import tiny_config
    from afford_studio.policy.synthetic import write_synthetic_zarr
    from afford_studio.policy.train import train_policy

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("policy")
    data = write_synthetic_zarr(root / "syn.zarr", n_episodes=4, n_points=64, seed=0)
    out = root / "run"
    train_policy(tiny_config("afforddp", max_steps=10, checkpoint_every=10), data, out, device="cpu", progress=False)
    return out


def _spec(**kw):
    s = make_specs("PullDrawer", "seen_instance", "easy", 1, seed=2, affordance="gt", max_steps=8)[0]
    return dataclasses.replace(s, **kw)


def test_checkpoint_rollout_with_guidance(tiny_run, tmp_path):
    rrd = tmp_path / "pol.rrd"
    src = PolicySource(kind="checkpoint", path=str(tiny_run), guidance="on", guidance_theta=10.0)  # gate always open
    r = run_episode(_spec(), src, RunOptions(rrd=str(rrd), threads=1))
    assert r.error is None, r.error
    assert r.steps == 8 and r.n_chunks == 2 and len(r.chunks) == 2  # tiny config: n_action 4
    assert all(np.asarray(c.tcp).shape == (4, 3) and np.asarray(c.tcp_full).shape == (8, 3) for c in r.chunks)
    assert r.guidance_chunks == 2 and all(c.guidance_active and c.guided_iterations > 0 for c in r.chunks)
    assert r.affordance_source == "gt" and r.contact_error == pytest.approx(0.0, abs=1e-9)
    assert np.asarray(r.targets).shape == (8, 9)
    s, v = read_scalars(rrd, ENTITY["guidance"])
    assert list(s) == [0, 4] and list(v) == [1.0, 1.0]
    info = read_rrd(rrd)
    assert info["/" + ENTITY["chunk_full"]].rows == 2
    # same spec -> same rollout (sampling noise from the spec seed); physics only to keep this test short
    phys = RunOptions(threads=1, render="off")
    r2a = run_episode(_spec(), src, phys)
    r2b = run_episode(_spec(), src, phys)
    assert r2a.error is None and r2a.joints == r2b.joints and r2a.targets == r2b.targets
    # guidance "none" (eta = 0 DDIM): no guidance recorded, different samples
    r3 = run_episode(_spec(), dataclasses.replace(src, guidance="none"), phys)
    assert r3.error is None and r3.guidance_chunks == 0 and r3.targets != r2a.targets


def test_eval_cli_checkpoint(tiny_run, tmp_path):
    from afford_studio.cli import main

    out = tmp_path / "e.json"
    main(["eval", "--task", "PullDrawer", "--checkpoint", str(tiny_run), "--variant", "afforddp", "--affordance", "gt",
          "--episodes", "1", "--max-steps", "4", "--backend", "serial", "--render", "off", "--json", str(out),
          "--no-progress", "--trace"])
    rep = json.loads(out.read_text())
    assert rep["cell"]["rate"]["n"] == 1 and rep["cell"]["guidance"] == "on"
    ep = rep["episodes"][0]
    assert ep["error"] is None and ep["steps"] == 4 and len(ep["joints"]) == 5 and len(ep["chunks"]) == 1
    with pytest.raises(SystemExit):  # a DP3 label on an AffordDP checkpoint is refused
        main(["eval", "--task", "PullDrawer", "--checkpoint", str(tiny_run), "--variant", "dp3", "--episodes", "1",
              "--json", str(out), "--no-progress"])
