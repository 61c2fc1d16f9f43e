"""The closed-loop rollout runner: ONE entry point, ``run_episode``, for the CLI, the benchmark and the studio.

The loop, in the pieces below::

    env    = make_env(spec, ctrl, opts, resources.scenes)         # scene on the worker's kept renderer
    obs    = env.reset(spec.seed)                                 # this episode's noise
    aff    = resolve_affordance(spec, ctrl, env, first_frame)     # transfer | gt | given | none
    chunks = ChunkExecutor(env, obs, n_obs, max_steps)           # owns the observation history
    while not chunks.done:
        chunk = ctrl.act(chunks.history, aff)                     # n_obs observations -> (n_action, 9)
        acts  = trace.chunk(chunk)                                # TraceRecorder: result, .rrd, progress
        for st in chunks.execute(acts):                           # one 25 Hz PD control step each,
            trace.step(st)                                        # success test after every step

``ChunkExecutor`` observes on a fixed schedule (the last ``n_obs`` steps of every chunk, like Diffusion
Policy's ``MultiStepWrapper``), so observations never depend on timing. ``EpisodeRun`` is that loop as an
object advanced one chunk at a time; ``run_episode_batch`` runs several of them side by side in one
process (sub-scenes, each its own SAPIEN scene) and batches their policy calls into one forward pass;
``run_episodes(..., slots=K)`` hands groups of specs to workers that do so.

Fast path (default) and reference path (``RunOptions(fast=False)``): the fast path builds each episode's
scene on the worker's kept render system (``eval.resources``; a new PhysX world every episode) and renders
the policy's clouds with a depth-only camera at the resolution the controller was trained on; the
reference path builds every scene from nothing and observes through the 640x480 capture camera, as the
runner did before. Noise, physics and the oracle's joints are identical on both (tests/test_eval_runner.py).

Determinism: the noise draws come from ``spec.seed`` (``TaskEnv.reset(seed)``), the policy's sampling noise
from a ``torch.Generator`` seeded with ``spec.seed``, and observations are taken on a fixed schedule (the
last ``n_obs`` steps of every chunk), so a spec and a controller give the same result in any process.

``episode_task`` is the picklable ``(spec, source, options) -> EpisodeResult`` function the parallel
backends map over; it turns a crash into a failed result with the traceback instead of killing the run.
"""

from __future__ import annotations

import dataclasses
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from afford_studio.eval.episode import ChunkRecord, EpisodeResult, EpisodeSpec, PolicySource, RunOptions
from afford_studio.robot.state import ACTION_DIM
from afford_studio.tasks import get_task, task_names

# Each task's default step limit (``TaskSpec.max_steps``), by task name, for callers that list them all.
DEFAULT_MAX_STEPS = {t: get_task(t).max_steps for t in task_names()}



@dataclass
class StepUpdate:
    """Handed to ``progress`` after every control step (and once per phase change) of ``run_episode``."""

    phase: str  # "setup" | "affordance" | "rollout" | "done"
    step: int
    max_steps: int
    opening: float = 0.0
    success: bool = False
    grasped: bool = False
    q: np.ndarray | None = None
    tcp: np.ndarray | None = None
    chunk: ChunkRecord | None = None  # set on the step a new chunk was predicted
    result: EpisodeResult | None = None  # set when phase == "done"
    object_qpos: dict[str, float] | None = None  # the object's joint positions by URDF joint name (rollout steps)
    object_pose: np.ndarray | None = None  # (4, 4) object frame -> world of this episode (rollout steps)
    observation: list | None = None  # with ``chunk``: the n_obs observations the controller was given for it


# ---------------------------------------------------------------------------------------------- helpers
def find_entry(spec: EpisodeSpec):
    """The catalog entry of the spec's object (``afford_studio.assets.splits.find_entry``)."""
    from afford_studio.assets.splits import find_entry as _find

    return _find(spec.task, spec.category, int(spec.instance), spec.part, split=spec.split or "custom")


def set_object_xy(env, xy) -> None:
    """Move the (already reset) object so its frame origin is at world ``xy`` (``TaskEnv.set_object_xy``)."""
    env.set_object_xy(xy)


def episode_max_steps(spec: EpisodeSpec) -> int:
    """The spec's step limit, or its task's default (``TaskSpec.max_steps``: about 1.6x the expert's length at
    25 Hz control)."""
    if spec.max_steps:
        return int(spec.max_steps)
    try:
        return int(get_task(spec.task).max_steps)
    except KeyError:  # an unknown task fails later, inside the episode, with its own message
        return 300


def transfer_pipeline(memory: str):
    """A ``TransferPipeline`` over the memory folder, from this process's ``TransferCache``."""
    from afford_studio.eval.resources import process_resources

    return process_resources().transfers.get(memory)


