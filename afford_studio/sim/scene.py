"""A SAPIEN 3 scene with a fixed-base Panda (PD joint drives + gravity compensation), ground, lights and
a side-mounted RGB-D camera.

Two cameras share one pose: the *capture* camera (``SimConfig.camera``, 640x480, SAPIEN's default deferred
shader: colour, depth, segmentation) makes the frames the affordance transfer and the studio see; the
*observation* camera (``SimConfig.obs_resolution``) makes the policy's point clouds with the project's
depth-only shader (``shaders/depth``: one geometry pass that stores nothing but its depth buffer; the
points unprojected from that depth equal the default shader's Position buffer to ~1e-5 m at the same
resolution, at about a quarter of the default shader's render cost on lavapipe). The workspace crop is
done on the depth image itself (``observation_points``: each pixel's ray enters and leaves the crop box
at two depths, computed once per camera pose), so only the kept pixels are unprojected.
``obs_resolution=None`` observes through the capture camera itself (the reference path).

A ``SimScene`` can be built on the render system of an earlier one (``render_system=``): the renderer and
its compiled pipelines are made once per worker (``sim.pool.ScenePool``), while every episode still gets a
new PhysX world, so its physics is bit for bit that of a scene built from nothing.

Rendering needs a Vulkan device; lavapipe (software Vulkan, set up by ``afford_studio._vulkan``) counts.
When none exists the scene runs physics only and ``capture()`` raises ``CameraUnavailable`` with the
reason, printed once.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from afford_studio._vulkan import configure_vulkan

_VULKAN_CHOICE = configure_vulkan()

import sapien  # noqa: E402  (after VK_ICD_FILENAMES is chosen)

from afford_studio.perception.rgbd import RGBDScene  # noqa: E402
from afford_studio.robot.panda import NQ, READY_Q, panda_paths  # noqa: E402

log = logging.getLogger(__name__)

# OpenGL camera axes (x right, y up, z back) -> OpenCV (x right, y down, z forward)
_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


class CameraUnavailable(RuntimeError):
    """Raised by ``capture()`` when the scene was built without a renderer."""


@dataclass
class CameraConfig:
    """Side-mounted RGB-D camera; ``position`` looks at ``look_at`` with world z up."""

    width: int = 640
    height: int = 480
    fovy_deg: float = 55.0
    position: tuple[float, float, float] = (0.05, -0.85, 1.0)
    look_at: tuple[float, float, float] = (0.7, 0.0, 0.4)
    near: float = 0.05
    far: float = 6.0
    shader: Literal["default", "minimal"] = "default"

    def intrinsics(self, width: int | None = None, height: int | None = None) -> tuple[float, float, float, float]:
        """``(fx, fy, cx, cy)`` of this camera, or of the same field of view at ``width`` x ``height``."""
        w, h = width or self.width, height or self.height
        fy = (h / 2.0) / np.tan(np.deg2rad(self.fovy_deg) / 2.0)
        return fy, fy, w / 2.0, h / 2.0


OBS_SHADER_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "shaders", "depth")  # depth only
DEPTH_PICTURE = "GbufferDepth"  # SAPIEN's name of a camera pass's depth attachment ([0, 1], 1 = nothing)
LEGACY_OBS_RESOLUTION = (640, 480)  # clouds of collections and checkpoints made before the obs camera


@dataclass
class SimConfig:
    """Physics and rendering settings of one simulated scene."""

    timestep: float = 1.0 / 250.0
    control_substeps: int = 10  # physics steps per control step (25 Hz control)
    render: Literal["auto", "on", "off"] = "auto"
    camera: CameraConfig = field(default_factory=CameraConfig)
    arm_stiffness: float = 1000.0
    arm_damping: float = 100.0
    arm_force_limit: float = 200.0
    gripper_stiffness: float = 1000.0
    gripper_damping: float = 100.0
    gripper_force_limit: float = 100.0
    robot_qpos: tuple[float, ...] = tuple(READY_Q.tolist())
    # (width, height) of the observation camera (same pose and vertical field of view as ``camera``);
    # None = observe through the capture camera (the reference path, 640x480 default shader)
    obs_resolution: tuple[int, int] | None = None

    @property
    def control_hz(self) -> float:
        return 1.0 / (self.timestep * self.control_substeps)

    def scene_key(self) -> str:
        """What a reusable scene must match (the observation camera is switched per episode)."""
        return repr(dataclasses.replace(self, obs_resolution=None))


_RENDER_OK: bool | None = None
_RENDER_REASON = ""


def render_available() -> tuple[bool, str]:
    """Whether SAPIEN can create a renderer here (probed once per process) and why not."""
    global _RENDER_OK, _RENDER_REASON
    if _RENDER_OK is None:
        try:
            probe = sapien.Scene()
            del probe
            _RENDER_OK, _RENDER_REASON = True, _VULKAN_CHOICE
        except Exception as exc:  # SAPIEN raises RuntimeError("failed to find a rendering device")
            _RENDER_OK = False
            _RENDER_REASON = (
                f"cameras are off: SAPIEN found no usable Vulkan device ({exc}); {_VULKAN_CHOICE}. "
                "Physics still runs. Run `make setup` to fetch Mesa lavapipe, or install a GPU driver."
            )
            log.warning(_RENDER_REASON)
    return _RENDER_OK, _RENDER_REASON


def look_at_pose(position, target, up=(0.0, 0.0, 1.0)) -> sapien.Pose:
    """SAPIEN camera pose (x forward, y left, z up) at ``position`` looking at ``target``."""
    p, t, up = (np.asarray(v, dtype=np.float64) for v in (position, target, up))
    fwd = t - p
    fwd /= np.linalg.norm(fwd)
    left = np.cross(up, fwd)
    if np.linalg.norm(left) < 1e-6:
        left = np.cross([0.0, 1.0, 0.0], fwd)
    left /= np.linalg.norm(left)
    upv = np.cross(fwd, left)
    T = np.eye(4)
    T[:3, :3] = np.stack([fwd, left, upv], axis=1)
    T[:3, 3] = p
    return sapien.Pose(T)


class SimScene:
    """The Panda at the world origin, ground, lights and one RGB-D camera; objects are added by callers."""

    def __init__(self, config: SimConfig | None = None, render_system=None):
        """``render_system``: a ``sapien.render.RenderSystem`` emptied by ``release_render_system()`` of an
        earlier scene, reused instead of creating one (saves its 5-14 s first frame on lavapipe)."""
        self.config = config or SimConfig()
        want = self.config.render
        ok, reason = render_available() if want != "off" else (False, "rendering disabled by config")
        if want == "on" and not ok:
            raise CameraUnavailable(reason)
        self.render_enabled = ok
        self.render_reason = reason
        if self.render_enabled:
            if self.config.camera.shader == "minimal":
                sapien.render.set_camera_shader_dir("minimal")
            if render_system is None:
                self.scene = sapien.Scene()
            else:
                self.scene = sapien.Scene([sapien.physx.PhysxCpuSystem(), render_system])
        else:
            self.scene = sapien.Scene([sapien.physx.PhysxCpuSystem()])
        self.scene.set_timestep(self.config.timestep)
        self.scene.add_ground(0.0, render=self.render_enabled)
        if self.render_enabled:
            self.scene.set_ambient_light([0.45, 0.45, 0.45])
            self.scene.add_directional_light([0.3, 0.6, -1.0], [0.9, 0.9, 0.9], shadow=False)
            self.scene.add_point_light([0.5, -0.8, 1.8], [0.8, 0.8, 0.8])
        self.robot = self._load_panda()
        self.camera = self._add_camera() if self.render_enabled else None
        self._obs_cameras: dict[tuple[int, int], Any] = {}
        self._rays: dict[tuple, "_DepthRays"] = {}  # per (resolution, pose, crop box): unprojection tables
        self.obs_camera = None  # None: observations come from ``camera``
        self.use_obs_resolution(self.config.obs_resolution)
        self.objects: dict[str, sapien.physx.PhysxArticulation] = {}

    # ------------------------------------------------------------------ building
    def load_urdf(self, urdf: str, name: str, fix_root: bool = True, package_dir: str | None = None):
        """Load an articulation from URDF (visuals dropped in physics-only mode)."""
        loader = self.scene.create_urdf_loader()
        loader.fix_root_link = fix_root
        builder = loader.load_file_as_articulation_builder(urdf, package_dir=package_dir)
        if not self.render_enabled:
            for lb in builder.link_builders:
                lb.visual_records = []
        art = builder.build()
        art.set_name(name)
        return art

    def _load_panda(self):
        paths = panda_paths()
        robot = self.load_urdf(paths.urdf, "panda", fix_root=True, package_dir=paths.package_dir)
        robot.set_root_pose(sapien.Pose())
        c = self.config
        joints = robot.get_active_joints()
        if len(joints) != NQ:
            raise RuntimeError(f"Panda has {len(joints)} active joints in SAPIEN, expected {NQ}")
        for i, j in enumerate(joints):
            if i < 7:
                j.set_drive_properties(c.arm_stiffness, c.arm_damping, c.arm_force_limit)
            else:
                j.set_drive_properties(c.gripper_stiffness, c.gripper_damping, c.gripper_force_limit)
        # No self-collisions inside the Panda: without its SRDF, PhysX pushes the hand against link7
        # (2 cm overlap at every pose) and the wrist against link5. Bit 31 of group 2 = same-robot filter.
        for link in robot.get_links():
            for shape in link.get_collision_shapes():
                g = shape.get_collision_groups()
                shape.set_collision_groups([g[0], g[1], g[2] | (1 << 31), g[3]])
        q = np.asarray(c.robot_qpos, dtype=np.float32)
        robot.set_qpos(q)
        self._targets = q.copy()
        for j, t in zip(joints, q):
            j.set_drive_target(float(t))
        return robot

    def _add_camera(self):
        c = self.config.camera
        cam = self.scene.add_camera("rgbd", c.width, c.height, np.deg2rad(c.fovy_deg), c.near, c.far)
        cam.set_entity_pose(look_at_pose(c.position, c.look_at))
        return cam

    def use_obs_resolution(self, resolution: tuple[int, int] | None) -> None:
        """Observe through a depth-only camera of ``resolution`` (w, h) at the capture camera's pose
        and field of view (built once per resolution), or through the capture camera (None)."""
        self.config = dataclasses.replace(self.config, obs_resolution=None if resolution is None else
                                          (int(resolution[0]), int(resolution[1])))
        if not self.render_enabled or resolution is None:
            self.obs_camera = None
            return
        key = self.config.obs_resolution
        cam = self._obs_cameras.get(key)
        if cam is None:
            import sapien.render as sr

            c = self.config.camera
            cam = sr.RenderCameraComponent(key[0], key[1], OBS_SHADER_DIR)
            fx, fy, cx, cy = c.intrinsics(*key)
            cam.set_perspective_parameters(c.near, c.far, fx, fy, cx, cy, 0.0)
            ent = sapien.Entity()
            ent.set_name(f"obs_camera_{key[0]}x{key[1]}")
            ent.add_component(cam)
            ent.set_pose(self.camera.get_entity_pose())
            self.scene.add_entity(ent)
            self._obs_cameras[key] = cam
        self.obs_camera = cam

    def set_camera_pose(self, position, look_at) -> None:
        if self.camera is not None:
            pose = look_at_pose(position, look_at)
            self.camera.set_entity_pose(pose)
            for cam in self._obs_cameras.values():
                cam.entity.set_pose(pose)
            self._rays.clear()

    def world_points(self) -> np.ndarray:
        """All valid observation-camera points (M, 3) in the world frame, row-major pixel order: one render
        (float32 unprojected from the observation camera's depth, float64 from the capture camera's
        Position buffer, as the reference path always did)."""
        cam = self.obs_camera if self.obs_camera is not None else self.camera
        if cam is None:
            raise CameraUnavailable(self.render_reason)
        if cam is self.camera:
            return self._capture_world_points()
        depth = self._obs_depth()
        rays = self._depth_rays(None, None)
        return rays.unproject(depth, depth < 1.0)

    def observation_points(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """The observation's world points inside the box ``lo <= p <= hi`` (M, 3), row-major pixel order:
        exactly ``world_points()`` cropped to the box (float32 on the observation camera), but the crop is
        two comparisons per pixel on the depth image (``_DepthRays``), and only the pixels whose depth may
        lie in the box are unprojected and tested exactly."""
        lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        if self.obs_camera is None:
            p = self.world_points()
            return p[np.all((p >= lo) & (p <= hi), axis=1)]
        depth = self._obs_depth()
        rays = self._depth_rays(lo, hi)
        near_box = (depth >= rays.d_in) & (depth <= rays.d_out)  # a superset; background (1.0) is never in it
        p = rays.unproject(depth, near_box)
        return p[np.all((p >= lo) & (p <= hi), axis=1)]  # the exact test, on the few candidates

    def _capture_world_points(self) -> np.ndarray:
        cam = self.camera
        self.scene.update_render()
        cam.take_picture()
        pos = cam.get_picture("Position")  # (H, W, 4), OpenGL camera frame; w < 1 where geometry
        M = np.asarray(cam.get_model_matrix(), dtype=np.float64)
        p = pos[pos[..., 3] < 1.0][:, :3].astype(np.float64)
        return p @ M[:3, :3].T + M[:3, 3]

    def _obs_depth(self) -> np.ndarray:
        """One observation render: the depth buffer (H, W) float32 in [0, 1] (1 where nothing was drawn)."""
        cam = self.obs_camera
        self.scene.update_render()
        cam.take_picture()
        return cam.get_picture(DEPTH_PICTURE)

    def _depth_rays(self, lo, hi) -> "_DepthRays":
        cam = self.obs_camera
        M = np.asarray(cam.get_model_matrix(), dtype=np.float64)
        key = (cam.get_width(), cam.get_height(), M.tobytes(), None if lo is None else (lo.tobytes(), hi.tobytes()))
        rays = self._rays.get(key)
        if rays is None:
            c = self.config.camera
            rays = _DepthRays(cam.get_width(), cam.get_height(), c.intrinsics(cam.get_width(), cam.get_height()),
                              M @ _GL_TO_CV, c.near, c.far, lo, hi)
            self._rays[key] = rays
        return rays

    # ------------------------------------------------------------------ robot control
    @property
    def qpos(self) -> np.ndarray:
        return np.asarray(self.robot.get_qpos(), dtype=np.float64)

    def set_qpos(self, q: np.ndarray) -> None:
        q = np.asarray(q, dtype=np.float32)
        self.robot.set_qpos(q)
        self.robot.set_qvel(np.zeros(NQ, dtype=np.float32))
        self.set_joint_targets(q)

    def set_joint_targets(self, q: np.ndarray) -> None:
        """PD targets for the 9 joints (7 arm + 2 fingers), clamped to the joint limits."""
        lim = self.robot.get_qlimit()
        q = np.clip(np.asarray(q, dtype=np.float32), lim[:, 0], lim[:, 1])
        self._targets = q
        for j, t in zip(self.robot.get_active_joints(), q):
            j.set_drive_target(float(t))

    def step(self, n: int = 1) -> None:
        """Advance physics n steps, compensating gravity and Coriolis terms of the Panda every step."""
        for _ in range(n):
            self.robot.set_qf(self.robot.compute_passive_force(gravity=True, coriolis_and_centrifugal=True))
            self.scene.step()

    def control_step(self, q_target: np.ndarray) -> None:
        """One control step: set joint targets, run ``control_substeps`` physics steps."""
        self.set_joint_targets(q_target)
        self.step(self.config.control_substeps)

    # ------------------------------------------------------------------ ids and camera
    def entity_ids(self, articulation) -> list[int]:
        return [int(link.entity.per_scene_id) for link in articulation.get_links()]

    def label_map(self) -> dict[str, list[int]]:
        """Per-pixel segmentation ids grouped by name: 'robot', 'ground', and each added object."""
        labels = {"robot": self.entity_ids(self.robot)}
        for name, art in self.objects.items():
            labels[name] = self.entity_ids(art)
        ground = [int(e.per_scene_id) for e in self.scene.entities if e.name == "ground"]
        labels["ground"] = ground
        return labels

    def capture(self, object_name: str | None = None) -> RGBDScene:
        """Render one RGB-D frame: colour, metric depth, actor-level segmentation, K, cam_to_world.

        ``mask`` is the object's pixels when ``object_name`` (or the only added object) is given."""
        if self.camera is None:
            raise CameraUnavailable(self.render_reason)
        self.scene.update_render()
        self.camera.take_picture()
        rgba = self.camera.get_picture("Color")  # (H, W, 4) float in [0, 1]
        pos = self.camera.get_picture("Position")  # (H, W, 4) OpenGL camera frame; w < 1 where geometry
        seg = self.camera.get_picture("Segmentation")  # (H, W, 4) uint32; [..., 1] = entity id
        valid = pos[..., 3] < 1.0
        depth = np.where(valid, -pos[..., 2], 0.0).astype(np.float32)
        color = np.clip(rgba[..., :3] * 255.0 + 0.5, 0, 255).astype(np.uint8)
        ids = seg[..., 1].astype(np.int32)
        K = np.asarray(self.camera.get_intrinsic_matrix(), dtype=np.float64)
        cam_to_world = np.asarray(self.camera.get_model_matrix(), dtype=np.float64) @ _GL_TO_CV
        mask = None
        if object_name is None and len(self.objects) == 1:
            object_name = next(iter(self.objects))
        if object_name is not None:
            mask = (np.isin(ids, self.entity_ids(self.objects[object_name])) & valid).astype(np.uint8) * 255
        meta = {"robot_qpos": self.qpos.tolist(), "source": "sapien"}
        return RGBDScene(color=color, depth=depth, K=K, cam_to_world=cam_to_world, mask=mask, meta=meta, segmentation=ids)

    def add_object(self, name: str, articulation) -> None:
        self.objects[name] = articulation

    def remove_object(self, name: str) -> None:
        """Take the named articulation out of the scene (physics and render bodies)."""
        art = self.objects.pop(name, None)
        if art is not None:
            self.scene.remove_articulation(art)

    def release_render_system(self):
        """Empty this scene (every entity removed) and hand back its render system for a new ``SimScene``;
        the scene is closed. None when the scene renders nothing."""
        if self.scene is None or not self.render_enabled:
            self.close()
            return None
        rs = self.scene.render_system
        for ent in list(self.scene.entities):
            self.scene.remove_entity(ent)
        self.close()
        return rs

    def close(self) -> None:
        """Drop the SAPIEN scene (objects, robot, cameras); the renderer is freed with the last scene."""
        self.objects.clear()
        self._obs_cameras.clear()
        self._rays.clear()
        self.obs_camera = self.camera = self.robot = None
        self.scene = None


