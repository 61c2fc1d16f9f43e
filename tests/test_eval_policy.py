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


def test_batched_episode_is_independent_of_its_batch_mates(tiny_run):
    """Sub-scenes with batched policy calls: an episode's result is a function of its spec and the slot
    count only (the same with other batch mates, in another slot, or with its slot mates gone), its noise
    is its own generator's, and one slot is exactly ``run_episode``. Against ``run_episode`` a batch of 2
    changes only the rounding of the network's products (the first chunk, on identical observations)."""
    from afford_studio.eval.resources import RolloutResources
    from afford_studio.eval.runner import run_episode_batch

    src = PolicySource(kind="checkpoint", path=str(tiny_run), guidance="on")
    specs = make_specs("PullDrawer", "seen_instance", "easy", 3, seed=5, affordance="gt", max_steps=12)
    a, b, c = specs
    opts = RunOptions(threads=1)
    with RolloutResources() as res:
        ab = run_episode_batch([a, b], src, opts, slots=2, resources=res)
        ca = run_episode_batch([c, a], src, opts, slots=2, resources=res)
        a_only = run_episode_batch([a], src, opts, slots=2, resources=res)
        one_slot = run_episode_batch([a, b], src, opts, slots=1, resources=res)
        alone = [run_episode(s, src, opts, resources=res) for s in (a, b)]
        assert res.scenes.built == 2  # two sub-scenes, each on its own kept renderer, reused after
    for r in ab + ca + a_only + one_slot + alone:
        assert r.error is None, r.error
    first = ab[0]
    assert first.steps == 12 and first.n_chunks == 3
    for other in (ca[1], a_only[0]):
        assert other.joints == first.joints and other.targets == first.targets
        assert [ch.tcp_full for ch in other.chunks] == [ch.tcp_full for ch in first.chunks]
    assert ab[1].targets != first.targets  # batch mates do not share noise
    for x, y in zip(one_slot, alone):  # one slot = the unbatched runner, exactly
        assert x.joints == y.joints and x.targets == y.targets
    assert np.allclose(ab[0].chunks[0].tcp_full, alone[0].chunks[0].tcp_full, atol=1e-5)


def test_per_row_generators_give_each_row_its_own_noise(tiny_run):
    import torch

    from afford_studio.policy import load_policy

    pol = load_policy(str(tiny_run))
    rng = np.random.default_rng(0)
    cfg = pol.cfg
    obs = {"point_cloud": rng.random((2, cfg.n_obs, cfg.n_points, 3)).astype(np.float32),
           "state": rng.random((2, cfg.n_obs, cfg.state_dim)).astype(np.float32)}
    aff = {"contact": rng.random((2, 3)).astype(np.float32), "trajectory": rng.random((2, cfg.traj_len, 3)).astype(np.float32)}
    both = pol.predict(obs, aff, generator=[torch.Generator().manual_seed(7), torch.Generator().manual_seed(8)])
    row1 = pol.predict({k: v[1:] for k, v in obs.items()}, {k: v[1:] for k, v in aff.items()},
                       generator=torch.Generator().manual_seed(8))
    assert torch.allclose(both.action_full[1], row1.action_full[0], atol=1e-5)
    with pytest.raises(ValueError, match="1 generators for a batch of 2"):
        pol.predict(obs, aff, generator=[torch.Generator().manual_seed(7)])


def test_handle_roll_on_a_world_frame_checkpoint_is_one_line_and_exit_2(tiny_run, tmp_path, capsys):
    """The tiny checkpoint is the paper's world frame: --handle-roll on is refused before any episode runs,
    naming the checkpoint and its frame; auto (the default) and off run it unturned."""
    from afford_studio.cli import main
    from afford_studio.eval.controllers import load_checkpoint

    out = tmp_path / "e.json"
    with pytest.raises(SystemExit) as ei:
        main(["eval", "--task", "PullDrawer", "--checkpoint", str(tiny_run), "--affordance", "gt", "--episodes", "1",
              "--handle-roll", "on", "--json", str(out), "--no-progress"])
    assert ei.value.code == 2 and not out.exists()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--handle-roll on needs a contact-frame checkpoint; this one's frame is 'world'" in err[0]
    assert str(tiny_run) in err[0]
    for mode in ("auto", "off"):
        assert load_checkpoint(str(tiny_run), "cpu", mode).layout.handle_roll is False
