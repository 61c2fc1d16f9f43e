"""Franka Panda kinematics (pinocchio), the policy's state vector, and a differentiable torch FK.

``thread_panda()`` is the one shared model (one per thread); ``robot.state`` builds the 16-d state
(``STATE_DIM``) the policy observes and fixes ``ACTION_DIM`` (9 joint targets).
"""

from afford_studio.robot.panda import IKResult, Panda, PandaPaths, panda_paths, thread_panda
from afford_studio.robot.state import ACTION_DIM, STATE_DIM, quat_wxyz, robot_state, state_from_tcp

__all__ = ["IKResult", "Panda", "PandaPaths", "panda_paths", "thread_panda", "ACTION_DIM", "STATE_DIM", "quat_wxyz",
           "robot_state", "state_from_tcp"]
