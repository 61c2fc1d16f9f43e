"""Where the policy looks from and what it commands: its observation frame, local view and action space.

AffordDP as published (``PolicyConfig`` defaults, the ``paper`` layout) sees the world frame and commands
absolute joint targets, so a handle 20 cm higher than every demonstrated handle asks the network for
joint configurations it never saw. The ``centric`` layout makes the transferred affordance the origin of
what the policy sees and does (issue 13, levers 1-3):

``frame="contact"``      the point cloud, the TCP position and the trajectory are expressed relative to the
                         contact point ``c`` (the contact itself becomes the origin, so the contact encoder
                         sees zeros), and the state keeps only what does not depend on where the object
                         stands: [TCP - c (3), TCP quaternion (4), finger joints (2)] (9 values; the 7 arm
                         joints are dropped);
``crop_radius=r``        the cloud is cut to the ball of radius ``r`` around ``c`` (the handle's
                         neighbourhood and the gripper once it comes near), from the scene cloud's
                         ``scene_points`` farthest-point samples, keeping the first ``n_points`` inside
                         (a prefix of an FPS set is itself spread out) and repeating them when fewer are
                         inside (the max-pooling point encoder is blind to repeats);
``action_space="tcp"``   the network predicts TCP targets [position (relative to c in the contact frame),
                         6D rotation, finger width] (``robot.state.TCP_ACTION_DIM`` = 10); ``predict``
                         turns them into joint targets by damped IK chained from the current joints, so
                         everything downstream (the runner, the studio) still receives joint targets.

Training batches always carry joint targets (the collector's ``data/action``); the layout converts them
(forward kinematics) and the normalizer is fitted on the converted values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from afford_studio.robot.panda import NQ, thread_panda
from afford_studio.robot.state import STATE_DIM, TCP_ACTION_DIM, joints_from_tcp_actions, tcp_actions

FRAMES = ("world", "contact")
ACTION_SPACES = ("joint", "tcp")
CONTACT_STATE_DIM = 3 + 4 + 2
"""State of the contact frame: TCP position - c, TCP quaternion (w x y z), the two finger joints."""

LAYOUTS: dict[str, dict] = {
    "paper": dict(frame="world", action_space="joint", crop_radius=None),
    "centric": dict(frame="contact", action_space="tcp", crop_radius=0.30),
}
"""Named layouts (``train --layout``): the paper's, and the affordance-centric one of issue 13."""


