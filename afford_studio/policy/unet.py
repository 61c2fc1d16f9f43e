"""1D temporal conditional U-Net with FiLM, following the design of Diffusion Policy's ConditionalUnet1D.

The noisy action sequence (B, T, D) is treated as D channels over T time steps. Every residual block gets
a FiLM modulation (per-channel scale and bias) computed from ``cond = [step embedding, global condition]``.
Down path: per level two residual blocks then a stride-2 conv (none after the last level); two middle
blocks; up path mirrors it with skip connections and transposed convs.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


class TemporalConv(nn.Conv1d):
    """``nn.Conv1d`` (same parameters and state_dict) with a fast path for small inputs.

    At batch 1 PyTorch's CPU conv falls back to an im2col + GEMM whose layout (C_out x C_in k) @ (C_in k x T)
    with T = 4..16 is several times slower than the transposed product on this hardware. For small inputs
    (B * T <= ``SMALL``; the sampler's batch-1 case), and stride 1 with "same" padding, the conv is computed
    as ``unfold(x)^T @ W^T`` instead; larger inputs (training batches) and small kernels (fewer than
    ``MIN_WEIGHTS`` weights, where the stock kernel is faster) use the stock kernel.
    """

    SMALL = 256
    MIN_WEIGHTS = 32768

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, C_in, T) -> (B, C_out, T)
        B, C, T = x.shape
        k = self.kernel_size[0]
        if B * T > self.SMALL or self.weight.numel() < self.MIN_WEIGHTS or self.stride[0] != 1 or self.groups != 1 or self.padding[0] != k // 2 or x.is_cuda:
            return super().forward(x)
        p = k // 2
        xp = F.pad(x, (p, p)) if p else x
        cols = xp.unfold(2, k, 1).permute(0, 2, 1, 3).reshape(B * T, C * k)  # (B T, C_in k)
        out = F.linear(cols, self.weight.reshape(self.out_channels, C * k), self.bias)  # (B T, C_out)
        return out.reshape(B, T, self.out_channels).transpose(1, 2)


class StepEmbedding(nn.Module):
    """Sinusoidal embedding of the diffusion timestep followed by an MLP (dim -> 4 dim -> dim, Mish)."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim
        half = dim // 2
        freq = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / (half - 1))
        self.register_buffer("freq", freq, persistent=False)
        self.mlp = nn.Sequential(nn.Linear(dim, 4 * dim), nn.Mish(), nn.Linear(4 * dim, dim))

    def forward(self, t: torch.Tensor) -> torch.Tensor:  # t (B,) -> (B, dim)
        arg = t.float()[:, None] * self.freq[None]
        return self.mlp(torch.cat([arg.sin(), arg.cos()], dim=-1))


class ConvBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish, length-preserving."""

    def __init__(self, c_in: int, c_out: int, kernel: int, groups: int):
        super().__init__()
        self.net = nn.Sequential(
            TemporalConv(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(groups, c_out), nn.Mish()
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, C_in, T) -> (B, C_out, T)
        return self.net(x)


class FiLMResBlock(nn.Module):
    """Two conv blocks; the first one's output is FiLM-modulated by the condition; 1x1 conv residual."""

    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel: int, groups: int):
        super().__init__()
        self.block1 = ConvBlock(c_in, c_out, kernel, groups)
        self.block2 = ConvBlock(c_out, c_out, kernel, groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.skip = TemporalConv(c_in, c_out, 1) if c_in != c_out else nn.Identity()
        self.c_out = c_out

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """x (B, C_in, T); film (B, 2 C_out, 1) = ``self.film(cond)[:, :, None]`` -> (B, C_out, T)."""
        h = self.block1(x)
        scale, bias = film.chunk(2, dim=1)  # (B, C_out, 1) each
        h = scale * h + bias
        h = self.block2(h)
        return h + self.skip(x)


class ConditionalUnet1D(nn.Module):
    """eps_theta(a^k, k, global_cond): (B, T, D) -> (B, T, D)."""

    def __init__(
        self,
        input_dim: int,
        global_cond_dim: int,
        down_dims: tuple[int, ...] = (256, 512, 1024),
        step_embed_dim: int = 128,
        kernel: int = 5,
        groups: int = 8,
    ):
        super().__init__()
        self.step_embed = StepEmbedding(step_embed_dim)
        cond_dim = step_embed_dim + global_cond_dim
        dims = [input_dim, *down_dims]
        pairs = list(zip(dims[:-1], dims[1:]))

        self.down = nn.ModuleList()
        for i, (ci, co) in enumerate(pairs):
            last = i == len(pairs) - 1
            self.down.append(
                nn.ModuleList(
                    [
                        FiLMResBlock(ci, co, cond_dim, kernel, groups),
                        FiLMResBlock(co, co, cond_dim, kernel, groups),
                        nn.Conv1d(co, co, 3, stride=2, padding=1) if not last else nn.Identity(),
                    ]
                )
            )
        mid = down_dims[-1]
        self.mid = nn.ModuleList(
            [FiLMResBlock(mid, mid, cond_dim, kernel, groups), FiLMResBlock(mid, mid, cond_dim, kernel, groups)]
        )
        self.up = nn.ModuleList()
        for ci, co in reversed(pairs[1:]):  # one upsampling per downsampling
            self.up.append(
                nn.ModuleList(
                    [
                        FiLMResBlock(2 * co, ci, cond_dim, kernel, groups),
                        FiLMResBlock(ci, ci, cond_dim, kernel, groups),
                        nn.ConvTranspose1d(ci, ci, 4, stride=2, padding=1),
                    ]
                )
            )
        first = down_dims[0]
        self.out = nn.Sequential(ConvBlock(first, first, kernel, groups), TemporalConv(first, input_dim, 1))

    def res_blocks(self) -> list[FiLMResBlock]:
        """All FiLM residual blocks in forward order."""
        blocks: list[FiLMResBlock] = []
        for res1, res2, _ in self.down:
            blocks += [res1, res2]
        blocks += list(self.mid)
        for res1, res2, _ in self.up:
            blocks += [res1, res2]
        return blocks

    def film(self, timestep: torch.Tensor | int, global_cond: torch.Tensor) -> list[torch.Tensor]:
        """FiLM parameters of every block, [(B, 2 C_out, 1)], for timesteps (B,) or a scalar.

        They depend only on (timestep, global condition), so the sampler computes them for all DDIM
        steps at once (one linear per block for the whole sampling run) instead of once per step.
        """
        B = global_cond.shape[0]
        t = torch.as_tensor(timestep, device=global_cond.device)
        if t.ndim == 0:
            t = t.expand(B)
        cond = torch.cat([self.step_embed(t), global_cond], dim=-1)  # (B, cond_dim)
        return [blk.film(cond)[:, :, None] for blk in self.res_blocks()]

    def forward(
        self,
        sample: torch.Tensor,  # (B, T, D)
        timestep: torch.Tensor | int | None,  # (B,) or scalar
        global_cond: torch.Tensor | None,  # (B, global_cond_dim)
        film: list[torch.Tensor] | None = None,  # precomputed ``self.film(timestep, global_cond)``
    ) -> torch.Tensor:  # (B, T, D)
        if film is None:
            film = self.film(timestep, global_cond)
        it = iter(film)
        x = sample.transpose(1, 2)  # (B, D, T)
        skips = []
        for res1, res2, down in self.down:
            x = res2(res1(x, next(it)), next(it))
            skips.append(x)
            x = down(x)
        for res in self.mid:
            x = res(x, next(it))
        for res1, res2, up in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = res2(res1(x, next(it)), next(it))
            x = up(x)
        return self.out(x).transpose(1, 2)