def _transfer_summary(res) -> dict[str, Any]:
    try:
        s = res.summary()
    except Exception:  # a pipeline without summary(): keep the essentials
        s = {}
    s.pop("tau", None)
    return s


def rrd_path_for(spec: EpisodeSpec, rrd: str) -> str:
    """``rrd`` itself when it names a ``.rrd`` file, else ``<rrd>/<task>_<object>_<split>_<level>_s<seed>.rrd``."""
    if rrd.endswith(".rrd"):
        return rrd
    name = f"{spec.task}_{spec.category}-{spec.instance}_{spec.split}_{spec.level}_s{spec.seed}.rrd"
    return str(Path(rrd) / name)


def _log_object(logger, env) -> None:
    """The env's object (URDF at its episode pose) and the stand it may sit on, into a RolloutLogger."""
    if not hasattr(logger, "log_object"):
        return
    box = env.stand_box() if hasattr(env, "stand_box") else None
    stand = None if box is None else (box[0][:3, 3].copy(), box[1])
    logger.log_object(env.asset.urdf, env.object_pose, stand)
    _log_object_joints(logger, env)


def object_joints(env) -> dict[str, float] | None:
    """The env's object joint positions by URDF joint name (None without an articulated object)."""
    if getattr(env, "obj", None) is None:
        return None
    names = [j.get_name() for j in env.obj.get_active_joints()]
    return dict(zip(names, map(float, np.asarray(env.obj.get_qpos(), dtype=float))))


def _log_object_joints(logger, env) -> None:
    if hasattr(logger, "log_object_joints"):
        joints = object_joints(env)
        if joints is not None:
            logger.log_object_joints(joints)


def _frame_cloud(frame, n: int = 6000):
    """World points and colours of an RGB-D frame, uniformly subsampled to ``n`` (deterministic)."""
    pts, col, _ = frame.point_cloud(with_color=True)
    if len(pts) > n:
        idx = np.linspace(0, len(pts) - 1, n).astype(int)
        pts, col = pts[idx], col[idx]
    return pts, col


# ---------------------------------------------------------------------------------------------- pieces
@dataclass
class AffordanceOutcome:
    """What ``resolve_affordance`` decided: the source used and the affordance the controller gets."""

    source: str  # "transfer" | "gt" | "given" | "none"
    affordance: dict[str, np.ndarray] | None = None  # contact (3,), trajectory (8, 3), world frame
    transfer: dict[str, Any] = field(default_factory=dict)  # the transfer's summary (scores, source entry)


def resolve_affordance(spec: EpisodeSpec, ctrl, env, first, get_pipeline: Callable[[], Any]) -> AffordanceOutcome:
    """The affordance step: transfer it onto the first frame, take the ground truth, or use the spec's.

    ``first``: the first RGB-D frame (None without a camera); ``get_pipeline()`` returns the
    ``TransferPipeline`` (called only for ``spec.affordance == "transfer"``). A controller that uses no
    affordance gets none."""
    src = spec.affordance if ctrl.uses_affordance else "none"
    if src == "transfer":
        if first is None:
            raise RuntimeError("affordance transfer needs a rendered first frame, but the scene has no camera "
                               f"({env.sim.render_reason}); use --affordance gt or given")
        tres = get_pipeline().transfer(first, env.task)
        aff = {"contact": np.asarray(tres.c3d, float).reshape(3), "trajectory": np.asarray(tres.tau, float).reshape(-1, 3),
               "handle_axis": tres.handle_axis()}
        return AffordanceOutcome(src, aff, _transfer_summary(tres))
    if src == "gt":
        return AffordanceOutcome(src, {"contact": env.gt_contact(), "trajectory": env.gt_trajectory()})
    if src == "given":
        if spec.contact is None or spec.trajectory is None:
            raise ValueError("spec.affordance == 'given' needs spec.contact and spec.trajectory")
        return AffordanceOutcome(src, {"contact": np.asarray(spec.contact, float),
                                       "trajectory": np.asarray(spec.trajectory, float)})
    if src != "none":
        raise ValueError(f"unknown affordance source {spec.affordance!r}")
    return AffordanceOutcome(src)


@dataclass
class StepState:
    """The env after one executed control step (what ``ChunkExecutor.execute`` yields)."""

    step: int  # control steps done so far (1 after the first)
    target: np.ndarray  # (9,) the joint targets just commanded
    q: np.ndarray  # (9,) measured joints
    tcp: np.ndarray  # (3,) TCP position
    opening: float
    success: bool
    grasped: bool
    last: bool  # the episode ends after this step (success with stop_on_success, or the step limit)


