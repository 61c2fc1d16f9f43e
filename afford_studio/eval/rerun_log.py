"""rerun recordings of rollouts: the writer (``RolloutLogger``) and the entity layout.

Reading back lives in :mod:`afford_studio.eval.rerun_log_read` (``read_rrd``, ``read_scalars``,
``summarize_rrd``), the viewer process and chunk compaction in :mod:`afford_studio.eval.rerun_log_view`
(``RerunWebViewer``, ``optimize_rrd``), recordings of demonstration datasets in
:mod:`afford_studio.eval.rerun_log_demos`; the names are re-exported here.

Every logger owns its own ``rr.RecordingStream`` (never the global one), so rollouts that run at the same
time in threads of one process (the studio) write separate files. ``close()`` compacts the finished file
with rerun's own ``rerun rrd optimize`` (a rollout logs thousands of small chunks; compacted it loads
faster and is ~40 % smaller), unless the logger was made with ``optimize=False``.

Entity layout of one rollout (timeline ``step`` = control step, plus ``sim_time`` in seconds):

``world/robot/...``                    the Panda, loaded by rerun's own URDF importer (static); its joints are
                                       animated by ``world/robot/joints/<joint name>`` (Transform3D with
                                       parent/child frames, one entity per moving joint)
``world/object/...``                   the articulated object (URDF importer, static, placed by a static
                                       transform), its joints animated by ``world/object/joints/<joint>``;
                                       ``world/object_stand`` the box some objects stand on
``world/camera``                       Pinhole + camera pose; ``world/camera/rgb`` (JPEG EncodedImage),
                                       ``world/camera/depth`` (DepthImage, uint16 millimetres)
``world/observation/point_cloud``      the policy's observed (FPS-sampled) point cloud, Points3D (for
                                       controllers that observe none: the camera frame's cloud, subsampled)
``world/policy/chunk``                 each predicted action chunk as the TCP path it commands (LineStrips3D),
                                       coloured orange when guidance acted on it, blue otherwise;
                                       ``world/policy/chunk_full`` the whole predicted horizon
``world/tcp``                          the TCP position (Points3D) and ``world/tcp_path`` its path so far
``world/affordance/contact``           the contact point used by the policy; ``.../trajectory`` the trajectory
                                       (LineStrips3D); ``world/affordance/gt/...`` the ground truth (static)
``metrics/opening``                    part joint opening (rad or m), Scalars; ``metrics/success``,
                                       ``metrics/grasped``, ``metrics/guidance_active`` (0/1 Scalars),
                                       ``metrics/joints/<i>`` the 9 joint positions
``episode/info``                       TextDocument with the spec (static)
"""

from __future__ import annotations

import json
import os
import threading
import uuid
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from afford_studio.eval.rerun_log_read import EntityInfo, missing_entities, read_rrd, read_scalars, summarize_rrd
from afford_studio.eval.rerun_log_view import (
    RerunWebViewer,
    disable_rerun_analytics,
    free_port,
    optimize_rrd,
    quiet_rerun,
    rerun_binary,
)
from afford_studio.io import json_default

__all__ = ["ENTITY", "EntityInfo", "RerunWebViewer", "RolloutLogger", "disable_rerun_analytics", "free_port",
           "missing_entities", "optimize_rrd", "read_rrd", "read_scalars", "rerun_binary", "rollout_blueprint",
           "summarize_rrd"]

GUIDED_COLOR = (255, 140, 0)
PLAIN_COLOR = (40, 120, 255)
CONTACT_COLOR = (230, 30, 30)
TRAJ_COLOR = (240, 200, 0)
GT_COLOR = (30, 200, 60)