class _DepthRays:
    """Unprojection tables of one camera (resolution, pose, optional crop box), so a depth image becomes
    world points with a handful of array operations.

    A pixel's world point at linear depth z (metres along the optical axis) is ``origin + z * ray`` with
    ``ray`` = the pixel centre's direction scaled to unit z. SAPIEN's depth buffer holds
    ``d = f (z - n) / (z (f - n))`` (Vulkan [0, 1] depth), so ``z = n f / (f - d (f - n))``, which is
    monotonic in ``d``. Along a ray the box ``lo <= p <= hi`` is one interval of z (slab method), so the
    crop is ``d_in <= d <= d_out`` in buffer units: two comparisons per pixel, no unprojection of the
    pixels it drops. ``d_in > d_out`` where a ray misses the box."""

    def __init__(self, width: int, height: int, K: tuple[float, float, float, float], cam_to_world_cv: np.ndarray,
                 near: float, far: float, lo: np.ndarray | None = None, hi: np.ndarray | None = None):
        fx, fy, cx, cy = K
        u = (np.arange(width, dtype=np.float64) + 0.5 - cx) / fx
        v = (np.arange(height, dtype=np.float64) + 0.5 - cy) / fy
        d_cam = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((height, width))), axis=-1)  # (H, W, 3)
        R, t = cam_to_world_cv[:3, :3], cam_to_world_cv[:3, 3]
        rays = d_cam @ R.T  # (H, W, 3) world direction per unit z
        self.ray = rays.reshape(-1, 3).astype(np.float32)  # (H*W, 3)
        self.origin = t.astype(np.float32)  # (3,)
        self.near, self.far = float(near), float(far)
        self.d_in = self.d_out = None
        if lo is not None:
            with np.errstate(divide="ignore", invalid="ignore"):
                a = (lo - t) / rays  # (H, W, 3) z where each slab plane is crossed
                b = (hi - t) / rays
            par = rays == 0.0  # ray parallel to a slab: inside for every z, or for none
            inside = (t >= lo) & (t <= hi)
            a = np.where(par, np.where(inside, -np.inf, np.inf), a)
            b = np.where(par, np.where(inside, np.inf, -np.inf), b)
            z_in = np.minimum(a, b).max(axis=-1)  # (H, W)
            z_out = np.maximum(a, b).min(axis=-1)
            self.d_in = self._to_buffer(np.maximum(z_in, self.near), lower=True)
            self.d_out = self._to_buffer(np.minimum(z_out, self.far), lower=False)
            self.d_out[z_out < z_in] = -1.0  # the ray misses the box: nothing kept

    def _to_buffer(self, z: np.ndarray, lower: bool) -> np.ndarray:
        """Depth-buffer thresholds (float32) of metric depths ``z``, widened by one float32 step so the test
        on the buffer keeps every pixel the metric test ``lo <= p <= hi`` keeps (the exact test follows)."""
        n, f = self.near, self.far
        with np.errstate(divide="ignore", invalid="ignore"):
            d = (f * (z - n)) / (z * (f - n))
        d = np.where(np.isfinite(d), d, 2.0 if lower else -1.0).astype(np.float32)
        return np.nextafter(d, np.float32(-np.inf) if lower else np.float32(np.inf))

    def depth_to_z(self, d: np.ndarray) -> np.ndarray:
        n, f = self.near, self.far
        return (n * f) / (f - d * np.float32(f - n))

    def unproject(self, depth: np.ndarray, keep: np.ndarray) -> np.ndarray:
        """World points (M, 3) float32 of the pixels where ``keep`` (H, W), row-major pixel order."""
        idx = np.flatnonzero(keep.reshape(-1))
        z = self.depth_to_z(depth.reshape(-1)[idx])
        return self.ray[idx] * z[:, None] + self.origin
