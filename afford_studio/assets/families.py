"""Object families: groups of catalog categories that share a construction, the unit a leave-one-family-out
protocol holds out (memory and training without a family, evaluation on it).

The task splits (``assets/splits.py``) hold out *instances* and *categories* of the catalog's first ten
generators; the families below are further generators of our own design (``assets/generators.py``) that
differ from those in how the front is built, not only in size: a recursively partitioned front, a sink base
under a countertop, tall narrow doors, drawer handles turned vertical or moved off-centre, wide doors, flaps
near the floor, tall tilt-out fronts hinged at the floor. No task split or benchmark split uses them, so the numbers measured on the task splits do not
change when families are added. Only the families protocol's training split (``"family_train"``,
``TaskSpec.family_train``) draws instances of some families, from their training seeds; a policy trained on it
has those families in training, and their dev / test instances are then unseen instances, not a family left out.

``FAMILIES`` maps a family name to ``Family(categories, tasks)``; ``family_instances(task, family,
set_name, n)`` gives ``n`` usable instances of a family (``CatalogEntry`` with split ``"family"``) drawn from
the family's categories in turn with the seeds of ``set_name``:

=========  ===============  ======================================================
set        object seeds     use
=========  ===============  ======================================================
dev        30000-30999      choices made on a held-out family (tuning, ablations)
test       40000-40999      the reported numbers, never tuned on
train      50000-59999      training / memory instances of a family, where a protocol trains on it
=========  ===============  ======================================================

Instances without a graspable part of the task's kind are skipped (the next seed is used), as for the
benchmark splits.
"""

from __future__ import annotations

import logging
from typing import NamedTuple

from afford_studio.assets.entry import CatalogEntry
from afford_studio.tasks import get_task, normalize_task

log = logging.getLogger(__name__)

FAMILY_SPLIT = "family"  # the split name of every family instance (never a task split)
FAMILY_OBJECT_SEEDS = {"dev": (30_000, 31_000), "test": (40_000, 41_000), "train": (50_000, 60_000)}


class Family(NamedTuple):
    """A family: its catalog categories and the tasks its objects serve (``categories, tasks = FAMILIES[name]``)."""

    categories: tuple[str, ...]
    tasks: tuple[str, ...]

    @property
    def kinds(self) -> tuple[str, ...]:
        """Part kinds the family's tasks manipulate ("door", "drawer")."""
        return tuple(get_task(t).kind for t in self.tasks)


FAMILIES: dict[str, Family] = {
    "mixed_cabinet": Family(("mixed_cabinet",), ("OpenDoor", "PullDrawer")),
    "sink_cabinet": Family(("sink_cabinet",), ("OpenDoor",)),
    "tall_cabinet": Family(("tall_cabinet",), ("OpenDoor",)),
    "vertical_handle_dresser": Family(("vertical_handle_dresser",), ("PullDrawer",)),
    "wide_door_cabinet": Family(("wide_door_cabinet",), ("OpenDoor",)),
    "low_flap_cabinet": Family(("low_flap_cabinet",), ("OpenDoor",)),
    "tilt_front_cabinet": Family(("tilt_front_cabinet",), ("OpenDoor",)),
}


def family_names(task: str | None = None) -> list[str]:
    """The families (all, or those serving ``task``), in registry order."""
    if task is None:
        return list(FAMILIES)
    task = normalize_task(task)
    return [name for name, fam in FAMILIES.items() if task in fam.tasks]


def family_of(category: str) -> str | None:
    """The family a category belongs to, or None for the task splits' categories."""
    for name, fam in FAMILIES.items():
        if category in fam.categories:
            return name
    return None


def family_categories() -> set[str]:
    """Every category that belongs to a family."""
    return {c for fam in FAMILIES.values() for c in fam.categories}


def family_instances(task: str, family: str, set_name: str, n: int) -> list[CatalogEntry]:
    """``n`` instances of ``family`` for ``task`` (split ``"family"``, part = the task's most reachable
    handle), the family's categories in turn, seeds from the start of ``set_name``'s range ("dev", "test",
    "train"); instances without a graspable part of the task's kind are skipped. ValueError for an unknown
    family, seed set, or a task the family does not serve; RuntimeError when the seed range runs out."""
    from afford_studio.assets.catalog import choose_default_part, get_asset

    task = normalize_task(task)
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r}; choose one of {list(FAMILIES)}")
    fam = FAMILIES[family]
    if task not in fam.tasks:
        raise ValueError(f"family {family!r} has no {get_task(task).kind}s for {task}; it serves {list(fam.tasks)}")
    if set_name not in FAMILY_OBJECT_SEEDS:
        raise ValueError(f"unknown seed set {set_name!r}; choose one of {list(FAMILY_OBJECT_SEEDS)}")
    if int(n) < 0:
        raise ValueError(f"n must be >= 0, got {n}")
    first, limit = FAMILY_OBJECT_SEEDS[set_name]
    kind = get_task(task).kind
    out: list[CatalogEntry] = []
    seed = first
    while len(out) < int(n):
        if seed >= limit:
            raise RuntimeError(f"{family} {task}: fewer than {n} usable instances in the {set_name} seed range")
        cat = fam.categories[(seed - first) % len(fam.categories)]
        seed += 1
        try:
            inst = get_asset(cat, seed - 1)
        except RuntimeError as exc:  # the build found no graspable part of the category's kinds
            log.info("skipping %s-%d: %s", cat, seed - 1, exc)
            continue
        part = choose_default_part(inst.parts, (kind,), inst.stand_height)
        if part is None:
            continue
        out.append(CatalogEntry(task=task, category=cat, seed=seed - 1, split=FAMILY_SPLIT, part=part))
    return out
