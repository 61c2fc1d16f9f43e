"""Controllers the rollout runner can drive: a trained policy checkpoint, or scripted references.

A controller has ``n_obs``, ``n_action``, ``n_points``, ``uses_affordance`` and two methods:

``reset(env, affordance, seed)``      before the first step (scripted controllers plan here, with the env)
``act(history, affordance) -> Chunk`` ``history``: the last ``n_obs`` ``Observation``s, oldest first

``PolicyController`` wraps ``AffordancePolicy.predict``; ``PlanController`` replays a joint plan
(``oracle``: the scripted expert's plan, which must succeed; ``wrong``: the expert's plan for a handle
moved sideways, which must fail; ``hold``: the initial joints forever).
A worker loads each checkpoint once (``ControllerCache``, held by ``eval.resources.RolloutResources``).
``act_batch(controllers, histories, affordances)`` acts for several episodes at once, the policy
controllers that share a network in one batched forward pass (``eval.runner.run_episode_batch``).

``obs_resolution`` is the (width, height) of the camera whose clouds the controller expects: a checkpoint's
``PolicyConfig.obs_resolution`` (checkpoints that record none were trained on 640x480 clouds, the only
camera before the observation camera existed); the scripted controllers look at no cloud.
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Protocol

import numpy as np

from afford_studio.eval.episode import PolicySource
from afford_studio.robot.state import ACTION_DIM, DEFAULT_REACH


@dataclass
class Chunk:
    """One controller call: joint targets to execute (n, 9) and what the model predicted around them."""

    actions: np.ndarray  # (n_action, 9) executed in order
    action_full: np.ndarray | None = None  # (horizon, 9) whole predicted sequence, if any
    guidance_active: bool = False  # guidance changed at least one DDIM update of this sample
    guided_iterations: int = 0  # DDIM iterations on which some horizon step was inside the gate
    info: dict[str, Any] = dataclasses.field(default_factory=dict)


class Controller(Protocol):
    n_obs: int
    n_action: int
    n_points: int
    uses_affordance: bool
    label: str
    needs_points: bool  # False: the rollout renders no clouds for it
    obs_resolution: tuple[int, int]  # (width, height) of the observation camera it expects

    def reset(self, env, affordance: dict | None, seed: int) -> None: ...

    def act(self, history: list, affordance: dict | None) -> Chunk: ...


# ---------------------------------------------------------------------------------------------- policy
class PolicyController:
    """A trained ``AffordancePolicy`` (any variant). ``guidance``: a GuidanceConfig, or None for eta=0 DDIM."""

    def __init__(self, policy, guidance=None, label: str = "policy", device: str = "cpu", posture: str = "off",
                 held: str = "auto", execution=None):
        from afford_studio.policy.config import ExecutionConfig

        self.policy = policy
        self.cfg = policy.cfg
        self.guidance = guidance
        self.execution = ExecutionConfig() if execution is None else execution
        self.label = label
        from afford_studio.policy.layout import Layout

        tcp = Layout.of(self.cfg).actions.tcp_targets
        reach = self.execution.reach
        aligned = getattr(self.cfg, "frame", "world") == "aligned"  # the frame that follows the trajectory
        self.posture = (ArcPosture() if posture == "arc" else GraspPitch(reach) if posture == "pitch"
                        else BarRoll(reach) if aligned else None) \
            if tcp else None
        self.held = (HeldCarry() if held == "carry" else GraspSeat() if held in ("seat", "auto") else None) \
            if tcp else None
        self.n_obs = int(self.cfg.n_obs)
        self.n_action = int(self.cfg.n_action)
        self.n_points = int(self.cfg.input_points)  # what the runner renders (the policy may crop it)
        self.uses_affordance = bool(self.cfg.use_contact or self.cfg.use_traj or guidance is not None)
        self.needs_points = True
        self.obs_resolution = checkpoint_obs_resolution(self.cfg)
        self.generator = None
        self.route: str | None = None  # a routed checkpoint's member for this episode (``reset``)

    def reset(self, env, affordance, seed: int) -> None:
        import torch

        self.generator = torch.Generator().manual_seed(int(seed))
        self.route = self.policy.route(affordance) if hasattr(self.policy, "route") else None
        if self.posture is not None:
            self.posture.reset(affordance)
        if self.held is not None:
            self.held.reset(affordance)

    def _observed(self, state: np.ndarray) -> np.ndarray:
        """The raw state (16,) as the policy is shown it: an executor that turns the policy's targets
        (``GraspPitch``) shows it the state turned back, so the policy sees the motion it commanded."""
        seat = getattr(self.held, "observed", None)
        state = state if seat is None else seat(state)
        fn = getattr(self.posture, "observed", None)
        return state if fn is None else fn(state)

    def _chunk(self, res, b: int, history: list, affordance: dict | None, active: bool, iters: int) -> Chunk:
        """Row ``b`` of a ``PredictResult`` as a Chunk; with a posture the TCP actions are executed again
        (``ArcPosture.joints``) from the same joints, so only the arm's null-space motion differs."""
        full = res.action_full[b].detach().cpu().numpy().astype(np.float64)  # (horizon, 9)
        info: dict[str, Any] = {}
        executor = self.posture is not None or self.held is not None
        if executor and affordance is not None and res.native is not None:
            native = res.native[b].detach().cpu().numpy().astype(np.float64)  # (horizon, 10) world TCP actions
            state = np.asarray(history[-1].state, np.float64)
            if self.held is not None:
                carried, info = self.held.targets(native, self._observed(state))
                if carried is not None:
                    from afford_studio.robot.panda import thread_panda
                    from afford_studio.robot.state import joints_from_tcp_actions

                    native = carried
                    full = joints_from_tcp_actions(native, state[:9], thread_panda(), reach=self.execution.reach)
            if self.posture is not None:
                full, more = self.posture.joints(native, state, affordance, full)
                info = {**info, **more}
        start = self.n_obs - 1
        return Chunk(actions=full[start : start + self.n_action], action_full=full, guidance_active=active,
                     guided_iterations=iters, info=info)

    def act(self, history: list, affordance: dict | None) -> Chunk:
        pc = np.stack([o.point_cloud for o in history])[None].astype(np.float32)  # (1, n_obs, N, 3)
        st = np.stack([self._observed(o.state) for o in history])[None].astype(np.float32)  # (1, n_obs, 16)
        aff = None if affordance is None else policy_affordance([affordance])
        res = self.policy.predict({"point_cloud": pc, "state": st}, aff, guidance=self.guidance,
                                  generator=self.generator, return_trace=self.guidance is not None,
                                  execution=self.execution)
        active, iters = False, 0
        tr = getattr(res, "trace", None)
        if tr is not None and self.guidance is not None and self.guidance.enabled:
            guided = tr.guided.bool()  # (S,)
            act_s = tr.active[:, 0].any(dim=-1) & guided  # (S,) some step inside the gate on a guided iteration
            iters = int(act_s.sum())
            active = iters > 0
        return self._chunk(res, 0, history, affordance, active, iters)

    @staticmethod
    def act_many(ctrls: list["PolicyController"], histories: list[list], affordances: list[dict | None],
                 width: int | None = None) -> list[Chunk]:
        """One ``predict`` call for several episodes' controllers that share a network and guidance
        (``act_batch`` groups them): batch row b is episode b, sampled with its own controller's generator
        (its noise is what it would draw alone). The inputs and outputs are ``act``'s, row by row (keep the
        two in step: tests/test_eval_runner.py compares an episode alone and batched).

        ``width``: run the network at this batch size whatever the number of episodes, padding with copies
        of row 0 (their noise from a throwaway generator, their outputs dropped). The CPU matrix kernels
        round differently at different batch sizes (~1e-6), but at one batch size a row's result depends
        on that row alone; a fixed width therefore makes an episode's actions independent of how many
        episodes and which ones share its call."""
        import torch

        head = ctrls[0]
        n = len(ctrls)
        pad = max(0, int(width or n) - n)
        rows = list(range(n)) + [0] * pad
        pc = np.stack([np.stack([o.point_cloud for o in histories[i]]) for i in rows]).astype(np.float32)  # (B, n_obs, N, 3)
        st = np.stack([np.stack([ctrls[i]._observed(o.state) for o in histories[i]]) for i in rows]).astype(np.float32)  # (B, n_obs, 16)
        aff = None if affordances[0] is None else policy_affordance([affordances[i] for i in rows])
        gens = [c.generator for c in ctrls] + [torch.Generator().manual_seed(0) for _ in range(pad)]
        res = head.policy.predict({"point_cloud": pc, "state": st}, aff, guidance=head.guidance,
                                  generator=gens[0] if len(gens) == 1 else gens, return_trace=head.guidance is not None,
                                  execution=head.execution)
        tr = getattr(res, "trace", None)
        out = []
        for b in range(n):
            active, iters = False, 0
            if tr is not None and head.guidance is not None and head.guidance.enabled:
                guided = tr.guided.bool()  # (S,)
                act_s = tr.active[:, b].any(dim=-1) & guided  # (S,) some step inside the gate on a guided iteration
                iters = int(act_s.sum())
                active = iters > 0
            out.append(ctrls[b]._chunk(res, b, histories[b], affordances[b], active, iters))
        return out

    def batch_key(self, affordance: dict | None):
        """Controllers with equal keys can act in one batched call (same network, guidance, inputs; a routed
        checkpoint's episodes by the member their affordance routes to)."""
        route = self.policy.route(affordance) if hasattr(self.policy, "route") else None
        return (id(self.policy), route, repr(self.guidance), repr(self.execution), affordance is None)


