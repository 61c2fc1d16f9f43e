"""Robustness of the transfer's part choice: the same objects over many placements and with memories of
different composition (``transfer-bench --robustness``).

The main transfer benchmark (``bench.py``) measures one memory (the training objects at two poses) against
small placement noise. A user's memory is smaller or different and a user's object stands elsewhere, so this
benchmark asks whether the choice of the target *part* survives both:

* **objects**: the task's training objects (their memory entries are the exact-match case) and, with
  ``unseen`` > 0, that many new instances of the training categories (``splits.benchmark_instances``);
* **placements**: the ``easy`` / ``median`` / ``hard`` noise levels of the task, and ``workspace``: the easy
  level, then the object moved over the reachable workspace (``WORKSPACE``: up to 15 cm sideways, -5 / +8 cm in
  depth, +-12 degrees of extra yaw), ``poses`` draws each;
* **memories** (``MEMORIES``), built from the training objects at the bench's memory poses:

  ==================  =========================================================================
  ``full``            every training object at two poses (the main benchmark's memory)
  ``one_per_object``  every training object at one pose
  ``own_only``        the scene's own object alone, one pose (training objects only)
  ``own_plus_one``    the scene's own object and one other training object (seeded per scene)
  ``with_others``     ``full`` plus one entry of each of the task's unseen categories (other categories)
  ``without_own``     ``full`` without the scene's own object (a cross-instance transfer)
  ==================  =========================================================================

Per (pipeline, memory, placement) the wrong-part rate with its 95 % Wilson interval; per scene the chosen
source, the candidates' scores and score terms and whether each candidate is the right part, so a failure can
be read. Scenes are cached like the main benchmark's (``cache``). Seeds: ``seeds.ROBUST_SET_SEEDS`` (dev /
test), disjoint from the main benchmark's.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from afford_studio.affordance.bench import (MEMORY_NOISE_BASE, BenchScene, SceneSource, build_pipelines,
                                            candidate_rows, wrong_part)
from afford_studio.seeds import ROBUST_MEMORY_SALT, ROBUST_SET_SEEDS, ROBUST_WORKSPACE_SALT
from afford_studio.stats import wilson_interval

log = logging.getLogger(__name__)

PLACEMENTS = ("easy", "median", "hard", "workspace")
MEMORIES = ("full", "one_per_object", "own_only", "own_plus_one", "with_others", "without_own")
SAME_INSTANCE_MEMORIES = ("full", "one_per_object", "own_only", "own_plus_one", "with_others")


@dataclass(frozen=True)
class WorkspaceRange:
    """The ``workspace`` placement: offsets of the object's origin (m) and extra yaw (rad), uniform."""

    dx: tuple[float, float] = (-0.05, 0.08)  # toward / away from the robot
    dy: tuple[float, float] = (-0.15, 0.15)  # sideways
    yaw: tuple[float, float] = (-0.21, 0.21)  # about 12 degrees


WORKSPACE = WorkspaceRange()


class PlacedSceneSource(SceneSource):
    """``SceneSource`` with the ``workspace`` placement (cached under its own keys)."""

    def __init__(self, task: str, cache: str | os.PathLike | None = None):
        super().__init__(task, "easy", cache)
        self._by_level: dict[str, SceneSource] = {}

    def source(self, placement: str) -> SceneSource:
        if placement == "workspace":
            return self
        if placement not in self._by_level:
            self._by_level[placement] = SceneSource(self.task, placement, self.cache)
        return self._by_level[placement]

    def key(self, cat: str, seed: int, part: str, noise_seed: int) -> str:
        return "ws-" + super().key(cat, seed, part, noise_seed)

    def place(self, env, noise_seed: int) -> None:
        """The workspace placement: the easy level's pose, then the object moved by ``WORKSPACE`` offsets drawn
        from ``[noise_seed, seeds.ROBUST_WORKSPACE_SALT]``."""
        rng = np.random.default_rng([int(noise_seed), ROBUST_WORKSPACE_SALT])
        w = WORKSPACE
        xy = np.asarray(env.object_pose)[:2, 3] + [rng.uniform(*w.dx), rng.uniform(*w.dy)]
        env.set_object_xy(xy, yaw_delta=float(rng.uniform(*w.yaw)))

    def close(self):
        for s in self._by_level.values():
            s.close()
        self._by_level.clear()
        super().close()


