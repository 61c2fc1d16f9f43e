"""Plain, picklable descriptions of one evaluation episode and its outcome.

``EpisodeSpec``   what to run: task, object instance (category, instance seed, split, part), noise level,
                  the episode seed (noise draws and diffusion sampling), where the affordance comes from,
                  an optional object position override (spatial map), step limit.
``PolicySource``  which controller acts: a checkpoint folder, the scripted expert replayed ("oracle"), or
                  a deliberately wrong controller (tests and sanity checks).
``RunOptions``    how: affordance memory folder, rerun file, how much per-step detail to keep.
``EpisodeResult`` success, opening, per-step traces (joints, TCP, opening, success flags), each predicted
                  chunk as a TCP path with whether guidance acted, the affordance used and its error.

All of them are frozen or plain dataclasses of builtins/numpy, so they cross process and Ray boundaries
and serialize to JSON (``to_dict``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np

from afford_studio.robot.state import DEFAULT_REACH

AffordanceSource = Literal["transfer", "gt", "given", "none"]
GuidanceMode = Literal["default", "on", "off", "none"]
ControllerKind = Literal["checkpoint", "oracle", "wrong", "hold"]
PostureMode = Literal["off", "arc", "pitch"]
POSTURES: tuple[str, ...] = get_args(PostureMode)
# a TCP policy's targets at and after the grasp: auto (= seat where the checkpoint predicts TCP targets), the
# policy's own, carried about the transferred hinge, or a drop-down door's grasp seated deeper on its bar
HeldMode = Literal["auto", "policy", "carry", "seat"]
HELD_MODES: tuple[str, ...] = get_args(HeldMode)
HandleRollMode = Literal["auto", "on", "off"]
HANDLE_ROLLS: tuple[str, ...] = get_args(HandleRollMode)
TurnMode = Literal["off", "guide", "project"]  # post-contact turn: none, a guidance term, a projection
TURN_MODES: tuple[str, ...] = get_args(TurnMode)
ReachMode = Literal["pose", "position_first"]  # robot.state.REACH_MODES: what the TCP executor's IK gives up


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode, fully determined by its fields (results are a function of the spec and the policy)."""

    task: str
    category: str
    instance: int  # the object instance seed of the catalog (CatalogEntry.seed)
    split: str = "seen_instance"
    level: str = "easy"
    seed: int = 0  # noise draws of reset() and the policy's sampling noise
    part: str | None = None  # target part; None = the instance's default part for the task
    affordance: AffordanceSource = "transfer"
    contact: tuple[float, float, float] | None = None  # used when affordance == "given"
    trajectory: tuple[tuple[float, float, float], ...] | None = None  # (8, 3) when affordance == "given"
    object_xy: tuple[float, float] | None = None  # object position override (spatial map), world x, y
    max_steps: int = 0  # control steps; 0 = the task's default limit
    episode: int = 0  # index within its evaluation (bookkeeping only)

    def key(self) -> str:
        return f"{self.task}/{self.category}-{self.instance}/{self.split}/{self.level}/s{self.seed}"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EpisodeSpec":
        d = dict(d)
        for k in ("contact", "object_xy"):
            if d.get(k) is not None:
                d[k] = tuple(float(x) for x in d[k])
        if d.get("trajectory") is not None:
            d["trajectory"] = tuple(tuple(float(x) for x in p) for p in d["trajectory"])
        return cls(**d)

    def with_affordance(self, contact: np.ndarray, trajectory: np.ndarray) -> "EpisodeSpec":
        """The same episode with a given (e.g. user-corrected) affordance."""
        c = tuple(float(x) for x in np.asarray(contact, dtype=float).reshape(3))
        t = tuple(tuple(float(x) for x in p) for p in np.asarray(trajectory, dtype=float).reshape(-1, 3))
        return dataclasses.replace(self, affordance="given", contact=c, trajectory=t)


