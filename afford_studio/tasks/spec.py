"""``TaskSpec``: everything the project knows about one manipulation task, in one value.

A task is a goal on one movable part of a catalog object (a door or a drawer): which part kind it
manipulates, the instruction text, the object splits it is trained and evaluated on, how the part starts
(closed, or opened by a random amount), when the episode counts as a success, which way the scripted
expert and the ground-truth affordance trajectory move the part, the episode step limit, the paper's
numbers where the paper has them, and the units its opening is plotted in.

Standard library only: the catalog, the simulator, the expert, the evaluation
and the studio all read their task facts from here, so this layer imports nothing of the project but
``afford_studio.errors``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping, Protocol

# How an opening is shown on plots and in the studio, per part kind: (unit, scale from rad or m, least range).
KIND_UNITS: dict[str, tuple[str, float, float]] = {"door": ("°", 180.0 / math.pi, 10.0), "drawer": ("cm", 100.0, 5.0)}
# The SI unit of a part kind's opening (joint displacement).
KIND_SI_UNIT: dict[str, str] = {"door": "rad", "drawer": "m"}
GOALS = ("open", "close")


class _Part(Protocol):  # the parts of assets.annotation.PartAnnotation a task reads
    kind: str
    lower: float
    upper: float
    open_target: float


class _Env(Protocol):  # the parts of sim.tasks.TaskEnv a success predicate reads
    def part_opening(self) -> float: ...

    def grasped(self) -> bool: ...


@dataclass(frozen=True)
class TaskSpec:
    """One task. ``goal`` "open": the part starts closed and succeeds when its opening reaches ``threshold``;
    "close": it starts open by ``initial_opening`` (a uniform draw in that range, joint units) and succeeds
    when its opening is at most ``threshold``. ``needs_grasp``: success also needs the handle grasped.

    ``splits``: ``{"seen_instance" | "unseen_instance" | "unseen_category": ((category, seed), ...)}``;
    ``extra_train``: the extended protocol's added training objects; ``scaled_train``: the scaled
    protocol's ``(category, first seed, count)`` runs; ``family_train``: the families protocol's
    ``(family, count)`` pairs, instances drawn from the family's training seeds (``assets/families.py``);
    ``handle_train``: ``(category, first seed, count)`` runs of training generators that hold parts by handles
    no other training generator builds (OpenDoor: side-hinged doors with horizontal bars);
    ``paper``: ``{table: {method: (values, ...)}}``."""

    name: str
    kind: str  # the part kind the task manipulates: "door" (revolute) | "drawer" (prismatic)
    goal: str  # "open" | "close"
    text: str  # the instruction (LeRobot's task string)
    threshold: float  # success threshold on the opening (rad or m)
    max_steps: int  # default episode step limit (control steps at 25 Hz)
    splits: Mapping[str, tuple[tuple[str, int], ...]]
    needs_grasp: bool = True
    aliases: tuple[str, ...] = ()
    initial_opening: tuple[float, float] | None = None  # (low, high) the part starts open by ("close" goals)
    extra_train: tuple[tuple[str, int], ...] = ()
    scaled_train: tuple[tuple[str, int, int], ...] = ()
    family_train: tuple[tuple[str, int], ...] = ()
    handle_train: tuple[tuple[str, int, int], ...] = ()
    paper: Mapping[str, Mapping[str, tuple[float, ...]]] = field(default_factory=dict)
    summary: str = ""  # one line for listings and docs

    def __post_init__(self) -> None:
        if self.goal not in GOALS:
            raise ValueError(f"task {self.name}: goal {self.goal!r} is not one of {GOALS}")
        if self.kind not in KIND_UNITS:
            raise ValueError(f"task {self.name}: part kind {self.kind!r} is not one of {tuple(KIND_UNITS)}")
        if (self.goal == "close") != (self.initial_opening is not None):
            raise ValueError(f"task {self.name}: a 'close' goal needs initial_opening, an 'open' goal none")
        missing = {"seen_instance", "unseen_instance", "unseen_category"} - set(self.splits)
        if missing:
            raise ValueError(f"task {self.name}: splits lack {sorted(missing)}")

    # ------------------------------------------------------------------ episode facts
    def draw_opening(self, part: _Part, rng: Any) -> float:
        """The part's opening at reset (joint units from its lower limit): 0 for "open" goals (no draw);
        for "close" goals uniform in ``initial_opening``, kept 1 mm / 1 mrad inside the joint's range."""
        if self.initial_opening is None:
            return 0.0
        lo, hi = self.initial_opening
        top = float(part.upper - part.lower) - 1e-3
        return float(min(lo + (hi - lo) * float(rng.random()), top))

    def success(self, env: _Env) -> bool:
        """The task's test on the env's current state (``needs_grasp``: the handle grasped too)."""
        opening = env.part_opening()
        reached = opening >= self.threshold if self.goal == "open" else opening <= self.threshold
        return reached and (not self.needs_grasp or env.grasped())

    def motion(self, part: _Part, start: float) -> tuple[float, float]:
        """Where the expert moves the part, and the ground-truth trajectory runs: ``(from, to)`` openings.
        "open": from closed to the part's ``open_target``; "close": from ``start`` back to closed."""
        return (0.0, float(part.open_target)) if self.goal == "open" else (float(start), 0.0)

    # ------------------------------------------------------------------ presentation
    @property
    def units(self) -> tuple[str, float, float]:
        """How the opening is plotted: (unit, scale from joint units, least axis range)."""
        return KIND_UNITS[self.kind]

    @property
    def si_unit(self) -> str:
        """The unit of ``part_opening`` for this task's part kind ("rad" | "m")."""
        return KIND_SI_UNIT[self.kind]

    @property
    def train_categories(self) -> list[str]:
        return sorted({c for c, _ in self.splits["seen_instance"]})

    @property
    def unseen_categories(self) -> list[str]:
        return sorted({c for c, _ in self.splits["unseen_category"]})
