"""Families as the unit of held-out-ness for the transfer (``transfer-bench --families``).

A *family* is a generator design. Two kinds are measured, both with a memory that holds no member of the
family evaluated:

* **held-out families** (``assets.families``): cabinet designs no memory entry, training set or tuning run
  has seen (mixed door / drawer partitions, sink bases, tall pantries, vertical-handle dressers, wide doors,
  low flaps, tilt-out fronts). Memory: the task's training objects at the main benchmark's memory poses.
* **leave one training family out**: each of the task's training categories in turn, with a memory of the
  task's other training categories only; scenes: new instances of the left-out category
  (``splits.benchmark_instances``, the seed set's range).

Per family: ``n`` instances x ``poses`` easy-level poses, wrong-part rate with its 95 % Wilson interval,
contact error, and each scene's part-choice candidates (``bench.candidate_rows``). Pose seeds:
``seeds.ROBUST_SET_SEEDS`` + 500_000 (apart from the robustness benchmark's), then 10_000 per plan *slot*.
Slots are stable: the families that existed when the benchmark was built (``EARLY_FAMILIES``) first, the
left-out training categories next, families registered later after them, so adding a family never moves
another row's seeds; ``only`` runs some entries of the plan with the seeds they have in the full run.
"""

from __future__ import annotations

import shutil
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from afford_studio.affordance.bench import (MEMORY_NOISE_BASE, SceneSource, build_pipelines, candidate_rows,
                                            wrong_part)
from afford_studio.seeds import FAMILY_POSE_OFFSET, ROBUST_SET_SEEDS
from afford_studio.stats import wilson_interval


# The families registered when this benchmark was built: their slots come before the left-out training
# categories'; every family registered since takes a slot after those (see the module doc).
EARLY_FAMILIES = ("mixed_cabinet", "sink_cabinet", "tall_cabinet", "vertical_handle_dresser", "wide_door_cabinet",
                  "low_flap_cabinet")


def family_plan(task: str, set_name: str, n: int, training_families: bool = True,
                only: list[str] | None = None) -> list[dict[str, Any]]:
    """One dict per family: name, kind ("held_out" | "left_out_training"), its pose-seed slot, the objects
    (CatalogEntry list) and the training categories its memory may hold. ``only``: these entries (family or
    left-out training category names) of the full plan, with their slots there; ValueError naming the
    choices for a name the plan lacks."""
    from afford_studio.assets.families import family_instances, family_names
    from afford_studio.assets.splits import benchmark_instances, task_splits, train_categories

    train_cats = train_categories(task)
    names = family_names(task)
    others = {c: [o for o in train_cats if o != c] for c in train_cats}  # a left-out category's memory
    seen = {e.category for e in task_splits(task, "seen_instance")}
    left_out = [c for c in train_cats if training_families and set(others[c]) & seen]
    order = ([("held_out", f) for f in names if f in EARLY_FAMILIES] + [("left_out_training", c) for c in left_out]
             + [("held_out", f) for f in names if f not in EARLY_FAMILIES])
    if only is not None:
        unknown = [x for x in only if x not in {name for _, name in order}]
        if unknown:
            raise ValueError(f"{task} has no family or left-out training category {unknown[0]!r}; choose from "
                             f"{[name for _, name in order]}")
    unseen = benchmark_instances(task, "unseen_instance", set_name, max(n * len(train_cats), n)) if left_out else []
    plan = []
    for slot, (kind, name) in enumerate(order):
        if only is not None and name not in only:
            continue
        if kind == "held_out":
            plan.append({"family": name, "kind": kind, "slot": slot, "objects": family_instances(task, name, set_name, n),
                         "memory_categories": list(train_cats)})
        else:
            plan.append({"family": name, "kind": kind, "slot": slot, "objects": [e for e in unseen if e.category == name][:n],
                         "memory_categories": others[name]})
    return plan


class _MemoryOfCategories:
    """The benchmark's memories, one per set of training categories (built on first use from the training
    scenes ``mem_scenes``: (category, seed, noise seed) -> (entry, scene))."""

    def __init__(self, task: str, root: Path, mem_scenes: dict):
        self.task, self.root, self.mem_scenes = task, root, mem_scenes
        self.mems: dict[tuple[str, ...], Any] = {}

    def __call__(self, cats: list[str]):
        from afford_studio.affordance.memory import AffordanceMemory

        key = tuple(sorted(cats))
        if key not in self.mems:
            mem = AffordanceMemory(self.root / f"m{len(self.mems)}")
            with mem.batch():
                for (c, s, ns), (e, bs) in self.mem_scenes.items():
                    if c in cats:
                        mem.add(self.task, bs.contact, bs.trajectory, bs.scene, category=c, object_id=bs.object_id,
                                split="seen_instance", part=e.part, origin="bench",
                                entry_id=f"{self.task}-{c}-{s}-{ns}")
            self.mems[key] = mem
        return self.mems[key]


