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