def policy_affordance(affordances: list[dict]) -> dict[str, np.ndarray]:
    """Episodes' affordances (world: contact (3,), trajectory (L, 3), optionally the detected handle's axis
    (3,)) stacked as ``predict`` takes them: contact (B, 3), trajectory (B, L, 3), and handle_axis (B, 3)
    when any episode has one (zeros where one has none: a zero axis never turns the frame)."""
    aff = {"contact": np.stack([np.asarray(a["contact"], np.float32).reshape(3) for a in affordances]),
           "trajectory": np.stack([np.asarray(a["trajectory"], np.float32).reshape(-1, 3) for a in affordances])}
    if any(a.get("handle_axis") is not None for a in affordances):
        aff["handle_axis"] = np.stack([np.zeros(3, np.float32) if a.get("handle_axis") is None
                                       else np.asarray(a["handle_axis"], np.float32).reshape(3) for a in affordances])
    return aff


def predicted_grasp(native: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The grasp pose (4x4, world) the policy predicts: the orientation of its TCP action (horizon, 10) nearest
    the contact ``c`` (3,), placed at ``c``."""
    from afford_studio.robot.state import rot_from_6d

    near = int(np.argmin(np.linalg.norm(native[:, :3] - c, axis=1)))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rot_from_6d(native[near, 3:9]), c
    return T


# m: the posture is chosen when the TCP first comes within the first radius of the contact, and chosen again at
# the second (from where the arm has swung to, with the grasp orientation the policy predicts there)
POSTURE_RADII = (0.3, 0.1)
POSTURE_OPEN_WIDTH = 0.04  # m: the null-space pull acts while the commanded finger width is at least this


class ArcPosture:
    """The TCP executor's choice of arm posture from the transferred affordance (``robot.posture``).

    When the TCP first comes within each of ``POSTURE_RADII`` of the contact ``c``, the grasp pose is taken as
    the policy's predicted orientation nearest ``c`` placed at ``c``, and ``choose_posture`` picks the member
    of its self-motion family nearest the arm that follows the motion predicted from ``(c, tau)`` within the
    joint limits (the second choice refines the first with the nearer orientation). From then on, while
    the commanded gripper is open (width >= ``POSTURE_OPEN_WIDTH``), each TCP target is executed with a
    null-space step toward that posture; once the gripper closes the arm follows the TCP targets by plain
    chained IK again (the motion ``choose_posture`` evaluated). Per-episode state: ``reset()`` clears it."""

    def __init__(self):
        self.choice = None
        self.stage = 0  # how many of POSTURE_RADII were passed

    def reset(self, affordance: dict | None = None) -> None:
        self.choice = None
        self.stage = 0

    def joints(self, native: np.ndarray, state: np.ndarray, affordance: dict,
               full: np.ndarray) -> tuple[np.ndarray, dict]:
        """Joint targets (horizon, 9) for world TCP actions ``native`` (horizon, 10) from the state (16,)
        of the last observation; ``full`` (the plain execution) is returned while no posture is chosen."""
        from afford_studio.robot.panda import thread_panda
        from afford_studio.robot.posture import arc_motions, choose_posture
        from afford_studio.robot.state import joints_from_tcp_actions

        c = np.asarray(affordance["contact"], np.float64).reshape(3)
        q_now, tcp_now = state[:9], state[9:12]
        panda = thread_panda()
        info: dict[str, Any] = {}
        passed = sum(np.linalg.norm(tcp_now - c) <= r for r in POSTURE_RADII)
        if passed > self.stage:  # a radius crossed since the last choice (one choice for several at once)
            self.stage = passed
            T_grasp = predicted_grasp(native, c)
            motions = arc_motions(c, np.asarray(affordance["trajectory"], np.float64))
            self.choice = choose_posture(panda, q_now, T_grasp, motions)
            info["posture"] = {"reach": self.choice.reach, "margin": self.choice.margin,
                               "baseline_reach": self.choice.baseline_reach,
                               "baseline_margin": self.choice.baseline_margin, "stage": self.stage}
        if self.choice is None:
            return full, info
        open_ = native[:, 9] >= POSTURE_OPEN_WIDTH
        n_open = int(np.argmin(open_)) if not open_.all() else len(native)  # the open prefix is pulled
        if n_open == 0:
            return full, info
        pulled = joints_from_tcp_actions(native[:n_open], q_now, panda, q_pref=self.choice.q)
        if n_open == len(native):
            return pulled, info
        rest = joints_from_tcp_actions(native[n_open:], pulled[-1], panda)
        return np.vstack([pulled, rest]), info


PITCH_RADIUS = 0.15  # m: the grasp's turn is chosen when the TCP first comes this near the contact


def bar_to_hinge(affordance: dict) -> tuple[np.ndarray | None, float | None, str | None]:
    """The trajectory's hinge axis (3,) and the angle in degrees (0..90) between it and the detected handle bar
    (``affordance["handle_axis"]``), or ``(axis, None, why)`` where there is no hinge or no detected bar."""
    from afford_studio.robot.posture import hinge_axis

    n = hinge_axis(np.asarray(affordance["trajectory"], np.float64).reshape(-1, 3),
                   np.asarray(affordance["contact"], np.float64).reshape(3))
    h = affordance.get("handle_axis")
    if n is None or h is None or not np.linalg.norm(h) > 0:
        return n, None, "no hinge" if n is None else "no detected handle bar"
    cos = abs(float(n @ np.asarray(h, np.float64))) / float(np.linalg.norm(h))
    return n, float(np.degrees(np.arccos(min(cos, 1.0)))), None


PITCH_PARALLEL_DEG = 20.0  # degrees: a handle bar within this of the hinge axis may be held at any turn about it


class GraspPitch:
    """The TCP executor's choice of the grasp's turn about the handle bar (``posture="pitch"``).

    A handle bar parallel to the door's hinge (the transferred trajectory's fitted axis ``n``, the detected bar's
    axis within ``PITCH_PARALLEL_DEG``) can be held at any turn about ``n``; which turn decides whether the
    wrist reaches the end of the door's arc (large drop-down doors lose the grasp with joint 6 at its limit).
    When the TCP first comes within ``PITCH_RADIUS`` of the contact ``c``, ``robot.posture.choose_pitch``
    tries turns of the policy's predicted grasp (its orientation nearest ``c``, placed at ``c``) along the
    motion predicted from ``(c, tau)``; from then on every TCP target's orientation is turned by the chosen
    angle about ``n`` through its own position (positions, widths and the policy itself are untouched) before
    the IK. The choice is made once per episode (``reset()`` clears it); a turn of 0 leaves the execution
    exactly as without this option."""

    def __init__(self, reach: str = DEFAULT_REACH):
        self.reach = reach
        self.reset()

    def reset(self, affordance: dict | None = None) -> None:
        self.choice = None
        self.decided = False
        self.c = None

    def observed(self, state: np.ndarray) -> np.ndarray:
        """The raw state (16,) with the TCP turned back by the chosen angle (about the bar's line through ``c``
        while the fingers are open, about the TCP itself while they hold): the inverse of ``joints``' turn."""
        if self.choice is None or self.choice.angle == 0.0:
            return state
        from afford_studio.robot.posture import rotation_about
        from afford_studio.robot.state import quat_wxyz, tcp_from_state

        out = np.array(state, dtype=np.float64, copy=True)
        Rt = rotation_about(self.choice.axis, -self.choice.angle)
        out[12:16] = quat_wxyz(Rt @ tcp_from_state(out)[:3, :3])
        if out[7] + out[8] >= POSTURE_OPEN_WIDTH:
            out[9:12] = self.c + Rt @ (out[9:12] - self.c)
        return out.astype(np.asarray(state).dtype)

    def _decide(self, native: np.ndarray, q_now: np.ndarray, affordance: dict) -> dict:
        from afford_studio.robot.panda import thread_panda
        from afford_studio.robot.posture import arc_motions, choose_pitch

        c = np.asarray(affordance["contact"], np.float64).reshape(3)
        self.c = c
        tau = np.asarray(affordance["trajectory"], np.float64).reshape(-1, 3)
        n, off, why = bar_to_hinge(affordance)
        if off is None:
            return {"skipped": why}
        if off > PITCH_PARALLEL_DEG:
            return {"skipped": f"handle bar {off:.0f} deg off the hinge axis"}
        T_grasp = predicted_grasp(native, c)
        self.choice = choose_pitch(thread_panda(), q_now, T_grasp, arc_motions(c, tau), n)
        ch = self.choice
        return {"angle_deg": round(float(np.degrees(ch.angle)), 1), "reach": ch.reach, "margin": ch.margin,
                "baseline_reach": ch.baseline_reach, "baseline_margin": ch.baseline_margin}

    def joints(self, native: np.ndarray, state: np.ndarray, affordance: dict,
               full: np.ndarray) -> tuple[np.ndarray, dict]:
        """Joint targets (horizon, 9) for world TCP actions ``native`` (horizon, 10) from the state (16,) of
        the last observation; ``full`` (the plain execution) while no turn is chosen or the turn is 0."""
        from afford_studio.robot.panda import thread_panda
        from afford_studio.robot.posture import rotation_about
        from afford_studio.robot.state import joints_from_tcp_actions, rot6d, rot_from_6d

        info: dict[str, Any] = {}
        if native.shape[-1] != 10:  # not TCP targets (a joint-space member): nothing to turn
            return full, info
        q_now, tcp_now = state[:9], state[9:12]
        c = np.asarray(affordance["contact"], np.float64).reshape(3)
        if not self.decided and np.linalg.norm(tcp_now - c) <= PITCH_RADIUS:
            self.decided = True
            info["posture"] = {"pitch": self._decide(native, q_now, affordance)}
        if self.choice is None or self.choice.angle == 0.0:
            return full, info
        A = native.copy()
        R = rotation_about(self.choice.axis, self.choice.angle)
        A[:, 3:9] = rot6d(R @ rot_from_6d(A[:, 3:9]))
        open_ = A[:, 9] >= POSTURE_OPEN_WIDTH  # the approach swings about the bar's line through c with it
        A[open_, :3] = c + (A[open_, :3] - c) @ R.T
        return joints_from_tcp_actions(A, q_now, thread_panda(), reach=self.reach), info