def _family_row(name: str, fam: dict, part: str, ns: int, bs, res) -> dict[str, Any]:
    """One transfer's row: its source, whether it chose the wrong part, its contact error, its candidates."""
    w, dt, nearest = wrong_part(res.c3d, bs.parts, bs.part)
    return {"pipeline": name, "family": fam["family"], "kind": fam["kind"], "object": bs.object_id, "part": part,
            "noise_seed": ns, "source": res.source.id, "wrong_part": bool(w), "nearest_part": nearest,
            "target_dist_cm": round(dt * 100, 2), "contact_err_cm": float(np.linalg.norm(res.c3d - bs.contact)) * 100,
            "ambiguous": bool(getattr(res, "ambiguous", False)), "part_choice": res.info.get("part_choice", {}),
            "candidates": candidate_rows(res, bs)}


def _family_summary(pipelines: dict, plan: list[dict], rows: list[dict]) -> dict[str, Any]:
    """Per pipeline and family: wrong-part count, rate and Wilson interval, median contact error."""
    summary: dict[str, Any] = {}
    for name in pipelines:
        summary[name] = {}
        for fam in plan:
            fr = [r for r in rows if r["pipeline"] == name and r["family"] == fam["family"]]
            k_w = sum(r["wrong_part"] for r in fr)
            lo, hi = wilson_interval(k_w, len(fr))
            summary[name][fam["family"]] = {
                "kind": fam["kind"], "n": len(fr), "wrong_part": k_w, "wrong_part_rate": k_w / len(fr) if fr else None,
                "wrong_part_wilson95": [lo, hi], "memory_categories": fam["memory_categories"],
                "contact_err_cm_median": float(np.median([r["contact_err_cm"] for r in fr])) if fr else None}
    return summary


def run_family_bench(task: str, set_name: str, n: int = 10, poses: int = 2, cache=None,
                     pipelines: dict[str, dict[str, Any]] | None = None, training_families: bool = True,
                     progress: bool = True, only: list[str] | None = None) -> dict[str, Any]:
    """Run the family benchmark (module doc) for ``task`` on ``set_name``; ``pipelines``: name ->
    ``TransferPipeline`` keywords (default {"default": {}}); ``only``: some entries of the plan
    (``family_plan``)."""
    from tqdm import tqdm

    from afford_studio.assets.splits import normalize_task, task_splits

    task = normalize_task(task)
    if set_name not in ROBUST_SET_SEEDS:
        raise ValueError(f"unknown seed set {set_name!r}; choose one of {sorted(ROBUST_SET_SEEDS)}")
    pipelines = pipelines or {"default": {}}
    t0 = time.time()
    plan = family_plan(task, set_name, n, training_families, only)
    train = [(e, MEMORY_NOISE_BASE + 10 * i + j) for i, e in enumerate(task_splits(task, "seen_instance"))
             for j in range(2)]
    src = SceneSource(task, "easy", cache)
    root = Path(tempfile.mkdtemp(prefix="afford-family-"))
    base = ROBUST_SET_SEEDS[set_name] + FAMILY_POSE_OFFSET
    total = len(train) + sum(len(p["objects"]) * poses for p in plan)
    bar = tqdm(total=total, desc=f"family bench {task} {set_name}", unit="scene", disable=not progress)
    rows: list[dict[str, Any]] = []
    try:
        mem_scenes = {}
        for e, ns in train:
            mem_scenes[(e.category, e.seed, ns)] = (e, src.get("memory", e.category, e.seed, e.part, ns))
            bar.update(1)
        memory_for = _MemoryOfCategories(task, root, mem_scenes)
        pipes = build_pipelines(pipelines)
        for fam in plan:
            mem = memory_for(fam["memory_categories"])
            for i, e in enumerate(fam["objects"]):
                for j in range(poses):
                    ns = base + 10_000 * fam["slot"] + 10 * i + j
                    bar.set_postfix_str(f"{fam['family']} {e.object_id}")
                    bs = src.get(fam["kind"], e.category, e.seed, e.part, ns)
                    for name, pipe in pipes.items():
                        with warnings.catch_warnings():
                            warnings.simplefilter("ignore")
                            res = pipe.transfer(bs.scene, task, memory=mem)
                        rows.append(_family_row(name, fam, e.part, ns, bs, res))
                    bar.update(1)
        bar.close()
    finally:
        src.close()
        shutil.rmtree(root, ignore_errors=True)
    summary = _family_summary(pipelines, plan, rows)
    return {"task": task, "set": set_name, "instances": n, "poses": poses,
            "families": [{k: (v if k != "objects" else [e.object_id for e in v]) for k, v in f.items()} for f in plan],
            "summary": summary, "per_scene": rows, "wall_s": time.time() - t0}


def family_table(res: dict[str, Any]) -> str:
    lines = [f"{res['task']} families, set {res['set']}: wrong part k/n [95% Wilson], contact error median (cm)"]
    for name, per in res["summary"].items():
        lines.append(f"  {name}:")
        for fam, d in per.items():
            lo, hi = d["wrong_part_wilson95"]
            lines.append(f"    {fam:24s} {d['kind']:18s} {d['wrong_part']:3d}/{d['n']:<3d} [{100 * lo:4.1f},{100 * hi:5.1f}]%"
                         f"  c_med {d['contact_err_cm_median']:.2f}")
    return "\n".join(lines)
