"""Per-task object splits, like the paper's unified setting, read from the task registry (``afford_studio.tasks``).

For each task: 5 training instances (split ``"seen_instance"``: the eval split of the objects the policy
was trained on), 5 unseen instances of the training categories (``"unseen_instance"``) and 5 instances of
categories never used in training for that task (``"unseen_category"``). ``"train"`` is accepted as an
alias of ``"seen_instance"`` wherever a split name is taken. Each task module lists its objects
(``TaskSpec.splits``); this module resolves them into ``CatalogEntry`` values with their target parts.

The *extended protocol* adds training objects on top of these (split ``"extra_train"``, never an eval
split, ``TaskSpec.extra_train``): for OpenDoor 5 flap cabinets (bottom-hinged drop-front doors), so the
drop-down motion of ovens and dishwashers is in the training data while those categories stay unseen. The
paper's 5-object protocol has no drop-down door in training (its claim is generalization "to objects with
similar affordance trajectories, regardless of their category").

The *scaled protocol* adds, on top of the extended one, new instances of every training category (split
``"scaled_train"``, never an eval split, ``TaskSpec.scaled_train``) so that each category has about 20
training instances instead of 1-5 (OpenDoor: 69 more instances; PullDrawer: 35).

The *families protocol* adds, on top of the scaled one, instances of some object families
(``assets/families.py``) drawn from the families' training seeds (split ``"family_train"``, never an eval split,
``TaskSpec.family_train``). Those families are then training families: their dev / test instances are unseen
instances of a family in training, no longer a family left out.

The *handle protocol* adds, on top of the scaled one, instances of training generators that hold a part by a
handle construction none of the task's other training generators builds (split ``"handle_train"``, never an
eval split, ``TaskSpec.handle_train``). OpenDoor: 20 cabinets whose side-hinged doors open by horizontal bars
(``bar_door_cabinet``; the sink family, whose doors often carry such bars, stays held out) and 30 drop-down
fronts near the floor whose bars leave 3-4 cm behind them (``tight_bar_front_cabinet``; dishwashers stay an
unseen category). No shipped checkpoint trains on it (the experiments that did: ``docs/results/hinge-across-bar``,
``docs/results/floor-slip``).
"""

from __future__ import annotations

from dataclasses import replace

from afford_studio.assets.entry import (  # noqa: F401 (re-exported)
    EXTRA_TRAIN,
    FAMILY_TRAIN,
    HANDLE_TRAIN,
    SCALED_TRAIN,
    TRAIN_ONLY_SPLITS,
    CatalogEntry,
)
from afford_studio.errors import UnknownName
from afford_studio.tasks import get_task, normalize_task, task_key, task_names, tasks_of_kind  # noqa: F401 (re-exported)

# The tasks come from the registry; the splits are defined here (their order is the order of every table and listing).
TASKS = task_names()
SPLITS = ("seen_instance", "unseen_instance", "unseen_category")
SPLIT_ALIASES = {"train": "seen_instance", "seen": "seen_instance", "all": "all"}
TASK_KIND = {t: get_task(t).kind for t in TASKS}  # task -> the part kind it manipulates


def normalize_split(split: str, extra: bool = False) -> str:
    """The canonical split name; ``extra`` also accepts the training-only splits ``TRAIN_ONLY_SPLITS`` (where
    training objects are chosen: collect, memory build)."""
    s = SPLIT_ALIASES.get(split, split)
    if s in TRAIN_ONLY_SPLITS and extra:
        return s
    if s != "all" and s not in SPLITS:
        more = "".join(f", '{t}'" for t in TRAIN_ONLY_SPLITS) if extra else ""
        raise UnknownName("--split", f"unknown split {split!r}; choose one of {SPLITS} (or 'train', 'all'{more})")
    return s


def target_part(task: str, category: str, seed: int) -> str:
    """The part a task manipulates on ``(category, seed)``: the most reachable handle of the task's kind."""
    from afford_studio.assets.catalog import choose_default_part, get_asset

    kind = get_task(task).kind
    inst = get_asset(category, seed)
    part = choose_default_part(inst.parts, (kind,), inst.stand_height)
    if part is None:
        raise ValueError(f"{category}-{seed} has no {kind} with a graspable handle")
    return part


def find_entry(task: str, category: str, seed: int, part: str | None = None, split: str = "custom") -> CatalogEntry:
    """The catalog entry of object ``(category, seed)`` for ``task``: its split's entry when the object is
    listed in one (and ``part``, if given, is that entry's part), else an entry of split ``split`` whose
    part is ``part`` or the task's default part of the object."""
    task = normalize_task(task)
    for e in task_splits(task):
        if e.category == category and int(e.seed) == int(seed) and (part is None or e.part == part):
            return e
    return CatalogEntry(task=task, category=category, seed=int(seed), split=split or "custom",
                        part=part or target_part(task, category, int(seed)))


