"""The closed-loop rollout runner: ONE entry point, ``run_episode``, for the CLI, the benchmark and the studio.

Per episode: build the object with this episode's noise (task, split, level, seed), render the first frame,
get the affordance (transferred from the memory, the ground truth, or a given/corrected one), then loop:
observation history (point cloud + proprioception, ``n_obs`` steps) -> controller chunk -> execute its
``n_action`` joint targets through the PD controller, one control step each, checking the task's success
test after every step, until success (``RunOptions.stop_on_success``) or the step limit.

Determinism: the noise draws come from ``spec.seed`` (``TaskEnv.reset(seed)``), the policy's sampling noise
from a ``torch.Generator`` seeded with ``spec.seed``, and observations are taken on a fixed schedule (the
last ``n_obs`` steps of every chunk), so a spec and a controller give the same result in any process.

``episode_task`` is the picklable ``(spec, source, options) -> EpisodeResult`` function the parallel
backends map over; it turns a crash into a failed result with the traceback instead of killing the run.
"""

from __future__ import annotations

import dataclasses
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from afford_studio.eval.episode import ChunkRecord, EpisodeResult, EpisodeSpec, PolicySource, RunOptions

# Control runs at 25 Hz (SimConfig: 10 substeps of 4 ms). Default limits leave ~1.6x the expert's length.
DEFAULT_MAX_STEPS = {"OpenDoor": 300, "PullDrawer": 250}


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


# ---------------------------------------------------------------------------------------------- helpers
def find_entry(spec: EpisodeSpec):
    """The catalog entry of the spec's object (its split's entry when listed, else a custom one)."""
    from afford_studio.assets.splits import CatalogEntry, normalize_task, target_part, task_splits

    task = normalize_task(spec.task)
    for e in task_splits(task):
        if e.category == spec.category and int(e.seed) == int(spec.instance) and (spec.part is None or e.part == spec.part):
            return e
    part = spec.part or target_part(task, spec.category, int(spec.instance))
    return CatalogEntry(task=task, category=spec.category, seed=int(spec.instance), split=spec.split or "custom", part=part)


def set_object_xy(env, xy) -> None:
    """Move the (already reset) object so its frame origin is at world ``xy``, keeping yaw and height."""
    import sapien

    T = env.object_pose.copy()
    T[0, 3], T[1, 3] = float(xy[0]), float(xy[1])
    env.object_pose = T
    env.obj.set_root_pose(sapien.Pose(T))
    if hasattr(env, "_place_stand"):
        env._place_stand()
    env.noise_sample = dict(getattr(env, "noise_sample", {}), object_xy=[float(xy[0]), float(xy[1])])


_PIPELINES: dict[str, Any] = {}
_PIPE_LOCK = threading.Lock()


def transfer_pipeline(memory: str):
    """A ``TransferPipeline`` over the memory folder, built once per process (models load on first use)."""
    from afford_studio.affordance.memory import AffordanceMemory
    from afford_studio.affordance.pipeline import TransferPipeline

    key = str(Path(memory).resolve())
    with _PIPE_LOCK:
        p = _PIPELINES.get(key)
        if p is None:
            p = TransferPipeline(AffordanceMemory(key, create=False))
            _PIPELINES[key] = p
    return p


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
    asset = env.asset
    stand = None
    h = float(getattr(asset, "stand_height", 0.0) or 0.0)
    if h > 0:
        (x0, y0, _), (x1, y1, _) = asset.bounds
        T = env.object_pose
        c = T[:3, :3] @ np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0]) + T[:3, 3]
        c[2] = h / 2
        stand = (c, np.array([max((x1 - x0) / 2 - 0.01, 0.05), max((y1 - y0) / 2 - 0.01, 0.05), h / 2]))
    logger.log_object(asset.urdf, env.object_pose, stand)
    _log_object_joints(logger, env)


def _log_object_joints(logger, env) -> None:
    if hasattr(logger, "log_object_joints") and getattr(env, "obj", None) is not None:
        names = [j.get_name() for j in env.obj.get_active_joints()]
        logger.log_object_joints(dict(zip(names, np.asarray(env.obj.get_qpos(), dtype=float))))


def _frame_cloud(frame, n: int = 6000):
    """World points and colours of an RGB-D frame, uniformly subsampled to ``n`` (deterministic)."""
    pts, col, _ = frame.point_cloud(with_color=True)
    if len(pts) > n:
        idx = np.linspace(0, len(pts) - 1, n).astype(int)
        pts, col = pts[idx], col[idx]
    return pts, col