ACROSS_HINGE_DEG = 60.0  # a detected bar at least this far from the hinge axis lies across it


class BarRoll:
    """The TCP executor's quarter turn of the gripper for a handle bar that lies across its door's hinge (the
    plain executor of an aligned-frame checkpoint, ``posture="off"``).

    The aligned layouts turn the policy's frame onto the transferred trajectory, and every training door holds
    its bar along its hinge (vertical bars on side-hinged doors, horizontal ones on drop-down doors), so the
    policy learns one finger direction in that frame: across the hinge, which is across the bar. A side-hinged
    door opened by a horizontal bar breaks that: the fingers would close along the bar. When the detected bar
    (``affordance["handle_axis"]``) lies at least ``ACROSS_HINGE_DEG`` from the trajectory's hinge axis, every
    TCP target is turned a quarter about its own approach axis (positions and widths untouched) before the IK,
    and the policy is shown the state turned back, so it sees the motion it commanded. Anywhere else (drawers,
    bars along their hinge, no detected bar) the execution is exactly the plain one."""

    def __init__(self, reach: str = DEFAULT_REACH):
        self.reach = reach
        self.reset()

    def reset(self, affordance: dict | None = None) -> None:
        from afford_studio.robot.posture import rotation_about

        self.turn: np.ndarray | None = None  # (3, 3) in the TCP frame, or None: no turn this episode
        self.info: dict[str, Any] = {}
        self.reported = False  # the episode's record gets ``info`` once, with the first chunk
        if affordance is None:
            return
        _, off, why = bar_to_hinge(affordance)
        if off is None:
            self.info = {"skipped": why}
            return
        self.info = {"bar_to_hinge_deg": round(off, 1), "turned": off >= ACROSS_HINGE_DEG}
        if off >= ACROSS_HINGE_DEG:
            self.turn = rotation_about(np.array([0.0, 0.0, 1.0]), np.pi / 2)

    def observed(self, state: np.ndarray) -> np.ndarray:
        """The raw state (16,) with the TCP's orientation turned back by the quarter turn (the inverse of
        ``joints``' turn)."""
        if self.turn is None:
            return state
        from afford_studio.robot.state import quat_wxyz, tcp_from_state

        out = np.array(state, dtype=np.float64, copy=True)
        out[12:16] = quat_wxyz(tcp_from_state(out)[:3, :3] @ self.turn.T)
        return out.astype(np.asarray(state).dtype)

    def joints(self, native: np.ndarray, state: np.ndarray, affordance: dict,
               full: np.ndarray) -> tuple[np.ndarray, dict]:
        """Joint targets (horizon, 9) for world TCP actions ``native`` (horizon, 10) from the state (16,) of the
        last observation: ``full`` (the plain execution) unless the bar lies across the hinge."""
        from afford_studio.robot.panda import thread_panda
        from afford_studio.robot.state import joints_from_tcp_actions, rot6d, rot_from_6d

        info: dict[str, Any] = {"posture": {"roll": self.info}} if self.info and not self.reported else {}
        self.reported = True
        if self.turn is None or native.shape[-1] != 10:
            return full, info
        A = native.copy()
        A[:, 3:9] = rot6d(rot_from_6d(A[:, 3:9]) @ self.turn)
        return joints_from_tcp_actions(A, np.asarray(state, np.float64)[:9], thread_panda(), reach=self.reach), info


