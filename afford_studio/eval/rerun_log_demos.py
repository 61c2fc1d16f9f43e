"""A rerun recording of a demonstration dataset (``afford-studio dataset view X.zarr``), in the spirit of
LeRobot's dataset visualizer: scrub through episodes and see what the policy is trained on.

Every store the readers accept is shown (checked first by :func:`afford_studio.data.layout.inspect_store`):
ours (state 16, action 9: the Panda's joints) and other tools' (Diffusion Policy's, DP3's: e.g. state 9,
action 4, xyz+rgb clouds, no robot model). One ``.rrd`` holds the chosen episodes one after another on the
``step`` timeline (the global frame index of the store) and the ``episode_step`` timeline (the step within
its episode). Entities, beside the rollout layout of :mod:`afford_studio.eval.rerun_log`
(``world/observation/point_cloud`` the stored cloud of each frame, coloured from its rgb channels when it
has them; for our stores also the robot animated from the stored joint positions, ``world/tcp`` /
``world/tcp_path`` the TCP and its path in the current episode, ``world/affordance/contact`` /
``trajectory`` the episode's demonstrated affordance, ``world/camera/...`` its first-frame RGB-D image)::

    metrics/state/<i>          every state dimension, Scalars (all stores)
    metrics/action/<i>         every action dimension, Scalars (all stores)
    world/demo/action_path     the TCP path the episode's actions command (forward kinematics of the
                               9 joint targets; our stores), LineStrips3D, logged at the episode's first frame
    world/demo/action_tcp      the TCP position the current action commands, Points3D (our stores)
    demo/img, demo/depth       the per-step small frames, in stores collected with --store-images
    metrics/gripper            finger opening (sum of the two finger joints, metres), Scalars (our stores)
    metrics/episode            the episode index, Scalars
    episode/info               the episode's info dict (object, split, level, seed, ...), TextDocument

With a policy checkpoint (``dataset view --policy CKPT``) the policy runs on the episode's own observations
at every chunk start (every ``n_action`` steps; the ``n_obs`` frames up to it, edge-padded) and its chunk
is drawn beside the recorded actions of the same steps (:data:`PRED_ENTITY`)::

    world/predictions/recorded     TCP path of the recorded actions over the chunk (our stores), LineStrips3D
    world/predictions/unguided     TCP path of the predicted chunk without guidance
    world/predictions/guided       ... with the variant's guidance (afforddp), same noise
    metrics/prediction/<kind>/<j>  every predicted action dimension at the step it targets (a "worm" of
                                   chunks beside metrics/action/<j>), Scalars
    metrics/prediction_error/<kind> the chunk's mean L2 distance to the recorded actions, at the chunk start
    metrics/prediction/guidance_active  1 where guidance changed the guided chunk, else 0
    world/predictions/guided_rows  the guided chunk's rows guidance acted on, magenta Points3D (our stores)

The chunks come from :func:`afford_studio.pipelines.predict_episode`, the call the studio's Demos tab makes
for its predictions view.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import tyro

from afford_studio.eval.rerun_log import RolloutLogger
from afford_studio.eval.rerun_log_view import RerunWebViewer, quiet_rerun

log = logging.getLogger(__name__)

DEMO_ENTITY = {
    "action_path": "world/demo/action_path",
    "action_tcp": "world/demo/action_tcp",
    "img": "demo/img",
    "depth": "demo/depth",
    "gripper": "metrics/gripper",
    "episode": "metrics/episode",
    "state": "metrics/state",
    "action": "metrics/action",
}
ACTION_COLOR = (180, 80, 255)
PRED_ENTITY = {
    "recorded": "world/predictions/recorded",
    "unguided": "world/predictions/unguided",
    "guided": "world/predictions/guided",
    "values": "metrics/prediction",  # /<kind>/<j>
    "error": "metrics/prediction_error",  # /<kind>
    "guidance_active": "metrics/prediction/guidance_active",
    "guided_rows": "world/predictions/guided_rows",
}
PRED_COLOR = {"recorded": (180, 80, 255), "unguided": (80, 180, 255), "guided": (255, 140, 40),
              "guided_rows": (255, 40, 200)}
DEFAULT_EPISODES = 10


@dataclass
class DemoRecording:
    """What ``record_demos`` wrote."""

    rrd: Path
    episodes: list[int]
    frames: int
    optimized: bool | None


def demos_blueprint():
    """3D scene beside the first-frame camera image, the per-step frames (if any), gripper and joints."""
    quiet_rerun()
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="demonstration",
                              contents=["+ /world/**", "- /world/robot/panda/collision_geometries/**",
                                        "- /world/camera/**"]),
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.Spatial2DView(origin="/world/camera", name="first frame", contents=["+ /world/camera/rgb"]),
                    rrb.Spatial2DView(origin="/demo", name="frames", contents=["+ /demo/img"]),
                ),
                rrb.TimeSeriesView(origin="/metrics", name="gripper, episode, prediction error",
                                   contents=["+ /metrics/gripper", "+ /metrics/episode",
                                             "+ /metrics/prediction_error/**"]),
                rrb.TimeSeriesView(origin="/metrics/state", name="state"),
                rrb.TimeSeriesView(origin="/metrics", name="action (recorded, predicted)",
                                   contents=["+ /metrics/action/**", "+ /metrics/prediction/**"]),
                rrb.TextDocumentView(origin="/episode/info", name="episode"),
                row_shares=[3, 2, 2, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="expanded"),
    )


def _cloud_colors(pc: np.ndarray) -> np.ndarray | None:
    """uint8 colours (N, 3) from a cloud's channels 3:6 (DP3's rgb, in [0, 1] or [0, 255]), else None."""
    if pc.shape[-1] < 6:
        return None
    rgb = np.asarray(pc[:, 3:6], dtype=np.float64)
    if not np.all(np.isfinite(rgb)):
        return None
    scale = 255.0 if rgb.max(initial=0.0) <= 1.0 else 1.0
    return np.clip(np.round(rgb * scale), 0, 255).astype(np.uint8)


def _store_infos(src: Path, layout) -> list[dict]:
    """Each episode's info from our store's attributes, or (a store of another tool, or attributes that do not
    parse) the bare episode bounds."""
    from afford_studio.data.replay import episode_infos

    try:
        infos = episode_infos(src) if layout.ours else []
    except Exception:  # attributes of ours that do not parse: fall back to the bare episode bounds
        infos = []
    if len(infos) != layout.n_episodes:
        infos = [{"episode": i, "start": int(s), "end": int(t), "steps": int(t - s)}
                 for i, (s, t) in enumerate(zip(layout.starts(), layout.ends))]
    return infos


def _log_episode_start(logger, rr, src: Path, root, e: int, info: dict, s: int, has: dict, act_tcp) -> None:
    """What an episode logs once, at its first step: its info and index; for our stores the action path, the
    affordance and the first-frame camera."""
    from afford_studio.data.replay import load_episode_scene

    logger.log_info(info, static=False)  # changes with the episode
    logger.rec.log(DEMO_ENTITY["episode"], rr.Scalars([float(e)]))
    if act_tcp is None:
        return
    logger.rec.log(DEMO_ENTITY["action_path"], rr.LineStrips3D([act_tcp], colors=[ACTION_COLOR], radii=0.003))
    c = np.asarray(root["data/contact"][s]) if has["contact"] else None
    tr = np.asarray(root["data/trajectory"][s]) if has["trajectory"] else None
    logger.log_affordance(c, tr)
    try:
        logger.log_camera(load_episode_scene(src, e), force=True)
    except Exception as exc:  # a store from another tool has no first-frame scenes
        log.debug("episode %d: no scene (%s)", e, exc)


def _log_demo_frame(logger, rr, state, action, pc, img, depth, act_tcp, max_points: int | None) -> None:
    """One stored step: the state and action plots; for our stores (``act_tcp`` given) the robot, gripper and
    commanded TCP; the cloud, image and depth frames the store has."""
    for j, v in enumerate(state):
        logger.rec.log(f"{DEMO_ENTITY['state']}/{j}", rr.Scalars([float(v)]))
    for j, v in enumerate(action):
        logger.rec.log(f"{DEMO_ENTITY['action']}/{j}", rr.Scalars([float(v)]))
    if act_tcp is not None:
        logger.log_robot(state[:9], tcp=state[9:12])
        logger.rec.log(DEMO_ENTITY["gripper"], rr.Scalars([float(state[7] + state[8])]))
        logger.rec.log(DEMO_ENTITY["action_tcp"], rr.Points3D([act_tcp], colors=[ACTION_COLOR], radii=0.008))
    if pc is not None:
        pts = pc[:max_points] if max_points else pc
        logger.log_point_cloud(pts[:, :3], colors=_cloud_colors(pts))
    if img is not None:
        logger.rec.log(DEMO_ENTITY["img"], rr.Image(np.asarray(img)))
    if depth is not None:
        d = np.asarray(depth, dtype=np.float64)
        logger.rec.log(DEMO_ENTITY["depth"],
                       rr.DepthImage(np.clip(np.round(d * 1000), 0, 65535).astype(np.uint16), meter=1000.0))


def record_demos(zarr_path: str | os.PathLike, out: str | os.PathLike, episodes=None, robot_model: bool = True,
                 max_points: int | None = None, optimize: bool = True, policy=None, seed: int = 0) -> DemoRecording:
    """Write episodes ``episodes`` (default: the first ten) of the replay store ``zarr_path`` to ``out``
    (an ``.rrd``; written whole, then compacted). ``max_points``: log only that many points per cloud.
    ``policy``: an ``AffordancePolicy`` whose chunks are drawn against the recorded actions (module doc);
    ``seed`` its sampling noise (the guided and unguided chunk of one start share it).

    A store without our widths gets no robot, TCP or action path (nothing says what its numbers are),
    but its clouds, state and action plots. Bad stores and episodes raise ``DatasetError`` before anything
    is written."""
    from afford_studio.data.layout import choose_episodes, inspect_store

    src = Path(zarr_path)
    layout = inspect_store(src)
    chosen = choose_episodes(layout, episodes, default=DEFAULT_EPISODES)
    out = Path(out)
    if out.suffix != ".rrd":
        raise ValueError(f"{out}: the recording must be an .rrd file")
    if out.exists() and not out.is_file():
        raise ValueError(f"{out} exists and is not a file")
    ours = layout.ours
    infos = _store_infos(src, layout)
    rr = quiet_rerun()
    panda = None
    if ours:
        from afford_studio.robot.panda import Panda

        panda = Panda()
    root = layout.root
    has = {k: k in layout.shapes for k in ("point_cloud", "contact", "trajectory", "img", "depth")}
    if policy is not None:
        from afford_studio.pipelines import EpisodePredictor, predict_episode

        EpisodePredictor(policy, layout, seed)  # a policy that does not fit the store: refused before writing
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp.rrd")
    frames = 0
    logger = RolloutLogger(tmp, application_id="afford_studio_demos", robot_model=robot_model and ours,
                           optimize=False)
    try:
        logger.rec.send_blueprint(demos_blueprint())
        for e in chosen:
            s, t = infos[e]["start"], infos[e]["end"]
            state = layout.read("state", s, t).astype(np.float64)  # (L, S)
            action = layout.read("action", s, t).astype(np.float64)  # (L, A)
            pc = layout.read("point_cloud", s, t) if has["point_cloud"] else None  # (L, N, 3+)
            img = layout.read("img", s, t) if has["img"] else None
            depth = layout.read("depth", s, t) if has["depth"] else None
            act_tcp = np.stack([panda.fk_pos(a) for a in action]) if ours else None  # (L, 3)
            # the predictions view: the same call as the studio's Demos tab (pipelines.predict_episode)
            preds = predict_episode(policy, layout, e, seed) if policy is not None else None
            logger._tcp_path = []  # the TCP path restarts with each episode
            for i in range(t - s):
                logger.set_step(s + i, sim_time=None)
                logger.rec.set_time("episode_step", sequence=i)
                if i == 0:
                    _log_episode_start(logger, rr, src, root, e, infos[e], s, has, act_tcp)
                _log_demo_frame(logger, rr, state[i], action[i], None if pc is None else pc[i],
                                None if img is None else img[i], None if depth is None else depth[i],
                                None if act_tcp is None else act_tcp[i], max_points)
                if preds is not None and i % preds.n_action == 0:
                    _log_prediction(logger, rr, s, preds.chunks[i // preds.n_action], panda)
                frames += 1
    except BaseException:
        logger.close()
        tmp.unlink(missing_ok=True)
        raise
    logger.close()
    optimized = None
    if optimize:
        from afford_studio.eval.rerun_log_view import optimize_rrd

        optimized = optimize_rrd(tmp)
    os.replace(tmp, out)
    return DemoRecording(out, chosen, frames, optimized)


def _log_prediction(logger, rr, s: int, pred, panda) -> None:
    """One ``ChunkPrediction`` (``afford_studio.pipelines``) at its chunk start (module doc)."""
    i = pred.start
    if panda is not None:
        logger.rec.log(PRED_ENTITY["recorded"], rr.LineStrips3D([pred.recorded_tcp], colors=[PRED_COLOR["recorded"]],
                                                                radii=0.004))
    for kind, chunk in pred.predicted.items():
        logger.rec.log(f"{PRED_ENTITY['error']}/{kind}", rr.Scalars([pred.error[kind]]))
        if panda is not None:
            logger.rec.log(PRED_ENTITY[kind], rr.LineStrips3D([pred.tcp[kind]], colors=[PRED_COLOR[kind]], radii=0.004))
        if kind == "guided":
            logger.rec.log(PRED_ENTITY["guidance_active"], rr.Scalars([1.0 if pred.guidance_active else 0.0]))
            if panda is not None:  # empty where guidance did not act: the last chunk's markers never linger
                rows = pred.active_rows if pred.active_rows is not None else np.zeros(len(pred.steps), bool)
                logger.rec.log(PRED_ENTITY["guided_rows"], rr.Points3D(pred.tcp[kind][rows], colors=[PRED_COLOR["guided_rows"]],
                                                                       radii=0.007))
        for k, t in enumerate(pred.steps):  # each value at the step it targets (then back to the chunk start)
            logger.set_step(s + int(t), sim_time=None)
            logger.rec.set_time("episode_step", sequence=int(t))
            for j, v in enumerate(chunk[k]):
                logger.rec.log(f"{PRED_ENTITY['values']}/{kind}/{j}", rr.Scalars([float(v)]))
        logger.set_step(s + i, sim_time=None)
        logger.rec.set_time("episode_step", sequence=i)


def is_rrd(path: Path) -> bool:
    """Whether ``path`` starts like a rerun recording (the ``RRF`` magic of every .rrd version)."""
    try:
        with open(path, "rb") as f:
            return f.read(3) == b"RRF"
    except OSError:
        return False


def view(
    store: Annotated[str, tyro.conf.Positional, tyro.conf.arg(metavar="STORE.zarr")],
    out: str | None = None,
    episodes: list[int] | None = None,
    max_points: int | None = None,
    robot_model: bool = True,
    serve: bool = False,
    port: int = 9090,
    bind: str = "127.0.0.1",
    seconds: float = 0.0,
    policy: str | None = None,
    seed: int = 0,
) -> None:
    """Write a rerun recording of a demonstration dataset (cloud, robot, TCP and action paths, contact and
    trajectory, gripper over time) and optionally serve it in rerun's web viewer.

    Args:
        store: the zarr replay store (ours, or a Diffusion Policy / DP3 store of any state / action width).
        out: the .rrd to write (default: next to the store, <store name>.rrd).
        episodes: which episodes (default: the first ten).
        max_points: log at most this many points of each cloud.
        robot_model: load the Panda's meshes (rerun's URDF importer).
        serve: serve the recording in rerun's web viewer on --bind (prints the URL).
        port: HTTP port of the web viewer (0 = any free port).
        bind: address the viewer listens on; keep 127.0.0.1 unless you mean to expose it.
        seconds: with --serve, stop after this many seconds (0 = until Ctrl-C).
        policy: a policy checkpoint (policy.safetensors): draw its predicted chunks (guided and unguided)
            against the recorded actions at every chunk start, with the per-chunk error.
        seed: the policy's sampling seed.
    """
    from afford_studio.cli import run_command

    run_command("dataset view", lambda: _view(store, out, episodes, max_points, robot_model, serve, port, bind,
                                              seconds, policy, seed))


def _view(store, out, episodes, max_points, robot_model, serve, port, bind, seconds, policy=None, seed=0) -> None:
    from afford_studio.data.layout import check_output, choose_episodes, inspect_store
    from afford_studio.errors import UsageError

    src = Path(store)
    layout = inspect_store(src)  # every store problem before anything else
    chosen = choose_episodes(layout, episodes, default=DEFAULT_EPISODES)
    if max_points is not None and max_points <= 0:
        raise UsageError("--max-points", f"must be a positive count, got {max_points}")
    dst = Path(out) if out else src.with_name(src.name.removesuffix(".zarr") + ".rrd")
    check_output(dst, src, suffix=".rrd", replaceable=is_rrd, parent_must_exist=False)
    pol = None
    if policy is not None:
        from afford_studio.eval.controllers import load_checkpoint

        pol = load_checkpoint(str(policy), "cpu")  # as the rollouts run it (a routed checkpoint's members too)
        from afford_studio.pipelines import EpisodePredictor

        EpisodePredictor(pol, layout, seed)  # refuse a policy that does not fit the store before writing anything
    rec = record_demos(src, dst, episodes=chosen, robot_model=robot_model, max_points=max_points, policy=pol,
                       seed=seed)
    print(f"{rec.rrd}: episodes {rec.episodes}, {rec.frames} frames"
          f"{' (compacted)' if rec.optimized else ''}", flush=True)
    if not serve:
        return
    viewer = RerunWebViewer(rec.rrd, bind=bind, web_port=port)
    viewer.serve(seconds)
