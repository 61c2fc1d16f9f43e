"""A checkpoint of several policies, one per motion kind of the transferred affordance.

A checkpoint folder may hold, beside its own ``policy.safetensors`` (the *default* member), a ``routes.json``
naming member checkpoints in its subfolders, each for one motion kind (``affordance.motion``)::

    checkpoints/OpenDoor/
        policy.json, policy.safetensors       the default member (every motion kind not routed)
        routes.json                           {"format": "afford_studio.routes/1",
                                               "routes": {"vertical_hinge": "vertical_hinge",
                                                          "floor_hinge": "floor_hinge"}}
        vertical_hinge/policy.{json,safetensors}
        floor_hinge/policy.{json,safetensors}

Why: OpenDoor's side-hinged and drop-down doors are best served by different action spaces (path actions
turn with a side-hinged door of any radius; they grasp drop-down doors with a pitch the arm cannot follow).
The route is read from the transferred trajectory, so it follows the transfer and any user correction; no
ground truth is used. Members must agree on what they observe (points, frames, chunking), so one rollout
renders one observation for whichever member acts.

A folder without ``routes.json`` loads as the plain policy it is; tools that read only ``policy.json``
(training resume, ``dataset view --policy``) see the default member.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from afford_studio.affordance.motion import MOTION_KINDS, motion_kind, route_kinds
from afford_studio.policy.checkpoint import CheckpointError, read_json

ROUTES_FILE = "routes.json"
ROUTES_FORMAT = "afford_studio.routes/1"
SHARED_FIELDS = ("n_obs", "n_action", "horizon", "n_points", "input_points", "obs_resolution", "use_contact",
                 "use_traj", "state_dim")
"""Config fields every member must share with the default: what a rollout observes and how it steps."""


def read_routes(folder: Path) -> dict[str, Path]:
    """``{motion kind: member folder}`` from ``folder/routes.json`` ({} when there is none). Every member folder
    must be a subfolder of ``folder`` after resolving symlinks; ``CheckpointError`` names the file otherwise."""
    folder = Path(folder)
    f = folder / ROUTES_FILE
    if not f.exists() and not f.is_symlink():
        return {}
    doc = read_json(f, ("format", "routes"))
    if doc["format"] != ROUTES_FORMAT:
        raise CheckpointError(f"{f}: format is {doc['format']!r}, expected {ROUTES_FORMAT!r}")
    routes = doc["routes"]
    if not isinstance(routes, dict) or not routes:
        raise CheckpointError(f"{f}: routes must be a non-empty object of motion kind -> subfolder")
    root = folder.resolve()
    out: dict[str, Path] = {}
    for kind, sub in routes.items():
        if kind not in MOTION_KINDS:
            raise CheckpointError(f"{f}: unknown motion kind {kind!r}; choose from {', '.join(MOTION_KINDS)}")
        if not isinstance(sub, str) or not sub or Path(sub).is_absolute() or ".." in Path(sub).parts:
            raise CheckpointError(f"{f}: route {kind!r} must name a subfolder of the checkpoint, got {sub!r}")
        d = (folder / sub).resolve()
        if d == root or root not in d.parents:
            raise CheckpointError(f"{f}: route {kind!r} ({sub!r}) resolves to {d}, outside {root}")
        if not d.is_dir():
            raise CheckpointError(f"{f}: route {kind!r} names {d}, which is not a folder")
        out[kind] = d
    return out


def check_alike(default_cfg, kind: str, cfg, source) -> None:
    """``CheckpointError`` unless member ``kind``'s config shares the default's ``SHARED_FIELDS``."""
    for k in SHARED_FIELDS:
        a, b = getattr(default_cfg, k, None), getattr(cfg, k, None)
        if (tuple(a) if isinstance(a, (list, tuple)) else a) != (tuple(b) if isinstance(b, (list, tuple)) else b):
            raise CheckpointError(f"{source}: member {kind!r} has {k} = {b!r}, the default {a!r}; "
                                  "the members of a routed checkpoint must observe alike")


def check_routed(folder: Path | str) -> None:
    """Every check loading a checkpoint folder makes, its members included (``check_checkpoint`` each, and
    that they observe alike), without keeping the networks: commands call it before their first episode."""
    from afford_studio.policy.checkpoint import check_checkpoint

    folder = Path(folder)
    default = check_checkpoint(folder)
    if folder.is_dir():
        for kind, d in read_routes(folder).items():
            check_alike(default, kind, check_checkpoint(d), folder)


class RoutedPolicy:
    """Policies by motion kind behind one ``predict``: each call runs the member its affordance's motion kind
    routes to (the default member without a route, or without an affordance). Quacks like the
    ``AffordancePolicy`` it wraps where the rollouts and the studio use one: ``cfg`` (the default's),
    ``predict``, ``set_handle_roll``."""

    def __init__(self, default, members: dict, source: Path | str = ""):
        self.default = default
        self.members = dict(members)  # motion kind -> AffordancePolicy
        self.source = str(source)
        for kind, m in self.members.items():
            check_alike(default.cfg, kind, m.cfg, self.source)

    @property
    def cfg(self):
        return self.default.cfg

    def route(self, affordance: dict | None, base_pose=None) -> str | None:
        """The member the affordance's batch routes to (None: the default member): the narrowest of its motion
        kind and the broader kinds it also is (``affordance.motion.route_kinds``: a ``floor_hinge`` falls back
        to ``horizontal_hinge``) that has a member. Every row of a batched affordance (contact (B, 3),
        trajectory (B, L, 3)) must route alike (``ValueError`` otherwise: batch by ``route``). ``base_pose``
        (4, 4): the robot base in the world (default identity), the floor a floor hinge is measured from."""
        if affordance is None or affordance.get("trajectory") is None:
            return None
        tau = np.asarray(affordance["trajectory"], dtype=np.float64)
        tau = tau.reshape((-1,) + tau.shape[-2:])  # (B, L, 3)
        c = affordance.get("contact")
        cs = [None] * len(tau) if c is None else np.asarray(c, dtype=np.float64).reshape(-1, 3)
        kinds = {motion_kind(t, ci, base_pose) for t, ci in zip(tau, cs)}
        routed = {next((k for k in route_kinds(kind) if k in self.members), None) for kind in kinds}
        if len(routed) > 1:
            raise ValueError(f"{self.source}: the batch's affordances route to different members "
                             f"({sorted(kinds)}); predict them in separate calls")
        return routed.pop()

    def member(self, affordance: dict | None, base_pose=None):
        """The policy that acts on this affordance."""
        kind = self.route(affordance, base_pose)
        return self.default if kind is None else self.members[kind]

    def predict(self, obs: dict, affordance: dict | None = None, guidance=None, generator=None,
                return_trace: bool = False, base_pose=None, seed: int | None = None, execution=None):
        pol = self.member(affordance, base_pose)
        return pol.predict(obs, affordance, guidance=guidance, generator=generator, return_trace=return_trace,
                           base_pose=base_pose, seed=seed, execution=member_execution(pol.cfg, execution))

    def set_handle_roll(self, on: bool) -> None:
        for pol in (self.default, *self.members.values()):
            pol.set_handle_roll(on)


def member_execution(cfg, execution):
    """``execution`` (an ``ExecutionConfig``, None = its defaults) as a member runs it: a path-action member
    with its held-gripper progress floor (``policy.path.DEFAULT_PROGRESS`` unless one is set), any other
    member without one."""
    from afford_studio.policy.config import ExecutionConfig
    from afford_studio.policy.path import DEFAULT_PROGRESS

    execution = ExecutionConfig() if execution is None else execution
    if cfg.action_space == "path":
        return execution if execution.path_progress > 0 else dataclasses.replace(execution, path_progress=DEFAULT_PROGRESS)
    return execution if execution.path_progress == 0 else dataclasses.replace(execution, path_progress=0.0)