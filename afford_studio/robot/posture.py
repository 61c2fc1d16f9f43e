"""Arm posture chosen from the affordance: which of the Panda's arm configurations to grasp with.

The Panda has 7 joints for a 6-D TCP pose, so every grasp pose has a one-parameter family of arm
configurations (the elbow's swivel). Chained IK from the home pose lands on whichever member its path
happens to reach; for a door whose handle sweeps a large arc (a dishwasher: 0.44-0.56 m from its hinge)
that member often runs joint 6 into its limit (3.75 rad) part-way through the opening, and the grasp is
lost. The scripted expert avoids this by planning the whole motion before it moves. The policy's TCP
executor can do the same with what it knows before contact: the transferred affordance (contact ``c``
and post-contact path ``tau``) predicts the motion the grasp will undergo, so the executor

1. turns ``(c, tau)`` into rigid motions of the grasp frame (``arc_motions``: a circle about a fitted
   hinge axis for a door, a translation for a drawer),
2. samples members of the self-motion family at the grasp pose (``self_motion``: the TCP held fixed,
   the arm moved in the Jacobian's null space toward random postures) and follows the predicted motion
   from each by chained IK (``follow``), and
3. keeps the nearest one that follows it to the end with a joint-limit margin (``choose_posture``).

Executing the policy's TCP targets with a null-space pull toward that posture (``robot.state``'s
``joints_from_tcp_actions(q_pref=...)``) leaves every commanded TCP pose as it is: only the elbow moves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from afford_studio.robot.panda import ARM_DOF, Panda
from afford_studio.shapes import Joints, Pose

STRAIGHT_TOL = 0.005  # m: a path within this of its chord is a translation (a drawer)
SELF_MOTION_STEP = 0.05  # rad: largest joint change of one null-space step


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """The rotation (3, 3) by ``angle`` radians about ``axis`` (3,)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()


