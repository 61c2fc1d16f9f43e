"""The policy overfits a tiny synthetic dataset: the diffusion loss falls by at least 10x (noise or sample
prediction), and a sample-prediction policy trained on one episode reproduces its actions when sampled."""

from __future__ import annotations

import pytest
import torch

from afford_studio.policy.config import tiny_config
from afford_studio.policy.synthetic import write_synthetic_zarr
from afford_studio.policy.train import _Trainer, evaluate_loss


@pytest.mark.slow  # ~27 s each on 2 shared cores (400 training steps)
@pytest.mark.parametrize("prediction_type", ["epsilon", "sample"])
def test_overfits_tiny_dataset(tmp_path, prediction_type):
    data = {"one": write_synthetic_zarr(tmp_path / "one.zarr", n_episodes=1, n_points=32, seed=1)}
    cfg = tiny_config(
        n_points=32, lr=2e-3, max_steps=500, warmup_steps=20, batch_size=16, down_dims=(64, 128),
        traj_dropout=0.0, grad_clip=None, prediction_type=prediction_type,
    )
    tr = _Trainer(cfg, data["one"], tmp_path, "cpu", progress=False)
    # loss on every window with fixed noise/timestep draws, before vs after (~25 windows, 500 steps)
    before = evaluate_loss(tr.policy, tr.ds, repeats=8, seed=123)
    for _ in range(cfg.max_steps):
        tr.train_step()
    after = evaluate_loss(tr.policy, tr.ds, repeats=8, seed=123)
    assert before / after >= 10.0, (before, after)
    first, last = sum(tr.losses[:10]) / 10, sum(tr.losses[-50:]) / 50
    assert first / last >= 8.0, (first, last)


@pytest.mark.slow  # ~26 s on 2 shared cores
def test_sample_prediction_reproduces_training_actions(tmp_path):
    """Sampled chunks (eta = 0 DDIM) of a policy fitted to one episode land on that episode's actions, measured
    where it matters: the TCP positions of the executed steps (joint space -> FK)."""
    import numpy as np

    from afford_studio.robot.panda import Panda

    path = write_synthetic_zarr(tmp_path / "one.zarr", n_episodes=1, n_points=32, seed=1)
    cfg = tiny_config(n_points=32, lr=2e-3, max_steps=600, warmup_steps=20, batch_size=16, down_dims=(64, 128),
                      traj_dropout=0.0, grad_clip=None, prediction_type="sample")
    tr = _Trainer(cfg, path, tmp_path / "run", "cpu", progress=False)
    for _ in range(cfg.max_steps):
        tr.train_step()
    panda, s = Panda(), cfg.n_obs - 1
    idx = torch.arange(0, len(tr.ds), 3)
    b = tr.ds.batch(idx)
    pred = tr.policy.predict(b["obs"], b["affordance"], seed=0).action  # (B, n_action, 9)
    gt = b["action"][:, s : s + cfg.n_action]
    P, _ = panda.fk_pos_jac_batch(pred.reshape(-1, 9).double().numpy())
    G, _ = panda.fk_pos_jac_batch(gt.reshape(-1, 9).double().numpy())
    spread = np.linalg.norm(G - G.mean(0), axis=1).mean()  # how far apart the episode's TCP targets are
    err = np.linalg.norm(P - G, axis=1).mean()
    assert err < 0.25 * spread, (err, spread)