ENTITY = {
    "robot": "world/robot",
    "joints": "world/robot/joints",
    "object": "world/object",
    "object_joints": "world/object/joints",
    "stand": "world/object_stand",
    "camera": "world/camera",
    "rgb": "world/camera/rgb",
    "depth": "world/camera/depth",
    "point_cloud": "world/observation/point_cloud",
    "chunk": "world/policy/chunk",
    "chunk_full": "world/policy/chunk_full",
    "tcp": "world/tcp",
    "tcp_path": "world/tcp_path",
    "contact": "world/affordance/contact",
    "trajectory": "world/affordance/trajectory",
    "gt_contact": "world/affordance/gt/contact",
    "gt_trajectory": "world/affordance/gt/trajectory",
    "opening": "metrics/opening",
    "success": "metrics/success",
    "grasped": "metrics/grasped",
    "guidance": "metrics/guidance_active",
    "joint_scalars": "metrics/joints",
    "info": "episode/info",
}

_URDF_LOCK = threading.Lock()
rr: Any = None  # the rerun module, imported by the first logger (quiet_rerun), not at import time


def rollout_blueprint():
    """Viewer layout: the 3D scene (robot visuals, clouds, chunks, affordance) beside the camera image,
    opening / success / grasped / guidance over time, and the joints."""
    quiet_rerun()
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="scene",
                              contents=["+ /world/**", "- /world/robot/panda/collision_geometries/**",
                                        "- /world/object/*/collision_geometries/**", "- /world/camera/**"],
                              eye_controls=rrb.archetypes.EyeControls3D(position=(1.35, -1.25, 1.05),
                                                                        look_target=(0.5, 0.0, 0.35),
                                                                        eye_up=(0.0, 0.0, 1.0))),
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.Spatial2DView(origin="/world/camera", name="camera RGB", contents=["+ /world/camera/rgb"]),
                    rrb.Spatial2DView(origin="/world/camera", name="depth", contents=["+ /world/camera/depth"]),
                ),
                rrb.TimeSeriesView(origin="/metrics", name="opening, success, grasped, guidance",
                                   contents=["+ /metrics/opening", "+ /metrics/success", "+ /metrics/grasped",
                                             "+ /metrics/guidance_active"]),
                rrb.TimeSeriesView(origin="/metrics/joints", name="joint positions"),
                rrb.TextDocumentView(origin="/episode/info", name="episode"),
                row_shares=[3, 2, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )  # ROS_PACKAGE_PATH is process-global while rerun's importer reads it


