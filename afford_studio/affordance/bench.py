"""Affordance-transfer benchmark: memory from the training instances, transfer into seen instances (new
poses), unseen instances and unseen categories, errors against the catalog's ground truth.

Scenes come straight from the task definitions (``afford_studio.sim.tasks``): one ``TaskEnv`` per object,
``reset(noise_seed)`` per pose, so no demonstration collection is needed. ``seed`` picks the poses and, for
seed != 0, other instances of the unseen splits' categories (object seeds shifted by 1000 * seed); seed 0 is
the catalog's own split table. A ``cache`` folder keeps rendered scenes (scene folder + ground truth) so that
re-runs only re-run the transfer.

Metrics per split: n, contact_err_cm_median / _p90 (|c_T - c_GT|), traj_err_cm_mean (mean over waypoints of
|tau_T[i] - tau_GT[i]|, then over scenes), retrieval_same_category_rate / _same_instance_rate (of the chosen
source), timing_s per pipeline stage (mean). ``variants`` re-run the same scenes with other settings (paper
pipeline, no refinement, release scale, rigid frame transfer) for the with/without comparison.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from afford_studio.io import atomic_folder, atomic_write_json
from afford_studio.perception.rgbd import RGBDScene, load_scene, save_scene

log = logging.getLogger(__name__)

SPLITS = ("seen_instance", "unseen_instance", "unseen_category")
TARGETS_CM = {  # (median contact error, mean trajectory error)
    "seen_instance": (2.0, 3.0),
    "unseen_instance": (3.0, 5.0),
    "unseen_category": (5.0, 8.0),
}
# variants: name -> TransferPipeline keyword overrides
VARIANTS: dict[str, dict[str, Any]] = {
    "paper": {"refine": False, "rotation": "icp", "scale_mode": "none"},  # argmax match, ICP R, tau = R(.)+c
    "no_refine": {"refine": False},  # our dynamic part, the paper's static match
    "no_handle_cues": {"handle_cues": {}, "vote_k": 1},  # refinement on feature score only
    "no_world_prior": {"handle_cues": {"w_layout": 1.0}},
    "no_layout": {"handle_cues": {"w_world": 1.0}},
    "icp_rotation": {"rotation": "icp", "scale_mode": "none"},  # our static part, the paper's dynamic one
    "release_scale": {"rotation": "icp", "scale_mode": "part"},  # ... with the release's part-size scaling
    "frame_rigid": {"scale_mode": "none"},  # frame rotation without rebuilding the arc
}


@dataclass
class BenchScene:
    key: str
    split: str
    category: str
    seed: int
    part: str
    noise_seed: int
    scene: RGBDScene
    contact: np.ndarray
    trajectory: np.ndarray

    @property
    def object_id(self) -> str:
        return f"{self.category}-{self.seed}"


def bench_objects(task: str, seed: int = 0, instances: int = 5) -> dict[str, list[tuple[str, int, str]]]:
    """(category, object seed, part) per split. Training objects (memory + seen split) never change."""
    from afford_studio.assets.splits import target_part, task_splits

    table: dict[str, list[tuple[str, int, str]]] = {s: [] for s in SPLITS}
    for e in task_splits(task):
        table[e.split].append((e.category, e.seed, e.part))
    out = {"seen_instance": table["seen_instance"][:instances]}
    for split in ("unseen_instance", "unseen_category"):
        base = table[split]
        if seed == 0 and instances <= len(base):
            out[split] = base[:instances]
            continue
        objs: list[tuple[str, int, str]] = []
        k = 0
        while len(objs) < instances and k < 20 * instances:
            cat, s0, _ = base[k % len(base)]
            s = s0 + 1000 * seed + 37 * (k // len(base))
            k += 1
            try:
                part = target_part(task, cat, s)
            except Exception as exc:  # an instance without a graspable part of the task's kind
                log.info("skipping %s-%d: %s", cat, s, exc)
                continue
            objs.append((cat, s, part))
        out[split] = objs
    return out


class SceneSource:
    """Renders task scenes (one TaskEnv per object, kept for its poses), optionally cached on disk."""

    def __init__(self, task: str, level: str = "easy", cache: str | os.PathLike | None = None):
        self.task, self.level = task, level
        self.cache = Path(cache) if cache else None
        self._envs: dict[tuple[str, int, str], Any] = {}
        self._keep = None

    def _env(self, cat: str, seed: int, part: str):
        k = (cat, seed, part)
        if k not in self._envs:
            from afford_studio.assets.splits import CatalogEntry
            from afford_studio.sim.scene import SimScene
            from afford_studio.sim.tasks import TaskEnv

            if self._keep is None:
                # a live scene keeps SAPIEN's renderer warm: without one every new scene's first frame
                # recompiles pipelines (~10 s on lavapipe)
                self._keep = SimScene()
                self._keep.capture()
            self._envs.clear()  # one object at a time
            self._envs[k] = TaskEnv(self.task, CatalogEntry(self.task, cat, seed, "bench", part), level=self.level)
        return self._envs[k]

    def get(self, split: str, cat: str, seed: int, part: str, noise_seed: int) -> BenchScene:
        key = f"{self.task}-{self.level}-{cat}-{seed}-{part}-{noise_seed}"
        folder = self.cache / key if self.cache else None
        if folder is not None and (folder / "gt.json").is_file():
            try:
                gt = json.loads((folder / "gt.json").read_text())
                sc = load_scene(folder / "scene")
                return BenchScene(key, split, cat, seed, part, noise_seed, sc, np.asarray(gt["contact"]),
                                  np.asarray(gt["trajectory"]))
            except Exception as exc:
                log.warning("re-rendering %s (cache unreadable: %s)", key, exc)
        env = self._env(cat, seed, part)
        env.reset(seed=noise_seed)
        sc = env.capture()
        bs = BenchScene(key, split, cat, seed, part, noise_seed, sc, env.gt_contact(), env.gt_trajectory())
        if folder is not None:
            with atomic_folder(folder) as tmp:
                save_scene(sc, tmp / "scene")
                atomic_write_json(tmp / "gt.json", {"contact": bs.contact, "trajectory": bs.trajectory})
            bs.scene = load_scene(folder / "scene")  # what a cached re-run will see (depth quantised to 1 mm)
        return bs

    def close(self):
        self._envs.clear()
        self._keep = None


def _metrics(rows: list[dict]) -> dict[str, Any]:
    if not rows:
        return {"n": 0}
    ce = np.array([r["contact_err_cm"] for r in rows])
    te = np.array([r["traj_err_cm"] for r in rows])
    timing: dict[str, float] = {}
    for r in rows:
        for k, v in r["timings"].items():
            timing.setdefault(k, []).append(v)  # type: ignore[arg-type]
    return {
        "n": len(rows),
        "contact_err_cm_median": float(np.median(ce)),
        "contact_err_cm_p90": float(np.percentile(ce, 90)),
        "contact_err_cm_mean": float(np.mean(ce)),
        "traj_err_cm_mean": float(np.mean(te)),
        "traj_err_cm_median": float(np.median(te)),
        "retrieval_same_category_rate": float(np.mean([r["same_category"] for r in rows])),
        "retrieval_same_instance_rate": float(np.mean([r["same_instance"] for r in rows])),
        "timing_s": {k: float(np.mean(v)) for k, v in timing.items()},
    }


def _row(bs: BenchScene, res) -> dict[str, Any]:
    ce = float(np.linalg.norm(res.c3d - bs.contact)) * 100
    n = min(len(res.tau), len(bs.trajectory))
    te = float(np.mean(np.linalg.norm(res.tau[:n] - bs.trajectory[:n], axis=1))) * 100
    return {
        "key": bs.key, "split": bs.split, "object": bs.object_id, "category": bs.category,
        "noise_seed": bs.noise_seed, "source": res.source.id, "source_object": res.source.object_id,
        "source_category": res.source.category, "same_category": res.source.category == bs.category,
        "same_instance": res.source.object_id == bs.object_id,
        "retrieval_top": [(r.entry.object_id, round(r.score, 4)) for r in res.retrieved[:3]],
        "contact_err_cm": ce, "traj_err_cm": te, "fitness": float(res.fitness), "scale": float(res.scale),
        "rotation_deg": float(np.degrees(np.arccos(np.clip((np.trace(res.R) - 1) / 2, -1, 1)))),
        "refined": bool(res.static.refined) if res.static is not None else False,
        "timings": {k: float(v) for k, v in res.timings.items()},
    }


def run_transfer_bench(task: str, seed: int = 0, instances: int = 5, poses: int = 2, memory_poses: int = 2,
                       level: str = "easy", cache: str | os.PathLike | None = None, variants: bool = True,
                       progress: bool = True, pipeline_kwargs: dict[str, Any] | None = None,
                       memory_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """Run the benchmark (see module doc) and return the result dict (what ``transfer-bench`` writes)."""
    from tqdm import tqdm

    from afford_studio.affordance.memory import AffordanceMemory
    from afford_studio.affordance.pipeline import TransferPipeline
    from afford_studio.assets.splits import normalize_task

    task = normalize_task(task)
    t_start = time.time()
    objs = bench_objects(task, seed, instances)
    src = SceneSource(task, level, cache)
    # ---------------------------------------------------------------- memory from the training instances
    tmp_mem = None
    if memory_dir is None:
        import tempfile

        tmp_mem = tempfile.mkdtemp(prefix="afford-bench-mem-")
        memory_dir = tmp_mem
    elif Path(memory_dir).exists():
        from afford_studio.affordance.memory import check_memory_output

        check_memory_output(Path(memory_dir), append=False)  # never delete a folder that is not a memory
        shutil.rmtree(memory_dir)
    mem = AffordanceMemory(memory_dir)
    # noise seeds: distinct per (split, object, pose) so that no two scenes share a placement draw
    jobs_mem = [(c, s, p, 100_000 + 1000 * seed + 10 * i + j) for i, (c, s, p) in enumerate(objs["seen_instance"])
                for j in range(memory_poses)]
    jobs = [(split, c, s, p, 1000 * seed + 200 * k + 10 * i + j) for k, split in enumerate(SPLITS)
            for i, (c, s, p) in enumerate(objs[split]) for j in range(poses)]
    bar = tqdm(total=len(jobs_mem) + len(jobs), desc=f"transfer-bench {task} seed {seed}", disable=not progress,
               unit="scene")
    with mem.batch():
        for c, s, p, ns in jobs_mem:
            bar.set_postfix_str(f"memory {c}-{s}")
            bs = src.get("memory", c, s, p, ns)
            mem.add(task, bs.contact, bs.trajectory, bs.scene, category=c, object_id=bs.object_id,
                    split="seen_instance", part=p, origin="bench", entry_id=f"{task}-{c}-{s}-{ns}",
                    meta={"noise_seed": ns, "level": level})
            bar.update(1)
    kw = dict(pipeline_kwargs or {})
    enc_spec, dense_spec = kw.pop("encoder", None), kw.pop("featurizer", None)
    pipe = TransferPipeline(mem, encoder=enc_spec, featurizer=dense_spec, **kw)
    pipe.warm_up(mem, task)
    pipes = {"default": pipe}
    if variants:
        for name, over in VARIANTS.items():
            pipes[name] = TransferPipeline(mem, encoder=pipe.encoder, featurizer=pipe.static.featurizer,
                                           **{**kw, **over})
    rows: dict[str, list[dict]] = {name: [] for name in pipes}
    for split, c, s, p, ns in jobs:
        bar.set_postfix_str(f"{split} {c}-{s}")
        bs = src.get(split, c, s, p, ns)
        for name, pp in pipes.items():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = pp.transfer(bs.scene, task)
            rows[name].append(_row(bs, res))
        bar.update(1)
    bar.close()
    src.close()
    out: dict[str, Any] = {
        "task": task, "seed": seed, "level": level, "instances": instances, "poses_per_instance": poses,
        "memory": {"entries": len(mem), "poses_per_instance": memory_poses,
                   "objects": [f"{c}-{s}" for c, s, _ in objs["seen_instance"]]},
        "objects": {k: [f"{c}-{s}:{p}" for c, s, p in v] for k, v in objs.items()},
        "pipeline": {**{k: str(v) for k, v in kw.items()}, "rotation": pipe.rotation, "scale_mode": pipe.scale_mode,
                     "refine": pipe.static.refiner is not None, "encoder": pipe.encoder.name,
                     "dense": pipe.static.featurizer.name, "vote_k": pipe.vote_k,
                     "handle_cues": None if pipe.static.refiner is None else
                     {k: getattr(pipe.static.refiner, k) for k in ("w_layout", "w_axis", "w_world", "world_sigma")}},
        "targets_cm": {k: {"contact_median": v[0], "traj_mean": v[1]} for k, v in TARGETS_CM.items()},
        "splits": {}, "meets_targets": {}, "variants": {},
    }
    for split in SPLITS:
        m = _metrics([r for r in rows["default"] if r["split"] == split])
        out["splits"][split] = m
        if m["n"]:
            tc, tt = TARGETS_CM[split]
            out["meets_targets"][split] = bool(m["contact_err_cm_median"] <= tc and m["traj_err_cm_mean"] <= tt)
    for name in pipes:
        if name == "default":
            continue
        out["variants"][name] = {"settings": VARIANTS[name],
                                 **{split: _metrics([r for r in rows[name] if r["split"] == split]) for split in SPLITS}}
    out["per_scene"] = rows["default"]
    out["wall_s"] = time.time() - t_start
    if tmp_mem:
        shutil.rmtree(tmp_mem, ignore_errors=True)
    return out


def summary_table(res: dict[str, Any]) -> str:
    lines = [f"{res['task']} seed {res['seed']} ({res['level']}), memory {res['memory']['entries']} entries"]
    lines.append(f"{'':22s} {'n':>3s} {'c_med':>6s} {'c_p90':>6s} {'tau':>6s} {'samecat':>7s}")
    def fmt(name, m):
        return (f"{name:22s} {m['n']:3d} {m['contact_err_cm_median']:6.2f} {m['contact_err_cm_p90']:6.2f} "
                f"{m['traj_err_cm_mean']:6.2f} {m['retrieval_same_category_rate']:7.2f}")
    for split, m in res["splits"].items():
        if m.get("n"):
            lines.append(fmt(split, m) + ("  ok" if res["meets_targets"].get(split) else "  MISS"))
    for vname, v in res.get("variants", {}).items():
        for split in SPLITS:
            if v.get(split, {}).get("n"):
                lines.append(fmt(f"  {vname}:{split[:8]}", v[split]))
    t = res["splits"]["seen_instance"].get("timing_s", {})
    lines.append("timing (s, mean): " + ", ".join(f"{k} {v:.3f}" for k, v in t.items()))
    return "\n".join(lines)
