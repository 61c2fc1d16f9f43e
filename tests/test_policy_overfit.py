"""The policy overfits a tiny synthetic dataset: the noise-prediction loss falls by at least 10x."""

from __future__ import annotations

import pytest
import torch

from afford_studio.policy.config import tiny_config
from afford_studio.policy.synthetic import write_synthetic_zarr
from afford_studio.policy.train import _Trainer, evaluate_loss


def test_overfits_tiny_dataset(tmp_path):
    data = {"one": write_synthetic_zarr(tmp_path / "one.zarr", n_episodes=1, n_points=32, seed=1)}
    cfg = tiny_config(
        n_points=32, lr=2e-3, max_steps=500, warmup_steps=20, batch_size=16, down_dims=(64, 128),
        traj_dropout=0.0, grad_clip=None,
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
