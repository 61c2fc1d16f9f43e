"""Observation and affordance encoders (docs/method.md, section 5) and the global-condition builder.

Per observation step: DP3 point feature (64) + state feature (64) + contact feature (64) + trajectory
feature (64) = 256 for ``afforddp``; ablations drop the affordance parts. The affordance features are the
same for every observation step (the affordance is per episode). The per-step features are flattened over
the ``n_obs`` steps into the U-Net's global condition.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from afford_studio.policy.config import PolicyConfig


def mlp(dims: list[int], act: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    """Linear layers ``dims[0] -> ... -> dims[-1]`` with ``act`` between them (none after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2:
            layers.append(act())
    return nn.Sequential(*layers)


class DP3PointEncoder(nn.Module):
    """DP3's point encoder: per-point MLP 3->64->128->256 (LayerNorm + ReLU), max-pool, Linear + LayerNorm."""

    def __init__(self, out_dim: int = 64, widths: tuple[int, ...] = (64, 128, 256)):
        super().__init__()
        layers: list[nn.Module] = []
        d = 3
        for w in widths:
            layers += [nn.Linear(d, w), nn.LayerNorm(w), nn.ReLU()]
            d = w
        self.point_mlp = nn.Sequential(*layers)
        self.proj = nn.Sequential(nn.Linear(d, out_dim), nn.LayerNorm(out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:  # points (..., N, 3) -> (..., out_dim)
        h = self.point_mlp(points)  # (..., N, 256)
        h = h.max(dim=-2).values  # (..., 256)
        return self.proj(h)


def sinusoidal_table(n: int, dim: int) -> torch.Tensor:
    """Fixed sinusoidal position table (n, dim) of "Attention is all you need"."""
    pos = torch.arange(n, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    table = torch.zeros(n, dim)
    table[:, 0::2] = torch.sin(pos * freq)
    table[:, 1::2] = torch.cos(pos * freq)
    return table


class TrajectoryEncoder(nn.Module):
    """Transformer encoder over the trajectory waypoints with a learned [CLS] token.

    Width 64, 4 heads, 4 layers, feed-forward x4, pre-norm, GELU, dropout 0.1, sinusoidal (or learned)
    positions over [CLS] + L points; the output is the final-LayerNorm'd [CLS] token.
    """

    def __init__(
        self,
        traj_len: int = 8,
        width: int = 64,
        heads: int = 4,
        layers: int = 4,
        dropout: float = 0.1,
        positions: str = "sinusoidal",
    ):
        super().__init__()
        self.inp = nn.Linear(3, width)
        self.cls = nn.Parameter(torch.zeros(1, 1, width))
        nn.init.normal_(self.cls, std=0.02)
        if positions == "sinusoidal":
            self.register_buffer("pos", sinusoidal_table(traj_len + 1, width)[None], persistent=False)
        elif positions == "learned":
            self.pos = nn.Parameter(torch.zeros(1, traj_len + 1, width))
            nn.init.normal_(self.pos, std=0.02)
        else:
            raise ValueError(f"unknown trajectory position encoding {positions!r}")
        layer = nn.TransformerEncoderLayer(
            d_model=width,
            nhead=heads,
            dim_feedforward=4 * width,
            dropout=dropout,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.encoder = nn.TransformerEncoder(layer, num_layers=layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(width)

    def forward(self, traj: torch.Tensor) -> torch.Tensor:  # traj (B, L, 3) -> (B, width)
        h = self.inp(traj)  # (B, L, W)
        h = torch.cat([self.cls.expand(h.shape[0], -1, -1), h], dim=1) + self.pos  # (B, L+1, W)
        h = self.encoder(h)
        return self.norm(h[:, 0])


class ObservationEncoder(nn.Module):
    """Encodes (point cloud, state, affordance) into the U-Net's flattened global condition."""

    def __init__(self, cfg: PolicyConfig):
        super().__init__()
        self.cfg = cfg
        self.points = DP3PointEncoder(cfg.point_feat)
        self.state = mlp([cfg.net_state_dim, 64, cfg.state_feat])
        self.contact = mlp([3, 64, cfg.contact_feat]) if cfg.use_contact else None
        self.traj = (
            TrajectoryEncoder(
                cfg.traj_len, cfg.traj_feat, cfg.traj_heads, cfg.traj_layers, cfg.traj_dropout, cfg.traj_positions
            )
            if cfg.use_traj
            else None
        )

    def forward(
        self,
        point_cloud: torch.Tensor,  # (B, n_obs, N, 3)
        state: torch.Tensor,  # (B, n_obs, net_state_dim), normalized (policy layout)
        contact: torch.Tensor | None = None,  # (B, 3)
        trajectory: torch.Tensor | None = None,  # (B, L, 3)
    ) -> torch.Tensor:  # (B, n_obs * obs_feat_dim)
        B, T = point_cloud.shape[:2]
        feats = [self.points(point_cloud), self.state(state)]  # (B, T, 64) each
        if self.contact is not None:
            if contact is None:
                raise ValueError(f"variant {self.cfg.variant!r} needs affordance['contact'] (B, 3)")
            feats.append(self.contact(contact)[:, None].expand(B, T, -1))
        if self.traj is not None:
            if trajectory is None:
                raise ValueError(f"variant {self.cfg.variant!r} needs affordance['trajectory'] (B, {self.cfg.traj_len}, 3)")
            feats.append(self.traj(trajectory)[:, None].expand(B, T, -1))
        return torch.cat(feats, dim=-1).reshape(B, -1)