@dataclass(frozen=True)
class PolicySource:
    """Where the controller comes from; hashable so each worker process loads a checkpoint once.

    ``checkpoint``: ``path`` is a policy folder (``afford_studio.policy`` checkpoint); ``guidance``:
    ``default`` = the variant's own setting (on for afforddp), ``on``/``off`` force it (``off`` keeps the
    eta = 1 sampler with guidance disabled), ``none`` = deterministic eta = 0 DDIM.
    ``oracle``: the scripted expert's joint plan replayed chunk by chunk (privileged; proves the runner).
    ``wrong``: the expert's plan for the part moved ``wrong_offset`` metres sideways (misses the handle).
    ``hold``: keeps the initial joints (never moves).
    ``posture``: ``arc`` lets a TCP-space checkpoint grasp with the arm posture chosen from the transferred
    affordance (``eval.controllers.ArcPosture``); ``off`` = plain chained IK (for an aligned-frame checkpoint with ``BarRoll``'s quarter turn where the detected bar lies across the hinge). Joint-space checkpoints ignore it.
    ``handle_roll``: ``on`` / ``off`` run a contact-frame checkpoint with / without the quarter turn for upright
    handle bars (``PolicyConfig.handle_roll``); ``auto`` = on for a contact-frame checkpoint (the turn is the
    identity wherever no detected bar stands upright), off otherwise; other frames refuse ``on``.
    """

    kind: ControllerKind = "checkpoint"
    path: str | None = None
    guidance: GuidanceMode = "default"
    guidance_theta: float | None = None  # override GuidanceConfig.theta
    guidance_rate: float | None = None  # override GuidanceConfig.rate
    guidance_trajectory: bool = False  # GuidanceConfig.trajectory: post-contact trajectory guidance as well
    guidance_traj_theta: float | None = None  # override GuidanceConfig.traj_theta
    guidance_turn: TurnMode = "off"  # TURN_MODES: "guide" = GuidanceConfig.turn, "project" = .turn_project
    path_progress: float | None = None  # ExecutionConfig.path_progress; None: path.DEFAULT_PROGRESS for path actions
    reach: ReachMode = DEFAULT_REACH  # ExecutionConfig.reach: what a TCP target the IK cannot reach exactly gives up
    n_action: int = 8  # chunk length of the scripted controllers (checkpoints use their config)
    wrong_offset: float = 0.25
    device: str = "cpu"
    posture: PostureMode = "off"  # "arc": a TCP policy grasps with the arm posture chosen from the affordance
    handle_roll: HandleRollMode = "auto"  # auto: on for contact-frame checkpoints; on / off force it
    held: HeldMode = "auto"  # HELD_MODES; auto: a TCP policy's drop-down grasps seated (``GraspSeat``)

    @property
    def label(self) -> str:
        if self.kind == "checkpoint":
            extra = f", posture {self.posture}" if self.posture != "off" else ""
            extra += ", trajectory" if self.guidance_trajectory else ""
            extra += f", turn {self.guidance_turn}" if self.guidance_turn != "off" else ""
            extra += f", path progress {self.path_progress:g} m/step" if self.path_progress is not None else ""
            extra += f", reach {self.reach}" if self.reach != DEFAULT_REACH else ""
            extra += f", held {self.held}" if self.held != "auto" else ""
            return f"{self.path} (guidance {self.guidance}{extra})"
        return self.kind


@dataclass(frozen=True)
class RunOptions:
    """How an episode is run and recorded (not what: that is the spec)."""

    memory: str | None = None  # affordance memory folder for affordance == "transfer"
    rrd: str | None = None  # write a rerun recording here (a file, or a folder -> <folder>/<spec key>.rrd)
    rrd_images_every: int = 1  # camera images every n-th chunk in the recording
    keep_trace: bool = True  # per-step arrays in the result (the studio wants them; tables do not)
    stop_on_success: bool = True
    render: Literal["auto", "on", "off"] = "auto"
    threads: int | None = None  # torch threads inside the episode (None = leave as is)
    # fast path: scenes built on the worker's kept renderer, clouds from the observation camera. False =
    # the reference path (a scene built from nothing per episode, clouds from the 640x480 capture camera)
    fast: bool = True
    # (width, height) of the observation camera; None = what the controller expects (a checkpoint's
    # PolicyConfig.obs_resolution, 640x480 for checkpoints that record none)
    obs_resolution: tuple[int, int] | None = None


