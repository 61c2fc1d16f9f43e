"""The task registry: lookups by any spelling, refused duplicates, spec validation, and every consumer reading it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from afford_studio.assets.splits import SPLITS, TASK_KIND, TASKS, default_task, task_splits, train_categories
from afford_studio.errors import UnknownName
from afford_studio.tasks import get_task, normalize_task, register, task_names, tasks_of_kind
from afford_studio.tasks.spec import TaskSpec

_SPLITS = {"seen_instance": (("drawer_cabinet", 0),), "unseen_instance": (("drawer_cabinet", 100),),
           "unseen_category": (("oven", 0),)}


def test_names_spellings_and_unknown_task():
    assert task_names()[:2] == ("OpenDoor", "PullDrawer") and TASKS == task_names()
    for spelling in ("PullDrawer", "pull_drawer", "Pull-Drawer", "pulldrawer", "PULLDRAWER"):
        assert normalize_task(spelling) == "PullDrawer"
    with pytest.raises(UnknownName) as err:
        get_task("FlipTable")
    assert str(err.value) == f"--task: unknown task 'FlipTable'; choose one of {task_names()}"


def test_duplicate_names_and_aliases_are_refused():
    spec = get_task("OpenDoor")
    with pytest.raises(ValueError, match=r"task OpenDoor: the name 'opendoor' is already registered for OpenDoor"):
        register(spec)
    twin = TaskSpec(name="ShutDoor", kind="door", goal="open", text="t", threshold=0.1, max_steps=10, splits=_SPLITS,
                    aliases=("open-door",))
    with pytest.raises(ValueError, match="the name 'opendoor' is already registered for OpenDoor"):
        register(twin)
    assert "ShutDoor" not in task_names()  # nothing half-registered


def test_spec_validation_messages():
    with pytest.raises(ValueError, match=r"task X: goal 'wiggle' is not one of \('open', 'close'\)"):
        TaskSpec(name="X", kind="drawer", goal="wiggle", text="", threshold=0, max_steps=1, splits=_SPLITS)
    with pytest.raises(ValueError, match="task X: part kind 'lid'"):
        TaskSpec(name="X", kind="lid", goal="open", text="", threshold=0, max_steps=1, splits=_SPLITS)
    with pytest.raises(ValueError, match="task X: a 'close' goal needs initial_opening"):
        TaskSpec(name="X", kind="drawer", goal="close", text="", threshold=0, max_steps=1, splits=_SPLITS)
    with pytest.raises(ValueError, match=r"task X: splits lack \['unseen_category'\]"):
        TaskSpec(name="X", kind="drawer", goal="open", text="", threshold=0, max_steps=1,
                 splits={k: v for k, v in _SPLITS.items() if k != "unseen_category"})


class _Env:
    def __init__(self, opening, grasped):
        self.opening, self.held = opening, grasped

    def part_opening(self):
        return self.opening

    def grasped(self):
        return self.held


def test_success_motion_and_opening_of_the_goals():
    door, drawer = get_task("OpenDoor"), get_task("PullDrawer")
    assert door.threshold == pytest.approx(math.radians(30.0)) and drawer.threshold == 0.15
    assert drawer.success(_Env(0.15, True)) and not drawer.success(_Env(0.15, False)) and not drawer.success(_Env(0.149, True))

    class Part:
        kind, lower, upper, open_target = "drawer", 0.0, 0.2, 0.19

    assert drawer.motion(Part, 0.0) == (0.0, 0.19)
    assert drawer.draw_opening(Part, None) == 0.0  # an opening task draws nothing
    close = TaskSpec(name="X", kind="drawer", goal="close", text="", threshold=0.02, max_steps=1, splits=_SPLITS,
                     needs_grasp=False, initial_opening=(0.15, 0.25))
    draws = [close.draw_opening(Part, np.random.default_rng(i)) for i in range(200)]
    assert min(draws) >= 0.15 and max(draws) == pytest.approx(0.2 - 1e-3)  # capped inside the joint's travel
    assert close.motion(Part, 0.18) == (0.18, 0.0)
    assert close.success(_Env(0.02, False)) and not close.success(_Env(0.021, True))


def test_splits_kinds_and_defaults_come_from_the_specs():
    for t in TASKS:
        spec = get_task(t)
        assert TASK_KIND[t] == spec.kind
        assert [(e.category, e.seed) for e in task_splits(t)] == [cs for s in SPLITS for cs in spec.splits[s]]
        assert train_categories(t) == sorted({c for c, _ in spec.splits["seen_instance"]})
    assert tasks_of_kind("door")[0] == "OpenDoor" and tasks_of_kind("drawer")[0] == "PullDrawer"
    assert default_task("drawer_cabinet") == "PullDrawer" and default_task("microwave") == "OpenDoor"


def test_consumers_read_the_registry():
    from afford_studio.data.export import _task_text
    from afford_studio.eval.episode import EpisodeSpec
    from afford_studio.eval.runner import episode_max_steps
    from afford_studio.eval.stats import PAPER, paper_value

    assert _task_text("pull_drawer") == "pull the drawer open" and _task_text("Juggle") == "Juggle"
    spec = EpisodeSpec(task="OpenDoor", category="cabinet", instance=0, split="seen_instance", level="easy", seed=0)
    assert episode_max_steps(spec) == get_task("OpenDoor").max_steps == 300
    assert PAPER["unified"]["PullDrawer"]["AffordDP"] == (90.0, 55.6, 73.3)
    assert paper_value("unified", "open_door", "DP3", 0) == 41.1
    assert PAPER["spatial"] == {"PullDrawer": {"DP3": (65, 1000), "AffordDP": (170, 1000)}}