HELD_RADIUS = 0.05  # m: a grasp is taken when the fingers have closed with the TCP this near the contact
HELD_WIDTH = 0.04  # m: observed finger width below which the fingers are closed on something


class HeldCarry:
    """The TCP executor's pull of a held door along its transferred hinge (``held="carry"``).

    A door turns its handle rigidly about the hinge, so once the fingers hold the handle the gripper's pose is
    fixed by one number, the door's angle. The policy's own pull does not keep to that: it turns the gripper
    at the rate of the doors it was trained on, so on a drop-down door of a larger radius (a dishwasher,
    0.44-0.56 m from its hinge) it turns 10-18 degrees ahead of the door and bends the wrist into its limit.
    Here, from the first observation with the fingers closed (observed width below ``HELD_WIDTH``) and the TCP
    within ``HELD_RADIUS`` of the contact, the grasp pose ``T_g`` is kept, and every commanded target with a
    closed width is replaced by ``T_g`` carried about the transferred trajectory's fitted hinge
    (``robot.posture.hinge_circle``) by the angle the commanded position lies at about it: the policy still
    decides how far and how fast the door turns, and when to let go; the executor keeps the grasp on the
    hinge's circle. Poses are in the policy's view (``observed`` state), before any turn of the executor.
    Straight paths (drawers) are never carried. Opening the fingers again ends the carry."""

    def __init__(self):
        self.reset()

    def reset(self, affordance: dict | None = None) -> None:
        from afford_studio.robot.posture import hinge_circle

        self.grasp: np.ndarray | None = None  # (4, 4) the held grasp pose, policy view
        self.fit = None
        self.info: dict[str, Any] = {}
        self.reported = False
        if affordance is not None:
            self.c = np.asarray(affordance["contact"], np.float64).reshape(3)
            self.fit = hinge_circle(self.c, np.asarray(affordance["trajectory"], np.float64))

    def carry(self, native: np.ndarray, observed: np.ndarray) -> tuple[np.ndarray | None, dict]:
        """World TCP actions (horizon, 10) with the closed rows carried about the hinge, or None where nothing
        changes (no hinge, no grasp yet, or not TCP actions); ``observed``: the state (16,) as the policy saw it.
        The second value is the episode's record, once (the chunk the carry starts on)."""
        from afford_studio.robot.posture import rotation_motion, turn_angle
        from afford_studio.robot.state import rot6d, tcp_from_state

        if self.fit is None or native.shape[-1] != 10:
            return None, {}
        width = float(observed[7] + observed[8])
        if width >= HELD_WIDTH:
            self.grasp = None
        elif self.grasp is None and np.linalg.norm(observed[9:12] - self.c) <= HELD_RADIUS:
            self.grasp = tcp_from_state(observed)
            centre, axis = self.fit
            r = self.grasp[:3, 3] - centre
            self.info = {"radius": round(float(np.linalg.norm(r - (r @ axis) * axis)), 3)}
        if self.grasp is None:
            return None, {}
        centre, axis = self.fit
        A = native.copy()
        rows = np.flatnonzero(A[:, 9] < HELD_WIDTH)
        if len(rows) == 0:
            return None, {}
        for t in rows:
            M = rotation_motion(centre, axis, turn_angle(centre, axis, self.grasp[:3, 3], A[t, :3]))
            T = M @ self.grasp
            A[t, :3], A[t, 3:9] = T[:3, 3], rot6d(T[:3, :3][None])[0]
        rec = {} if self.reported else {"held": self.info}
        self.reported = True
        return A, rec

    targets = carry  # the held executors' one entry point (``PolicyController._chunk``)


