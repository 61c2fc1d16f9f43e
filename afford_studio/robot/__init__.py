"""Franka Panda kinematics (pinocchio) and a differentiable torch FK."""

from afford_studio.robot.panda import IKResult, Panda, PandaPaths, panda_paths

__all__ = ["IKResult", "Panda", "PandaPaths", "panda_paths"]
