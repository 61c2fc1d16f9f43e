"""The scripted expert of ``afford_studio.demos.expert`` as a joint plan for ``PlanController``.

``plan(env)`` is the expert's open-loop plan for the env's current episode (privileged ground truth).
``plan(env, offset)`` plans for the handle moved by ``offset`` (world metres) without moving the object:
the gripper closes on air beside the handle, a controller that must fail.
"""

from __future__ import annotations

import numpy as np


class _ShiftedHandleEnv:
    """Read-only view of a ``TaskEnv`` whose grasp pose is translated by ``offset``."""

    def __init__(self, env, offset: np.ndarray):
        self._env = env
        self._offset = np.asarray(offset, dtype=np.float64).reshape(3)

    def __getattr__(self, name):
        return getattr(self._env, name)

    def grasp_pose(self) -> np.ndarray:
        G = np.array(self._env.grasp_pose(), dtype=np.float64)
        G[:3, 3] += self._offset
        return G


def plan(env, offset: np.ndarray | None = None) -> np.ndarray:
    from afford_studio.demos.expert import ScriptedExpert

    target = env if offset is None else _ShiftedHandleEnv(env, offset)
    return np.asarray(ScriptedExpert().plan(target).actions, dtype=np.float64)