def scene_jobs(task: str, set_name: str, placements=PLACEMENTS, poses: int = 3,
               unseen: int = 0) -> list[tuple[str, str, str, int, str, int]]:
    """(placement, split, category, object seed, part, noise seed) of every bench scene."""
    from afford_studio.assets.splits import benchmark_instances, task_splits

    if set_name not in ROBUST_SET_SEEDS:
        raise ValueError(f"unknown seed set {set_name!r}; choose one of {sorted(ROBUST_SET_SEEDS)}")
    objs = [("seen_instance", e.category, e.seed, e.part) for e in task_splits(task, "seen_instance")]
    if unseen:
        objs += [("unseen_instance", e.category, e.seed, e.part)
                 for e in benchmark_instances(task, "unseen_instance", set_name, unseen)]
    base = ROBUST_SET_SEEDS[set_name]
    out = []
    for k, pl in enumerate(placements):
        if pl not in PLACEMENTS:
            raise ValueError(f"unknown placement {pl!r}; choose from {', '.join(PLACEMENTS)}")
        for i, (split, c, s, p) in enumerate(objs):
            for j in range(poses):
                out.append((pl, split, c, int(s), p, base + 10_000 * k + 10 * i + j))
    return out


def memory_plan(task: str, memory_poses: int = 2) -> tuple[list[tuple[str, str, int, str, int]],
                                                           list[tuple[str, str, int, str, int]]]:
    """(training entries, other-category entries): (entry id, category, seed, part, noise seed) each. The
    training entries use the main benchmark's memory seeds (object ``i``, pose ``j``: MEMORY_NOISE_BASE + 10 i + j)."""
    from afford_studio.assets.splits import benchmark_instances, task_splits

    train = [(f"{task}-{e.category}-{e.seed}-{MEMORY_NOISE_BASE + 10 * i + j}", e.category, int(e.seed), e.part,
              MEMORY_NOISE_BASE + 10 * i + j)
             for i, e in enumerate(task_splits(task, "seen_instance")) for j in range(memory_poses)]
    others = []
    seen_cats: set[str] = set()
    for e in benchmark_instances(task, "unseen_category", "dev", 8):  # one instance per unseen category
        if e.category in seen_cats:
            continue
        seen_cats.add(e.category)
        ns = MEMORY_NOISE_BASE + 900 + len(others)
        others.append((f"{task}-{e.category}-{e.seed}-{ns}", e.category, int(e.seed), e.part, ns))
    return train, others


def memory_ids(name: str, obj: str, train: list, others: list, rng: np.random.Generator) -> list[str] | None:
    """Entry ids of memory ``name`` for a scene of object ``obj`` ("category-seed"); None where the memory
    does not apply (own_* for objects without entries)."""
    objs = sorted({f"{c}-{s}" for _, c, s, _, _ in train})
    first = {}
    for eid, c, s, _, _ in train:
        first.setdefault(f"{c}-{s}", eid)
    own = [eid for eid, c, s, _, _ in train if f"{c}-{s}" == obj]
    if name == "full":
        return [t[0] for t in train]
    if name == "one_per_object":
        return list(first.values())
    if name == "with_others":
        return [t[0] for t in train] + [t[0] for t in others]
    if name == "without_own":
        return [t[0] for t in train if f"{t[1]}-{t[2]}" != obj]
    if not own:
        return None
    if name == "own_only":
        return own[:1]
    if name == "own_plus_one":
        rest = [o for o in objs if o != obj]
        return own[:1] + [first[rest[int(rng.integers(len(rest)))]]]
    raise ValueError(f"unknown memory {name!r}; choose from {', '.join(MEMORIES)}")


def _rate(rows: list[dict]) -> dict[str, Any]:
    k = int(sum(r["wrong_part"] for r in rows))
    n = len(rows)
    lo, hi = wilson_interval(k, n)
    return {"n": n, "wrong_part": k, "wrong_part_rate": k / n if n else None, "wrong_part_wilson95": [lo, hi],
            "ambiguous_rate": float(np.mean([r["ambiguous"] for r in rows])) if n else None}


def summarize(rows: list[dict]) -> dict[str, Any]:
    """Wrong-part rates per pipeline: overall, per memory, per placement, per (memory, placement), and over
    the memories that hold the scene's own object."""
    out: dict[str, Any] = {}
    for pipe in sorted({r["pipeline"] for r in rows}):
        pr = [r for r in rows if r["pipeline"] == pipe]
        d: dict[str, Any] = {"all": _rate(pr), "same_instance_memories": _rate(
            [r for r in pr if r["memory"] in SAME_INSTANCE_MEMORIES and r["split"] == "seen_instance"])}
        d["per_memory"] = {m: _rate([r for r in pr if r["memory"] == m]) for m in MEMORIES
                           if any(r["memory"] == m for r in pr)}
        d["per_placement"] = {p: _rate([r for r in pr if r["placement"] == p]) for p in PLACEMENTS
                              if any(r["placement"] == p for r in pr)}
        d["per_cell"] = {f"{m}/{p}": _rate([r for r in pr if r["memory"] == m and r["placement"] == p])
                         for m in MEMORIES for p in PLACEMENTS
                         if any(r["memory"] == m and r["placement"] == p for r in pr)}
        out[pipe] = d
    return out