@dataclass(frozen=True)
class Layout:
    """The frame / crop / action-space choices of one policy (built from its ``PolicyConfig``)."""

    frame: str = "world"
    action_space: str = "joint"
    crop_radius: float | None = None
    n_points: int = 256

    @classmethod
    def of(cls, cfg) -> "Layout":
        return cls(getattr(cfg, "frame", "world"), getattr(cfg, "action_space", "joint"),
                   getattr(cfg, "crop_radius", None), int(cfg.n_points))

    @property
    def action_dim(self) -> int:
        return TCP_ACTION_DIM if self.action_space == "tcp" else NQ

    @property
    def state_dim(self) -> int:
        return CONTACT_STATE_DIM if self.frame == "contact" else STATE_DIM

    @property
    def relative(self) -> bool:
        return self.frame == "contact"

    # ------------------------------------------------------------------ observations (torch)
    def points(self, pc: torch.Tensor, contact: torch.Tensor | None) -> torch.Tensor:
        """Cloud (..., M, 3) world -> (..., N, 3) in the policy's frame (cropped to the ball when asked)."""
        if not self.relative:
            return pc[..., : self.n_points, :]
        pc = pc - contact[..., None, :]
        if self.crop_radius is None:
            return pc[..., : self.n_points, :]
        return ball_crop(pc, self.crop_radius, self.n_points)

    def state(self, state: torch.Tensor, contact: torch.Tensor | None) -> torch.Tensor:
        """Raw state (..., 16) -> the policy's state (..., state_dim)."""
        if not self.relative:
            return state
        return torch.cat([state[..., 9:12] - contact, state[..., 12:16], state[..., 7:9]], dim=-1)

    def trajectory(self, traj: torch.Tensor | None, contact: torch.Tensor | None) -> torch.Tensor | None:
        """Trajectory (..., L, 3) world -> the policy's frame."""
        if traj is None or not self.relative:
            return traj
        return traj - contact[..., None, :]

    def contact_input(self, contact: torch.Tensor | None) -> torch.Tensor | None:
        """What the contact encoder sees: c itself, or the origin of the contact frame."""
        if contact is None or not self.relative:
            return contact
        return torch.zeros_like(contact)

    # ------------------------------------------------------------------ actions
    def actions_in(self, joints: torch.Tensor, contact: torch.Tensor | None) -> torch.Tensor:
        """Training targets: joint targets (B, T, 9) -> actions in the policy's space and frame (B, T, D)."""
        if self.action_space == "joint":
            return joints
        B, T, _ = joints.shape
        a = torch.from_numpy(tcp_actions(joints.detach().cpu().double().numpy().reshape(-1, NQ)))
        a = a.to(joints.dtype).reshape(B, T, TCP_ACTION_DIM).to(joints.device)
        return self._shift(a, contact, -1.0)

    def actions_out(self, a: torch.Tensor, contact: torch.Tensor | None) -> torch.Tensor:
        """Policy-frame actions (..., T, D) -> world-frame actions of the same space."""
        return self._shift(a, contact, 1.0)

    def _shift(self, a: torch.Tensor, contact: torch.Tensor | None, sign: float) -> torch.Tensor:
        if self.action_space != "tcp" or not self.relative:
            return a
        return torch.cat([a[..., :3] + sign * contact[..., None, :], a[..., 3:]], dim=-1)

    def tcp(self, a: torch.Tensor, contact: torch.Tensor | None, base_pose=None) -> torch.Tensor:
        """TCP positions (..., T, 3) of policy-frame actions (..., T, D), differentiable."""
        if self.action_space == "joint":
            from afford_studio.robot.torch_fk import tcp_positions

            return tcp_positions(a, base_pose)
        return self.actions_out(a, contact)[..., :3]

    def tcp_jacobian(self, a: np.ndarray, contact: np.ndarray, base_pose=None) -> tuple[np.ndarray, np.ndarray]:
        """TCP positions (N, 3) and d position / d action (N, 3, D) of policy-frame actions ``a`` (N, D)
        whose contacts are ``contact`` (N, 3)."""
        if self.action_space == "joint":
            return thread_panda(base_pose).fk_pos_jac_batch(a)
        P = a[:, :3] + (contact if self.relative else 0.0)
        J = np.zeros((len(a), 3, TCP_ACTION_DIM))
        J[:, [0, 1, 2], [0, 1, 2]] = 1.0
        return P, J

    def width(self, a):
        """Finger width (...,) of policy-frame actions (..., D)."""
        return a[..., 9] if self.action_space == "tcp" else a[..., 7] + a[..., 8]

    def joints(self, a: torch.Tensor, q0: torch.Tensor, base_pose=None) -> torch.Tensor:
        """World-frame actions (B, T, D) -> joint targets (B, T, 9) (IK from the current joints ``q0`` (B, 9))."""
        if self.action_space == "joint":
            return a
        panda = thread_panda(None if base_pose is None else np.asarray(base_pose, dtype=np.float64))
        A = a.detach().cpu().double().numpy()
        Q0 = q0.detach().cpu().double().numpy()
        out = np.stack([joints_from_tcp_actions(A[b], Q0[b], panda) for b in range(A.shape[0])])
        return torch.from_numpy(out).to(a.dtype).to(a.device)


def ball_crop(pc: torch.Tensor, radius: float, n: int) -> torch.Tensor:
    """The first ``n`` points (..., n, 3) of ``pc`` (..., M, 3, already centred) inside the ball of
    ``radius`` around the origin, in their order; repeated cyclically when fewer lie inside. A cloud with
    no point inside keeps its first ``n`` points (nothing better to show)."""
    M = pc.shape[-2]
    inside = pc.square().sum(-1) < radius * radius  # (..., M)
    order = torch.arange(M, device=pc.device).expand_as(inside)
    key = torch.where(inside, order, order + M)  # inside points first, each group in its order
    ranked = key.argsort(dim=-1)  # (..., M)
    k = inside.sum(-1, keepdim=True)  # (..., 1)
    k = torch.where(k > 0, k, torch.full_like(k, min(n, M)))
    j = torch.arange(n, device=pc.device).expand(*inside.shape[:-1], n) % k  # (..., n)
    idx = ranked.gather(-1, j)
    return pc.gather(-2, idx[..., None].expand(*idx.shape, 3))
