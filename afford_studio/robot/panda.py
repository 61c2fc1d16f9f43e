"""The Franka Panda of example-robot-data, loaded with pinocchio: FK, Jacobians and damped IK.

Joint vector convention everywhere in afford-studio: 9 values, 7 arm joints then 2 finger joints
(each finger 0..0.04 m). The end-effector frame is ``panda_hand_tcp`` (the point between the finger
pads, 0.1034 m beyond the hand flange), which is where grasps and affordance contact points are measured.
"""

from __future__ import annotations

import os
import sysconfig
import threading
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pinocchio as pin

from afford_studio.shapes import Jacobian, Joints, JointsBatch, Pose, PositionJacobians, Positions, Vec3

ARM_DOF = 7
NQ = 9
# A comfortable "ready" configuration, gripper open, pointing down in front of the base.
READY_Q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.04, 0.04])


@dataclass(frozen=True)
class PandaPaths:
    """Where the installed example-robot-data package keeps the Panda description."""

    urdf: str
    srdf: str
    package_dir: str  # resolves ``package://example-robot-data/...`` mesh URIs


@lru_cache(maxsize=1)
def panda_paths() -> PandaPaths:
    """Find the Panda URDF inside the installed ``example-robot-data`` wheel (cmeel prefix)."""
    candidates = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    for base in candidates:
        share = os.path.join(base, "cmeel.prefix", "share")
        root = os.path.join(share, "example-robot-data", "robots", "panda_description")
        urdf = os.path.join(root, "urdf", "panda.urdf")
        if os.path.isfile(urdf):
            return PandaPaths(urdf=urdf, srdf=os.path.join(root, "srdf", "panda.srdf"), package_dir=share)
    raise FileNotFoundError(
        "example-robot-data is not installed in this environment (looked for "
        "cmeel.prefix/share/example-robot-data/robots/panda_description/urdf/panda.urdf under "
        f"{candidates}); run `make setup`."
    )


@dataclass
class IKResult:
    """Outcome of one IK solve: the joints found and how far the TCP is from the target."""

    q: Joints  # (9,)
    success: bool
    pos_err: float  # metres
    rot_err: float  # radians
    iters: int