class ChunkExecutor:
    """Executes chunks of joint targets and owns the observation history (Diffusion Policy's
    ``MultiStepWrapper``): ``history`` holds the last ``n_obs`` observations, oldest first, taken on the
    last ``n_obs`` steps of every chunk (point clouds only when ``needs_points``); ``done`` once the task
    succeeded (with ``stop_on_success``) or ``max_steps`` control steps ran."""

    def __init__(self, env, obs, n_obs: int, max_steps: int, needs_points: bool = True,
                 stop_on_success: bool = True, timings: dict[str, float] | None = None):
        self.env = env
        self.n_obs = int(n_obs)
        self.max_steps = int(max_steps)
        self.needs_points = bool(needs_points)
        self.stop_on_success = bool(stop_on_success)
        self.timings = timings if timings is not None else {}
        self._history: deque = deque([obs] * self.n_obs, maxlen=self.n_obs)
        self.step = 0
        self.success = env.success()
        self.opening = env.part_opening()
        self.grasped = env.grasped()

    @property
    def history(self) -> list:
        return list(self._history)

    @property
    def done(self) -> bool:
        return self.step >= self.max_steps or (self.success and self.stop_on_success)

    def execute(self, actions: np.ndarray):
        """Run the chunk's targets (n, 9) one control step each, yielding a ``StepState`` after each; stops
        early when the episode ends (the caller may also stop iterating, e.g. when asked to)."""
        env, panda, tm = self.env, self.env.panda, self.timings
        m = len(actions)
        for k, a in enumerate(actions):
            t0 = time.perf_counter()
            env.step(a)
            self.step += 1
            self.opening = env.part_opening()
            self.grasped = env.grasped()
            self.success = env.success()
            tm["sim"] = tm.get("sim", 0.0) + time.perf_counter() - t0
            last = self.done
            t0 = time.perf_counter()
            if k >= m - self.n_obs or last:
                obs = env.observe(with_points=self.needs_points and not last)
                if not last:
                    self._history.append(obs)
                q, tcp = np.asarray(obs.qpos, float), np.asarray(obs.tcp, float)[:3, 3]
            else:
                q = np.asarray(env.sim.qpos, float)
                tcp = panda.fk_pos(q)
            tm["observe"] = tm.get("observe", 0.0) + time.perf_counter() - t0
            yield StepState(self.step, np.asarray(a, float), q, tcp, self.opening, self.success, self.grasped, last)
            if last:
                return