SEAT_DEPTH = 0.01  # m: the contact this far behind the TCP along the approach when the fingers close
SEAT_MAX = 0.025  # m: the most the grasp is moved deeper
SEAT_RADIUS = 0.06  # m: a closing target this near the contact is the grasp


class GraspSeat:
    """The TCP executor's deeper grasp of a drop-down door's bar (``held="seat"``).

    Traced dev episodes of drop-down doors (tilt-out fronts, dishwashers) close the fingers with the TCP at
    the bar's outer face, about 2 cm short of where the scripted expert closes (the bar's middle). Closing
    on the bar's edge pushes the gripper back, and the door's turn rolls the bar out of the fingertips. Here
    the first closing target (commanded width under ``HELD_WIDTH``) within ``SEAT_RADIUS`` of the contact
    fixes a depth ``delta``: how far that target's TCP must move along its own approach axis to put the
    contact ``SEAT_DEPTH`` behind it (0 to ``SEAT_MAX``). Every closing target from then on moves ``delta``
    along its approach axis, and the policy is shown the state moved back (``observed``), so it sees the
    motion it commanded. Opening the fingers again ends the seat (a new grasp gets its own). Only doors
    whose transferred trajectory turns about a lying hinge (``affordance.motion.motion_kind``: the drop-down
    doors a routed checkpoint sends to its ``horizontal_hinge`` / ``floor_hinge`` members) are seated."""

    def __init__(self):
        self.reset()

    def reset(self, affordance: dict | None = None) -> None:
        from afford_studio.affordance.motion import motion_kind, route_kinds

        self.delta: float | None = None
        self.info: dict[str, Any] = {}
        self.reported = False
        self.active = False
        if affordance is None:
            return
        self.c = np.asarray(affordance["contact"], np.float64).reshape(3)
        kind = motion_kind(np.asarray(affordance["trajectory"], np.float64), self.c)
        self.active = "horizontal_hinge" in route_kinds(kind)

    def observed(self, state: np.ndarray) -> np.ndarray:
        """The raw state (16,) with the TCP moved back by ``delta`` along its approach while the seated
        fingers are closed (observed width under ``HELD_WIDTH``)."""
        if not self.delta or float(state[7] + state[8]) >= HELD_WIDTH:
            return state
        from afford_studio.robot.state import tcp_from_state

        out = np.array(state, dtype=np.float64, copy=True)
        out[9:12] -= self.delta * tcp_from_state(out)[:3, 2]
        return out.astype(np.asarray(state).dtype)

    def seat(self, native: np.ndarray, observed: np.ndarray) -> tuple[np.ndarray | None, dict]:
        """World TCP actions (horizon, 10) with the closing rows moved deeper, or None where nothing changes;
        ``observed``: the state (16,) as the policy saw it. The second value is the episode's record, once."""
        from afford_studio.robot.state import rot_from_6d

        if not self.active or native.shape[-1] != 10:
            return None, {}
        if float(observed[7] + observed[8]) >= HELD_WIDTH and self.delta is not None:
            commanded_open = native[:, 9] >= HELD_WIDTH
            if commanded_open.all():
                self.delta = None  # the fingers open again: the next grasp is seated anew
        rows = np.flatnonzero(native[:, 9] < HELD_WIDTH)
        if len(rows) == 0:
            return None, {}
        Z = rot_from_6d(native[rows, 3:9])[:, :, 2]  # (k, 3) each closing target's approach axis
        if self.delta is None:
            near = np.linalg.norm(native[rows, :3] - self.c, axis=1) <= SEAT_RADIUS
            if not near.any():
                return None, {}
            i = int(np.argmax(near))
            depth = float((self.c - native[rows[i], :3]) @ Z[i])  # the contact's place ahead of the TCP
            self.delta = float(np.clip(depth + SEAT_DEPTH, 0.0, SEAT_MAX))
            self.info = {"depth_cm": round(100 * depth, 2), "delta_cm": round(100 * self.delta, 2)}
        if not self.delta:
            return None, {}
        A = native.copy()
        A[rows, :3] += self.delta * Z
        rec = {} if self.reported else {"held": {"seat": self.info}}
        self.reported = True
        return A, rec

    targets = seat  # the held executors' one entry point (``PolicyController._chunk``)


