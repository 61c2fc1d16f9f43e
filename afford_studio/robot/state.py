"""The robot state vector the policy observes, and the rotation-to-quaternion conversion it uses.

One home for the layout, so the simulator, the static-scene pipeline and the synthetic data agree::

    state = [q (9: 7 arm joints, 2 fingers), TCP position (3, world), TCP quaternion (4, w x y z, w >= 0)]

``STATE_DIM`` = 16 and ``ACTION_DIM`` = 9 (actions are absolute joint targets, the same 9 joints).
"""

from __future__ import annotations

import numpy as np

from afford_studio.robot.panda import NQ, Panda
from afford_studio.shapes import Joints, Pose, QuatWXYZ, Rotation, State

STATE_DIM = NQ + 3 + 4
ACTION_DIM = NQ


def quat_wxyz(R: Rotation) -> QuatWXYZ:
    """Unit quaternion (w, x, y, z) of a rotation matrix, sign fixed so that w >= 0 (q and -q are one
    rotation; a fixed sign keeps the state continuous for the policy)."""
    from scipy.spatial.transform import Rotation as _R

    x, y, z, w = _R.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


def tcp_from_state(state: State) -> Pose:
    """The TCP pose (4x4, world) a state (16,) records: the inverse of ``state_from_tcp``'s TCP part."""
    from scipy.spatial.transform import Rotation as _R

    s = np.asarray(state, dtype=np.float64).reshape(-1)
    w, x, y, z = s[12:16]
    T = np.eye(4)
    T[:3, :3] = _R.from_quat([x, y, z, w]).as_matrix()
    T[:3, 3] = s[9:12]
    return T


def state_from_tcp(q: Joints, tcp: Pose) -> State:
    """The (16,) float32 state of joints ``q`` (9,) whose TCP pose (4x4, world) is ``tcp``."""
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    if q.shape[0] != NQ:
        raise ValueError(f"state_from_tcp expects {NQ} joint values, got {q.shape[0]}")
    tcp = np.asarray(tcp, dtype=np.float64)
    return np.concatenate([q, tcp[:3, 3], quat_wxyz(tcp[:3, :3])]).astype(np.float32)


def robot_state(q: Joints, panda: Panda | None = None) -> State:
    """The (16,) float32 state of joints ``q`` (9,), the TCP from ``panda``'s FK (default: this thread's
    Panda at the world origin, see ``afford_studio.robot.panda.thread_panda``)."""
    from afford_studio.robot.panda import thread_panda

    panda = panda or thread_panda()
    return state_from_tcp(q, panda.fk(q))


# ---------------------------------------------------------------------------------------------- TCP actions
TCP_ACTION_DIM = 3 + 6 + 1
"""A TCP action: [position (3), rotation as its first two matrix columns (6, Zhou et al.'s 6D form),
finger width (1: the sum of the two finger joints, each finger gets half)]."""


def rot6d(R: np.ndarray) -> np.ndarray:
    """The 6D form (..., 6) of rotations (..., 3, 3): the first two columns, column after column."""
    R = np.asarray(R)
    return np.concatenate([R[..., :, 0], R[..., :, 1]], axis=-1)