class RolloutLogger:
    """Writes one rollout to an ``.rrd`` file through a private ``rr.RecordingStream``.

    ``image_every``: log camera images every n-th call of ``log_camera`` (the first is always logged).
    Call ``close()`` (or use it as a context manager) to flush and finish the file.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        application_id: str = "afford_studio_rollout",
        recording_id: str | None = None,
        robot_model: bool = True,
        image_every: int = 1,
        jpeg_quality: int | None = 90,
        optimize: bool = True,
    ):
        global rr
        rr = quiet_rerun()
        self.path = str(path)
        self.optimize = optimize
        self.optimized: bool | None = None  # set by close(): whether the compaction ran
        Path(self.path).parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id or uuid.uuid4().hex)
        self.rec.save(self.path, default_blueprint=rollout_blueprint())
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.image_every = max(1, int(image_every))
        self.jpeg_quality = jpeg_quality  # camera RGB as JPEG (None: raw pixels)
        self._camera_calls = 0
        self._camera_static_done = False
        self._tcp_path: list[np.ndarray] = []
        self._joints = None
        self.counts: dict[str, int] = defaultdict(int)  # what was logged, by ENTITY key
        if robot_model:
            self._log_robot_model()

    # ------------------------------------------------------------------ plumbing
    def __enter__(self) -> "RolloutLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.rec is None:
            return
        self.rec.flush()
        self.rec.disconnect()
        self.rec = None
        if self.optimize:
            self.optimized = optimize_rrd(self.path)

    def _log(self, key: str, archetype, static: bool = False, path: str | None = None) -> None:
        self.rec.log(path or ENTITY[key], archetype, static=static)
        self.counts[key] += 1

    def set_step(self, step: int, sim_time: float | None = None) -> None:
        self.rec.set_time("step", sequence=int(step))
        if sim_time is not None:
            self.rec.set_time("sim_time", duration=float(sim_time))

    # ------------------------------------------------------------------ static content
    def _log_robot_model(self) -> None:
        import rerun.urdf as rru

        from afford_studio.robot.panda import panda_paths

        paths = panda_paths()
        with _URDF_LOCK:
            old = os.environ.get("ROS_PACKAGE_PATH")
            os.environ["ROS_PACKAGE_PATH"] = paths.package_dir  # resolves package://example-robot-data/...
            try:
                self.rec.log_file_from_path(paths.urdf, entity_path_prefix=ENTITY["robot"], static=True)
                self.rec.flush()
            finally:
                if old is None:
                    os.environ.pop("ROS_PACKAGE_PATH", None)
                else:
                    os.environ["ROS_PACKAGE_PATH"] = old
        # The importer puts the robot in its own frame tree rooted at "panda_link0"; the robot base sits at
        # the world origin, so tie that root to the implicit frame of the "world" entity (identity).
        self.rec.log(f"{ENTITY['robot']}/base_in_world",
                     rr.Transform3D(translation=[0.0, 0.0, 0.0], parent_frame="tf#/world", child_frame="panda_link0"),
                     static=True)
        tree = rru.UrdfTree.from_file_path(paths.urdf, ENTITY["robot"])
        self._joints = [j for j in tree.joints() if j.joint_type != "fixed"]  # 7 revolute + 2 prismatic
        self.counts["robot"] += 1

    def log_info(self, info: dict[str, Any], static: bool = True) -> None:
        text = "```json\n" + json.dumps(info, indent=2, default=_json_default) + "\n```"
        self._log("info", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=static)

    def log_object(self, urdf: str, pose: np.ndarray, stand: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """The articulated object (rerun's URDF importer, static) placed at ``pose`` (4x4 object -> world);
        its joints are animated by ``log_object_joints``. ``stand``: (centre, half size) of a support box."""
        import rerun.urdf as rru

        urdf = str(urdf)
        with _URDF_LOCK:
            self.rec.log_file_from_path(urdf, entity_path_prefix=ENTITY["object"], static=True)
            self.rec.flush()
        tree = rru.UrdfTree.from_file_path(urdf)
        T = np.asarray(pose, dtype=np.float64)
        self.rec.log(f"{ENTITY['object']}/pose_in_world",
                     rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3], parent_frame="tf#/world",
                                    child_frame=tree.root_link().name), static=True)
        self._object_joints = {j.name: j for j in tree.joints() if j.joint_type != "fixed"}
        if stand is not None:
            c, h = stand
            self._log("stand", rr.Boxes3D(centers=[np.asarray(c, float)], half_sizes=[np.asarray(h, float)],
                                          colors=[(140, 128, 115)], fill_mode="solid"), static=True)
        self.counts["object"] += 1

    def log_object_joints(self, values: dict[str, float]) -> None:
        """Object joint positions by URDF joint name (radians / metres)."""
        joints = getattr(self, "_object_joints", None)
        if not joints:
            return
        for name, v in values.items():
            j = joints.get(name)
            if j is not None:
                self.rec.log(f"{ENTITY['object_joints']}/{name}", j.compute_transform(float(v), clamp=False))
        self.counts["object_joints"] += 1

    def log_gt_affordance(self, contact: np.ndarray | None, trajectory: np.ndarray | None) -> None:
        if contact is not None:
            self._log("gt_contact", rr.Points3D([np.asarray(contact, float)], colors=[GT_COLOR], radii=0.012), static=True)
        if trajectory is not None:
            self._log("gt_trajectory", rr.LineStrips3D([np.asarray(trajectory, float)], colors=[GT_COLOR], radii=0.004), static=True)

    # ------------------------------------------------------------------ per step
    def log_robot(self, q: np.ndarray, tcp: np.ndarray | None = None) -> None:
        """Joint positions (9) -> animated URDF joints, joint scalars, TCP point and path."""
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        if self._joints is not None:
            for j, v in zip(self._joints, q):
                lo, hi = j.limit_lower, j.limit_upper
                self.rec.log(f"{ENTITY['joints']}/{j.name}", j.compute_transform(float(np.clip(v, lo, hi)), clamp=False))
            self.counts["joints"] += 1
        for i, v in enumerate(q):
            self.rec.log(f"{ENTITY['joint_scalars']}/{i}", rr.Scalars([float(v)]))
        self.counts["joint_scalars"] += 1
        if tcp is not None:
            tcp = np.asarray(tcp, dtype=np.float64).reshape(3)
            self._tcp_path.append(tcp)
            self._log("tcp", rr.Points3D([tcp], radii=0.01, colors=[(255, 255, 255)]))
            if len(self._tcp_path) > 1:
                self._log("tcp_path", rr.LineStrips3D([np.stack(self._tcp_path)], radii=0.003, colors=[(200, 200, 200)]))

    def log_camera(self, scene, force: bool = False) -> bool:
        """An ``RGBDScene`` (colour, metric depth, K, cam_to_world); returns whether images were logged."""
        self._camera_calls += 1
        if not force and (self._camera_calls - 1) % self.image_every:
            return False
        if not self._camera_static_done:
            T = np.asarray(scene.cam_to_world, dtype=np.float64)
            self._log("camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
            self.rec.log(
                ENTITY["camera"],
                rr.Pinhole(image_from_camera=np.asarray(scene.K), resolution=[scene.width, scene.height],
                           camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.3),
                static=True,
            )
            self._camera_static_done = True
        self._log("rgb", rr.Image(np.ascontiguousarray(scene.color)).compress(jpeg_quality=self.jpeg_quality)
                  if self.jpeg_quality else rr.Image(np.asarray(scene.color)))
        depth_mm = np.clip(np.round(np.asarray(scene.depth, dtype=np.float64) * 1000.0), 0, 65535).astype(np.uint16)
        self._log("depth", rr.DepthImage(depth_mm, meter=1000.0))  # millimetres, 0 = invalid
        return True

    def log_point_cloud(self, points: np.ndarray, colors: np.ndarray | None = None) -> None:
        pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        self._log("point_cloud", rr.Points3D(pts, colors=colors if colors is not None else (150, 150, 150), radii=0.004))

    def log_chunk(self, tcp_path: np.ndarray, guidance_active: bool, full_path: np.ndarray | None = None) -> None:
        """A predicted chunk as the TCP path its joint targets command (n_action, 3); full horizon optional."""
        color = GUIDED_COLOR if guidance_active else PLAIN_COLOR
        self._log("chunk", rr.LineStrips3D([np.asarray(tcp_path, float)], colors=[color], radii=0.005))
        if full_path is not None:
            self._log("chunk_full", rr.LineStrips3D([np.asarray(full_path, float)], colors=[(*color, 90)], radii=0.002))
        self._log("guidance", rr.Scalars([1.0 if guidance_active else 0.0]))

    def log_affordance(self, contact: np.ndarray | None, trajectory: np.ndarray | None) -> None:
        if contact is not None:
            self._log("contact", rr.Points3D([np.asarray(contact, float)], colors=[CONTACT_COLOR], radii=0.012))
        if trajectory is not None:
            tr = np.asarray(trajectory, float)
            self._log("trajectory", rr.LineStrips3D([tr], colors=[TRAJ_COLOR], radii=0.004))

    def log_status(self, opening: float, success: bool, grasped: bool | None = None) -> None:
        self._log("opening", rr.Scalars([float(opening)]))
        self._log("success", rr.Scalars([1.0 if success else 0.0]))
        if grasped is not None:
            self._log("grasped", rr.Scalars([1.0 if grasped else 0.0]))


def _json_default(o):
    """numpy via the project's JSON hook; anything else (enums, dataclasses) as its ``str``."""
    try:
        return json_default(o)
    except TypeError:
        return str(o)