def act_batch(ctrls: list, histories: list[list], affordances: list[dict | None], width: int = 1) -> list[Chunk]:
    """``[c.act(h, a) for ...]`` with the policy controllers that share a network and guidance batched into
    ONE forward pass (``PolicyController.act_many``, at batch size ``width`` or more); any other controller
    acts on its own. Results in input order. ``width=1`` with one policy controller is its own ``act``."""
    out: list[Chunk | None] = [None] * len(ctrls)
    groups: dict[Any, list[int]] = {}
    for i, (c, a) in enumerate(zip(ctrls, affordances)):
        if isinstance(c, PolicyController):
            groups.setdefault(c.batch_key(a), []).append(i)
        else:
            out[i] = c.act(histories[i], a)
    for idx in groups.values():
        if len(idx) == 1 and width <= 1:  # alone: exactly the controller's own call
            out[idx[0]] = ctrls[idx[0]].act(histories[idx[0]], affordances[idx[0]])
            continue
        chunks = PolicyController.act_many([ctrls[i] for i in idx], [histories[i] for i in idx],
                                           [affordances[i] for i in idx], width=width)
        for i, ch in zip(idx, chunks):
            out[i] = ch
    return out  # type: ignore[return-value]


def checkpoint_obs_resolution(cfg) -> tuple[int, int]:
    """The (width, height) of the camera a policy was trained on (``PolicyConfig.obs_resolution``; 640x480
    when the config predates the field: every cloud was rendered by the 640x480 capture camera then)."""
    from afford_studio.sim.scene import LEGACY_OBS_RESOLUTION

    res = getattr(cfg, "obs_resolution", None)
    return tuple(int(x) for x in res) if res else LEGACY_OBS_RESOLUTION


