"""A rerun recording of a demonstration dataset (``afford-studio dataset view X.zarr``), in the spirit of
LeRobot's dataset visualizer: scrub through episodes and see what the policy is trained on.

One ``.rrd`` holds the chosen episodes one after another on the ``step`` timeline (the global frame index
of the store) and the ``episode_step`` timeline (the step within its episode). Entities, beside the
rollout layout of :mod:`afford_studio.eval.rerun_log` (robot animated from the stored joint positions,
``world/observation/point_cloud`` the stored cloud of each frame, ``world/tcp`` / ``world/tcp_path`` the
TCP and its path in the current episode, ``world/affordance/contact`` / ``trajectory`` the episode's
demonstrated affordance, ``world/camera/...`` its first-frame RGB-D image)::

    world/demo/action_path     the TCP path the episode's actions command (forward kinematics of the
                               9 joint targets), LineStrips3D, logged at the episode's first frame
    world/demo/action_tcp      the TCP position the current action commands, Points3D
    demo/img, demo/depth       the per-step small frames, in stores collected with --store-images
    metrics/gripper            finger opening (sum of the two finger joints, metres), Scalars
    metrics/episode            the episode index, Scalars
    episode/info               the episode's info dict (object, split, level, seed, ...), TextDocument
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
}
ACTION_COLOR = (180, 80, 255)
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
                rrb.TimeSeriesView(origin="/metrics", name="gripper, episode",
                                   contents=["+ /metrics/gripper", "+ /metrics/episode"]),
                rrb.TimeSeriesView(origin="/metrics/joints", name="joint positions"),
                rrb.TextDocumentView(origin="/episode/info", name="episode"),
                row_shares=[3, 2, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="expanded"),
    )


def _choose(n_committed: int, episodes) -> list[int]:
    if episodes is None or len(episodes) == 0:
        return list(range(min(DEFAULT_EPISODES, n_committed)))
    eps = [int(e) for e in episodes]
    bad = [e for e in eps if not 0 <= e < n_committed]
    if bad:
        raise IndexError(f"episodes {bad} not among the store's {n_committed} committed episodes")
    return eps


def record_demos(zarr_path: str | os.PathLike, out: str | os.PathLike, episodes=None, robot_model: bool = True,
                 max_points: int | None = None, optimize: bool = True) -> DemoRecording:
    """Write episodes ``episodes`` (default: the first ten) of the replay store ``zarr_path`` to ``out``
    (an ``.rrd``; written whole, then compacted). ``max_points``: log only that many points per cloud."""
    from afford_studio.data.replay import committed_count, episode_infos, load_episode_scene, open_replay
    from afford_studio.robot.panda import Panda

    src = Path(zarr_path)
    root = open_replay(src)
    chosen = _choose(committed_count(root), episodes)
    out = Path(out)
    if out.suffix != ".rrd":
        raise ValueError(f"{out}: the recording must be an .rrd file")
    if out.exists() and not out.is_file():
        raise ValueError(f"{out} exists and is not a file")
    infos = episode_infos(src)
    rr = quiet_rerun()
    panda = Panda()
    has = {k: f"data/{k}" in root for k in ("point_cloud", "contact", "trajectory", "img", "depth")}
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp.rrd")
    frames = 0
    logger = RolloutLogger(tmp, application_id="afford_studio_demos", robot_model=robot_model, optimize=False)
    try:
        logger.rec.send_blueprint(demos_blueprint())
        for e in chosen:
            s, t = infos[e]["start"], infos[e]["end"]
            state = np.asarray(root["data/state"][s:t], dtype=np.float64)  # (L, 16)
            action = np.asarray(root["data/action"][s:t], dtype=np.float64)  # (L, 9)
            pc = np.asarray(root["data/point_cloud"][s:t]) if has["point_cloud"] else None  # (L, N, 3+)
            act_tcp = np.stack([panda.fk_pos(a) for a in action])  # (L, 3)
            logger._tcp_path = []  # the TCP path restarts with each episode
            for i in range(t - s):
                logger.set_step(s + i, sim_time=None)
                logger.rec.set_time("episode_step", sequence=i)
                if i == 0:
                    logger.log_info(infos[e], static=False)  # changes with the episode
                    logger.rec.log(DEMO_ENTITY["episode"], rr.Scalars([float(e)]))
                    logger.rec.log(DEMO_ENTITY["action_path"],
                                   rr.LineStrips3D([act_tcp], colors=[ACTION_COLOR], radii=0.003))
                    c = np.asarray(root["data/contact"][s]) if has["contact"] else None
                    tr = np.asarray(root["data/trajectory"][s]) if has["trajectory"] else None
                    logger.log_affordance(c, tr)
                    try:
                        logger.log_camera(load_episode_scene(src, e), force=True)
                    except Exception as exc:  # a store from another tool has no first-frame scenes
                        log.debug("episode %d: no scene (%s)", e, exc)
                logger.log_robot(state[i, :9], tcp=state[i, 9:12])
                logger.rec.log(DEMO_ENTITY["gripper"], rr.Scalars([float(state[i, 7] + state[i, 8])]))
                logger.rec.log(DEMO_ENTITY["action_tcp"], rr.Points3D([act_tcp[i]], colors=[ACTION_COLOR], radii=0.008))
                if pc is not None:
                    pts = pc[i, :, :3]
                    logger.log_point_cloud(pts[:max_points] if max_points else pts)
                if has["img"]:
                    logger.rec.log(DEMO_ENTITY["img"], rr.Image(np.asarray(root["data/img"][s + i])))
                if has["depth"]:
                    d = np.asarray(root["data/depth"][s + i], dtype=np.float64)
                    logger.rec.log(DEMO_ENTITY["depth"],
                                   rr.DepthImage(np.clip(np.round(d * 1000), 0, 65535).astype(np.uint16), meter=1000.0))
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
) -> None:
    """Write a rerun recording of a demonstration dataset (cloud, robot, TCP and action paths, contact and
    trajectory, gripper over time) and optionally serve it in rerun's web viewer.

    Args:
        store: the zarr replay store (ours, or a Diffusion Policy / DP3 store).
        out: the .rrd to write (default: next to the store, <store name>.rrd).
        episodes: which episodes (default: the first ten).
        max_points: log at most this many points of each cloud.
        robot_model: load the Panda's meshes (rerun's URDF importer).
        serve: serve the recording in rerun's web viewer on --bind (prints the URL).
        port: HTTP port of the web viewer (0 = any free port).
        bind: address the viewer listens on; keep 127.0.0.1 unless you mean to expose it.
        seconds: with --serve, stop after this many seconds (0 = until Ctrl-C).
    """
    src = Path(store)
    dst = Path(out) if out else src.with_name(src.name.removesuffix(".zarr") + ".rrd")
    from afford_studio.errors import DatasetError

    try:
        rec = record_demos(src, dst, episodes=episodes, robot_model=robot_model, max_points=max_points)
    except DatasetError:  # already names the store
        raise
    except (FileNotFoundError, IndexError) as e:  # a missing store / an episode it does not hold
        raise DatasetError(src, str(e)) from None
    print(f"{rec.rrd}: episodes {rec.episodes}, {rec.frames} frames"
          f"{' (compacted)' if rec.optimized else ''}", flush=True)
    if not serve:
        return
    viewer = RerunWebViewer(rec.rrd, bind=bind, web_port=port)
    viewer.serve(seconds)