class Panda:
    """Kinematic model of a fixed-base Panda whose base sits at ``base_pose`` (4x4, world frame)."""

    def __init__(self, base_pose: Pose | None = None, tcp_frame: str = "panda_hand_tcp"):
        paths = panda_paths()
        self.model = pin.buildModelFromUrdf(paths.urdf)
        self.data = self.model.createData()
        if not self.model.existFrame(tcp_frame):
            raise ValueError(f"frame {tcp_frame!r} not in {paths.urdf}")
        self.tcp_id = self.model.getFrameId(tcp_frame)
        self.lower = np.array(self.model.lowerPositionLimit, dtype=np.float64)
        self.upper = np.array(self.model.upperPositionLimit, dtype=np.float64)
        self.joint_names = [self.model.names[i] for i in range(1, self.model.njoints)]
        self.set_base_pose(np.eye(4) if base_pose is None else base_pose)

    # ------------------------------------------------------------------ frames
    def set_base_pose(self, base_pose: Pose) -> None:
        """Place the robot base in the world (4x4 homogeneous transform)."""
        base_pose = np.asarray(base_pose, dtype=np.float64)
        self.base = pin.SE3(base_pose[:3, :3].copy(), base_pose[:3, 3].copy())
        self.base_inv = self.base.inverse()

    def clamp(self, q: Joints) -> Joints:
        return np.clip(q, self.lower, self.upper)

    def _q(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        if q.shape[0] == ARM_DOF:
            q = np.concatenate([q, [0.04, 0.04]])
        if q.shape[0] != NQ:
            raise ValueError(f"expected 7 or 9 joint values, got {q.shape[0]}")
        return q

    def fk_se3(self, q: Joints) -> pin.SE3:
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        return self.base * self.data.oMf[self.tcp_id]

    def fk(self, q: Joints) -> Pose:
        """TCP pose in the world, 4x4."""
        return self.fk_se3(q).homogeneous

    def fk_pos(self, q: Joints) -> Vec3:
        """TCP position in the world, (3,)."""
        return self.fk_se3(q).translation.copy()

    def frame_pose(self, q: Joints, frame: str) -> Pose:
        """World pose (4x4) of any named frame of the model (links for visualisation)."""
        pin.framesForwardKinematics(self.model, self.data, self._q(q))
        return (self.base * self.data.oMf[self.model.getFrameId(frame)]).homogeneous

    def jacobian(self, q: Joints) -> Jacobian:
        """TCP Jacobian (6, 9) in the world-aligned frame at the TCP: rows vx vy vz wx wy wz."""
        q = self._q(q)
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        J = pin.getFrameJacobian(self.model, self.data, self.tcp_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        R = self.base.rotation
        return np.vstack([R @ J[:3], R @ J[3:]])

    def fk_pos_jac_batch(self, Q: JointsBatch) -> tuple[Positions, PositionJacobians]:
        """Batched TCP positions (B, 3) and position Jacobians (B, 3, 9) for joints Q (B, 9)."""
        Q = np.asarray(Q, dtype=np.float64).reshape(-1, NQ)
        P = np.empty((Q.shape[0], 3))
        J = np.empty((Q.shape[0], 3, NQ))
        R = self.base.rotation
        for i, q in enumerate(Q):
            pin.computeJointJacobians(self.model, self.data, q)
            pin.updateFramePlacements(self.model, self.data)
            P[i] = (self.base * self.data.oMf[self.tcp_id]).translation
            Jl = pin.getFrameJacobian(self.model, self.data, self.tcp_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            J[i] = R @ Jl[:3]
        return P, J

    # ------------------------------------------------------------------ IK
    def ik(
        self,
        target: Pose | Vec3,
        q0: Joints | None = None,
        position_only: bool = False,
        max_iters: int = 200,
        pos_tol: float = 1e-4,
        rot_tol: float = 1e-3,
        damping: float = 1e-4,
        restarts: int = 20,
        rng: np.random.Generator | None = None,
    ) -> IKResult:
        """Damped least-squares IK on the SE(3) log error, clamped to joint limits every step.

        ``target`` is a 4x4 world pose of the TCP (or a 3-vector with ``position_only``). Fingers keep
        their value from ``q0``. When the first start (``q0``) fails, random starts inside the limits
        are tried; the best result is returned either way.
        """
        q_start = self._q(READY_Q if q0 is None else q0).copy()
        if position_only:
            goal_p = np.asarray(target, dtype=np.float64).reshape(-1)[:3]
            goal = pin.SE3(np.eye(3), goal_p)
        else:
            T = np.asarray(target, dtype=np.float64)
            goal = pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
        goal_base = self.base_inv * goal  # solve in the base frame
        rng = rng or np.random.default_rng(0)
        best: IKResult | None = None
        for attempt in range(restarts + 1):
            if attempt == 0:
                q = q_start.copy()
            else:
                q = q_start.copy()
                q[:ARM_DOF] = rng.uniform(self.lower[:ARM_DOF], self.upper[:ARM_DOF])
            res = self._solve(q, goal_base, position_only, max_iters, pos_tol, rot_tol, damping)
            if best is None or (res.pos_err + 0.1 * res.rot_err) < (best.pos_err + 0.1 * best.rot_err):
                best = res
            if res.success:
                return res
        assert best is not None
        return best

    def _solve(self, q, goal, position_only, max_iters, pos_tol, rot_tol, damping) -> IKResult:
        m, d = self.model, self.data
        pos_err = rot_err = np.inf
        for it in range(max_iters):
            pin.framesForwardKinematics(m, d, q)
            cur = d.oMf[self.tcp_id]
            if position_only:
                err_w = goal.translation - cur.translation  # world-aligned position error
                pos_err, rot_err = float(np.linalg.norm(err_w)), 0.0
                if pos_err < pos_tol:
                    return IKResult(q, True, pos_err, rot_err, it)
                pin.computeJointJacobians(m, d, q)
                J = pin.getFrameJacobian(m, d, self.tcp_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3, :ARM_DOF]
                e = err_w
            else:
                err = pin.log6(cur.actInv(goal)).vector  # in the TCP frame
                pos_err = float(np.linalg.norm(goal.translation - cur.translation))
                rot_err = float(np.linalg.norm(err[3:]))
                if pos_err < pos_tol and rot_err < rot_tol:
                    return IKResult(q, True, pos_err, rot_err, it)
                pin.computeJointJacobians(m, d, q)
                J = pin.getFrameJacobian(m, d, self.tcp_id, pin.ReferenceFrame.LOCAL)[:, :ARM_DOF]
                Jlog = pin.Jlog6(cur.actInv(goal))
                J = -Jlog @ J  # d(err)/dq; err decreases along -J
                e = -err
            dq = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(J.shape[0]), e)
            step = np.linalg.norm(dq)
            if step > 0.5:
                dq *= 0.5 / step
            q = q.copy()
            q[:ARM_DOF] = np.clip(q[:ARM_DOF] + dq, self.lower[:ARM_DOF], self.upper[:ARM_DOF])
        return IKResult(q, False, pos_err, rot_err, max_iters)


_thread = threading.local()


def thread_panda(base_pose: Pose | None = None) -> Panda:
    """This thread's Panda, placed at ``base_pose`` (4x4 world pose of the base; None = the world origin).

    The one provider of a shared model: building a pinocchio model costs ~20 ms, and its ``Data`` is not
    thread-safe, so each thread (the studio samples off the UI thread) gets its own instance, reused by
    guidance, the differentiable FK and the state builder. Every call sets the base pose, so a caller never
    sees the placement another caller left behind; keep the returned object within one call."""
    panda = getattr(_thread, "panda", None)
    if panda is None:
        panda = _thread.panda = Panda()
    panda.set_base_pose(np.eye(4) if base_pose is None else np.asarray(base_pose, dtype=np.float64))
    return panda