def guidance_for(cfg, source: PolicySource):
    """The GuidanceConfig a ``PolicySource`` asks for (None = deterministic eta = 0 DDIM)."""
    from afford_studio.policy.config import GuidanceConfig

    mode = source.guidance
    if mode == "default":
        g = cfg.default_guidance()
    elif mode == "on":
        g = GuidanceConfig(enabled=True)
    elif mode == "off":
        g = GuidanceConfig(enabled=False)
    elif mode == "none":
        g = None
    else:
        raise ValueError(f"unknown guidance mode {mode!r}; choose default, on, off or none")
    if g is not None:
        kw = {}
        if source.guidance_theta is not None:
            kw["theta"] = float(source.guidance_theta)
        if source.guidance_rate is not None:
            kw["rate"] = float(source.guidance_rate)
        if source.guidance_trajectory:
            kw["trajectory"] = True
        if source.guidance_traj_theta is not None:
            kw["traj_theta"] = float(source.guidance_traj_theta)
        if source.guidance_turn == "guide":
            kw["turn"] = True
        elif source.guidance_turn == "project":
            kw["turn_project"] = True
        if kw:
            g = dataclasses.replace(g, **kw)
    return g


def execution_for(cfg, source: PolicySource):
    """The ``ExecutionConfig`` a ``PolicySource`` asks for: its IK reach mode, and its held-gripper progress
    floor (a path-action checkpoint's own ``policy.path.DEFAULT_PROGRESS`` unless the source sets one)."""
    from afford_studio.policy.config import ExecutionConfig

    progress = 0.0
    if source.path_progress is not None:
        progress = float(source.path_progress)
    elif getattr(cfg, "action_space", "joint") == "path":  # the path layout's own execution rule
        from afford_studio.policy.path import DEFAULT_PROGRESS

        progress = DEFAULT_PROGRESS
    return ExecutionConfig(reach=source.reach, path_progress=progress)