class TraceRecorder:
    """Writes what happens into the ``EpisodeResult`` (per-step traces when ``keep_trace``), the rerun
    logger (when given) and the ``progress`` callback."""

    def __init__(self, result: EpisodeResult, env, panda, max_steps: int, keep_trace: bool, logger=None,
                 progress: Callable[[StepUpdate], None] | None = None, timings: dict[str, float] | None = None):
        self.result, self.env, self.panda = result, env, panda
        self.max_steps = max_steps
        self.keep_trace = keep_trace
        self.logger = logger
        self.progress = progress
        self.timings = timings if timings is not None else {}
        self.dt = env.sim.config.timestep * env.sim.config.control_substeps
        self.max_open = 0.0
        self._new_chunk: ChunkRecord | None = None
        self._new_obs: list | None = None  # the observations the new chunk was predicted from (progress only)

    def _log_time(self, t0: float) -> None:
        self.timings["log"] = self.timings.get("log", 0.0) + time.perf_counter() - t0

    def start(self, spec: EpisodeSpec, entry, first, aff: AffordanceOutcome, q, tcp, opening, success, grasped) -> None:
        """The episode's set-up (info, object, ground truth, first frame, affordance) and its initial state."""
        res = self.result
        res.ever_grasped = grasped
        self.max_open = opening
        if self.keep_trace:
            self._append(q, None, tcp, opening, success, grasped)
        lg = self.logger
        if lg is None:
            return
        t0 = time.perf_counter()
        lg.log_info({"spec": spec.to_dict(), "policy": res.policy, "entry": entry.to_dict(),
                     "noise": getattr(self.env, "noise_sample", {}), "transfer": res.transfer})
        _log_object(lg, self.env)
        lg.log_gt_affordance(np.asarray(res.gt_contact), np.asarray(res.gt_trajectory))
        lg.set_step(0, 0.0)
        if first is not None:
            lg.log_camera(first, force=True)
        if aff.affordance is not None:
            lg.log_affordance(aff.affordance["contact"], aff.affordance["trajectory"])
        lg.log_robot(q, tcp)
        lg.log_status(opening, success, grasped)
        self._log_time(t0)

    def _append(self, q, target, tcp, opening, success, grasped) -> None:
        r = self.result
        r.joints.append(np.asarray(q, float).tolist())
        if target is not None:
            r.targets.append(np.asarray(target, float).tolist())
        r.tcp.append(np.asarray(tcp, float).tolist())
        r.opening.append(opening)
        r.success_flags.append(success)
        r.grasped_flags.append(grasped)

    def chunk(self, step: int, chunk, affordance: dict | None, predict_s: float, history: list, first,
              needs_points: bool) -> np.ndarray:
        """Record one controller call (its TCP paths, guidance, distance to the contact); returns the
        actions (n, 9) to execute."""
        res, panda = self.result, self.panda
        acts = np.asarray(chunk.actions, float).reshape(-1, ACTION_DIM)
        if len(acts) == 0:
            raise RuntimeError(f"{res.policy} returned an empty chunk")
        tcp_chunk = np.stack([panda.fk_pos(a) for a in acts])
        tcp_full = None if chunk.action_full is None else np.stack(
            [panda.fk_pos(a) for a in np.asarray(chunk.action_full).reshape(-1, ACTION_DIM)])
        dmin = None
        if affordance is not None:
            ref = tcp_full if tcp_full is not None else tcp_chunk
            dmin = float(np.min(np.linalg.norm(ref - affordance["contact"], axis=1)))
        rec = ChunkRecord(step=step, tcp=tcp_chunk.tolist(), tcp_full=None if tcp_full is None else tcp_full.tolist(),
                          guidance_active=bool(chunk.guidance_active), guided_iterations=int(chunk.guided_iterations),
                          min_contact_dist=dmin, predict_s=predict_s)
        res.n_chunks += 1
        res.guidance_chunks += int(rec.guidance_active)
        if "posture" in chunk.info:
            res.posture = {"step": step, **chunk.info["posture"]}
        if "held" in chunk.info:
            res.held = {"step": step, **chunk.info["held"]}
        if self.keep_trace:
            res.chunks.append(rec)
        lg = self.logger
        if lg is not None:
            t0 = time.perf_counter()
            lg.set_step(step, step * self.dt)
            frame = first if step == 0 else None
            if step > 0 and self.env.sim.render_enabled and (res.n_chunks - 1) % lg.image_every == 0:
                frame = self.env.capture(with_meta=False)
                lg.log_camera(frame, force=True)
            if needs_points:
                lg.log_point_cloud(history[-1].point_cloud)
            elif frame is not None:  # the controller observes no cloud: show the camera's
                lg.log_point_cloud(*_frame_cloud(frame))
            lg.log_chunk(tcp_chunk, rec.guidance_active, tcp_full)
            self._log_time(t0)
        self._new_chunk = rec
        self._new_obs = list(history) if self.progress is not None else None
        return acts

    def step(self, st: StepState) -> None:
        res = self.result
        self.max_open = max(self.max_open, st.opening)
        res.ever_grasped |= st.grasped
        if st.success and res.success_step is None:
            res.success_step = st.step
        if self.keep_trace:
            self._append(st.q, st.target, st.tcp, st.opening, st.success, st.grasped)
        lg = self.logger
        if lg is not None:
            t0 = time.perf_counter()
            lg.set_step(st.step, st.step * self.dt)
            lg.log_robot(st.q, st.tcp)
            lg.log_status(st.opening, st.success, st.grasped)
            _log_object_joints(lg, self.env)
            self._log_time(t0)
        if self.progress is not None:
            self.progress(StepUpdate("rollout", st.step, self.max_steps, st.opening, st.success, st.grasped,
                                     st.q, st.tcp, self._new_chunk, object_qpos=object_joints(self.env),
                                     object_pose=getattr(self.env, "object_pose", None),
                                     observation=self._new_obs if self._new_chunk is not None else None))
        self._new_chunk = None


def observation_resolution(ctrl, opts: RunOptions) -> tuple[int, int]:
    """The observation camera's (width, height): ``opts.obs_resolution`` if set, else the controller's."""
    from afford_studio.sim.scene import LEGACY_OBS_RESOLUTION

    res = opts.obs_resolution or getattr(ctrl, "obs_resolution", None) or LEGACY_OBS_RESOLUTION
    return int(res[0]), int(res[1])


def make_env(spec: EpisodeSpec, ctrl, opts: RunOptions, scenes=None):
    """The episode's ``TaskEnv``: on the fast path its scene comes from ``scenes`` (a ``ScenePool``) with an
    observation camera at ``observation_resolution``; on the reference path it builds its own."""
    from afford_studio.sim.scene import SimConfig
    from afford_studio.sim.tasks import TaskEnv, normalize_task

    entry = find_entry(spec)
    if opts.fast:
        cfg = SimConfig(render=opts.render, obs_resolution=observation_resolution(ctrl, opts))
    else:
        cfg, scenes = SimConfig(render=opts.render), None
    env = TaskEnv(normalize_task(spec.task), entry, level=spec.level, seed=spec.seed, sim_config=cfg,
                  n_points=ctrl.n_points, scenes=scenes)
    return env, entry


