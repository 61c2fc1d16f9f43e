"""Where the policy looks from and what it commands: its observation frame, local view and action space.

AffordDP as published (``PolicyConfig`` defaults, the ``paper`` layout) sees the world frame and commands
absolute joint targets, so a handle 20 cm higher than every demonstrated handle asks the network for
joint configurations it never saw. The ``centric`` layout makes the transferred affordance the origin of
what the policy sees and does:

``frame="contact"``      the point cloud, the TCP position and the trajectory are expressed relative to the
                         contact point ``c`` (the contact itself becomes the origin, so the contact encoder
                         sees zeros), and the state keeps only what does not depend on where the object
                         stands: [TCP - c (3), TCP quaternion (4), finger joints (2)] (9 values; the 7 arm
                         joints are dropped);
``frame="aligned"``      the contact frame turned onto the transferred trajectory (``aligned_rotation``):
                         x = its first direction (out of the part), y = where it bends away from x (the
                         side a door swings to, up for a lid, down for a drop-down door), z = x cross y.
                         A door hinged on the left, the right, the top or the bottom then looks the same:
                         its handle along z, its opening arc in the x-y plane. Points, TCP position,
                         trajectory and the TCP-space actions are rotated into it; the state keeps the TCP
                         orientation as the 6D form of its rotation in the frame (``ALIGNED_STATE_DIM``);
``world_cues="up"``      (aligned frame, layout ``aligned_up``) the state also holds the world's up axis in
                         the frame; ``"up+base"`` (layout ``aligned_world``) also the robot base's offset
                         from ``c`` in it (``WORLD_CUES_DIM``): the frame hides which way gravity pulls and
                         where the arm stands, and the arm's reach depends on both;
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

Each frame is a ``Frame`` subclass (``FRAMES``, ``register_frame``) and each action space a strategy object
(``ACTION_SPACES``) owning its transforms and state / action sizes; ``Layout`` (one policy's choices) hands the
work to them. The named layouts ``train --layout`` offers live in ``afford_studio.policy.layouts``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from afford_studio.policy.path import PATH_ACTION_DIM
from afford_studio.policy.path import advance_held as path_advance_held
from afford_studio.policy.path import decode as path_decode
from afford_studio.policy.path import encode as path_encode
from afford_studio.robot.panda import NQ, thread_panda
from afford_studio.robot.state import DEFAULT_REACH, STATE_DIM, TCP_ACTION_DIM, joints_from_tcp_actions, tcp_actions

CONTACT_STATE_DIM = 3 + 4 + 2
"""State of the contact frame: TCP position - c, TCP quaternion (w x y z), the two finger joints."""
ALIGNED_STATE_DIM = 3 + 6 + 2
"""State of the aligned frame: TCP position in it, the TCP rotation in it (6D form), the two finger joints."""
WORLD_CUES_DIM = {"": 0, "up": 3, "up+base": 6}
"""State values ``world_cues`` appends to the aligned frame's state: "up", the world's up axis in the frame;
"up+base", also the robot base's offset from c (the world origin minus c) in it. The frame makes every
door alike; these say which way gravity pulls and on which side the arm stands (what its reach depends on)."""
HANDLE_ROLL_MIN = np.pi / 4
"""Radians: a detected handle bar further than this from the horizontal (across the pull direction) reads as
upright, and the contact frame is given a quarter turn about the pull (``handle_roll_rotation``)."""
MIN_BEND = 0.02
"""Metres: a trajectory whose end strays less than this from its first direction (a drawer's straight pull)
does not define a bend; the aligned frame's y then comes from the world's up axis."""


# ---------------------------------------------------------------------------------------------- frames
class Frame:
    """Where the policy looks from: how points, state, trajectory and contact reach the network. The base
    class is the world frame (everything as it is); a new frame subclasses it and is added with
    ``register_frame``."""

    name = "world"
    relative = False  # the frame's origin is the contact point
    needs_traj = False  # the frame is built from the transferred trajectory
    takes_cues = False  # the state can carry ``world_cues``

    def state_dim(self, raw_state: int, world_cues: str) -> int:
        """Width of the state the network sees (the stored state as it is, for the world frame)."""
        return raw_state

    def rotation(self, contact, traj):
        """The frame's rotation (..., 3, 3) (columns: its axes in world coordinates), or None."""
        return None

    def points(self, pc, contact, rot, crop_radius, n_points):
        return pc[..., :n_points, :]

    def state(self, state, contact, rot, world_cues):
        return state

    def trajectory(self, traj, contact, rot):
        return traj

    def contact_input(self, contact):
        return contact


class ContactFrame(Frame):
    """The contact point is the origin: the cloud (cut to a ball around c when asked), TCP and trajectory
    relative to it, the contact encoder sees zeros, the state drops the arm joints."""

    name = "contact"
    relative = True

    def state_dim(self, raw_state: int, world_cues: str) -> int:
        return CONTACT_STATE_DIM

    def points(self, pc, contact, rot, crop_radius, n_points):
        pc = pc - contact[..., None, :]
        pc = pc[..., :n_points, :] if crop_radius is None else ball_crop(pc, crop_radius, n_points)
        return pc if rot is None else pc @ rot  # row vectors: v @ R = (R^T v)^T

    def state(self, state, contact, rot, world_cues):
        if rot is None:
            return torch.cat([state[..., 9:12] - contact, state[..., 12:16], state[..., 7:9]], dim=-1)
        # turned by the handle roll: the TCP position and orientation read in the turned frame
        pos = ((state[..., 9:12] - contact)[..., None, :] @ rot)[..., 0, :]
        return torch.cat([pos, turn_quaternion(state[..., 12:16], rot), state[..., 7:9]], dim=-1)

    def trajectory(self, traj, contact, rot):
        if traj is None:
            return traj
        traj = traj - contact[..., None, :]
        return traj if rot is None else traj @ rot

    def contact_input(self, contact):
        return None if contact is None else torch.zeros_like(contact)


class AlignedFrame(ContactFrame):
    """The contact frame turned onto the transferred trajectory (``aligned_rotation``); the state holds the
    TCP rotation in it (6D form) and, with ``world_cues``, the world's up axis (and the base's offset)."""

    name = "aligned"
    needs_traj = True
    takes_cues = True

    def state_dim(self, raw_state: int, world_cues: str) -> int:
        return ALIGNED_STATE_DIM + WORLD_CUES_DIM[world_cues]

    def rotation(self, contact, traj):
        if contact is None or traj is None:
            raise ValueError("the aligned frame needs affordance['contact'] and affordance['trajectory']")
        return aligned_rotation(contact, traj)

    def state(self, state, contact, rot, world_cues):
        pos = ((state[..., 9:12] - contact)[..., None, :] @ rot)[..., 0, :]
        R = rot.transpose(-1, -2) @ quat_to_matrix(state[..., 12:16])  # (..., 3, 3) TCP rotation in the frame
        parts = [pos, R[..., :, 0], R[..., :, 1], state[..., 7:9]]
        if world_cues:  # the world's up axis in the frame: e_z @ rot = rot's row 2
            parts.append(rot[..., 2, :].expand_as(pos))
        if world_cues == "up+base":  # the base's offset from c (base at the world origin), in the frame
            parts.append(((-contact)[..., None, :] @ rot)[..., 0, :].expand_as(pos))
        return torch.cat(parts, dim=-1)


FRAMES: dict[str, Frame] = {}
"""The frames by name (``PolicyConfig.frame``)."""


def register_frame(frame: Frame) -> Frame:
    """Add a frame (ValueError for a name already taken)."""
    from afford_studio.policy.layouts import add_unique

    return add_unique(FRAMES, frame.name, frame, "frame")


for _f in (Frame(), ContactFrame(), AlignedFrame()):
    register_frame(_f)


# ---------------------------------------------------------------------------------------------- action spaces
class JointActions:
    """Absolute joint targets, as stored (the paper's action space)."""

    name = "joint"
    tcp_targets = False  # the network predicts TCP targets (IK turns them into joints)
    needs_traj = False  # its actions are read along the transferred trajectory (the aligned frame's)

    def action_dim(self, raw_action: int) -> int:
        return raw_action

    def actions_in(self, joints, contact, rot, relative, traj=None):
        return joints

    def actions_out(self, a, contact, rot, relative, traj=None):
        return a

    def tcp(self, a, contact, base_pose, rot, relative, traj=None):
        from afford_studio.robot.torch_fk import tcp_positions

        return tcp_positions(a, base_pose)

    def tcp_jacobian(self, a, contact, base_pose, rot, relative, traj=None):
        return thread_panda(base_pose).fk_pos_jac_batch(a)

    def width(self, a):
        return a[..., 7] + a[..., 8]

    def joints(self, a, q0, base_pose, reach: str = DEFAULT_REACH):
        return a


class TcpActions(JointActions):
    """TCP targets [position (relative to c in a contact-centred frame), 6D rotation, finger width]
    (``TCP_ACTION_DIM`` = 10), turned into joint targets by damped IK chained from the current joints."""

    name = "tcp"
    tcp_targets = True

    def action_dim(self, raw_action: int) -> int:
        return TCP_ACTION_DIM

    def actions_in(self, joints, contact, rot, relative, traj=None):
        B, T, _ = joints.shape
        a = torch.from_numpy(tcp_actions(joints.detach().cpu().double().numpy().reshape(-1, NQ)))
        a = a.to(joints.dtype).reshape(B, T, TCP_ACTION_DIM).to(joints.device)
        if not relative:
            return a
        a = torch.cat([a[..., :3] - contact[..., None, :], a[..., 3:]], dim=-1)
        return a if rot is None else _turn(a, rot, inverse=True)

    def actions_out(self, a, contact, rot, relative, traj=None):
        if not relative:
            return a
        a = a if rot is None else _turn(a, rot, inverse=False)
        return torch.cat([a[..., :3] + contact[..., None, :], a[..., 3:]], dim=-1)

    def tcp(self, a, contact, base_pose, rot, relative, traj=None):
        return self.actions_out(a, contact, rot, relative, traj)[..., :3]

    def tcp_jacobian(self, a, contact, base_pose, rot, relative, traj=None):
        J = np.zeros((len(a), 3, TCP_ACTION_DIM))
        if rot is None:
            P = a[:, :3] + (contact if relative else 0.0)
            J[:, [0, 1, 2], [0, 1, 2]] = 1.0
        else:  # P = c + R p: the Jacobian of the position block is R
            P = contact + np.einsum("nij,nj->ni", rot, a[:, :3])
            J[:, :, :3] = rot
        return P, J

    def width(self, a):
        return a[..., 9]

    def joints(self, a, q0, base_pose, reach: str = DEFAULT_REACH):
        panda = thread_panda(None if base_pose is None else np.asarray(base_pose, dtype=np.float64))
        A = a.detach().cpu().double().numpy()
        Q0 = q0.detach().cpu().double().numpy()
        out = np.stack([joints_from_tcp_actions(A[b], Q0[b], panda, reach=reach) for b in range(A.shape[0])])
        return torch.from_numpy(out).to(a.dtype).to(a.device)


class PathActions(TcpActions):
    """TCP targets in path coordinates along the transferred trajectory (``policy/path.py``): [arc length s,
    offset from tau(s) (3), rotation relative to tau's tangent frame there (6D), finger width]
    (``PATH_ACTION_DIM`` = 11), so that holding a door of any hinge radius is the same action: s grows, the
    rest stays. Aligned frame only (tau starts at its origin and bends in its x-y plane)."""

    name = "path"
    needs_traj = True

    def action_dim(self, raw_action: int) -> int:
        return PATH_ACTION_DIM

    def _tau(self, traj, contact, rot, a):
        if traj is None or rot is None or contact is None:
            raise ValueError("path actions need the contact, the trajectory and the aligned frame's rotation")
        return (traj.to(a.dtype) - contact.to(a.dtype)[..., None, :]) @ rot.to(a.dtype)  # (B, L, 3) in the frame

    def actions_in(self, joints, contact, rot, relative, traj=None):
        a = super().actions_in(joints, contact, rot, relative)  # (B, T, 10) in the aligned frame
        return path_encode(a, self._tau(traj, contact, rot, a))

    def advance_held(self, a, state, contact, rot, traj, start: int, rate: float):
        """``path.advance_held`` on path actions ``a`` (B, T, 11) from the raw observed state (B, n_obs, 16):
        the TCP now and the last two measured finger widths."""
        c, R = contact.to(a.dtype), rot.to(a.dtype)
        tcp = ((state[:, -1, 9:12].to(a.dtype) - c)[:, None, :] @ R)[:, 0]  # (B, 3) in the aligned frame
        widths = (state[:, -2:, 7] + state[:, -2:, 8]).to(a.dtype)  # (B, 2), or (B, 1) with one observation
        return path_advance_held(a, self._tau(traj, contact, rot, a), tcp, widths, start, rate)

    def actions_out(self, a, contact, rot, relative, traj=None):
        aligned = path_decode(a, self._tau(traj, contact, rot, a))  # (..., B, T, 10)
        return super().actions_out(aligned, contact, rot, relative)

    def tcp_jacobian(self, a, contact, base_pose, rot, relative, traj=None):
        """Positions (N, 3) and d position / d action (N, 3, 11), by autograd through the decoding."""
        c = torch.as_tensor(contact, dtype=torch.float64)
        R = None if rot is None else torch.as_tensor(rot, dtype=torch.float64)
        tr = None if traj is None else torch.as_tensor(traj, dtype=torch.float64)
        with torch.enable_grad():  # predict samples under no_grad
            x = torch.as_tensor(a, dtype=torch.float64)[:, None, :].clone().requires_grad_(True)  # (N, 1, 11)
            P = self.actions_out(x, c, R, relative, tr)[:, 0, :3]  # (N, 3)
            J = np.stack([torch.autograd.grad(P[:, i].sum(), x, retain_graph=i < 2)[0][:, 0].numpy()
                          for i in range(3)], 1)
        return P.detach().numpy(), J

    def width(self, a):
        return a[..., PATH_ACTION_DIM - 1]


ACTION_SPACES: dict[str, JointActions] = {s.name: s for s in (JointActions(), TcpActions(), PathActions())}
"""The action spaces by name (``PolicyConfig.action_space``)."""


@dataclass(frozen=True)
class Layout:
    """The frame / crop / action-space choices of one policy (built from its ``PolicyConfig``); its methods
    hand the work to the frame (``FRAMES[frame]``) and the action space (``ACTION_SPACES[action_space]``)."""

    frame: str = "world"
    action_space: str = "joint"
    crop_radius: float | None = None
    n_points: int = 256
    world_cues: str = ""  # aligned frame only: "", "up" or "up+base" (WORLD_CUES_DIM more state values)
    handle_roll: bool = False  # contact frame: turn it a quarter about the pull when the handle bar stands upright
    raw_state: int = STATE_DIM  # the stored state's width (16; another robot's store: its own)
    raw_action: int = NQ  # the stored action's width (9 joint targets; another robot's store: its own)

    @classmethod
    def of(cls, cfg) -> "Layout":
        return cls(getattr(cfg, "frame", "world"), getattr(cfg, "action_space", "joint"),
                   getattr(cfg, "crop_radius", None), int(cfg.n_points), str(getattr(cfg, "world_cues", "") or ""),
                   bool(getattr(cfg, "handle_roll", False)), int(getattr(cfg, "state_dim", STATE_DIM)),
                   int(getattr(cfg, "action_dim", NQ)))

    @property
    def view(self) -> Frame:
        """The frame's strategy object."""
        return FRAMES[self.frame]

    @property
    def actions(self) -> JointActions:
        """The action space's strategy object."""
        return ACTION_SPACES[self.action_space]

    @property
    def action_dim(self) -> int:
        """Width of what the network predicts: the TCP action, or the stored joint targets as they are."""
        return self.actions.action_dim(self.raw_action)

    @property
    def state_dim(self) -> int:
        """Width of the state the network sees: the frame's, or (world frame) the stored state as it is."""
        return self.view.state_dim(self.raw_state, self.world_cues)

    @property
    def relative(self) -> bool:
        """The frame's origin is the contact point (``contact`` and ``aligned``)."""
        return self.view.relative

    def rotation(self, contact: torch.Tensor | None, traj: torch.Tensor | None,
                 handle_axis: torch.Tensor | None = None) -> torch.Tensor | None:
        """The frame's rotation (..., 3, 3) (columns: its axes in world coordinates), or None (no rotation).

        The contact frame is unrotated, except with ``handle_roll`` and a detected handle axis (..., 3): a
        quarter turn about the pull where the bar stands upright (``handle_roll_rotation``), so that an
        upright bar reads as the level bars the policy was trained on."""
        if self.frame == "contact" and self.handle_roll and handle_axis is not None and traj is not None:
            rot = handle_roll_rotation(traj, handle_axis)
            eye = torch.eye(3, dtype=rot.dtype, device=rot.device)
            return None if bool((rot == eye).all()) else rot  # no bar upright: exactly the unrotated frame
        return self.view.rotation(contact, traj)

    # ------------------------------------------------------------------ observations (torch)
    def points(self, pc: torch.Tensor, contact: torch.Tensor | None, rot: torch.Tensor | None = None) -> torch.Tensor:
        """Cloud (..., M, 3) world -> (..., N, 3) in the policy's frame (cropped to the ball when asked).
        ``rot`` (..., 3, 3): the frame's rotation (``rotation``), None for an unrotated frame."""
        return self.view.points(pc, contact, rot, self.crop_radius, self.n_points)

    def state(self, state: torch.Tensor, contact: torch.Tensor | None, rot: torch.Tensor | None = None) -> torch.Tensor:
        """Raw state (..., 16) -> the policy's state (..., state_dim)."""
        return self.view.state(state, contact, rot, self.world_cues)

    def trajectory(self, traj: torch.Tensor | None, contact: torch.Tensor | None,
                   rot: torch.Tensor | None = None) -> torch.Tensor | None:
        """Trajectory (..., L, 3) world -> the policy's frame."""
        return self.view.trajectory(traj, contact, rot)

    def contact_input(self, contact: torch.Tensor | None) -> torch.Tensor | None:
        """What the contact encoder sees: c itself, or the origin of the contact frame."""
        return self.view.contact_input(contact)

    # ------------------------------------------------------------------ actions
    def actions_in(self, joints: torch.Tensor, contact: torch.Tensor | None,
                   rot: torch.Tensor | None = None, traj: torch.Tensor | None = None) -> torch.Tensor:
        """Training targets: joint targets (B, T, 9) -> actions in the policy's space and frame (B, T, D).
        ``traj`` (B, L, 3): the world-frame trajectory (path actions only)."""
        return self.actions.actions_in(joints, contact, rot, self.relative, traj)

    def actions_out(self, a: torch.Tensor, contact: torch.Tensor | None, rot: torch.Tensor | None = None,
                    traj: torch.Tensor | None = None) -> torch.Tensor:
        """Policy-frame actions (..., T, D) -> world-frame actions (TCP actions for the path space)."""
        return self.actions.actions_out(a, contact, rot, self.relative, traj)

    def tcp(self, a: torch.Tensor, contact: torch.Tensor | None, base_pose=None,
            rot: torch.Tensor | None = None, traj: torch.Tensor | None = None) -> torch.Tensor:
        """TCP positions (..., T, 3) of policy-frame actions (..., T, D), differentiable."""
        return self.actions.tcp(a, contact, base_pose, rot, self.relative, traj)

    def tcp_jacobian(self, a: np.ndarray, contact: np.ndarray, base_pose=None,
                     rot: np.ndarray | None = None, traj: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """TCP positions (N, 3) and d position / d action (N, 3, D) of policy-frame actions ``a`` (N, D)
        whose contacts are ``contact`` (N, 3), frame rotations ``rot`` (N, 3, 3) (None: unrotated) and
        trajectories ``traj`` (N, L, 3) (path actions only)."""
        return self.actions.tcp_jacobian(a, contact, base_pose, rot, self.relative, traj)

    def width(self, a):
        """Finger width (...,) of policy-frame actions (..., D)."""
        return self.actions.width(a)

    def joints(self, a: torch.Tensor, q0: torch.Tensor, base_pose=None, reach: str = DEFAULT_REACH) -> torch.Tensor:
        """World-frame actions (B, T, D) -> joint targets (B, T, 9) (IK from the current joints ``q0`` (B, 9);
        ``reach``: ``robot.state.REACH_MODES``, what a TCP target the IK cannot reach exactly gives up)."""
        return self.actions.joints(a, q0, base_pose, reach)


def aligned_rotation(contact: torch.Tensor, traj: torch.Tensor) -> torch.Tensor:
    """Rotations (..., 3, 3) of the aligned frame of contacts (..., 3) and trajectories (..., L, 3).

    x: the trajectory's first direction (traj[1] - traj[0]); y: the part of traj[-1] - c across x (where the
    path bends), or the world's up axis across x when it bends less than ``MIN_BEND`` (a straight pull);
    z = x cross y. Columns are the axes in world coordinates, so a world vector v reads ``v @ R`` in the frame.
    """
    t = traj.to(torch.float64)
    x = t[..., 1, :] - t[..., 0, :]
    x = x / x.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    end = t[..., -1, :] - contact.to(torch.float64)
    bend = end - (end * x).sum(-1, keepdim=True) * x
    up = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand_as(x)
    up = up - (up * x).sum(-1, keepdim=True) * x
    y = torch.where(bend.norm(dim=-1, keepdim=True) >= MIN_BEND, bend, up)
    y = y / y.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    z = torch.cross(x, y, dim=-1)
    return torch.stack([x, y, z], dim=-1).to(traj.dtype)


def handle_roll_rotation(traj: torch.Tensor, handle_axis: torch.Tensor) -> torch.Tensor:
    """Rotations (..., 3, 3) about the pull direction x (traj[1] - traj[0]) that carry a level bar onto the
    detected one: the identity when the bar, taken across x, lies within ``HANDLE_ROLL_MIN`` of the
    horizontal, otherwise a quarter turn (the level direction across x goes to the world's up axis), so a
    vertical bar on a drawer front is seen, and grasped, as the level bars of the training drawers.
    A quarter turn, not the measured angle: the detected axis is noisy by a few degrees, and a gripper that
    is symmetric under a half turn needs no more. Columns are the frame's axes in world coordinates."""
    t = traj.to(torch.float64)
    x = t[..., 1, :] - t[..., 0, :]
    x = x / x.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    h = handle_axis.to(torch.float64).expand_as(x)
    h = h - (h * x).sum(-1, keepdim=True) * x
    up = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand_as(x)
    up = up - (up * x).sum(-1, keepdim=True) * x
    cos_up = (h * up).sum(-1).abs() / (h.norm(dim=-1) * up.norm(dim=-1)).clamp_min(1e-9)
    upright = cos_up > float(np.cos(HANDLE_ROLL_MIN))  # (...,) the bar is nearer the vertical
    # a quarter turn about x: v -> (x.v) x + x cross v (Rodrigues at 90 degrees)
    eye = torch.eye(3, dtype=torch.float64).expand(*x.shape[:-1], 3, 3)
    K = torch.zeros_like(eye)
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -x[..., 2], x[..., 1], -x[..., 0]
    K = K - K.transpose(-1, -2)
    quarter = x[..., :, None] * x[..., None, :] + K
    return torch.where(upright[..., None, None], quarter, eye).to(traj.dtype)


def turn_quaternion(q: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
    """Quaternions (..., 4) (w x y z, w >= 0, the state's convention) of the rotations ``q`` read in a frame
    whose axes are the columns of ``rot`` (..., 3, 3): R^T R_q."""
    return matrix_to_quat(rot.transpose(-1, -2).to(q.dtype) @ quat_to_matrix(q))


def matrix_to_quat(R: torch.Tensor) -> torch.Tensor:
    """Unit quaternions (..., 4) (w x y z, w >= 0) of rotation matrices (..., 3, 3), by the largest of the
    four squared components (stable for every rotation)."""
    m = R
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cand = torch.stack([
        torch.stack([1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
        torch.stack([m[..., 2, 1] - m[..., 1, 2], 1 + 2 * m[..., 0, 0] - tr, m[..., 0, 1] + m[..., 1, 0],
                     m[..., 0, 2] + m[..., 2, 0]], -1),
        torch.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 0, 1] + m[..., 1, 0], 1 + 2 * m[..., 1, 1] - tr,
                     m[..., 1, 2] + m[..., 2, 1]], -1),
        torch.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 2] + m[..., 2, 1],
                     1 + 2 * m[..., 2, 2] - tr], -1),
    ], -2)  # (..., 4, 4): row k is 4 q_k q (exact for row k's own largest component)
    k = torch.stack([1 + tr, 1 + 2 * m[..., 0, 0] - tr, 1 + 2 * m[..., 1, 1] - tr, 1 + 2 * m[..., 2, 2] - tr], -1).argmax(-1)
    q = cand.gather(-2, k[..., None, None].expand(*k.shape, 1, 4))[..., 0, :]
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) in (w, x, y, z) order (the state's)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


def _turn(a: torch.Tensor, rot: torch.Tensor, inverse: bool) -> torch.Tensor:
    """TCP actions (B, T, 10) with their position and both 6D columns turned by ``rot`` (B, 3, 3):
    into the frame (``inverse``: v -> R^T v) or back to the world (v -> R v); the width is left alone."""
    R = rot[:, None]  # (B, 1, 3, 3) against the horizon axis
    M = R if inverse else R.transpose(-1, -2)  # row vectors: v @ R = R^T v, v @ R^T = R v
    parts = [a[..., k : k + 3][..., None, :] @ M for k in (0, 3, 6)]
    return torch.cat([p[..., 0, :] for p in parts] + [a[..., 9:]], dim=-1)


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