# ---------------------------------------------------------------------------------------------- scripted
class PlanController:
    """Replays a joint plan ``plan_fn(env, affordance) -> (T, 9)`` chunk by chunk; holds the last target."""

    n_obs = 1
    n_points = 256
    needs_points = False  # plans ignore observations: skip rendering point clouds during the rollout
    obs_resolution = (320, 240)  # unused (no clouds); what its observation camera would be

    def __init__(self, plan_fn: Callable[[Any, dict | None], np.ndarray], n_action: int = 8, label: str = "plan",
                 uses_affordance: bool = False):
        self.plan_fn = plan_fn
        self.n_action = int(n_action)
        self.label = label
        self.uses_affordance = uses_affordance
        self.plan = np.zeros((0, ACTION_DIM))
        self.t = 0

    def reset(self, env, affordance, seed: int) -> None:
        self.plan = np.asarray(self.plan_fn(env, affordance), dtype=np.float64).reshape(-1, ACTION_DIM)
        if len(self.plan) == 0:
            raise RuntimeError(f"{self.label}: empty plan")
        self.t = 0

    def act(self, history: list, affordance: dict | None) -> Chunk:
        idx = np.minimum(np.arange(self.t, self.t + self.n_action), len(self.plan) - 1)
        self.t += self.n_action
        acts = self.plan[idx]
        return Chunk(actions=acts, action_full=acts.copy())


def hold_plan(env, affordance) -> np.ndarray:
    return np.asarray(env.sim.qpos, dtype=np.float64)[None]


def expert_plan(env, affordance=None, offset: np.ndarray | None = None) -> np.ndarray:
    """The scripted expert's joint targets for this episode (privileged: reads the env's ground truth).

    ``offset`` (3,) shifts the handle the expert aims at (world metres): the deliberately wrong plan."""
    from afford_studio.eval import _expert_adapter

    return _expert_adapter.plan(env, offset=offset)


def wrong_plan_fn(offset: float) -> Callable:
    def fn(env, affordance):
        return expert_plan(env, offset=np.array([0.0, float(offset), 0.0]))

    return fn


# ---------------------------------------------------------------------------------------------- loading
def load_checkpoint(path: str, device: str = "cpu", handle_roll: str = "auto"):
    """``afford_studio.policy.load_policy(path, device)`` (the policy layer's loader), with the handle roll
    of ``PolicySource.handle_roll``: "auto" = on for a contact-frame checkpoint, "on" / "off" forced. A folder
    with a ``routes.json`` loads as a ``policy.routing.RoutedPolicy`` of its members, each set up alike."""
    from afford_studio.policy import load_policy
    from afford_studio.policy.routing import RoutedPolicy, read_routes

    def one(p):
        policy = load_policy(p, device=device)
        on = policy.cfg.frame == "contact" if handle_roll == "auto" else handle_roll == "on"
        if on != policy.cfg.handle_roll:
            policy.set_handle_roll(on)
        return policy

    routes = read_routes(Path(path)) if Path(path).is_dir() else {}
    if not routes:
        return one(path)
    return RoutedPolicy(one(path), {kind: one(d) for kind, d in routes.items()}, source=path)


class ControllerCache:
    """Loaded policy networks by ``PolicySource`` (guidance settings ignored: one network serves every
    guidance mode), so a worker loads each checkpoint once. ``close()`` drops them."""

    def __init__(self):
        self._policies: dict[PolicySource, Any] = {}
        self._lock = threading.Lock()

    def policy(self, source: PolicySource):
        key = dataclasses.replace(source, guidance="default", guidance_theta=None, guidance_rate=None, posture="off",
                                  guidance_trajectory=False, guidance_traj_theta=None, guidance_turn="off",
                                  reach=DEFAULT_REACH)
        with self._lock:
            policy = self._policies.get(key)
            if policy is None:
                policy = load_checkpoint(source.path, source.device, source.handle_roll)
                self._policies[key] = policy
        return policy

    def close(self) -> None:
        with self._lock:
            self._policies.clear()


def load_controller(source: PolicySource, cache: ControllerCache | None = None) -> Controller:
    """A fresh controller for one episode; a checkpoint's network comes from ``cache`` (loaded once per
    cache; without one it is loaded now)."""
    if source.kind == "oracle":
        return PlanController(lambda env, aff: expert_plan(env), source.n_action, "oracle")
    if source.kind == "wrong":
        return PlanController(wrong_plan_fn(source.wrong_offset), source.n_action, "wrong")
    if source.kind == "hold":
        return PlanController(hold_plan, source.n_action, "hold")
    if source.kind != "checkpoint":
        raise ValueError(f"unknown controller kind {source.kind!r}")
    if not source.path:
        raise ValueError("PolicySource(kind='checkpoint') needs path=<checkpoint folder>")
    policy = cache.policy(source) if cache is not None else load_checkpoint(source.path, source.device,
                                                                            source.handle_roll)
    return PolicyController(policy, guidance_for(policy.cfg, source), label=source.label, device=source.device,
                            posture=source.posture, held=source.held, execution=execution_for(policy.cfg, source))