def run_robustness_bench(task: str, set_name: str, placements=PLACEMENTS, memories=MEMORIES, poses: int = 3,
                         unseen: int = 0, cache: str | os.PathLike | None = None,
                         pipelines: dict[str, dict[str, Any]] | None = None, progress: bool = True) -> dict[str, Any]:
    """Run the robustness benchmark (module doc) for ``task`` on seed set ``set_name``; ``pipelines``: name
    -> ``TransferPipeline`` keywords (default: {"default": {}})."""
    from tqdm import tqdm

    from afford_studio.affordance.memory import AffordanceMemory
    from afford_studio.assets.splits import normalize_task

    task = normalize_task(task)
    for m in memories:
        if m not in MEMORIES:
            raise ValueError(f"unknown memory {m!r}; choose from {', '.join(MEMORIES)}")
    pipelines = pipelines or {"default": {}}
    t0 = time.time()
    jobs = scene_jobs(task, set_name, placements, poses, unseen)
    train, others = memory_plan(task)
    src = PlacedSceneSource(task, cache)
    root = Path(tempfile.mkdtemp(prefix="afford-robust-"))
    try:
        # every entry once, in one memory; each condition is a memory of symlink-free copies of its entries
        bar = tqdm(total=len(train) + len(others) + len(jobs), desc=f"robustness {task} {set_name}", unit="scene",
                   disable=not progress)
        scenes: dict[str, BenchScene] = {}
        for eid, c, s, p, ns in train + others:
            scenes[eid] = src.source("easy").get("memory", c, s, p, ns)
            bar.update(1)
        mems: dict[tuple[str, ...], Any] = {}

        def memory_of(ids: list[str]):
            key = tuple(sorted(ids))
            if key not in mems:
                mem = AffordanceMemory(root / f"m{len(mems)}")
                with mem.batch():
                    for eid in key:
                        bs = scenes[eid]
                        mem.add(task, bs.contact, bs.trajectory, bs.scene, category=bs.category,
                                object_id=bs.object_id, split="seen_instance", part=bs.part, origin="bench",
                                entry_id=eid)
                mems[key] = mem
            return mems[key]

        pipes = build_pipelines(pipelines)
        rows: list[dict[str, Any]] = []
        for pl, split, c, s, p, ns in jobs:
            bar.set_postfix_str(f"{pl} {c}-{s}")
            bs = src.source(pl).get(split, c, s, p, ns)
            rng = np.random.default_rng([int(ns), ROBUST_MEMORY_SALT])
            for mname in memories:
                ids = memory_ids(mname, bs.object_id, train, others, rng)
                if ids is None:
                    continue
                mem = memory_of(ids)
                for name, pipe in pipes.items():
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        res = pipe.transfer(bs.scene, task, memory=mem)
                    w, dt, nearest = wrong_part(res.c3d, bs.parts, bs.part)
                    rows.append({
                        "pipeline": name, "memory": mname, "placement": pl, "split": split, "object": bs.object_id,
                        "part": p, "noise_seed": ns, "memory_entries": len(ids),
                        "source": res.source.id, "source_object": res.source.object_id,
                        "same_instance": res.source.object_id == bs.object_id,
                        "retrieval_top": [(r.entry.object_id, round(r.score, 4)) for r in res.retrieved[:3]],
                        "wrong_part": bool(w), "target_dist_cm": round(dt * 100, 2), "nearest_part": nearest,
                        "ambiguous": bool(getattr(res, "ambiguous", False)),
                        "contact_err_cm": float(np.linalg.norm(res.c3d - bs.contact)) * 100,
                        "part_choice": res.info.get("part_choice", {}), "candidates": candidate_rows(res, bs),
                    })
            bar.update(1)
        bar.close()
    finally:
        src.close()
        shutil.rmtree(root, ignore_errors=True)
    return {"task": task, "set": set_name, "placements": list(placements), "memories": list(memories),
            "poses": poses, "unseen_instances": unseen, "workspace": WORKSPACE.__dict__,
            "pipelines": {n: p.describe() for n, p in pipes.items()}, "memory_entries": {
                "train": [t[0] for t in train], "others": [t[0] for t in others]},
            "summary": summarize(rows), "per_scene": rows, "wall_s": time.time() - t0}


def robustness_table(res: dict[str, Any]) -> str:
    """Text summary: wrong-part rate [Wilson 95 %] per pipeline and memory, per placement, and overall."""
    lines = [f"{res['task']} robustness, set {res['set']}: wrong part k/n [95% Wilson]"]

    def fmt(d):
        lo, hi = d["wrong_part_wilson95"]
        return f"{d['wrong_part']:3d}/{d['n']:<4d} [{100 * lo:4.1f},{100 * hi:5.1f}]%"

    for pipe, d in res["summary"].items():
        lines.append(f"  {pipe}: all {fmt(d['all'])}   same-instance memories {fmt(d['same_instance_memories'])}")
        for m, x in d["per_memory"].items():
            lines.append(f"    memory {m:15s} {fmt(x)}")
        for p, x in d["per_placement"].items():
            lines.append(f"    placement {p:12s} {fmt(x)}")
    return "\n".join(lines)
