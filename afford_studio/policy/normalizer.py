"""Per-dimension min-max normalization to [-1, 1], stored as buffers inside the policy's state_dict.

``y = x * scale + offset`` per key; fitted from data. Dimensions whose range is below ``eps`` (constant
in the data, e.g. a finger that never moves) get scale 1 and are centred on their value, so they map to
0 instead of blowing up. Keys that were never fitted are identity (the point cloud, and the affordance
unless ``PolicyConfig.normalize_affordance``).
"""

from __future__ import annotations

import torch
from torch import nn


class LinearNormalizer(nn.Module):
    """Named affine normalizers; their parameters are buffers ``<key>.scale`` / ``<key>.offset`` etc."""

    def __init__(self, dims: dict[str, int] | None = None):
        super().__init__()
        self.keys_: list[str] = []
        for key, d in (dims or {}).items():
            self.add_key(key, d)

    def add_key(self, key: str, dim: int) -> None:
        """Register an identity normalizer of width ``dim`` for ``key`` (fit it later)."""
        if "." in key:
            raise ValueError(f"normalizer key {key!r} must not contain '.'")
        mod = nn.Module()
        mod.register_buffer("scale", torch.ones(dim))
        mod.register_buffer("offset", torch.zeros(dim))
        mod.register_buffer("data_min", torch.zeros(dim))
        mod.register_buffer("data_max", torch.zeros(dim))
        mod.register_buffer("fitted", torch.zeros((), dtype=torch.bool))
        self.add_module(key, mod)
        self.keys_.append(key)

    def __contains__(self, key: str) -> bool:
        return key in self.keys_

    @torch.no_grad()
    def fit(self, key: str, data: torch.Tensor, eps: float = 1e-4) -> None:
        """Fit ``key`` from samples ``data`` (..., dim): min-max per last-axis dimension to [-1, 1]."""
        mod = getattr(self, key)
        x = torch.as_tensor(data, dtype=torch.float32).reshape(-1, mod.scale.shape[0])
        lo, hi = x.min(dim=0).values, x.max(dim=0).values
        rng = hi - lo
        flat = rng < eps
        scale = torch.where(flat, torch.ones_like(rng), 2.0 / rng.clamp_min(eps))
        offset = torch.where(flat, -(lo + hi) / 2, -1.0 - scale * lo)
        mod.scale.copy_(scale)
        mod.offset.copy_(offset)
        mod.data_min.copy_(lo)
        mod.data_max.copy_(hi)
        mod.fitted.fill_(True)

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:  # (..., dim) -> (..., dim)
        mod = getattr(self, key)
        return x * mod.scale + mod.offset

    def unnormalize(self, key: str, y: torch.Tensor) -> torch.Tensor:  # (..., dim) -> (..., dim)
        mod = getattr(self, key)
        return (y - mod.offset) / mod.scale

    def is_fitted(self, key: str) -> bool:
        return bool(getattr(self, key).fitted)