def rot_from_6d(d: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) from 6D forms (..., 6) by Gram-Schmidt (any two non-parallel vectors work)."""
    d = np.asarray(d, dtype=np.float64)
    a, b = d[..., :3], d[..., 3:6]
    x = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    b = b - (x * b).sum(-1, keepdims=True) * x
    y = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    z = np.cross(x, y)
    return np.stack([x, y, z], axis=-1)


def tcp_actions(Q: np.ndarray, panda: Panda | None = None) -> np.ndarray:
    """TCP actions (N, 10) of joint targets ``Q`` (N, 9): the FK pose of each target and its finger width."""
    from afford_studio.robot.panda import thread_panda

    panda = panda or thread_panda()
    Q = np.asarray(Q, dtype=np.float64).reshape(-1, NQ)
    out = np.empty((len(Q), TCP_ACTION_DIM))
    for i, q in enumerate(Q):
        T = panda.fk(q)
        out[i, :3] = T[:3, 3]
        out[i, 3:9] = rot6d(T[:3, :3])
        out[i, 9] = q[7] + q[8]
    return out


REACH_MODES = ("pose", "position_first")
"""How ``joints_from_tcp_actions`` handles a TCP target its chained IK cannot reach exactly: ``pose`` keeps
the full-pose solve whatever it missed by; ``position_first`` retries a closing or holding target (commanded
width below ``REACH_CLOSED_WIDTH``) whose solve ends blocked by a joint limit (``AT_LIMIT``) and more
than ``POSITION_FIRST_TOL`` from its position, position-only from the same joints, and keeps whichever misses
less (``reach_score``). Every other target (the approach, or one the solve has simply not reached yet) keeps
its full-pose result in both modes."""
DEFAULT_REACH = "position_first"
"""The reach mode of every TCP-action policy unless told otherwise (``eval --reach``, ``ExecutionConfig.reach``):
chosen on the dev seeds (docs/results/reach-position-first/); ``pose`` is the executor before it."""
POSITION_FIRST_TOL = 0.002
"""Metres: a full-pose solve that ends farther than this from its target position is retried position-only
(``reach="position_first"``)."""
REACH_CLOSED_WIDTH = 0.04
"""Metres of commanded finger width (half the open gripper's 0.08) below which a target is a closing or holding
one: only those fall back (``reach="position_first"``). Before contact the orientation is the grasp being
prepared and the full-pose solve's compromise is kept."""
REACH_ROT_WEIGHT = 0.1
"""Metres per radian in ``reach_score``: 10 degrees of orientation count as 1.7 cm of position (the IK's own
weighting of the two errors)."""


def reach_score(pos_err: float, rot_err: float) -> float:
    """How far a solve missed its target pose: position error (m) + ``REACH_ROT_WEIGHT`` x rotation error (rad)."""
    return float(pos_err) + REACH_ROT_WEIGHT * float(rot_err)


AT_LIMIT = 1e-6
"""Radians: a solve whose smallest joint margin (``robot.posture.joint_margin``) is at most this ended clamped
at a limit (the IK clamps every step into the limits)."""


def joints_from_tcp_actions(A: np.ndarray, q0: np.ndarray, panda: Panda | None = None, max_iters: int = 40,
                            q_pref: np.ndarray | None = None, reach: str = DEFAULT_REACH) -> np.ndarray:
    """Joint targets (T, 9) that reach the TCP actions ``A`` (T, 10) in order, from joints ``q0`` (9,).

    Each target's damped IK (joint limits clamped, no random restarts, so the arm never jumps to another
    branch) starts from the previous target's solution: the arm follows the TCP path the way a Cartesian
    controller stepping through it would. The fingers get half the width each, within [0, 0.04] m.
    ``q_pref`` (9,): after each target is reached, one null-space step (``robot.posture.self_motion``, at
    most ``SELF_MOTION_STEP`` a joint) moves the arm toward this posture with the TCP held on the target.

    ``reach`` (``REACH_MODES``): near the arm's reach the chained solve can drift along the arm's self-motion
    into a joint limit and then miss later targets by centimetres (an oven handle held with the elbow
    straight). ``position_first`` keeps the gripper where it is told to be and lets the orientation give a few
    degrees there instead, and the next targets start from joints that are not stuck at a limit."""
    from afford_studio.perception.pointcloud import rotation_angle_deg
    from afford_studio.robot.panda import thread_panda
    from afford_studio.robot.posture import joint_margin, self_motion

    if reach not in REACH_MODES:
        raise ValueError(f"unknown reach mode {reach!r}; choose one of {REACH_MODES}")
    panda = panda or thread_panda()
    A = np.asarray(A, dtype=np.float64).reshape(-1, TCP_ACTION_DIM)
    q = np.asarray(q0, dtype=np.float64).reshape(NQ).copy()
    out = np.empty((len(A), NQ))
    R = rot_from_6d(A[:, 3:9])
    for t in range(len(A)):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R[t], A[t, :3]
        res = panda.ik(T, q, max_iters=max_iters, restarts=0)
        q_next = res.q
        if (reach == "position_first" and A[t, 9] < REACH_CLOSED_WIDTH and res.pos_err > POSITION_FIRST_TOL
                and joint_margin(panda, res.q) <= AT_LIMIT):
            alt = panda.ik(T[:3, 3], q, position_only=True, max_iters=max_iters, restarts=0)
            alt_rot = np.radians(rotation_angle_deg(panda.fk(alt.q)[:3, :3].T @ R[t]))
            if reach_score(alt.pos_err, alt_rot) < reach_score(res.pos_err, res.rot_err):
                q_next = alt.q
        q = q_next.copy()
        if q_pref is not None:
            q = self_motion(panda, q, T, q_pref)
        q[7:] = np.clip(A[t, 9] / 2.0, 0.0, 0.04)
        out[t] = q
    return out
