"""Task episodes: a catalog object in front of the Panda, noise levels, observations, success.

Which part moves, how it starts, and when the episode succeeds come from the task's ``TaskSpec``
(``afford_studio.tasks``); this module builds and runs the scene.

Placement. Objects face the robot: the object frame's front (-y) is turned to world -x (yaw -90 deg)
and the object is shifted so that the target handle's grip centre sits at ``(HANDLE_X, 0, z)`` in the
world (``HANDLE_X`` = 0.60 m for drawers, 0.62 m for side-hinged doors, 0.75 m for drop-down doors;
``z`` = the handle's own height plus the stand
the microwave and wall cabinet sit on; handles land between 0.2 and 0.8 m).

Noise (the paper's supplementary table), every value drawn as ``x + 2*xi*u - xi`` with ``u ~ U[0, 1)``,
i.e. uniform in ``[x - xi, x + xi]`` (the paper prints N(0, 1) in that formula; its text implies the range):

=========  ===================  ===============  ===================  ===============
level      robot position (m)   robot DoF (rad)  object position (m)  object yaw (rad)
=========  ===================  ===============  ===================  ===============
easy       0.025                0.025            0.01                 0.035 (2 deg)
median     0.05                 0.05             0.05                 0.087 (5 deg)
hard       0.1                  0.1              0.05                 0.175 (10 deg)
=========  ===================  ===============  ===================  ===============

* robot position noise: on the initial TCP position (each of x, y, z), reached by IK from the ready
  pose with the ready orientation; the base stays at the world origin;
* robot DoF noise: then added to each of the 7 arm joints (fingers start open);
* object position noise: on the object's x and y; object yaw noise: about the vertical axis through
  the object-frame origin (our choice of magnitude; the paper gives none).

Initial opening. A task with an ``initial_opening`` range (a "close" goal) starts its part open by a draw from
that range, from its own salted stream (``INITIAL_OPENING_SALT``), so the object and robot noise of a seed
do not move; other tasks start closed.

Success: ``TaskSpec.success`` (e.g. OpenDoor: the designated door is open >= 30 deg and its handle is
grasped; PullDrawer: the designated drawer is out >= 0.15 m and its handle is grasped). Grasped = both finger links touched the
part's link at points within 1.5 cm of the handle's grip box (within 5 control steps of each other:
PhysX contacts flicker on edge contacts), and since then the TCP stayed within 1.5 cm of that box with
the finger gap at most the bar's thickness + 2 cm, and a finger still touches it (last 5 steps).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from afford_studio.assets.catalog import AssetInstance, PartAnnotation, get_asset
from afford_studio.assets.splits import CatalogEntry, normalize_task, target_part
from afford_studio.perception.rgbd import RGBDScene
from afford_studio.robot.panda import ARM_DOF, NQ, READY_Q, Panda
from afford_studio.robot.state import ACTION_DIM, STATE_DIM, quat_wxyz, state_from_tcp  # noqa: F401 (re-exported)
from afford_studio.seeds import INITIAL_OPENING_SALT, INITIAL_STATE_SALT, OBSERVATION_SALT
from afford_studio.sim.scene import SimConfig, SimScene
from afford_studio.tasks import get_task

if TYPE_CHECKING:
    from afford_studio.sim.pool import ScenePool

log = logging.getLogger(__name__)

HANDLE_X = {"door": 0.62, "drop_door": 0.75, "drawer": 0.60}


def handle_x(part: PartAnnotation) -> float:
    """Nominal world x of the grip centre: doors hinged at the bottom stand further away (their handle
    comes down toward the robot while opening)."""
    if part.kind == "door" and abs(part.axis[2]) < 0.5:
        return HANDLE_X["drop_door"]
    return HANDLE_X[part.kind]
OBJECT_NAME = "object"
FINGER_LINKS = ("panda_leftfinger", "panda_rightfinger")
GRASP_MEMORY = 5  # control steps a finger contact counts toward "grasped" (PhysX contacts flicker)


@dataclass(frozen=True)
class NoiseLevel:
    robot_pos: float
    robot_dof: float
    object_pos: float
    object_yaw: float


LEVELS: dict[str, NoiseLevel] = {
    "none": NoiseLevel(0.0, 0.0, 0.0, 0.0),
    "easy": NoiseLevel(0.025, 0.025, 0.01, float(np.deg2rad(2.0))),
    "median": NoiseLevel(0.05, 0.05, 0.05, float(np.deg2rad(5.0))),
    "hard": NoiseLevel(0.1, 0.1, 0.05, float(np.deg2rad(10.0))),
}
LEVEL_ALIASES = {"medium": "median"}


def noisy(x, xi: float, rng: np.random.Generator):
    """``x + 2*xi*u - xi`` with ``u ~ U[0, 1)`` elementwise (the paper's noise formula, uniform)."""
    x = np.asarray(x, dtype=np.float64)
    return x + 2.0 * xi * rng.random(x.shape) - xi


# Point-cloud workspace crop (world frame), applied before farthest point sampling.
WORKSPACE_MIN = np.array([-0.3, -0.8, 0.01])
WORKSPACE_MAX = np.array([1.6, 0.8, 1.4])


def farthest_point_sample(points: np.ndarray, n: int, rng: np.random.Generator | None = None, pre: int = 16) -> np.ndarray:
    """Indices of ``n`` farthest-point samples of ``points`` (M, 3), numpy, in the order they were picked
    (a prefix is itself a farthest-point sample).

    Clouds larger than ``pre * n`` are first uniformly subsampled to ``pre * n`` points (seeded by
    ``rng``); fewer points than ``n`` are padded by repeating indices. Each pick updates the squared
    distances as |p|^2 - 2 p.q + |q|^2 (one matrix-vector product instead of three squared differences,
    about 1.5x cheaper per cloud): every pick is the farthest point up to rounding, so only exact ties
    may break differently from the direct formula (tests check both)."""
    m = len(points)
    if m == 0:
        raise ValueError("empty point cloud")
    rng = rng or np.random.default_rng(0)
    base = np.arange(m)
    if m > pre * n:
        base = rng.choice(m, pre * n, replace=False)
    P = np.ascontiguousarray(np.asarray(points[base], dtype=np.float64))  # (m', 3)
    sq = np.einsum("ij,ij->i", P, P)  # (m',) |p|^2
    k = min(n, len(base))
    idx = np.empty(k, dtype=np.int64)
    j = int(rng.integers(len(base)))
    idx[0] = j
    d = ((P - P[j]) ** 2).sum(1)  # (m',) squared distance to the picked set
    tmp = np.empty_like(d)
    for i in range(1, k):
        j = int(d.argmax())
        idx[i] = j
        np.dot(P, -2.0 * P[j], out=tmp)
        tmp += sq
        tmp += sq[j]
        np.minimum(d, tmp, out=d)
    out = base[idx]
    if k < n:
        out = np.concatenate([out, rng.choice(out, n - k)])
    return out


def crop_and_sample(points: np.ndarray, n: int, rng: np.random.Generator | None = None,
                    lo: np.ndarray = WORKSPACE_MIN, hi: np.ndarray = WORKSPACE_MAX) -> np.ndarray:
    """Workspace crop then FPS to ``n`` points, (n, 3) float32."""
    keep = np.all((points >= lo) & (points <= hi), axis=1)
    return sample_cropped(points[keep], n, rng)


def sample_cropped(pts: np.ndarray, n: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """FPS of an already cropped cloud (M, 3) to ``n`` points, (n, 3) float32 (zeros for an empty crop):
    ``crop_and_sample`` after its crop, for clouds cropped by ``SimScene.observation_points``."""
    if len(pts) == 0:
        return np.zeros((n, 3), dtype=np.float32)
    return pts[farthest_point_sample(pts, n, rng)].astype(np.float32)


def yaw_matrix(yaw: float, t=(0.0, 0.0, 0.0)) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = t
    return T


def nominal_object_pose(inst: AssetInstance, part: PartAnnotation) -> np.ndarray:
    """World pose (4x4) of the object frame before noise: facing the robot, handle at HANDLE_X, y = 0."""
    T = yaw_matrix(-np.pi / 2)
    g = T[:3, :3] @ np.asarray(part.grasp_center)
    T[:3, 3] = [handle_x(part) - g[0], -g[1], inst.stand_height]
    return T


@dataclass
class Observation:
    """What a policy sees at one control step."""

    point_cloud: np.ndarray  # (N, 3) float32, world frame, workspace crop + FPS
    state: np.ndarray  # (16,) float32: 9 joints, TCP position (3), TCP quaternion wxyz (4)
    qpos: np.ndarray  # (9,)
    tcp: np.ndarray  # (4, 4) TCP pose in the world
    step: int


@dataclass
class TaskScene:
    """A rendered task scene with its ground-truth affordance (for affordance-transfer work)."""

    scene: RGBDScene  # mask = object pixels (255)
    contact: np.ndarray  # (3,) world
    trajectory: np.ndarray  # (8, 3) world, waypoint 0 = contact
    entry: CatalogEntry
    object_pose: np.ndarray  # (4, 4) object frame -> world
    part: PartAnnotation


class TaskEnv:
    """One task episode at a time on one catalog object, in a SAPIEN scene.

    ``TaskEnv(task, entry, level, seed, sim_config, n_points)``; ``reset()`` builds the scene with this
    episode's noise and returns the first ``Observation``. With ``scenes`` (a ``ScenePool``) the SAPIEN
    scene is borrowed from the pool on the first reset and handed back, object removed, by ``close()``."""

    def __init__(self, task: str, entry: CatalogEntry | tuple[str, int] | None = None, level: str = "easy",
                 seed: int = 0, sim_config: SimConfig | None = None, n_points: int = 1024, part: str | None = None,
                 category: str | None = None, object_seed: int | None = None, scenes: "ScenePool | None" = None):
        self.spec = get_task(task)
        self.task = self.spec.name
        self.kind = self.spec.kind
        if entry is None:
            if category is None:
                raise ValueError("give an entry or category and object_seed")
            entry = (category, int(object_seed or 0))
        if isinstance(entry, tuple):
            cat, s = entry
            entry = CatalogEntry(task=self.task, category=cat, seed=int(s), split="custom",
                                 part=part or target_part(self.task, cat, int(s)))
        elif part is not None:
            entry = replace(entry, part=part)
        self.entry = entry
        self.level = LEVEL_ALIASES.get(level, level)
        if self.level not in LEVELS:
            raise ValueError(f"unknown level {level!r}; choose one of {list(LEVELS)}")
        self.noise = LEVELS[self.level]
        self.seed = int(seed)
        self.sim_config = sim_config or SimConfig()
        self.n_points = int(n_points)
        self.asset = get_asset(entry.category, entry.seed)
        self.part_ann = self.asset.part(entry.part)
        if self.part_ann.kind != self.kind:
            raise ValueError(f"{entry.object_id} part {entry.part} is a {self.part_ann.kind}, task {self.task} needs a {self.kind}")
        self.panda = Panda()
        self.scenes = scenes
        self.sim: SimScene | None = None
        self._stand = None
        self.obj = None
        self.object_pose = np.eye(4)
        self._step = 0
        self._warned_no_points = False
        self._episode = 0
        self.initial_opening = 0.0  # the target part's opening at this episode's reset (rad or m)
        self.rng = np.random.default_rng(self.seed)

    # ------------------------------------------------------------------ building
    def _build_scene(self) -> None:
        from afford_studio.sim._physics import configure_object, high_friction

        sim = self.scenes.acquire(self.sim_config) if self.scenes is not None else SimScene(self.sim_config)
        obj = sim.load_urdf(self.asset.urdf, OBJECT_NAME, fix_root=True)
        sim.add_object(OBJECT_NAME, obj)
        self.sim, self.obj = sim, obj
        self._joint = {j.get_name(): j for j in obj.get_active_joints()}
        if self.part_ann.joint not in self._joint:
            raise RuntimeError(f"SAPIEN lost joint {self.part_ann.joint} of {self.entry.object_id}")
        self._jidx = [j.get_name() for j in obj.get_active_joints()].index(self.part_ann.joint)
        configure_object(obj, self.asset)
        high_friction(sim, obj, self.part_ann.link, FINGER_LINKS)
        self._part_link = next(l for l in obj.get_links() if l.get_name() == self.part_ann.link)
        self._finger_links = [l for l in sim.robot.get_links() if l.get_name() in FINGER_LINKS]
        self._stand = None

    def stand_box(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The box the object stands on at its current pose: world pose (4, 4) and half extents (3,), or
        None for objects that stand on the ground (``asset.stand_height == 0``)."""
        h = float(self.asset.stand_height or 0.0)
        if h <= 0:
            return None
        (x0, y0, _), (x1, y1, _) = self.asset.bounds
        half = np.array([max((x1 - x0) / 2 - 0.01, 0.05), max((y1 - y0) / 2 - 0.01, 0.05), h / 2])
        T = self.object_pose.copy()
        T[:3, 3] = T[:3, :3] @ np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0]) + T[:3, 3]
        T[2, 3] = h / 2
        return T, half

    def place_stand(self) -> None:
        """Put the stand (built on first use, kinematic) under the object at its current pose."""
        import sapien

        box = self.stand_box()
        if box is None:
            return
        T, half = box
        if self._stand is None:
            b = self.sim.scene.create_actor_builder()
            b.add_box_collision(half_size=half.tolist())
            if self.sim.render_enabled:
                b.add_box_visual(half_size=half.tolist(), material=sapien.render.RenderMaterial(base_color=[0.55, 0.5, 0.45, 1.0]))
            self._stand = b.build_kinematic(name="stand")
        self._stand.set_pose(sapien.Pose(T))

    _place_stand = place_stand  # the name callers used before it was public

    def set_object_xy(self, xy, yaw_delta: float = 0.0) -> None:
        """Move the (already reset) object so its frame origin is at world ``xy`` and, with ``yaw_delta``
        (rad), turn it that much further about the vertical through its origin, keeping its height; the stand
        follows. The next ``observe()`` sees it there."""
        import sapien

        T = self.object_pose.copy()
        if yaw_delta:
            T[:3, :3] = yaw_matrix(float(yaw_delta))[:3, :3] @ T[:3, :3]
        T[0, 3], T[1, 3] = float(xy[0]), float(xy[1])
        self.object_pose = T
        self.obj.set_root_pose(sapien.Pose(T))
        self.place_stand()
        ns = dict(getattr(self, "noise_sample", {}), object_xy=[float(xy[0]), float(xy[1])])
        if yaw_delta:
            ns["object_yaw"] = float(ns.get("object_yaw", 0.0)) + float(yaw_delta)
        self.noise_sample = ns

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None, with_points: bool = True) -> Observation:
        """New episode: object and robot noise drawn from ``seed`` (default: the env seed + episode count).

        Returns the first observation (its point cloud rendered only when ``with_points``)."""
        import sapien

        if self.sim is None:
            self._build_scene()
        s = self.seed + self._episode if seed is None else int(seed)
        self._episode += 1
        rng = np.random.default_rng([s, INITIAL_STATE_SALT])
        self.rng = np.random.default_rng([s, OBSERVATION_SALT])
        nz = self.noise
        # object
        T0 = nominal_object_pose(self.asset, self.part_ann)
        xy = noisy(T0[:2, 3], nz.object_pos, rng)
        yaw = float(noisy(0.0, nz.object_yaw, rng))
        T = T0.copy()
        T[:3, :3] = yaw_matrix(yaw)[:3, :3] @ T0[:3, :3]  # yaw about the vertical through the object origin
        T[:2, 3] = xy
        self.object_pose = T
        self.obj.set_root_pose(sapien.Pose(T))
        q0 = np.zeros(len(self._joint), dtype=np.float32)
        self.initial_opening = self.spec.draw_opening(self.part_ann, np.random.default_rng([s, INITIAL_OPENING_SALT]))
        if self.initial_opening:
            q0[self._jidx] = self.part_ann.lower + self.initial_opening
        self.obj.set_qpos(q0)
        self.obj.set_qvel(np.zeros_like(q0))
        self.place_stand()
        # robot
        tcp0 = self.panda.fk(READY_Q)
        tcp0[:3, 3] = noisy(tcp0[:3, 3], nz.robot_pos, rng)
        ik = self.panda.ik(tcp0, READY_Q)
        q = ik.q.copy()
        q[:ARM_DOF] = noisy(q[:ARM_DOF], nz.robot_dof, rng)
        q = self.panda.clamp(q)
        q[7:] = 0.04
        self.sim.set_qpos(q)
        self._step = 0
        self._last_contact = {n: -(10**9) for n in FINGER_LINKS}
        self._grasp_established = False
        self._contact_step = -1
        self.noise_sample = {"object_xy": xy.tolist(), "object_yaw": yaw, "tcp0": tcp0[:3, 3].tolist(), "q0": q.tolist()}
        return self.observe(with_points=with_points)

    def observe(self, with_points: bool = True) -> Observation:
        q = self.sim.qpos
        tcp = self.panda.fk(q)
        state = state_from_tcp(q, tcp)
        if with_points and self.sim.render_enabled:
            pc = sample_cropped(self.sim.observation_points(WORKSPACE_MIN, WORKSPACE_MAX), self.n_points, self.rng)
        else:
            if with_points and not self._warned_no_points and self.sim_config.render != "off":
                log.warning("no renderer (%s): observations carry all-zero point clouds", self.sim.render_reason)
                self._warned_no_points = True
            pc = np.zeros((self.n_points, 3), dtype=np.float32)
        return Observation(point_cloud=pc, state=state, qpos=q, tcp=tcp, step=self._step)

    def world_points(self) -> np.ndarray:
        """All valid observation-camera points (M, 3) in the world frame (one Position render, no colour)."""
        return self.sim.world_points()

    def step(self, q_target: np.ndarray) -> None:
        """One control step toward absolute joint targets (9 = 7 arm + 2 fingers)."""
        q_target = np.asarray(q_target, dtype=np.float64).reshape(NQ)
        self.sim.control_step(q_target)
        self._step += 1
        self._update_contacts()

    # ------------------------------------------------------------------ ground truth and checks
    def part_opening(self) -> float:
        """How far the target part is open: radians (door) or metres (drawer) from closed."""
        return float(self.obj.get_qpos()[self._jidx] - self.part_ann.lower)

    def handle_box_world(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The grip box at the part's current opening: centre (3,), rotation (3, 3), size (3,)."""
        M = self.object_pose @ self.part_ann.motion(self.part_opening())
        h = self.part_ann.handle
        return M[:3, :3] @ np.asarray(h.center) + M[:3, 3], M[:3, :3] @ np.asarray(h.rotation), np.asarray(h.size)

    def finger_contacts(self) -> dict[str, int]:
        """Number of contact points between each finger and the target part near its handle."""
        c, R, size = self.handle_box_world()
        part_body = self._part_link
        counts = {n: 0 for n in FINGER_LINKS}
        fingers = {f: f.get_name() for f in self._finger_links}
        for con in self.sim.scene.get_contacts():
            b0, b1 = con.bodies[0], con.bodies[1]
            if b0 is part_body and b1 in fingers:
                name = fingers[b1]
            elif b1 is part_body and b0 in fingers:
                name = fingers[b0]
            else:
                continue
            for p in con.points:
                if np.linalg.norm(p.impulse) <= 1e-7:
                    continue
                local = (np.asarray(p.position) - c) @ R
                if np.all(np.abs(local) <= size / 2 + 0.015):
                    counts[name] += 1
        return counts

    def _update_contacts(self) -> None:
        if self._contact_step == self._step:
            return
        self._contact_step = self._step
        for name, n in self.finger_contacts().items():
            if n > 0:
                self._last_contact[name] = self._step
        near = self._tcp_near_handle()
        recent = [self._step - self._last_contact[n] <= GRASP_MEMORY for n in FINGER_LINKS]
        if not near:
            self._grasp_established = False
        elif all(recent):
            self._grasp_established = True

    def _tcp_near_handle(self) -> bool:
        c, R, size = self.handle_box_world()
        tcp = self.panda.fk_pos(self.sim.qpos)
        if not np.all(np.abs((tcp - c) @ R) <= size / 2 + 0.015):
            return False
        gap = float(np.sum(self.sim.qpos[7:]))
        return gap <= float(max(size[1], size[2])) + 0.02

    def grasped(self) -> bool:
        """The fingers are closed on the target part's handle: both fingers touched the handle (contact
        points within 1.5 cm of its grip box, within ``GRASP_MEMORY`` control steps of each other) and
        since then the TCP stayed within 1.5 cm of the grip box with the finger gap at most the bar's
        thickness + 2 cm, and at least one finger still touches it (within ``GRASP_MEMORY`` steps)."""
        self._update_contacts()
        if not self._grasp_established or not self._tcp_near_handle():
            return False
        return any(self._step - self._last_contact[n] <= GRASP_MEMORY for n in FINGER_LINKS)

    def success(self) -> bool:
        """The task's success test (``TaskSpec.success``) on the current state."""
        return self.spec.success(self)

    def gt_contact(self) -> np.ndarray:
        """Ground-truth contact point (3,), world frame: the part at this episode's initial opening (closed
        for the opening tasks), this episode's object pose."""
        c = np.asarray(self.part_ann.contact)
        if self.initial_opening:
            c = (self.part_ann.motion(self.initial_opening) @ np.append(c, 1.0))[:3]
        return self.object_pose[:3, :3] @ c + self.object_pose[:3, 3]

    def gt_trajectory(self, n: int = 8) -> np.ndarray:
        """Ground-truth post-contact path (n, 3) of the contact point along the task's motion
        (``TaskSpec.motion``: closed -> open target, or initial opening -> closed), world frame."""
        start, end = self.spec.motion(self.part_ann, self.initial_opening)
        t = self.part_ann.path(start, end, n)
        return t @ self.object_pose[:3, :3].T + self.object_pose[:3, 3]

    def grasp_pose(self) -> np.ndarray:
        """World 4x4 of the grip bar's centre frame (columns: long axis, cross axis, outward normal), the part
        at this episode's initial opening."""
        h = self.part_ann.handle
        T = np.eye(4)
        T[:3, :3] = np.asarray(h.rotation)
        T[:3, 3] = self.part_ann.grasp_center
        if self.initial_opening:
            T = self.part_ann.motion(self.initial_opening) @ T
        return self.object_pose @ T

    def meta(self) -> dict[str, Any]:
        e = self.entry
        return {"task": self.task, "category": e.category, "seed": int(e.seed), "split": e.split, "part": e.part,
                "level": self.level, "object_id": e.object_id, "noise_seed": int(self.seed)}

    def capture(self, with_meta: bool = True) -> RGBDScene:
        """RGB-D frame with the object's mask; meta holds task, category, seed, split, part, level."""
        sc = self.sim.capture(OBJECT_NAME)
        if with_meta:
            sc.meta.update(self.meta())
            sc.meta["contact"] = self.gt_contact().tolist()
            sc.meta["trajectory"] = self.gt_trajectory().tolist()
        return sc

    def close(self) -> None:
        """End this env's use of its scene: a pooled scene is emptied and its renderer goes back to the
        pool; an own scene is dropped."""
        sim, self.sim = self.sim, None
        if sim is not None and self.scenes is not None:
            self.scenes.release(sim)
        self._stand = None
        self.obj = None

    def __enter__(self) -> "TaskEnv":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ----------------------------------------------------------------------------- conveniences
def render_task_scene(task: str, category: str, seed: int, level: str = "easy", noise_seed: int = 0,
                      part: str | None = None, sim_config: SimConfig | None = None) -> TaskScene:
    """Build ``(category, seed)`` for ``task`` with ``level`` noise drawn from ``noise_seed``, render one
    RGB-D frame (robot at its initial pose) and return it with the ground-truth contact and trajectory."""
    from afford_studio.assets.splits import find_entry

    task = normalize_task(task)
    entry = find_entry(task, category, int(seed), part)
    env = TaskEnv(task, entry, level=level, seed=noise_seed, sim_config=sim_config)
    env.reset(seed=noise_seed)
    sc = env.capture()
    out = TaskScene(scene=sc, contact=env.gt_contact(), trajectory=env.gt_trajectory(), entry=entry,
                    object_pose=env.object_pose.copy(), part=env.part_ann)
    env.close()
    return out


def build_demo_scene(category: str, seed: int, part: str | None = None, task: str | None = None,
                     level: str = "none", noise_seed: int = 0, sim_config: SimConfig | None = None):
    """A ready scene of one catalog object in front of the Panda, for rendering and the studio.

    Returns ``(sim, env)``: ``sim`` is the ``SimScene`` (object added as ``"object"``, camera on), ``env``
    the ``TaskEnv`` that placed it (``env.asset``, ``env.part_ann``, ``env.gt_contact()``, ...). ``task``
    defaults to the task of the category's first part kind; ``level="none"`` places it without noise."""
    from afford_studio.assets.splits import default_task

    if task is None:
        task = default_task(category, seed, part)
    entry = CatalogEntry(task=normalize_task(task), category=category, seed=int(seed), split="custom",
                         part=part or target_part(task, category, int(seed)))
    env = TaskEnv(task, entry, level=level, seed=noise_seed, sim_config=sim_config)
    env.reset(seed=noise_seed)
    return env.sim, env
