"""DDIM schedule arithmetic, computed from a diffusers ``DDIMScheduler``'s ``alphas_cumprod``.

Stock diffusers' ``DDIMScheduler.step`` returns neither the DDIM mean nor sigma, which the guided (DSG)
update needs, so the sampler here does the DDIM step itself (formulas (12) and (16) of the DDIM paper,
exactly as ``DDIMScheduler.step`` with ``use_clipped_model_output=False``):

    a0_hat  = clip((a_k - sqrt(1 - ab_k) eps) / sqrt(ab_k), -1, 1)
    sigma_k = eta * sqrt((1 - ab_prev) / (1 - ab_k)) * sqrt(1 - ab_k / ab_prev)
    mu      = sqrt(ab_prev) a0_hat + sqrt(1 - ab_prev - sigma_k^2) eps
    a_prev  = mu + sigma_k z

The coefficients are computed in float64 and applied as Python floats. ``ab_prev`` of the last step is
``final_alpha_cumprod`` (1 with ``set_alpha_to_one``), so the last step has sigma = 0 and returns a0_hat.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from diffusers import DDIMScheduler

from afford_studio.policy.config import PolicyConfig


def make_scheduler(cfg: PolicyConfig) -> DDIMScheduler:
    """The DDIM scheduler of Diffusion Policy / DP3 / the AffordDP release, with ``cfg``'s settings."""
    return DDIMScheduler(
        num_train_timesteps=cfg.train_timesteps,
        beta_schedule=cfg.beta_schedule,
        clip_sample=cfg.clip_sample,
        set_alpha_to_one=True,
        steps_offset=0,
        prediction_type=cfg.prediction_type,
    )


@dataclass(frozen=True)
class DDIMStep:
    """Coefficients of one DDIM step from train timestep ``t`` to ``t_prev`` (eta = 1 sigma)."""

    t: int
    t_prev: int
    alpha_bar: float
    alpha_bar_prev: float
    sigma: float  # eta = 1 standard deviation sigma_k

    @property
    def sqrt_ab(self) -> float:
        return math.sqrt(self.alpha_bar)

    @property
    def sqrt_1m_ab(self) -> float:
        return math.sqrt(1.0 - self.alpha_bar)

    def mean_coeffs(self, eta: float) -> tuple[float, float, float]:
        """(c_x0, c_eps, std) with mu = c_x0 a0_hat + c_eps eps and std = eta sigma_k."""
        std = eta * self.sigma
        return math.sqrt(self.alpha_bar_prev), math.sqrt(max(0.0, 1.0 - self.alpha_bar_prev - std * std)), std


def ddim_steps(scheduler: DDIMScheduler, n_steps: int) -> list[DDIMStep]:
    """The ``n_steps`` DDIM steps (noisiest first) as ``scheduler.set_timesteps`` lays them out."""
    scheduler.set_timesteps(n_steps)
    ab = scheduler.alphas_cumprod.double()
    final = float(scheduler.final_alpha_cumprod)
    ratio = scheduler.config.num_train_timesteps // n_steps
    steps = []
    for t in scheduler.timesteps.tolist():
        t_prev = t - ratio
        a = float(ab[t])
        ap = float(ab[t_prev]) if t_prev >= 0 else final
        var = (1.0 - ap) / (1.0 - a) * (1.0 - a / ap)
        steps.append(DDIMStep(int(t), int(t_prev), a, ap, math.sqrt(max(0.0, var))))
    return steps


def x0_and_eps(sample: torch.Tensor, out: torch.Tensor, step: DDIMStep, prediction_type: str, clip: bool,
               straight_through: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """(a0_hat, eps), both (B, T, D), from the network output ``out`` as ``DDIMScheduler.step`` derives them:
    epsilon prediction: eps = out, a0_hat from it; sample prediction: a0_hat = out, eps from the unclipped
    a0_hat. The clip of a0_hat to [-1, 1] is straight-through (identity gradient) when asked."""
    if prediction_type == "epsilon":
        eps = out
        x0 = (sample - step.sqrt_1m_ab * eps) / step.sqrt_ab
    else:
        x0 = out
        eps = (sample - step.sqrt_ab * x0) / step.sqrt_1m_ab
    if clip:
        x0 = x0 + (x0.clamp(-1.0, 1.0) - x0).detach() if straight_through else x0.clamp(-1.0, 1.0)
    return x0, eps


def ddim_mean(x0: torch.Tensor, eps: torch.Tensor, step: DDIMStep, eta: float) -> tuple[torch.Tensor, float]:
    """The DDIM mean mu (B, T, D) and the std (eta sigma_k) of the step."""
    c_x0, c_eps, std = step.mean_coeffs(eta)
    return c_x0 * x0 + c_eps * eps, std
