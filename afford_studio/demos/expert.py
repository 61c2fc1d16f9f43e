"""Scripted expert for every task, using privileged ground truth (the part's handle and joint).

Plan (all from the episode's initial state, open loop):
1. joint-space move to a far pre-grasp 0.20 m in front of the handle (IK of the TCP pose);
2. straight line to 0.10 m in front, then straight in to the grip bar's centre (TCP z = into the
   part, fingers closing across the bar);
3. close the gripper (finger targets 0) while holding the arm;
4. move along the part's joint motion: the grasp pose carried by the door's rotation about its hinge, or by
   the drawer's slide, over the task's ``TaskSpec.motion`` (the opening tasks: from closed to the part's
   ``open_target``, 45 deg / 0.21 m; CloseDrawer: from the episode's initial opening back to closed), then hold.
Every Cartesian path is IK-solved waypoint by waypoint (warm-started, damped IK of ``robot.panda``) and
joint targets are densified so no joint moves more than ``max_joint_step`` per control step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from afford_studio.robot.panda import ARM_DOF, NQ

GRIPPER_OPEN = 0.04
GRIPPER_CLOSED = 0.0


@dataclass
class ExpertConfig:
    far_dist: float = 0.20  # m in front of the handle: end of the joint-space move
    pre_dist: float = 0.10  # m in front of the handle: start of the straight approach
    grasp_depth: float = 0.0  # m past the bar centre along the approach (negative = stop short)
    free_step: float = 0.02  # m of TCP travel per control step, far -> pre
    approach_step: float = 0.008  # m per control step, pre -> grasp
    max_joint_step: float = 0.04  # rad per control step, any arm joint
    close_steps: int = 14
    pull_step_door: float = float(np.deg2rad(1.0))  # rad per control step
    pull_step_drawer: float = 0.004  # m per control step
    hold_steps: int = 6
    ik_tol: float = 5e-3  # m; waypoints the IK misses by more make the plan infeasible
    ik_rot_tol: float = 0.04  # rad, likewise
    n_ik_seeds: int = 16  # random IK starts for the pre-grasp configuration
    max_candidates: int = 4  # pre-grasp configurations tried per finger orientation and pitch
    pitches_deg: tuple[float, ...] = (0.0, 20.0, 35.0, 50.0, 65.0)  # approach tilts tried, in order


@dataclass
class ExpertPlan:
    """Joint targets (T, 9) and the index where the pull phase starts (gripper closed on the handle)."""

    actions: np.ndarray
    grasp_index: int
    pull_index: int
    flip: bool
    ik_max_err: float
    phases: list[str] = field(default_factory=list)
    pitch: float = 0.0


class PlanningError(RuntimeError):
    pass


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(axis / np.linalg.norm(axis) * angle).as_matrix()


def _grasp_tcp(env, flip: bool, pitch: float = 0.0) -> np.ndarray:
    """TCP pose (4x4) centred on the grip bar: z into the part, fingers (y) across the bar, the approach
    tilted down by ``pitch`` (rad) about the horizontal axis across it (low handles need it)."""
    G = env.grasp_pose()
    a, b, n = G[:3, 0], G[:3, 1], G[:3, 2]
    z = -n
    y = -b if flip else b
    x = np.cross(y, z)
    R = np.stack([x, y, z], axis=1)
    if pitch:
        h = np.cross(z, [0.0, 0.0, 1.0])
        if np.linalg.norm(h) > 1e-6:
            Rp = _rot(h, pitch)
            if (Rp @ z)[2] > 0:
                Rp = _rot(h, -pitch)
            R = Rp @ R
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = G[:3, 3]
    return T


def _translate(T: np.ndarray, d: np.ndarray) -> np.ndarray:
    T = T.copy()
    T[:3, 3] = T[:3, 3] + d
    return T


class ScriptedExpert:
    def __init__(self, config: ExpertConfig | None = None):
        self.cfg = config or ExpertConfig()

    # ------------------------------------------------------------------ IK helpers
    def _ik(self, env, T, q0, restarts=0):
        r = env.panda.ik(T, q0, restarts=restarts, max_iters=100)
        return r

    def _line(self, env, T0, T1, q0, step, fingers) -> tuple[list[np.ndarray], float]:
        """IK along a straight TCP line (same orientation as T1) from T0 to T1."""
        d = np.linalg.norm(T1[:3, 3] - T0[:3, 3])
        n = max(int(np.ceil(d / step)), 1)

        def pose(s):
            T = T1.copy()
            T[:3, 3] = (1 - s) * T0[:3, 3] + s * T1[:3, 3]
            return T

        return self._follow(env, (pose(s) for s in np.linspace(0, 1, n + 1)[1:]), q0, fingers)

    def _follow(self, env, poses, q0, fingers) -> tuple[list[np.ndarray], float]:
        """IK of each TCP pose in turn, warm-started from the last solution, fingers held at ``fingers``: the
        joint waypoints and the largest position error (``PlanningError`` when a waypoint is missed)."""
        qs, q, err = [], q0.copy(), 0.0
        for T in poses:
            r = self._ik(env, T, q)
            self._check(r)
            q = r.q.copy()
            q[7:] = fingers
            err = max(err, r.pos_err)
            qs.append(q)
        return qs, err

    def _check(self, r) -> None:
        if r.pos_err > self.cfg.ik_tol or r.rot_err > self.cfg.ik_rot_tol:
            raise PlanningError(f"IK misses a waypoint by {r.pos_err * 1000:.1f} mm / {np.rad2deg(r.rot_err):.1f} deg")

    def _densify(self, qs: list[np.ndarray], q_start: np.ndarray) -> list[np.ndarray]:
        out, prev = [], q_start
        for q in qs:
            k = max(int(np.ceil(np.max(np.abs(q[:ARM_DOF] - prev[:ARM_DOF])) / self.cfg.max_joint_step)), 1)
            for s in np.linspace(0, 1, k + 1)[1:]:
                out.append((1 - s) * prev + s * q)
            prev = q
        return out

    # ------------------------------------------------------------------ planning
    def _far_candidates(self, env, Tfar, q0, rng) -> list[np.ndarray]:
        """Distinct IK solutions of the far pre-grasp, best first (near q0, away from joint limits)."""
        lo, hi = env.panda.lower[:ARM_DOF], env.panda.upper[:ARM_DOF]
        starts = [q0] + [np.concatenate([rng.uniform(lo, hi), q0[7:]]) for _ in range(self.cfg.n_ik_seeds)]
        sols = []
        for s in starts:
            r = env.panda.ik(Tfar, s, restarts=0, max_iters=150)
            if r.pos_err > self.cfg.ik_tol or r.rot_err > 0.02:
                continue
            q = r.q
            if any(np.max(np.abs(q[:ARM_DOF] - o[:ARM_DOF])) < 0.05 for o in sols):
                continue
            sols.append(q)
        mid, span = (lo + hi) / 2, (hi - lo) / 2

        def cost(q):
            margin = np.min(1.0 - np.abs(q[:ARM_DOF] - mid) / span)
            return float(np.sum(np.abs(q[:ARM_DOF] - q0[:ARM_DOF]))) * 0.3 - 3.0 * margin

        return sorted(sols, key=cost)

    def plan(self, env) -> ExpertPlan:
        """Joint-target plan for the env's current episode; raises ``PlanningError`` when infeasible."""
        c = self.cfg
        q0 = env.sim.qpos.copy()
        rng = np.random.default_rng(0)
        errors = []
        for pitch in c.pitches_deg:
            for flip in (False, True):
                Tg = _grasp_tcp(env, flip, np.deg2rad(pitch))
                n = -Tg[:3, 2]  # back out along the (tilted) approach
                Tg_in = _translate(Tg, -n * c.grasp_depth)
                Tfar = _translate(Tg, n * c.far_dist)
                cands = self._far_candidates(env, Tfar, q0, rng)
                for q_far in cands[: c.max_candidates]:
                    try:
                        plan = self._plan_from(env, q0, q_far, Tfar, Tg_in, flip)
                        plan.pitch = float(pitch)
                        return plan
                    except PlanningError as exc:
                        errors.append(f"pitch {pitch}: {exc}")
        raise PlanningError(f"no feasible grasp/pull plan for {env.entry.object_id} {env.entry.part}: "
                            + ("; ".join(errors[:3]) or "pre-grasp unreachable"))

    def _pull(self, env, Tg, q_grasp) -> tuple[list[np.ndarray], float]:
        """IK of the grasp pose ``Tg`` carried along the task's part motion (``TaskSpec.motion`` from the
        episode's initial opening), gripper closed: the joint waypoints and the largest position error."""
        part = env.part_ann
        To = env.object_pose
        To_inv = np.linalg.inv(To)
        start, end = env.spec.motion(part, env.initial_opening)
        back = np.linalg.inv(part.motion(start)) if start else None  # grasp pose -> the part's closed pose
        step = self.cfg.pull_step_door if part.kind == "door" else self.cfg.pull_step_drawer
        k = max(int(np.ceil(abs(end - start) / step)), 1)
        moves = (part.motion(s) if back is None else part.motion(s) @ back for s in np.linspace(start, end, k + 1)[1:])
        return self._follow(env, (To @ M @ To_inv @ Tg for M in moves), q_grasp, GRIPPER_CLOSED)

    def _plan_from(self, env, q0, q_far, Tfar, Tg, flip) -> ExpertPlan:
        c = self.cfg
        n = -Tg[:3, 2]
        q_far = q_far.copy()
        q_far[7:] = GRIPPER_OPEN
        acts = self._densify([q_far], q0)
        phases = ["move"] * len(acts)
        Tpre = _translate(Tg, n * c.pre_dist)
        qs, e1 = self._line(env, Tfar, Tpre, q_far, c.free_step, GRIPPER_OPEN)
        qs2, e2 = self._line(env, Tpre, Tg, qs[-1], c.approach_step, GRIPPER_OPEN)
        seg = self._densify(qs + qs2, q_far)
        acts += seg
        phases += ["approach"] * len(seg)
        q_grasp = acts[-1].copy()
        grasp_index = len(acts)
        for _ in range(c.close_steps):
            q = q_grasp.copy()
            q[7:] = GRIPPER_CLOSED
            acts.append(q)
            phases.append("close")
        pull_index = len(acts)
        pull, e3 = self._pull(env, Tg, acts[-1])
        seg = self._densify(pull, acts[-1])
        acts += seg
        phases += ["pull"] * len(seg)
        for _ in range(c.hold_steps):
            acts.append(acts[-1].copy())
            phases.append("hold")
        err = max(e1, e2, e3)
        if err > c.ik_tol:
            raise PlanningError(f"IK misses a waypoint by {err * 1000:.1f} mm")
        A = np.asarray(acts, dtype=np.float64)
        lim_lo, lim_hi = env.panda.lower, env.panda.upper
        A = np.clip(A, lim_lo, lim_hi)
        return ExpertPlan(actions=A, grasp_index=grasp_index, pull_index=pull_index, flip=flip, ik_max_err=err, phases=phases)


