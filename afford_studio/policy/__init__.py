"""The policy layer: AffordDP's affordance-conditioned point-cloud diffusion policy (and its ablations).

Public API: ``PolicyConfig``/``GuidanceConfig``/``ExecutionConfig``/``preset`` (config), ``AffordancePolicy``/``PredictResult``/
``SampleTrace`` (policy), ``train_policy`` (train), ``load_policy``/``CheckpointError`` (checkpoint); the
training windows are ``afford_studio.data.dataset.WindowDataset``. Submodules are imported lazily so
``import afford_studio.policy`` is cheap.

Typical use::

    policy = load_policy("runs/opendoor_afforddp", variant="afforddp")      # EMA weights, eval mode
    out = policy.predict(obs, affordance, guidance=policy.cfg.default_guidance(), seed=0)
    out.action  # (B, n_action, 9) absolute joint targets to execute

For a like-for-like guidance ablation compare ``GuidanceConfig(enabled=False)`` (the same eta = 1
sampler and random stream) with a guided ``GuidanceConfig``; ``guidance=None`` is DP3's eta = 0 DDIM.
``predict(..., execution=ExecutionConfig(...))`` sets how the drawn sample becomes joint targets (the IK's
``reach`` mode for TCP actions, a path policy's held-gripper ``path_progress``), whatever the sampler.
On a shared CPU use ``torch.set_num_threads(1)``: at batch 1 a second thread gains nothing and, under
competing load, OpenMP waiting made 2-thread sampling 5-10x slower here.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "PolicyConfig": "config",
    "GuidanceConfig": "config",
    "ExecutionConfig": "config",
    "preset": "config",
    "tiny_config": "config",
    "AffordancePolicy": "policy",
    "PredictResult": "policy",
    "SampleTrace": "policy",
    "train_policy": "train",
    "TrainResult": "train",
    "evaluate_loss": "train",
    "load_policy": "checkpoint",
    "CheckpointError": "checkpoint",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"afford_studio.policy.{_EXPORTS[name]}"), name)
    raise AttributeError(name)