def hinge_axis(trajectory: np.ndarray, contact: np.ndarray | None = None) -> np.ndarray | None:
    """The unit axis (3,) a post-contact path ``trajectory`` (L, 3), world frame, turns about (the normal of
    the plane through its points; its sign is arbitrary), or None for a straight path (within
    ``STRAIGHT_TOL`` of its chord, or no motion). ``contact`` (3,), when given, is the path's first point.
    Raises ``ValueError`` for a path that is not (L >= 2, 3) of finite numbers."""
    P = np.asarray(trajectory, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2 or not np.isfinite(P).all():
        raise ValueError(f"a trajectory must be finite numbers of shape (L >= 2, 3), got shape {P.shape}")
    if contact is not None:
        P = np.vstack([np.asarray(contact, dtype=np.float64).reshape(3), P])
    chord = P[-1] - P[0]
    span = float(np.linalg.norm(chord))
    if span < 1e-9:
        return None  # no motion at all: nothing turns
    u = chord / span
    rel = P - P[0]
    if np.linalg.norm(rel - np.outer(rel @ u, u), axis=1).max() < STRAIGHT_TOL:
        return None
    return np.linalg.svd(P - P.mean(0))[2][2]


def hinge_circle(contact: np.ndarray, traj: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The hinge a door's post-contact path turns about: a point on its axis (3,), the circle's centre in the
    path's plane, and the unit axis (3,) oriented so the path turns positively about it (right hand), both
    world frame; None for a straight path (``hinge_axis``). The circle is a least-squares (Kasa) fit through
    the contact ``c`` (3,) and the path ``traj`` (L, 3)."""
    c = np.asarray(contact, dtype=np.float64).reshape(3)
    P = np.asarray(traj, dtype=np.float64).reshape(-1, 3)
    pts = np.vstack([c, P])  # (L + 1, 3)
    n = hinge_axis(pts)
    if n is None:
        return None
    chord = pts[-1] - pts[0]
    u = chord / np.linalg.norm(chord)
    centred = pts - pts.mean(0)
    e1 = u - (u @ n) * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    xy = np.stack([centred @ e1, centred @ e2], axis=1)  # (L + 1, 2) in the plane
    A = np.column_stack([2 * xy, np.ones(len(xy))])  # Kasa fit: |p|^2 = 2 p.o + k
    o2 = np.linalg.lstsq(A, (xy**2).sum(1), rcond=None)[0][:2]
    centre = pts.mean(0) + o2[0] * e1 + o2[1] * e2
    if np.cross(c - centre, pts[-1] - centre) @ n < 0:
        n = -n
    return centre, n


def turn_angle(centre: np.ndarray, axis: np.ndarray, start: np.ndarray, p: np.ndarray) -> float:
    """The signed angle (rad) about ``axis`` (3,) through ``centre`` (3,) from point ``start`` (3,) to ``p``
    (3,), both projected onto the plane normal to the axis."""
    r0, r1 = start - centre, p - centre
    r0 = r0 - (r0 @ axis) * axis
    r1 = r1 - (r1 @ axis) * axis
    return float(np.arctan2(np.cross(r0, r1) @ axis, r0 @ r1))


def arc_motions(contact: np.ndarray, traj: np.ndarray) -> np.ndarray:
    """Rigid motions (L, 4, 4), world frame, that carry the contact ``c`` (3,) to each point of the
    post-contact path ``traj`` (L, 3): a rotation about the axis of the circle through ``c`` and the path
    when the path bends (a door, ``hinge_circle``), a translation when it is straight to ``STRAIGHT_TOL`` (a
    drawer)."""
    c = np.asarray(contact, dtype=np.float64).reshape(3)
    P = np.asarray(traj, dtype=np.float64).reshape(-1, 3)
    out = np.tile(np.eye(4), (len(P), 1, 1))
    fit = hinge_circle(c, P)
    if fit is None:
        out[:, :3, 3] = P - c
        return out
    centre, n = fit
    for k, p in enumerate(P):
        out[k] = rotation_motion(centre, n, turn_angle(centre, n, c, p))
    return out


def rotation_motion(centre: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """The rigid motion (4, 4) turning by ``angle`` (rad) about ``axis`` (3,) through ``centre`` (3,)."""
    M = np.eye(4)
    M[:3, :3] = rotation_about(axis, angle)
    M[:3, 3] = centre - M[:3, :3] @ centre
    return M


def _pose_error_jacobian(panda: Panda, q: np.ndarray, goal: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
    """The TCP's SE(3) log error (6,) to ``goal`` (base frame) and its Jacobian (6, 7) at ``q`` (9,)."""
    m, d = panda.model, panda.data
    pin.framesForwardKinematics(m, d, q)
    cur = d.oMf[panda.tcp_id]
    err = pin.log6(cur.actInv(goal)).vector
    pin.computeJointJacobians(m, d, q)
    J = -pin.Jlog6(cur.actInv(goal)) @ pin.getFrameJacobian(m, d, panda.tcp_id, pin.ReferenceFrame.LOCAL)[:, :ARM_DOF]
    return err, J


def self_motion(panda: Panda, q: Joints, T: Pose, q_pref: Joints, iters: int = 1, step: float = SELF_MOTION_STEP,
                damping: float = 1e-4) -> np.ndarray:
    """Joints (9,) after ``iters`` steps that hold the TCP at world pose ``T`` (4x4) and move the arm toward
    ``q_pref`` (9,) inside the Jacobian's null space (each step at most ``step`` rad a joint), within the
    joint limits. The fingers keep their values."""
    q = np.asarray(q, dtype=np.float64).copy()
    T = np.asarray(T, dtype=np.float64)
    goal = panda.base_inv * pin.SE3(T[:3, :3].copy(), T[:3, 3].copy())
    lo, hi = panda.lower[:ARM_DOF], panda.upper[:ARM_DOF]
    pref = np.asarray(q_pref, dtype=np.float64)[:ARM_DOF]
    for _ in range(iters):
        err, J = _pose_error_jacobian(panda, q, goal)
        Jp = J.T @ np.linalg.inv(J @ J.T + damping * np.eye(6))
        dq = (np.eye(ARM_DOF) - Jp @ J) @ (pref - q[:ARM_DOF])  # the null-space move, first order
        big = np.abs(dq).max()
        if big > step:
            dq *= step / big
        q[:ARM_DOF] = np.clip(q[:ARM_DOF] + Jp @ (-err) + dq, lo, hi)
        for _ in range(2):  # take the TCP back onto T (the move's second-order drift, clamping)
            err, J = _pose_error_jacobian(panda, q, goal)
            Jp = J.T @ np.linalg.inv(J @ J.T + damping * np.eye(6))
            q[:ARM_DOF] = np.clip(q[:ARM_DOF] + Jp @ (-err), lo, hi)
    return q


def joint_margin(panda: Panda, q: Joints) -> float:
    """The smallest distance (rad) of an arm joint of ``q`` to its limits."""
    q = np.asarray(q)[:ARM_DOF]
    return float(np.min(np.minimum(q - panda.lower[:ARM_DOF], panda.upper[:ARM_DOF] - q)))


def follow(panda: Panda, q: Joints, T_grasp: Pose, motions: np.ndarray, substeps: int = 4,
           tol: float = 0.01) -> tuple[float, float]:
    """How well joints ``q`` (9,) holding ``T_grasp`` (4x4) follow the grasp frame through ``motions``
    (L, 4, 4) by chained damped IK (``substeps`` interpolated poses between waypoints): the fraction of
    the path followed before the TCP misses it by more than ``tol`` metres, and the smallest joint-limit
    margin (rad) on the way."""
    q = np.asarray(q, dtype=np.float64).copy()
    T_grasp = np.asarray(T_grasp, dtype=np.float64)
    margin = joint_margin(panda, q)
    prev = np.eye(4)
    n = len(motions)
    for k, M in enumerate(motions):
        for s in np.linspace(0.0, 1.0, substeps + 1)[1:]:
            Mi = _blend(prev, M, s)
            r = panda.ik(Mi @ T_grasp, q, restarts=0, max_iters=60)
            q = r.q.copy()
            margin = min(margin, joint_margin(panda, q))
            if r.pos_err > tol:
                return k / n, margin
        prev = M
    return 1.0, margin


def _blend(A: np.ndarray, B: np.ndarray, s: float) -> np.ndarray:
    """The rigid motion a fraction ``s`` of the way from ``A`` to ``B`` (4x4 each)."""
    from scipy.spatial.transform import Rotation, Slerp

    rots = Rotation.from_matrix(np.stack([A[:3, :3], B[:3, :3]]))
    out = np.eye(4)
    out[:3, :3] = Slerp([0.0, 1.0], rots)([s]).as_matrix()[0]
    out[:3, 3] = (1 - s) * A[:3, 3] + s * B[:3, 3]
    return out


@dataclass
class PostureChoice:
    """The arm posture to grasp with: ``q`` (9,), how far it follows the predicted motion (``reach``, 0-1)
    and its smallest joint-limit margin on the way (rad); ``baseline_*``: the same for the posture the
    arm would have taken anyway; ``candidates``: how many self-motion members were tried."""

    q: np.ndarray
    reach: float
    margin: float
    baseline_reach: float
    baseline_margin: float
    candidates: int


MIN_MARGIN = 0.05  # rad: a posture this far from every joint limit along the motion is good enough


def choose_posture(panda: Panda, q: Joints, T_grasp: Pose, motions: np.ndarray, n_walks: int = 8,
                   walk_iters: int = 60, every: int = 15, seed: int = 0) -> PostureChoice:
    """A member of ``T_grasp``'s (4x4) self-motion family that follows ``motions`` (L, 4, 4) to the end
    with a joint margin of at least ``MIN_MARGIN``, as close to the arm's own posture as possible (the
    arm has to swing there before the grasp). ``q`` (9,) is first moved onto ``T_grasp`` by IK; the
    candidates are the points every ``every`` steps of ``n_walks`` null-space walks from there toward
    random postures (deterministic in ``seed``). Without such a member: the furthest-reaching one, then
    the widest margin."""
    rng = np.random.default_rng(seed)
    q = np.asarray(q, dtype=np.float64).reshape(-1).copy()
    base = panda.ik(T_grasp, q, restarts=0, max_iters=100).q
    base_reach, base_margin = follow(panda, base, T_grasp, motions)

    def key(reach: float, margin: float, cand: np.ndarray) -> tuple:
        change = float(np.abs(cand[:ARM_DOF] - base[:ARM_DOF]).max())
        return (reach, 1, -change) if margin >= MIN_MARGIN else (reach, 0, margin)

    best, best_reach, best_margin = base, base_reach, base_margin
    best_key = key(base_reach, base_margin, base)
    lo, hi = panda.lower[:ARM_DOF], panda.upper[:ARM_DOF]
    target = np.asarray(T_grasp)[:3, 3]
    tried = 0
    for _ in range(n_walks):
        pref = base.copy()
        pref[:ARM_DOF] = rng.uniform(lo, hi)
        cand = base
        for _ in range(walk_iters // every):
            cand = self_motion(panda, cand, T_grasp, pref, iters=every)
            if np.linalg.norm(panda.fk(cand)[:3, 3] - target) > 2e-3:
                break  # the walk drifted off the grasp pose (a singular posture): not a member
            tried += 1
            reach, margin = follow(panda, cand, T_grasp, motions)
            k = key(reach, margin, cand)
            if k > best_key:
                best, best_reach, best_margin, best_key = cand, reach, margin, k
    return PostureChoice(q=best, reach=best_reach, margin=round(best_margin, 3), baseline_reach=base_reach,
                         baseline_margin=round(base_margin, 3), candidates=tried)


# ------------------------------------------------------------------------------------------------ grasp pitch
PITCHES_DEG = (0.0, -10.0, 10.0, -20.0, 20.0, -30.0, 30.0)
"""Degrees about the hinge-axis direction a grasp may be turned by (``choose_pitch``), smallest first."""


@dataclass
class PitchChoice:
    """The grasp turned by ``angle`` (rad) about the hinge-axis direction ``axis`` (3,): how far it follows
    the predicted motion (``reach``, 0-1) and its smallest joint-limit margin (rad); ``baseline_*``: the
    same for the grasp as predicted (angle 0)."""

    angle: float
    axis: np.ndarray
    reach: float
    margin: float
    baseline_reach: float
    baseline_margin: float


def choose_pitch(panda: Panda, q: Joints, T_grasp: Pose, motions: np.ndarray, axis: np.ndarray,
                 pitches_deg: tuple[float, ...] = PITCHES_DEG) -> PitchChoice:
    """The turn of the grasp ``T_grasp`` (4x4, world) about ``axis`` (3,) through its TCP that lets the arm
    follow ``motions`` (L, 4, 4) furthest, then with the widest joint margin (at least ``MIN_MARGIN`` counts
    as wide enough), then the smallest turn.

    Why the turn is free: a handle bar parallel to the hinge stays parallel to it while the door turns, and
    fingers closed across the bar hold it at any angle about the bar's axis; the arm's wrist, though, runs
    into its limit part-way through a large drop-down door's arc for some of those angles (the scripted
    expert pitches its approach by 35-50 degrees there). Each candidate is solved by IK from ``q`` (9,) and
    followed by ``follow``."""
    axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    T_grasp = np.asarray(T_grasp, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64).reshape(-1)
    best = None
    base = (0.0, 0.0)
    for deg in pitches_deg:
        T = T_grasp.copy()
        T[:3, :3] = rotation_about(axis, np.deg2rad(deg)) @ T_grasp[:3, :3]
        q0 = panda.ik(T, q, restarts=0, max_iters=100).q
        reach, margin = follow(panda, q0, T, motions)
        if deg == 0.0:
            base = (reach, margin)
        key = (round(reach, 3), min(margin, MIN_MARGIN), -abs(deg))
        if best is None or key > best[0]:
            best = (key, deg, reach, margin)
    _, deg, reach, margin = best
    return PitchChoice(angle=float(np.deg2rad(deg)), axis=axis, reach=reach, margin=round(margin, 3),
                       baseline_reach=base[0], baseline_margin=round(base[1], 3))