def default_task(category: str, seed: int | None = None, part: str | None = None) -> str:
    """The task of a part (needs ``seed``) or, without one, of the category's first part kind
    (a drawer -> PullDrawer, a door -> OpenDoor: the first registered task of the part's kind)."""
    from afford_studio.assets.catalog import CATEGORIES, get_asset

    if category not in CATEGORIES:
        raise UnknownName("--category", f"unknown category {str(category)[:80]!r}; choose one of {sorted(CATEGORIES)}")
    kind = get_asset(category, int(seed)).part(part).kind if part and seed is not None else CATEGORIES[category].kinds[0]
    return tasks_of_kind(kind)[0]


def task_splits(task: str, split: str = "all") -> list[CatalogEntry]:
    """The catalog entries of ``task`` (a registered task name), all splits or one of them; ``EXTRA_TRAIN``
    gives the extended protocol's added training objects, ``SCALED_TRAIN`` the scaled protocol's further ones,
    ``FAMILY_TRAIN`` the families protocol's family instances (none is part of ``"all"``)."""
    spec = get_task(task)
    task = spec.name
    split = normalize_split(split, extra=True)
    if split == EXTRA_TRAIN:
        return [CatalogEntry(task=task, category=cat, seed=seed, split=EXTRA_TRAIN, part=target_part(task, cat, seed))
                for cat, seed in spec.extra_train]
    if split == FAMILY_TRAIN:
        from afford_studio.assets.families import family_instances

        return [replace(e, split=FAMILY_TRAIN) for fam, n in spec.family_train
                for e in family_instances(task, fam, "train", n)]
    if split in (SCALED_TRAIN, HANDLE_TRAIN):
        runs = spec.scaled_train if split == SCALED_TRAIN else spec.handle_train
        return [e for cat, first, n in runs for e in _usable_instances(task, [cat], first, n, split, limit=first + 1000)]
    out = []
    for s in SPLITS:
        items = spec.splits[s]
        if split != "all" and s != split:
            continue
        for cat, seed in items:
            out.append(CatalogEntry(task=task, category=cat, seed=seed, split=s, part=target_part(task, cat, seed)))
    return out


def train_categories(task: str) -> list[str]:
    return get_task(task).train_categories


# ----------------------------------------------------------------------------- held-out benchmark instances
# Two disjoint seed ranges for benchmarks with tunable choices: tune on "dev", report on "test" (never tuned on).
# Object seeds of new instances: base + j (j < 1000); they never meet the split table's seeds (0-102).
BENCH_OBJECT_SEEDS = {"dev": 10_000, "test": 20_000}


def _unseen_categories(task: str) -> list[str]:
    return get_task(task).unseen_categories


def benchmark_instances(task: str, split: str, set_name: str, n: int) -> list[CatalogEntry]:
    """``n`` new instances for a benchmark split, drawn from the category generators with the seed range of
    ``set_name`` ("dev" | "test"). ``unseen_instance``: the training categories in turn; ``unseen_category``:
    the task's unseen categories in turn; ``seen_instance``: the training objects themselves (their poses are
    what is new). Instances without a graspable part of the task's kind are skipped (the next seed is used)."""
    task = normalize_task(task)
    split = normalize_split(split)
    if set_name not in BENCH_OBJECT_SEEDS:
        raise ValueError(f"unknown seed set {set_name!r}; choose one of {sorted(BENCH_OBJECT_SEEDS)}")
    if split == "seen_instance":
        return task_splits(task, "seen_instance")
    cats = train_categories(task) if split == "unseen_instance" else _unseen_categories(task)
    base = BENCH_OBJECT_SEEDS[set_name]
    return _usable_instances(task, cats, base, n, split, limit=base + 1000, what=f"the {set_name} seed range")


def _usable_instances(task: str, cats: list[str], first: int, n: int, split: str, limit: int,
                      what: str = "its seed range") -> list[CatalogEntry]:
    """``n`` entries of ``cats`` in turn with seeds ``first, first + 1, ...`` (below ``limit``), skipping
    instances without a graspable part of the task's kind."""
    out: list[CatalogEntry] = []
    seed = first
    while len(out) < n:
        if seed >= limit:
            raise RuntimeError(f"{task} {split}: fewer than {n} usable instances in {what}")
        cat = cats[(seed - first) % len(cats)]
        seed += 1
        try:
            part = target_part(task, cat, seed - 1)
        except ValueError:
            continue
        out.append(CatalogEntry(task=task, category=cat, seed=seed - 1, split=split, part=part))
    return out