@dataclass
class EpisodeResult:
    success: bool  # the task test held at some step of the pull / hold phase
    opening: float  # final opening (rad or m)
    grasped: bool  # handle grasped at the end
    steps: int
    plan: ExpertPlan | None
    error: str = ""
    success_step: int = -1  # first step at which the task test held
    final_success: bool = False  # the task test holds after the last step


def run_expert(env, expert: ScriptedExpert | None = None, reset_seed: int | None = None, on_step=None,
               reset: bool = True, with_points: bool | None = None) -> EpisodeResult:
    """Reset ``env`` (unless ``reset=False``), plan and execute the expert.

    ``on_step(t, obs, action)`` is called before each action is applied (the recorder hooks in here);
    observations carry point clouds when ``with_points`` (default: when ``on_step`` is given)."""
    expert = expert or ScriptedExpert()
    with_points = on_step is not None if with_points is None else with_points
    obs = env.reset(seed=reset_seed) if reset else env.observe(with_points=with_points)
    if reset and not with_points:
        obs = env.observe(with_points=False)
    try:
        plan = expert.plan(env)
    except PlanningError as exc:
        return EpisodeResult(False, env.part_opening(), False, 0, None, str(exc))
    first_ok = -1
    for t, a in enumerate(plan.actions):
        if on_step is not None:
            on_step(t, obs, a)
        env.step(a)
        if first_ok < 0 and t >= plan.pull_index and env.success():
            first_ok = t
        if t + 1 < len(plan.actions):
            obs = env.observe(with_points=with_points)
    final = env.success()
    return EpisodeResult(first_ok >= 0 or final, env.part_opening(), env.grasped(), len(plan.actions), plan, "",
                         first_ok, final)