@dataclass
class ChunkRecord:
    """One policy call: at control step ``step`` it predicted ``tcp`` (n_action, 3) for the executed chunk
    and ``tcp_full`` (horizon, 3); ``guidance_active``: guidance changed at least one DDIM update."""

    step: int
    tcp: list[list[float]]
    tcp_full: list[list[float]] | None = None
    guidance_active: bool = False
    guided_iterations: int = 0
    min_contact_dist: float | None = None  # closest predicted TCP to the contact point (m)
    predict_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class EpisodeResult:
    """What happened. Per-step lists have one entry per control step plus the initial state (index 0)."""

    spec: EpisodeSpec
    policy: str
    success: bool = False
    steps: int = 0
    success_step: int | None = None
    final_opening: float = 0.0
    max_opening: float = 0.0
    grasped: bool = False  # the designated handle is held at the end
    ever_grasped: bool = False
    affordance_source: str = ""
    contact: list[float] | None = None  # the affordance the controller got (world frame)
    trajectory: list[list[float]] | None = None
    gt_contact: list[float] | None = None
    gt_trajectory: list[list[float]] | None = None
    contact_error: float | None = None  # ||contact - gt_contact|| (m)
    transfer: dict[str, Any] = field(default_factory=dict)  # scores / source entry of the transfer
    guidance_chunks: int = 0  # chunks on which guidance acted
    n_chunks: int = 0
    posture: dict[str, Any] = field(default_factory=dict)  # the arm posture choice (posture "arc"), if made
    held: dict[str, Any] = field(default_factory=dict)  # when the seat / carry began: its depth / radius
    route: str | None = None  # the motion kind whose member of a routed checkpoint acted (None: its default)
    wall_s: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)
    error: str | None = None  # traceback text if the episode crashed (then success is False)
    rrd: str | None = None
    # ---- per-step traces (empty when RunOptions.keep_trace is False)
    opening: list[float] = field(default_factory=list)
    success_flags: list[bool] = field(default_factory=list)
    grasped_flags: list[bool] = field(default_factory=list)
    joints: list[list[float]] = field(default_factory=list)  # (steps + 1, 9) measured joint positions
    targets: list[list[float]] = field(default_factory=list)  # (steps, 9) commanded joint targets
    tcp: list[list[float]] = field(default_factory=list)  # (steps + 1, 3) measured TCP positions
    chunks: list[ChunkRecord] = field(default_factory=list)

    SUMMARY_FIELDS = (
        "policy", "success", "steps", "success_step", "final_opening", "max_opening", "grasped", "ever_grasped",
        "affordance_source", "contact", "trajectory", "gt_contact", "contact_error", "transfer",
        "guidance_chunks", "n_chunks", "posture", "held", "route", "wall_s", "timings", "error", "rrd",
    )

    def to_dict(self, trace: bool = False) -> dict[str, Any]:
        d: dict[str, Any] = {"spec": self.spec.to_dict()}
        for k in self.SUMMARY_FIELDS:
            d[k] = _plain(getattr(self, k))
        if trace:
            for k in ("opening", "success_flags", "grasped_flags", "joints", "targets", "tcp", "gt_trajectory"):
                d[k] = _plain(getattr(self, k))
            d["chunks"] = [c.to_dict() for c in self.chunks]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EpisodeResult":
        d = dict(d)
        spec = EpisodeSpec.from_dict(d.pop("spec"))
        chunks = [ChunkRecord(**c) for c in d.pop("chunks", [])]
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(spec=spec, chunks=chunks, **{k: v for k, v in d.items() if k in names})

    def outcome(self) -> dict[str, Any]:
        """The deterministic part of the result (no timings, paths or wall clock): for backend comparisons."""
        return {
            "key": self.spec.key(),
            "success": self.success,
            "steps": self.steps,
            "success_step": self.success_step,
            "final_opening": round(self.final_opening, 6),
            "contact": None if self.contact is None else [round(x, 6) for x in self.contact],
            "joints_end": [round(x, 5) for x in self.joints[-1]] if self.joints else None,
            "error": self.error is not None,
        }


def _plain(x):
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x
