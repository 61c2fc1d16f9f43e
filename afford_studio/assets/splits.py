"""Per-task object splits, like the paper's unified setting.

For each task: 5 training instances (split ``"seen_instance"``: the eval split of the objects the policy
was trained on), 5 unseen instances of the training categories (``"unseen_instance"``) and 5 instances of
categories never used in training for that task (``"unseen_category"``). ``"train"`` is accepted as an
alias of ``"seen_instance"`` wherever a split name is taken.

OpenDoor   train categories: cabinet, microwave, wall_cabinet (side-hinged doors)
           unseen categories: refrigerator (side-hinged, tall), oven and dishwasher (drop-down doors)
PullDrawer train categories: drawer_cabinet, base_cabinet
           unseen categories: kitchen_island, oven (the range's storage drawer)

The *extended protocol* adds training objects on top of these (split ``"extra_train"``, never an eval
split): for OpenDoor 5 flap cabinets (``flap_cabinet``, bottom-hinged drop-front doors), so the drop-down
motion of ovens and dishwashers is in the training data while those categories stay unseen. The paper's
5-object protocol has no drop-down door in training (its claim is generalization "to objects with similar
affordance trajectories, regardless of their category").

The *scaled protocol* (the issue's "more training diversity") adds, on top of the extended one, new instances of
every training category (split ``"scaled_train"``, never an eval split) so that each category has about 20
training instances instead of 1-5: for OpenDoor 18 more cabinets, microwaves and wall cabinets (seeds from 200)
and 15 more flap cabinets. PullDrawer has no scaled table yet (its 5-object numbers meet the paper's).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from afford_studio.errors import UnknownName

# The one definition of the tasks and splits (their order is the order of every table and listing).
TASKS = ("OpenDoor", "PullDrawer")
SPLITS = ("seen_instance", "unseen_instance", "unseen_category")
SPLIT_ALIASES = {"train": "seen_instance", "seen": "seen_instance", "all": "all"}
EXTRA_TRAIN = "extra_train"  # the extended protocol's added training objects (collect / memory only, never evaluated)
SCALED_TRAIN = "scaled_train"  # the scaled protocol's further training instances (collect / memory only, never evaluated)
TRAIN_ONLY_SPLITS = (EXTRA_TRAIN, SCALED_TRAIN)  # splits that name training objects and are never evaluated
TASK_KIND = {"OpenDoor": "door", "PullDrawer": "drawer"}
KIND_TASK = {kind: task for task, kind in TASK_KIND.items()}


@dataclass(frozen=True)
class CatalogEntry:
    """One object of a task split: ``(category, seed)`` builds it, ``part`` is the target part name."""

    task: str
    category: str
    seed: int
    split: str  # "seen_instance" (= training objects) | "unseen_instance" | "unseen_category" | "extra_train" | "scaled_train"
    part: str

    @property
    def is_train(self) -> bool:
        return self.split == "seen_instance" or self.split in TRAIN_ONLY_SPLITS

    @property
    def object_id(self) -> str:
        return f"{self.category}-{self.seed}"

    def to_dict(self) -> dict:
        return asdict(self)


# (category, seed) lists; parts are resolved from the catalog (its default part of the task's kind).
_SPLIT_TABLE: dict[str, dict[str, list[tuple[str, int]]]] = {
    "OpenDoor": {
        "seen_instance": [("cabinet", 0), ("cabinet", 1), ("microwave", 0), ("microwave", 1), ("wall_cabinet", 0)],
        "unseen_instance": [("cabinet", 100), ("cabinet", 101), ("microwave", 100), ("microwave", 101), ("wall_cabinet", 100)],
        "unseen_category": [("refrigerator", 0), ("refrigerator", 1), ("oven", 0), ("dishwasher", 0), ("dishwasher", 1)],
    },
    "PullDrawer": {
        "seen_instance": [("drawer_cabinet", 0), ("drawer_cabinet", 1), ("drawer_cabinet", 2), ("base_cabinet", 0), ("base_cabinet", 1)],
        "unseen_instance": [("drawer_cabinet", 100), ("drawer_cabinet", 101), ("drawer_cabinet", 102), ("base_cabinet", 100), ("base_cabinet", 101)],
        "unseen_category": [("kitchen_island", 0), ("kitchen_island", 1), ("kitchen_island", 2), ("oven", 0), ("oven", 1)],
    },
}


# The extended protocol's added training objects, per task (split EXTRA_TRAIN; seeds apart from every eval seed).
_EXTRA_TRAIN_TABLE: dict[str, list[tuple[str, int]]] = {
    "OpenDoor": [("flap_cabinet", s) for s in range(5)],
    "PullDrawer": [],
}


# The scaled protocol's further instances: per task, (category, first seed, how many); instances without a
# graspable part of the task's kind are skipped (the next seed is used). Seeds stay below the dev / test ranges.
_SCALED_TRAIN_TABLE: dict[str, list[tuple[str, int, int]]] = {
    "OpenDoor": [("cabinet", 200, 18), ("microwave", 200, 18), ("wall_cabinet", 200, 18), ("flap_cabinet", 5, 15)],
    "PullDrawer": [],
}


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


def task_key(name: str) -> str:
    """The spelling-free key of a task name: 'pull_drawer', 'Pull-Drawer', 'pulldrawer' -> 'pulldrawer'."""
    return str(name).replace("_", "").replace("-", "").lower()


def normalize_task(task: str) -> str:
    """'pull_drawer', 'pulldrawer', 'PullDrawer' -> 'PullDrawer'; ValueError for anything else."""
    for t in TASKS:
        if t.lower() == task_key(task):
            return t
    raise UnknownName("--task", f"unknown task {str(task)[:80]!r}; choose one of {TASKS}")


def target_part(task: str, category: str, seed: int) -> str:
    """The part a task manipulates on ``(category, seed)``: the most reachable handle of the task's kind."""
    from afford_studio.assets.catalog import choose_default_part, get_asset

    kind = TASK_KIND[normalize_task(task)]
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
    (a drawer -> PullDrawer, a door -> OpenDoor)."""
    from afford_studio.assets.catalog import CATEGORIES, get_asset

    if category not in CATEGORIES:
        raise UnknownName("--category", f"unknown category {str(category)[:80]!r}; choose one of {sorted(CATEGORIES)}")
    kind = get_asset(category, int(seed)).part(part).kind if part and seed is not None else CATEGORIES[category].kinds[0]
    return KIND_TASK[kind]


def task_splits(task: str, split: str = "all") -> list[CatalogEntry]:
    """The catalog entries of ``task`` ("OpenDoor" | "PullDrawer"), all splits or one of them; ``EXTRA_TRAIN``
    gives the extended protocol's added training objects, ``SCALED_TRAIN`` the scaled protocol's further ones
    (neither is part of ``"all"``)."""
    task = normalize_task(task)
    split = normalize_split(split, extra=True)
    if split == EXTRA_TRAIN:
        return [CatalogEntry(task=task, category=cat, seed=seed, split=EXTRA_TRAIN, part=target_part(task, cat, seed))
                for cat, seed in _EXTRA_TRAIN_TABLE[task]]
    if split == SCALED_TRAIN:
        return [e for cat, first, n in _SCALED_TRAIN_TABLE[task]
                for e in _usable_instances(task, [cat], first, n, SCALED_TRAIN, limit=first + 1000)]
    out = []
    for s, items in _SPLIT_TABLE[task].items():
        if split != "all" and s != split:
            continue
        for cat, seed in items:
            out.append(CatalogEntry(task=task, category=cat, seed=seed, split=s, part=target_part(task, cat, seed)))
    return out


def train_categories(task: str) -> list[str]:
    task = normalize_task(task)
    return sorted({c for c, _ in _SPLIT_TABLE[task]["seen_instance"]})


# ----------------------------------------------------------------------------- held-out benchmark instances
# Two disjoint seed ranges for benchmarks with tunable choices: tune on "dev", report on "test" (never tuned on).
# Object seeds of new instances: base + j (j < 1000); they never meet the split table's seeds (0-102).
BENCH_OBJECT_SEEDS = {"dev": 10_000, "test": 20_000}


def _unseen_categories(task: str) -> list[str]:
    task = normalize_task(task)
    return sorted({c for c, _ in _SPLIT_TABLE[task]["unseen_category"]})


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