# ---------------------------------------------------------------------------------------------- main
class EpisodeRun:
    """One episode as an object that is advanced one chunk at a time, so several can run side by side in
    one process (``run_episode_batch``) with their policy calls batched into one forward pass.

    ``start()`` sets the episode up (scene, noise, first frame, affordance, controller reset);
    then, while not ``done``: the controller acts on ``history`` / ``affordance`` and ``execute(chunk,
    predict_s)`` runs the chunk; ``finish()`` closes the scene and returns the ``EpisodeResult``. Any
    exception inside turns into a failed result with its traceback (``failed``), as in ``run_episode``.
    Arguments as ``run_episode``'s."""

    def __init__(self, spec: EpisodeSpec, policy: PolicySource | Any, options: RunOptions | None = None, *,
                 transfer: Any | None = None, logger: Any | None = None,
                 progress: Callable[[StepUpdate], None] | None = None,
                 should_stop: Callable[[], bool] | None = None, resources: Any | None = None):
        self.spec, self.policy, self.opts = spec, policy, options or RunOptions()
        self.transfer, self.logger, self.progress, self.should_stop = transfer, logger, progress, should_stop
        self.resources = resources
        self.t_start = time.perf_counter()
        self.timings: dict[str, float] = {"setup": 0.0, "affordance": 0.0, "observe": 0.0, "predict": 0.0,
                                          "sim": 0.0, "log": 0.0}
        label = policy.label if isinstance(policy, PolicySource) else getattr(policy, "label", type(policy).__name__)
        self.result = EpisodeResult(spec=spec, policy=label)
        self.max_steps = episode_max_steps(spec)
        self.own_logger = False
        self.env = self.ctrl = self.chunks = self.trace = None
        self.affordance = None
        self.first = None
        self.needs_points = True
        self.stopped = False
        self.failed = False
        self.finished = False

    def _emit(self, u: StepUpdate) -> None:
        if self.progress is not None:
            self.progress(u)

    def _fail(self) -> None:
        self.result.error = traceback.format_exc()
        self.result.success = False
        self.failed = True

    @property
    def done(self) -> bool:
        return self.failed or self.stopped or self.chunks is None or self.chunks.done

    @property
    def history(self) -> list:
        return self.chunks.history

    def start(self) -> "EpisodeRun":
        from afford_studio.eval.controllers import load_controller
        from afford_studio.eval.resources import process_resources

        spec, opts, result, timings = self.spec, self.opts, self.result, self.timings
        try:
            res_ = self.resources if self.resources is not None else process_resources()
            self.resources = res_
            policy = self.policy
            ctrl = load_controller(policy, res_.controllers) if isinstance(policy, PolicySource) else policy
            self.ctrl = ctrl
            result.policy = getattr(ctrl, "label", result.policy)
            if self.logger is None and opts.rrd:
                from afford_studio.eval.rerun_log import RolloutLogger

                result.rrd = rrd_path_for(spec, opts.rrd)
                self.logger = RolloutLogger(result.rrd, image_every=opts.rrd_images_every,
                                            recording_id=f"{spec.key()}".replace("/", "_"))
                self.own_logger = True
            elif self.logger is not None:
                result.rrd = getattr(self.logger, "path", None)
            if opts.threads is not None:
                import torch

                torch.set_num_threads(int(opts.threads))
            self._emit(StepUpdate("setup", 0, self.max_steps))

            # ---- scene with this episode's noise
            t0 = time.perf_counter()
            self.needs_points = needs_points = bool(getattr(ctrl, "needs_points", True))
            env, entry = make_env(spec, ctrl, opts, res_.scenes)
            self.env = env
            # the reference path renders the first cloud whatever the controller needs, as it always did
            obs = env.reset(seed=spec.seed, with_points=needs_points or not opts.fast)
            if spec.object_xy is not None:
                env.set_object_xy(spec.object_xy)
                obs = env.observe(with_points=needs_points or not opts.fast)
            gt_c, gt_t = env.gt_contact(), env.gt_trajectory()
            result.gt_contact, result.gt_trajectory = gt_c.tolist(), gt_t.tolist()
            timings["setup"] = time.perf_counter() - t0

            # ---- first frame and affordance
            t0 = time.perf_counter()
            first = None
            need_frame = self.logger is not None or (spec.affordance == "transfer" and ctrl.uses_affordance)
            if need_frame and env.sim.render_enabled:
                first = env.capture()
            self.first = first
            self._emit(StepUpdate("affordance", 0, self.max_steps))
            transfer = self.transfer
            aff = resolve_affordance(spec, ctrl, env, first,
                                     lambda: transfer if transfer is not None else _pipeline(opts, res_))
            result.affordance_source = aff.source
            result.transfer = aff.transfer
            self.affordance = affordance = aff.affordance
            if affordance is not None:
                result.contact = affordance["contact"].tolist()
                result.trajectory = affordance["trajectory"].tolist()
                result.contact_error = float(np.linalg.norm(affordance["contact"] - gt_c))
            timings["affordance"] = time.perf_counter() - t0

            # ---- rollout set-up
            t0 = time.perf_counter()
            ctrl.reset(env, affordance, spec.seed)  # scripted controllers plan here
            result.route = getattr(ctrl, "route", None)
            timings["controller_reset"] = time.perf_counter() - t0
            self.chunks = ChunkExecutor(env, obs, int(ctrl.n_obs), self.max_steps, needs_points,
                                        opts.stop_on_success, timings)
            self.trace = TraceRecorder(result, env, env.panda, self.max_steps, opts.keep_trace, self.logger,
                                       self.progress, timings)
            self.trace.start(spec, entry, first, aff, np.asarray(obs.qpos, float), np.asarray(obs.tcp, float)[:3, 3],
                             self.chunks.opening, self.chunks.success, self.chunks.grasped)
        except Exception:
            self._fail()
        return self

    def execute(self, chunk, predict_s: float = 0.0) -> None:
        """Record and run one controller chunk (``controllers.Chunk``) that took ``predict_s`` to predict."""
        if self.done:
            return
        try:
            self.timings["predict"] += predict_s
            chunks = self.chunks
            acts = self.trace.chunk(chunks.step, chunk, self.affordance, predict_s, chunks.history, self.first,
                                    self.needs_points)
            for st in chunks.execute(acts):
                self.trace.step(st)
                if self.should_stop is not None and self.should_stop():
                    self.stopped = True
                    break
        except Exception:
            self._fail()

    def act(self) -> None:
        """One chunk by this episode's own controller (what ``run_episode`` loops over)."""
        t0 = time.perf_counter()
        try:
            chunk = self.ctrl.act(self.chunks.history, self.affordance)
        except Exception:
            self._fail()
            return
        self.execute(chunk, time.perf_counter() - t0)

    def finish(self) -> EpisodeResult:
        """Close the scene (and an own logger); the result with its totals, timings and wall time."""
        result = self.result
        if not self.finished:
            self.finished = True
            chunks = self.chunks
            if chunks is not None and not self.failed:
                result.steps = chunks.step
                result.success = bool(result.success_step is not None)
                result.final_opening = float(chunks.opening)
                result.max_opening = float(self.trace.max_open)
                result.grasped = bool(chunks.grasped)
                if self.stopped:
                    result.error = "stopped by the caller"
                    result.success = False
            if self.env is not None:
                try:
                    self.env.close()
                except Exception:
                    pass
            if self.own_logger and self.logger is not None:
                self.logger.close()
            result.wall_s = time.perf_counter() - self.t_start
            result.timings = {k: round(v, 4) for k, v in self.timings.items()}
            self._emit(StepUpdate("done", result.steps, self.max_steps, result.final_opening, result.success,
                                  result.grasped, result=result))
        return result


