"""The policy layer: AffordDP's affordance-conditioned point-cloud diffusion policy (and its ablations).

Public API: ``PolicyConfig``/``GuidanceConfig``/``preset`` (config), ``AffordancePolicy``/``PredictResult``/
``SampleTrace`` (policy), ``WindowDataset`` (dataset), ``train_policy`` (train), ``load_policy``/
``CheckpointError`` (checkpoint). Submodules are imported lazily so ``import afford_studio.policy`` is cheap.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "PolicyConfig": "config",
    "GuidanceConfig": "config",
    "preset": "config",
    "tiny_config": "config",
    "AffordancePolicy": "policy",
    "PredictResult": "policy",
    "SampleTrace": "policy",
    "WindowDataset": "dataset",
    "train_policy": "train",
    "TrainResult": "train",
    "load_policy": "checkpoint",
    "CheckpointError": "checkpoint",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"afford_studio.policy.{_EXPORTS[name]}"), name)
    raise AttributeError(name)
