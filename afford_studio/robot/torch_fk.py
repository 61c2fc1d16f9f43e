"""Differentiable, batched TCP forward kinematics for torch.

The forward pass runs pinocchio FK row by row; the backward pass multiplies the incoming gradient by
pinocchio's analytic position Jacobian, so guidance can differentiate TCP positions of predicted joint
actions without a torch re-implementation of the kinematic chain.
"""

from __future__ import annotations

import numpy as np
import torch
from jaxtyping import Float

from afford_studio.robot.panda import NQ, thread_panda


class _TcpFK(torch.autograd.Function):
    @staticmethod
    def forward(ctx, q: torch.Tensor, base: torch.Tensor):  # q: (B, 9), base: (4, 4)
        panda = thread_panda(base.detach().cpu().numpy())
        P, J = panda.fk_pos_jac_batch(q.detach().cpu().double().numpy())
        ctx.save_for_backward(torch.from_numpy(J).to(q.device, q.dtype))
        return torch.from_numpy(P).to(q.device, q.dtype)  # (B, 3)

    @staticmethod
    def backward(ctx, grad_p: torch.Tensor):  # grad_p: (B, 3)
        (J,) = ctx.saved_tensors  # (B, 3, 9)
        grad_q = torch.einsum("bi,bij->bj", grad_p, J)
        return grad_q, None


def tcp_positions(q: Float[torch.Tensor, "*batch nq"],
                  base_pose: Float[np.ndarray, "4 4"] | Float[torch.Tensor, "4 4"] | None = None
                  ) -> Float[torch.Tensor, "*batch 3"]:
    """TCP positions (..., 3) in the world for joint vectors q (..., 9); differentiable w.r.t. q."""
    if q.shape[-1] != NQ:
        raise ValueError(f"tcp_positions expects (..., {NQ}) joints, got {tuple(q.shape)}")
    base = torch.eye(4, dtype=torch.float64) if base_pose is None else torch.as_tensor(base_pose, dtype=torch.float64)
    flat = q.reshape(-1, NQ)
    out = _TcpFK.apply(flat, base)
    return out.reshape(*q.shape[:-1], 3)