def run_episode(
    spec: EpisodeSpec,
    policy: PolicySource | Any,
    options: RunOptions | None = None,
    *,
    transfer: Any | None = None,
    logger: Any | None = None,
    progress: Callable[[StepUpdate], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    resources: Any | None = None,
) -> EpisodeResult:
    """Run one closed-loop episode and return everything that happened.

    ``policy``: a ``PolicySource`` (its network loaded once per ``resources``) or a ready controller (see
    ``controllers``). ``transfer``: a ``TransferPipeline`` to use for ``spec.affordance == "transfer"``
    (default: one over ``options.memory`` from ``resources``). ``logger``: a ``RolloutLogger`` to write to
    (default: one at ``options.rrd`` if set; a logger passed in is not closed here). ``progress``: called
    with a ``StepUpdate`` after every control step. ``should_stop``: polled every step; True ends the
    episode early (a failure). ``resources``: the ``eval.resources.RolloutResources`` to reuse (default:
    this process's, ``process_resources()``).
    """
    run = EpisodeRun(spec, policy, options, transfer=transfer, logger=logger, progress=progress,
                     should_stop=should_stop, resources=resources).start()
    while not run.done:
        run.act()
    return run.finish()


def run_episode_batch(specs: list[EpisodeSpec], policy: PolicySource, options: RunOptions | None = None, *,
                      slots: int = 2, resources: Any | None = None,
                      on_result: Callable[[int, EpisodeResult], None] | None = None) -> list[EpisodeResult]:
    """Several episodes at once in this process: ``slots`` sub-scenes (each its own SAPIEN scene and PhysX
    world, on its own kept render system) advance chunk by chunk in lock step, and every round the
    controllers of all running episodes act in ONE batched policy call (``controllers.act_batch``). A
    finished episode's slot takes the next spec. Results in spec order; ``on_result(i, result)`` as each
    ends.

    Each episode keeps its own noise: its reset draws and its sampling noise come from its own seed and
    generator (one generator per batch row), so batch mates never share a random stream; and the network
    always runs at batch size ``slots`` (rows padded when fewer episodes run), so an episode's result is a
    function of its spec and ``slots`` only: the same with any batch mates, in any slot, or alone
    (tests/test_eval_runner.py). Against ``run_episode`` (batch size 1) only the rounding of the network's
    matrix products differs (~1e-6 on the actions); through the clouds' random subsample, which one
    pixel more or less in the crop redraws, that is a different but equally likely rollout."""
    from afford_studio.eval.controllers import act_batch
    from afford_studio.eval.resources import process_resources

    res_ = resources if resources is not None else process_resources()
    slots = max(1, int(slots))
    res_.scenes.max_idle = max(res_.scenes.max_idle, slots)  # one kept render system per slot
    results: list[EpisodeResult | None] = [None] * len(specs)
    queue = deque(enumerate(specs))
    running: list[tuple[int, EpisodeRun]] = []

    def done(i: int, run: EpisodeRun) -> None:
        results[i] = run.finish()
        if on_result is not None:
            on_result(i, results[i])

    while queue or running:
        while queue and len(running) < slots:
            i, spec = queue.popleft()
            run = EpisodeRun(spec, policy, options, resources=res_).start()
            if run.done:
                done(i, run)
            else:
                running.append((i, run))
        if not running:
            continue
        runs = [r for _, r in running]
        t0 = time.perf_counter()
        try:
            chunks = act_batch([r.ctrl for r in runs], [r.history for r in runs], [r.affordance for r in runs],
                               width=slots)
        except Exception:
            for r in runs:
                r._fail()
            chunks = [None] * len(runs)
        dt = (time.perf_counter() - t0) / len(runs)  # each episode's share of the batched call
        for r, ch in zip(runs, chunks):
            if ch is not None:
                r.execute(ch, dt)
        still = []
        for i, r in running:
            if r.done:
                done(i, r)
            else:
                still.append((i, r))
        running = still
    return results  # type: ignore[return-value]


def _pipeline(opts: RunOptions, resources):
    if not opts.memory:
        raise ValueError("spec.affordance == 'transfer' needs RunOptions.memory (an affordance memory folder)")
    return resources.transfers.get(opts.memory)


# ---------------------------------------------------------------------------------------------- batch
@dataclass(frozen=True)
class EpisodeJob:
    """What a worker needs to run one episode (picklable)."""

    spec: EpisodeSpec
    source: PolicySource
    options: RunOptions = RunOptions()


@dataclass(frozen=True)
class EpisodeGroupJob:
    """Several episodes one worker runs side by side in ``slots`` sub-scenes (``run_episode_batch``)."""

    specs: tuple[EpisodeSpec, ...]
    source: PolicySource
    options: RunOptions = RunOptions()
    slots: int = 2

    def __len__(self) -> int:  # episodes in the group (what progress counts)
        return len(self.specs)


def episode_group_task(job: EpisodeGroupJob) -> list[EpisodeResult]:
    """``episode_task`` for a group: its episodes batched in one process, failures returned as results."""
    try:
        return run_episode_batch(list(job.specs), job.source, job.options, slots=job.slots)
    except Exception:
        tb = traceback.format_exc()
        return [EpisodeResult(spec=s, policy=job.source.label, error=tb) for s in job.specs]


def group_specs(specs: list[EpisodeSpec], slots: int, workers: int, per_slot: int = 4) -> list[tuple[EpisodeSpec, ...]]:
    """Consecutive groups of specs for ``slots``-wide workers: ``per_slot * slots`` episodes a group (a
    group's last episodes run with fewer batch mates), fewer when that leaves a worker without one. The
    grouping depends only on the arguments, so every backend batches the same episodes together."""
    n = len(specs)
    size = max(int(slots), min(int(per_slot) * int(slots), -(-n // max(1, int(workers)))))
    return [tuple(specs[i:i + size]) for i in range(0, n, size)]


def episode_task(job: EpisodeJob) -> EpisodeResult:
    """The function the process pool / Ray map over: one episode, failures returned as results. A worker
    process keeps its ``process_resources()`` (renderer, networks) for its whole life."""
    try:
        return run_episode(job.spec, job.source, job.options)
    except Exception:  # run_episode already catches episode errors; this is for loading the controller
        return EpisodeResult(spec=job.spec, policy=job.source.label, error=traceback.format_exc())


def make_specs(task: str, split: str, level: str, episodes: int, seed: int = 0, affordance: str = "transfer",
               max_steps: int = 0, categories: list[str] | None = None,
               objects: list[tuple[str, int]] | None = None, seed_set: str | None = None,
               family: str | None = None, family_offset: int = 0) -> list[EpisodeSpec]:
    """``episodes`` specs cycling over the split's objects; episode i gets seed ``seed + i``.

    With 5 objects in a split and 30 episodes each object gets 6 episodes with distinct noise draws.
    ``categories`` / ``objects`` ((category, instance) pairs) restrict the objects used. ``seed_set``
    ("dev" | "test") replaces the split table's unseen objects by that set's ``EVAL_SET_OBJECTS`` new
    instances from the category generators (the seen split keeps the training objects: their noise draws are
    what is new); the caller passes the set's noise seed base (``seeds.EVAL_SET_SEEDS``). ``family``: a held-out
    object family (``assets.families``) instead of a split: that family's ``EVAL_SET_OBJECTS`` instances of
    the seed set (default "test"), split "family", after its first ``family_offset`` (0: the family cell's
    own 15; 15: the next 15, which no family cell uses)."""
    from afford_studio.assets.splits import benchmark_instances, normalize_split, normalize_task, task_splits
    from afford_studio.seeds import EVAL_SET_OBJECTS

    task = normalize_task(task)
    if int(family_offset) < 0 or (family_offset and family is None):
        raise ValueError(f"family_offset {family_offset} needs a family and must be >= 0")
    if family is not None:
        from afford_studio.assets.families import FAMILY_SPLIT, family_instances

        split = FAMILY_SPLIT
        pool = family_instances(task, family, seed_set or "test", family_offset + EVAL_SET_OBJECTS)[family_offset:]
    else:
        split = normalize_split(split)
        pool = (task_splits(task, split) if seed_set is None
                else benchmark_instances(task, split, seed_set, EVAL_SET_OBJECTS))
    entries = [e for e in pool if not categories or e.category in categories]
    if objects:
        want = {(c, int(i)) for c, i in objects}
        entries = [e for e in entries if (e.category, int(e.seed)) in want]
    if not entries:
        raise ValueError(f"no objects for task {task} split {split} categories {categories} objects {objects}")
    out = []
    for i in range(int(episodes)):
        e = entries[i % len(entries)]
        out.append(EpisodeSpec(task=task, category=e.category, instance=int(e.seed), split=split, level=level,
                               seed=int(seed) + i, part=e.part, affordance=affordance, max_steps=int(max_steps), episode=i))
    return out


def run_episodes(specs: list[EpisodeSpec], source: PolicySource, options: RunOptions | None = None, *,
                 workers: int = 1, backend: str = "process", address: str | None = None, progress: bool = True,
                 desc: str = "eval", callback=None, slots: int = 1) -> list[EpisodeResult]:
    """Many episodes on a backend (see ``parallel.run_many``), results in spec order.

    ``slots > 1``: each worker runs ``slots`` episodes side by side (sub-scenes, ``run_episode_batch``)
    with their policy calls batched; the specs go to the workers in groups (``group_specs``)."""
    from afford_studio.eval.parallel import run_many

    opts = options or RunOptions()
    if opts.threads is None:  # one torch thread per episode: faster for these small nets, and reproducible
        opts = dataclasses.replace(opts, threads=1)
    if int(slots) > 1:
        if not opts.fast:
            raise ValueError("slots > 1 needs the fast path (RunOptions(fast=True)): sub-scenes share a worker's renderers")
        groups = [EpisodeGroupJob(g, source, opts, int(slots)) for g in group_specs(list(specs), slots, workers)]
        out = run_many(episode_group_task, groups, workers=workers, backend=backend, address=address,
                       progress=progress, desc=desc, callback=callback, count_of=len,
                       success_of=lambda rs: sum(bool(r.success) for r in rs))
        return [r for rs in out for r in rs]
    jobs = [EpisodeJob(s, source, opts) for s in specs]
    return run_many(episode_task, jobs, workers=workers, backend=backend, address=address, progress=progress,
                    desc=desc, callback=callback)