# ---------------------------------------------------------------------------------------------- main
def run_episode(
    spec: EpisodeSpec,
    policy: PolicySource | Any,
    options: RunOptions | None = None,
    *,
    transfer: Any | None = None,
    logger: Any | None = None,
    progress: Callable[[StepUpdate], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> EpisodeResult:
    """Run one closed-loop episode and return everything that happened.

    ``policy``: a ``PolicySource`` (loaded/cached here) or a ready controller (see ``controllers``).
    ``transfer``: a ``TransferPipeline`` to use for ``spec.affordance == "transfer"`` (default: one over
    ``options.memory``, cached per process). ``logger``: a ``RolloutLogger`` to write to (default: one at
    ``options.rrd`` if set; a logger passed in is not closed here). ``progress``: called with a ``StepUpdate``
    after every control step. ``should_stop``: polled every step; True ends the episode early (a failure).
    """
    from afford_studio.eval.controllers import load_controller
    from afford_studio.robot.panda import Panda
    from afford_studio.sim.scene import SimConfig
    from afford_studio.sim.tasks import TaskEnv, normalize_task

    opts = options or RunOptions()
    t_start = time.perf_counter()
    timings: dict[str, float] = {"setup": 0.0, "affordance": 0.0, "observe": 0.0, "predict": 0.0, "sim": 0.0, "log": 0.0}
    label = policy.label if isinstance(policy, PolicySource) else getattr(policy, "label", type(policy).__name__)
    result = EpisodeResult(spec=spec, policy=label)
    task = spec.task
    max_steps = int(spec.max_steps or DEFAULT_MAX_STEPS.get(task, 300))
    own_logger = False

    def emit(u: StepUpdate) -> None:
        if progress is not None:
            progress(u)

    env = None
    try:
        task = normalize_task(spec.task)
        max_steps = int(spec.max_steps or DEFAULT_MAX_STEPS.get(task, 300))
        ctrl = load_controller(policy) if isinstance(policy, PolicySource) else policy
        result.policy = getattr(ctrl, "label", label)
        if logger is None and opts.rrd:
            from afford_studio.eval.rerun_log import RolloutLogger

            result.rrd = rrd_path_for(spec, opts.rrd)
            logger = RolloutLogger(result.rrd, image_every=opts.rrd_images_every,
                                   recording_id=f"{spec.key()}".replace("/", "_"))
            own_logger = True
        elif logger is not None:
            result.rrd = getattr(logger, "path", None)
        if opts.threads is not None:
            import torch

            torch.set_num_threads(int(opts.threads))
        emit(StepUpdate("setup", 0, max_steps))
        t0 = time.perf_counter()
        entry = find_entry(spec)
        env = TaskEnv(task, entry, level=spec.level, seed=spec.seed, sim_config=SimConfig(render=opts.render),
                      n_points=ctrl.n_points)
        obs = env.reset(seed=spec.seed)
        if spec.object_xy is not None:
            set_object_xy(env, spec.object_xy)
            obs = env.observe()
        panda = env.panda if hasattr(env, "panda") else Panda()
        gt_c, gt_t = env.gt_contact(), env.gt_trajectory()
        result.gt_contact, result.gt_trajectory = gt_c.tolist(), gt_t.tolist()
        timings["setup"] = time.perf_counter() - t0

        # ---- first frame and affordance
        t0 = time.perf_counter()
        first = None
        need_frame = logger is not None or (spec.affordance == "transfer" and ctrl.uses_affordance)
        if need_frame and env.sim.render_enabled:
            first = env.capture()
        affordance = None
        src = spec.affordance if ctrl.uses_affordance else "none"
        emit(StepUpdate("affordance", 0, max_steps))
        if src == "transfer":
            if first is None:
                raise RuntimeError("affordance transfer needs a rendered first frame, but the scene has no camera "
                                   f"({env.sim.render_reason}); use --affordance gt or given")
            pipe = transfer
            if pipe is None:
                if not opts.memory:
                    raise ValueError("spec.affordance == 'transfer' needs RunOptions.memory (an affordance memory folder)")
                pipe = transfer_pipeline(opts.memory)
            tres = pipe.transfer(first, task)
            affordance = {"contact": np.asarray(tres.c3d, float).reshape(3), "trajectory": np.asarray(tres.tau, float).reshape(-1, 3)}
            result.transfer = _transfer_summary(tres)
        elif src == "gt":
            affordance = {"contact": gt_c, "trajectory": gt_t}
        elif src == "given":
            if spec.contact is None or spec.trajectory is None:
                raise ValueError("spec.affordance == 'given' needs spec.contact and spec.trajectory")
            affordance = {"contact": np.asarray(spec.contact, float), "trajectory": np.asarray(spec.trajectory, float)}
        elif src != "none":
            raise ValueError(f"unknown affordance source {spec.affordance!r}")
        result.affordance_source = src
        if affordance is not None:
            result.contact = affordance["contact"].tolist()
            result.trajectory = affordance["trajectory"].tolist()
            result.contact_error = float(np.linalg.norm(affordance["contact"] - gt_c))
        timings["affordance"] = time.perf_counter() - t0

        if logger is not None:
            t0 = time.perf_counter()
            info = {"spec": spec.to_dict(), "policy": result.policy, "entry": entry.to_dict(),
                    "noise": getattr(env, "noise_sample", {}), "transfer": result.transfer}
            logger.log_info(info)
            _log_object(logger, env)
            logger.log_gt_affordance(gt_c, gt_t)
            logger.set_step(0, 0.0)
            if first is not None:
                logger.log_camera(first, force=True)
            if affordance is not None:
                logger.log_affordance(affordance["contact"], affordance["trajectory"])
            timings["log"] += time.perf_counter() - t0

        # ---- rollout
        t0 = time.perf_counter()
        ctrl.reset(env, affordance, spec.seed)  # scripted controllers plan here
        timings["controller_reset"] = time.perf_counter() - t0
        n_obs = int(ctrl.n_obs)
        needs_points = bool(getattr(ctrl, "needs_points", True))
        history: deque = deque([obs] * n_obs, maxlen=n_obs)
        dt = env.sim.config.timestep * env.sim.config.control_substeps
        step = 0
        q = np.asarray(obs.qpos, float)
        tcp = np.asarray(obs.tcp, float)[:3, 3]
        opening = env.part_opening()
        grasped = env.grasped()
        success = env.success()
        result.ever_grasped = grasped
        if opts.keep_trace:
            result.joints.append(q.tolist())
            result.tcp.append(tcp.tolist())
            result.opening.append(opening)
            result.success_flags.append(success)
            result.grasped_flags.append(grasped)
        if logger is not None:
            logger.log_robot(q, tcp)
            logger.log_status(opening, success, grasped)
        max_open = opening
        stopped = False
        while step < max_steps and not (success and opts.stop_on_success) and not stopped:
            t0 = time.perf_counter()
            chunk = ctrl.act(list(history), affordance)
            t_pred = time.perf_counter() - t0
            timings["predict"] += t_pred
            acts = np.asarray(chunk.actions, float).reshape(-1, 9)
            if len(acts) == 0:
                raise RuntimeError(f"{result.policy} returned an empty chunk")
            tcp_chunk = np.stack([panda.fk_pos(a) for a in acts])
            tcp_full = None if chunk.action_full is None else np.stack([panda.fk_pos(a) for a in np.asarray(chunk.action_full).reshape(-1, 9)])
            dmin = None
            if affordance is not None:
                ref = tcp_full if tcp_full is not None else tcp_chunk
                dmin = float(np.min(np.linalg.norm(ref - affordance["contact"], axis=1)))
            rec = ChunkRecord(step=step, tcp=tcp_chunk.tolist(), tcp_full=None if tcp_full is None else tcp_full.tolist(),
                              guidance_active=bool(chunk.guidance_active), guided_iterations=int(chunk.guided_iterations),
                              min_contact_dist=dmin, predict_s=t_pred)
            result.n_chunks += 1
            result.guidance_chunks += int(rec.guidance_active)
            if opts.keep_trace:
                result.chunks.append(rec)
            if logger is not None:
                t0 = time.perf_counter()
                logger.set_step(step, step * dt)
                frame = first if step == 0 else None
                if step > 0 and env.sim.render_enabled and (result.n_chunks - 1) % logger.image_every == 0:
                    frame = env.capture(with_meta=False)
                    logger.log_camera(frame, force=True)
                if needs_points:
                    logger.log_point_cloud(history[-1].point_cloud)
                elif frame is not None:  # the controller observes no cloud: show the camera's
                    logger.log_point_cloud(*_frame_cloud(frame))
                logger.log_chunk(tcp_chunk, rec.guidance_active, tcp_full)
                timings["log"] += time.perf_counter() - t0
            m = len(acts)
            new_chunk = rec
            for k, a in enumerate(acts):
                t0 = time.perf_counter()
                env.step(a)
                step += 1
                opening = env.part_opening()
                grasped = env.grasped()
                success = env.success()
                timings["sim"] += time.perf_counter() - t0
                max_open = max(max_open, opening)
                result.ever_grasped |= grasped
                if success and result.success_step is None:
                    result.success_step = step
                last = (success and opts.stop_on_success) or step >= max_steps
                t0 = time.perf_counter()
                if k >= m - n_obs or last:
                    obs = env.observe(with_points=needs_points and not last)
                    if not last:
                        history.append(obs)
                    q, tcp = np.asarray(obs.qpos, float), np.asarray(obs.tcp, float)[:3, 3]
                else:
                    q = np.asarray(env.sim.qpos, float)
                    tcp = panda.fk_pos(q)
                timings["observe"] += time.perf_counter() - t0
                if opts.keep_trace:
                    result.joints.append(q.tolist())
                    result.targets.append(a.tolist())
                    result.tcp.append(tcp.tolist())
                    result.opening.append(opening)
                    result.success_flags.append(success)
                    result.grasped_flags.append(grasped)
                if logger is not None:
                    t0 = time.perf_counter()
                    logger.set_step(step, step * dt)
                    logger.log_robot(q, tcp)
                    logger.log_status(opening, success, grasped)
                    _log_object_joints(logger, env)
                    timings["log"] += time.perf_counter() - t0
                emit(StepUpdate("rollout", step, max_steps, opening, success, grasped, q, tcp, new_chunk))
                new_chunk = None
                if should_stop is not None and should_stop():
                    stopped = True
                    break
                if last:
                    break
        result.steps = step
        result.success = bool(result.success_step is not None)
        result.final_opening = float(opening)
        result.max_opening = float(max_open)
        result.grasped = bool(grasped)
        if stopped:
            result.error = "stopped by the caller"
            result.success = False
    except Exception:
        result.error = traceback.format_exc()
        result.success = False
    finally:
        if env is not None:
            try:
                env.close()
            except Exception:
                pass
        if own_logger and logger is not None:
            logger.close()
    result.wall_s = time.perf_counter() - t_start
    result.timings = {k: round(v, 4) for k, v in timings.items()}
    emit(StepUpdate("done", result.steps, max_steps, result.final_opening, result.success, result.grasped, result=result))
    return result


# ---------------------------------------------------------------------------------------------- batch
@dataclass(frozen=True)
class EpisodeJob:
    """What a worker needs to run one episode (picklable)."""

    spec: EpisodeSpec
    source: PolicySource
    options: RunOptions = RunOptions()


def episode_task(job: EpisodeJob) -> EpisodeResult:
    """The function the process pool / Ray map over: one episode, failures returned as results."""
    try:
        return run_episode(job.spec, job.source, job.options)
    except Exception:  # run_episode already catches episode errors; this is for loading the controller
        return EpisodeResult(spec=job.spec, policy=job.source.label, error=traceback.format_exc())


def make_specs(task: str, split: str, level: str, episodes: int, seed: int = 0, affordance: str = "transfer",
               max_steps: int = 0, categories: list[str] | None = None,
               objects: list[tuple[str, int]] | None = None) -> list[EpisodeSpec]:
    """``episodes`` specs cycling over the split's objects; episode i gets seed ``seed + i``.

    With 5 objects in a split and 30 episodes each object gets 6 episodes with distinct noise draws.
    ``categories`` / ``objects`` ((category, instance) pairs) restrict the objects used."""
    from afford_studio.assets.splits import normalize_split, normalize_task, task_splits

    task = normalize_task(task)
    split = normalize_split(split)
    entries = [e for e in task_splits(task, split) if not categories or e.category in categories]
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
                 desc: str = "eval", callback=None) -> list[EpisodeResult]:
    """Many episodes on a backend (see ``parallel.run_many``), results in spec order."""
    from afford_studio.eval.parallel import run_many

    opts = options or RunOptions()
    if opts.threads is None:  # one torch thread per episode: faster for these small nets, and reproducible
        opts = dataclasses.replace(opts, threads=1)
    jobs = [EpisodeJob(s, source, opts) for s in specs]
    return run_many(episode_task, jobs, workers=workers, backend=backend, address=address, progress=progress,
                    desc=desc, callback=callback)
