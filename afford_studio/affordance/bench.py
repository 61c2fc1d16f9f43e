"""Affordance-transfer benchmark: memory from the training instances, transfer into seen instances (new
poses), unseen instances and unseen categories, errors against the catalog's ground truth.

Protocol (``set_name``): two disjoint, documented seed ranges. Tune on ``"dev"``, report on ``"test"``.

==========  ========================  ======================================  =======================
set         object seeds (new objs)   pose (noise) seeds of the bench scenes  memory pose seeds
==========  ========================  ======================================  =======================
dev         10000-10999               1,000,000-1,099,999                     100,000+ (both sets)
test        20000-20999               2,000,000-2,099,999                     100,000+ (both sets)
==========  ========================  ======================================  =======================

Per split and task: ``seen_instance`` = the 5 training objects x 6 new poses (30 scenes);
``unseen_instance`` = 15 new instances of the training categories x 2 poses (30); ``unseen_category`` = 15
new instances of the task's unseen categories x 2 poses (30), instances from ``splits.benchmark_instances``.
The memory is always the 5 training objects x ``memory_poses`` poses (seeds 100,000+; no bench scene shares
one). ``set_name=None`` keeps the older ad-hoc protocol (``seed``: 0 = the split table, else shifted seeds).

Ground truth: the task's designated part (``splits.target_part``: the most reachable handle of the task's
kind). The task places that part's handle in front of the robot (world y = 0 up to the object noise), so the
designated part is observable in the scene; the transfer is asked for it (see docs/experiments.md, "Affordance transfer": the part that
corresponds to the source's part by layout rank can be another one, e.g. on a 2-column front the twin
drawers tie in reachability and the task centres one of them).

Metrics per split (``_metrics``): n; ``wrong_part_rate`` (the contact is nearer another movable part's handle
box than the target's, or more than 5 cm from the target's handle box) with a 95 % Wilson interval;
contact error median / p90 / mean (|c_T - c_GT|, cm); trajectory error mean / median (mean over waypoints of
|tau_T[i] - tau_GT[i]|, cm); retrieval same-category / same-instance rate of the chosen source; ``ambiguous``
rate; per-stage time (mean, median, s). ``contact_histogram_png`` draws the contact errors per split.
A ``cache`` folder keeps the rendered first frames per (task, level, object, part, pose) with the ground
truth of every part, resumably (each scene folder is written atomically).

Corrections (``overrides=True``, ``transfer-bench --overrides``): after each scene's transfer, a chain of three
clicks like a studio user's -- the ground-truth contact's pixel (``gt``), a seeded random point of the object
(``random``), a pixel 0-6 px from the ground truth's (``near_gt``) -- each corrected by ``override()`` with the
full registration (``full``, the first transfer's) and with each given ``CorrectionSettings`` (``fast`` = the
pipeline's), every mode along its own chain (``TransferResult.branch``) so no mode sees another's cached
registrations. ``override_metrics``: per split and mode, contact and trajectory error against the ground
truth on the ``gt`` / ``near_gt`` clicks, the paired difference to ``full`` (mean, 95 % bootstrap interval),
the trajectory and rotation deviation from ``full`` on every click, the override time, and which
registration path ran; a second ``full`` run of every click gives the noise floor of both (open3d's random
subsampling of the source part and near-tied ICP starts make ``full`` differ from itself).
"""

from __future__ import annotations

import logging
import os
import shutil
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from afford_studio.assets.splits import SPLITS
from afford_studio.io import atomic_folder, atomic_write_json
from afford_studio.perception.rgbd import RGBDScene, load_scene, save_scene
from afford_studio.tasks import get_task
from afford_studio.stats import wilson_interval

log = logging.getLogger(__name__)

TARGETS_CM = {  # (median contact error, mean trajectory error)
    "seen_instance": (2.0, 3.0),
    "unseen_instance": (3.0, 5.0),
    "unseen_category": (5.0, 8.0),
}
WRONG_PART_TARGET = 0.05
WRONG_PART_DIST_M = 0.05  # a contact further than this from the target's handle box is on the wrong part
# pose (noise) seed bases of the bench scenes per set; object seeds live in splits.BENCH_OBJECT_SEEDS
NOISE_SEED_BASE = {"dev": 1_000_000, "test": 2_000_000}
MEMORY_NOISE_BASE = 100_000
SET_POSES = {"seen_instance": 6, "unseen_instance": 2, "unseen_category": 2}
SET_INSTANCES = 15
CACHE_VERSION = 2  # scene folders carry every part's ground truth since version 2
# variants: name -> TransferPipeline keyword overrides
VARIANTS: dict[str, dict[str, Any]] = {
    "paper": {"refine": False, "rotation": "icp", "scale_mode": "none"},  # argmax match, ICP R, tau = R(.)+c
    "no_refine": {"refine": False},  # our dynamic part, the paper's static match
    "feature_only": {"part_choice": "feature"},
    "legacy": {"part_choice": "legacy"},  # the earlier handle cues (feature + panel layout + spatial prior)  # the handle holding the best feature match (no part reasoning)
    "parts_vote": {"part_choice": "parts"},  # descriptions voted over the top 3 sources + the spatial prior
    "no_world": {"part_choice": "parts", "part_weights": {"world": 0.0}},  # ... without the spatial prior
    "no_description": {"part_choice": "parts", "part_weights": {"describe": 0.0}},  # ... without the descriptions
    "structure_no_feature": {"structure_feature": 0.0},  # structural choice without the dense-feature term
    "structure_score_tie": {"tie_break": "score"},  # mirror twins broken by the dense features, not the task
    "structure_no_placement": {"placement": 0.0},  # structural choice without the task-placement prior
    "structure_door_gate": {"placement_gate": True},  # door tasks: no prior for centred-handle candidates
    "partial_bar_relative": {"partial_bar": "relative"},  # a partly hidden source bar's fraction kept (earlier rule)
    "icp_rotation": {"rotation": "icp", "scale_mode": "none"},  # our static part, the paper's dynamic one
    "release_scale": {"rotation": "icp", "scale_mode": "part"},  # ... with the release's part-size scaling
    "frame_rigid": {"scale_mode": "none"},  # frame rotation without rebuilding the arc
}


@dataclass
class PartTruth:
    """Ground truth of one movable part with a handle, world frame at this scene's object pose."""

    name: str
    kind: str  # "door" | "drawer"
    handle_center: np.ndarray  # (3,)
    handle_rotation: np.ndarray  # (3, 3) columns = box axes
    handle_size: np.ndarray  # (3,) full box extents
    contact: np.ndarray  # (3,)

    def distance(self, p: np.ndarray) -> float:
        """Distance from ``p`` (3,) to the handle box (0 inside)."""
        local = (np.asarray(p, dtype=np.float64) - self.handle_center) @ self.handle_rotation
        out = np.maximum(np.abs(local) - self.handle_size / 2, 0.0)
        return float(np.linalg.norm(out))

    def to_json(self) -> dict:
        return {"name": self.name, "kind": self.kind, "handle_center": self.handle_center.tolist(),
                "handle_rotation": self.handle_rotation.tolist(), "handle_size": self.handle_size.tolist(),
                "contact": self.contact.tolist()}

    @staticmethod
    def from_json(d: dict) -> "PartTruth":
        return PartTruth(d["name"], d["kind"], np.asarray(d["handle_center"], float),
                         np.asarray(d["handle_rotation"], float), np.asarray(d["handle_size"], float),
                         np.asarray(d["contact"], float))


@dataclass
class BenchScene:
    key: str
    split: str
    category: str
    seed: int
    part: str
    noise_seed: int
    scene: RGBDScene
    contact: np.ndarray  # (3,) world
    trajectory: np.ndarray  # (N, 3) world
    parts: list[PartTruth] = field(default_factory=list)  # every movable part with a handle

    @property
    def object_id(self) -> str:
        return f"{self.category}-{self.seed}"


def part_truths(asset, object_pose: np.ndarray, openings: dict[str, float] | None = None) -> list[PartTruth]:
    """World ground truth of every part of ``asset`` at ``object_pose`` (4, 4), each part at its opening in
    ``openings`` (joint units from closed; a part not named is closed): a task whose part starts open
    (CloseDrawer) is judged against the handle where it is, not where it would be closed."""
    out = []
    for p in asset.parts.values():
        M = np.asarray(object_pose) @ p.motion(float((openings or {}).get(p.name, 0.0)))
        R, t = M[:3, :3], M[:3, 3]
        h = p.handle
        out.append(PartTruth(p.name, p.kind, R @ np.asarray(h.center) + t, R @ np.asarray(h.rotation),
                             np.asarray(h.size, float), R @ np.asarray(p.contact) + t))
    return out


def wrong_part(contact: np.ndarray, parts: list[PartTruth], target: str,
               max_dist: float = WRONG_PART_DIST_M) -> tuple[bool, float, str | None]:
    """(wrong, distance to the target's handle box, the part whose handle box is nearest ``contact``).

    Wrong when another part's handle box is nearer than the target's, or the target's is further than
    ``max_dist``."""
    d = {p.name: p.distance(contact) for p in parts}
    if target not in d:
        raise KeyError(f"target part {target!r} not among the parts {sorted(d)}")
    nearest = min(d, key=d.get) if d else None
    dt = d[target]
    others = [v for k, v in d.items() if k != target]
    return bool(dt > max_dist or (others and min(others) < dt)), dt, nearest


def bench_objects(task: str, seed: int = 0, instances: int = 5,
                  set_name: str | None = None) -> dict[str, list[tuple[str, int, str]]]:
    """(category, object seed, part) per split. Training objects (memory + seen split) never change.

    With ``set_name`` ("dev" | "test"): ``instances`` new objects per unseen split from
    ``splits.benchmark_instances``; otherwise the older protocol (``seed`` 0 = the split table)."""
    from afford_studio.assets.splits import benchmark_instances, target_part, task_splits

    if set_name is not None:
        return {s: [(e.category, e.seed, e.part) for e in benchmark_instances(task, s, set_name, instances)]
                for s in SPLITS}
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


def bench_jobs(task: str, seed: int = 0, instances: int = 5, poses: int = 2, memory_poses: int = 2,
               set_name: str | None = None):
    """(objects per split, memory jobs (cat, seed, part, noise seed), scene jobs (split, cat, seed, part,
    noise seed)) of one benchmark run. No two scenes share a pose draw."""
    objs = bench_objects(task, seed, SET_INSTANCES if set_name and instances is None else instances, set_name)
    mseed = 0 if set_name is not None else seed  # the memory is the same for dev and test
    jobs_mem = [(c, s, p, MEMORY_NOISE_BASE + 1000 * mseed + 10 * i + j)
                for i, (c, s, p) in enumerate(objs["seen_instance"]) for j in range(memory_poses)]
    jobs = []
    for k, split in enumerate(SPLITS):
        n_pose = SET_POSES[split] if set_name is not None else poses
        base = NOISE_SEED_BASE[set_name] if set_name is not None else 1000 * seed
        for i, (c, s, p) in enumerate(objs[split]):
            for j in range(n_pose):
                jobs.append((split, c, s, p, base + (10_000 if set_name else 200) * k + 10 * i + j))
    return objs, jobs_mem, jobs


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
            for env in self._envs.values():
                env.close()
            self._envs.clear()  # one object at a time
            self._envs[k] = TaskEnv(self.task, CatalogEntry(self.task, cat, seed, "bench", part), level=self.level)
        return self._envs[k]

    def key(self, cat: str, seed: int, part: str, noise_seed: int) -> str:
        return f"v{CACHE_VERSION}-{self.task}-{self.level}-{cat}-{seed}-{part}-{noise_seed}"

    def cached(self, cat: str, seed: int, part: str, noise_seed: int) -> bool:
        return self.cache is not None and (self.cache / self.key(cat, seed, part, noise_seed) / "gt.json").is_file()

    def get(self, split: str, cat: str, seed: int, part: str, noise_seed: int) -> BenchScene:
        key = self.key(cat, seed, part, noise_seed)
        folder = self.cache / key if self.cache else None
        if folder is not None and (folder / "gt.json").is_file():
            try:
                from afford_studio.errors import load_json_file

                gt = load_json_file(folder / "gt.json")  # bounded: a huge or endless file is not read
                if "openings" not in gt and get_task(self.task).goal != "open":
                    raise ValueError("written before part openings were recorded")
                sc = load_scene(folder / "scene")
                return BenchScene(key, split, cat, seed, part, noise_seed, sc, np.asarray(gt["contact"]),
                                  np.asarray(gt["trajectory"]), [PartTruth.from_json(d) for d in gt["parts"]])
            except Exception as exc:
                log.warning("re-rendering %s (cache unreadable: %s)", key, exc)
        env = self._env(cat, seed, part)
        env.reset(seed=noise_seed)
        self.place(env, noise_seed)
        sc = env.capture()
        openings = {part: env.part_opening()}  # the target part may start open (a "close" task)
        bs = BenchScene(key, split, cat, seed, part, noise_seed, sc, env.gt_contact(), env.gt_trajectory(),
                        part_truths(env.asset, env.object_pose, openings))
        if folder is not None:
            gt = {"contact": bs.contact.tolist(), "trajectory": bs.trajectory.tolist(),
                  "parts": [p.to_json() for p in bs.parts], "object_pose": np.asarray(env.object_pose).tolist(),
                  "openings": openings}
            with atomic_folder(folder) as tmp:
                save_scene(sc, Path(tmp) / "scene")
                atomic_write_json(Path(tmp) / "gt.json", gt)
            bs.scene = load_scene(folder / "scene")  # what a cached re-run will see (depth quantised to 1 mm)
        return bs

    def place(self, env, noise_seed: int) -> None:
        """Hook after ``env.reset``: move the object further (a subclass's placement); none here."""

    def close(self):
        for env in self._envs.values():
            env.close()
        self._envs.clear()
        self._keep = None


def build_pipelines(pipelines: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """name -> ``TransferPipeline`` from name -> keywords; the first one's models (encoder, dense features)
    are shared by the others."""
    from afford_studio.affordance.pipeline import TransferPipeline

    out: dict[str, Any] = {}
    for name, kw in pipelines.items():
        if not out:
            out[name] = TransferPipeline(None, **kw)
        else:
            first = next(iter(out.values()))
            out[name] = TransferPipeline(None, encoder=first.encoder, featurizer=first.static.featurizer, **kw)
    return out


def _metrics(rows: list[dict]) -> dict[str, Any]:
    if not rows:
        return {"n": 0}
    ce = np.array([r["contact_err_cm"] for r in rows])
    te = np.array([r["traj_err_cm"] for r in rows])
    wrong = [r["wrong_part"] for r in rows if r.get("wrong_part") is not None]
    timing: dict[str, list[float]] = {}
    for r in rows:
        for k, v in r["timings"].items():
            timing.setdefault(k, []).append(v)
    m: dict[str, Any] = {
        "n": len(rows),
        "contact_err_cm_median": float(np.median(ce)),
        "contact_err_cm_p90": float(np.percentile(ce, 90)),
        "contact_err_cm_mean": float(np.mean(ce)),
        "traj_err_cm_mean": float(np.mean(te)),
        "traj_err_cm_median": float(np.median(te)),
        "retrieval_same_category_rate": float(np.mean([r["same_category"] for r in rows])),
        "retrieval_same_instance_rate": float(np.mean([r["same_instance"] for r in rows])),
        "ambiguous_rate": float(np.mean([bool(r.get("ambiguous")) for r in rows])),
        "timing_s": {k: float(np.mean(v)) for k, v in timing.items()},
        "timing_s_median": {k: float(np.median(v)) for k, v in timing.items()},
    }
    if wrong:
        k = int(np.sum(wrong))
        m["wrong_part"] = k
        m["wrong_part_rate"] = k / len(wrong)
        m["wrong_part_wilson95"] = list(wilson_interval(k, len(wrong)))
    return m


def meets_targets(split: str, m: dict[str, Any]) -> bool:
    tc, tt = TARGETS_CM[split]
    return bool(m.get("n") and m["contact_err_cm_median"] <= tc and m["traj_err_cm_mean"] <= tt
                and m.get("wrong_part_rate", 0.0) <= WRONG_PART_TARGET)


def candidate_rows(res, bs: BenchScene) -> list[dict[str, Any]]:
    """The part choice's candidates of one transfer, best first, each with its score terms and whether it is
    the scene's target part."""
    out = []
    for c in getattr(res, "candidates", []) or []:
        w, dt, nearest = wrong_part(c.contact, bs.parts, bs.part)
        out.append({"part_id": c.part_id, "score": round(float(c.score), 4), "terms": c.terms,
                    "description": c.description, "right_part": not w, "nearest_part": nearest,
                    "target_dist_cm": round(dt * 100, 2)})
    return out



def _row(bs: BenchScene, res) -> dict[str, Any]:
    ce = float(np.linalg.norm(res.c3d - bs.contact)) * 100
    n = min(len(res.tau), len(bs.trajectory))
    te = float(np.mean(np.linalg.norm(res.tau[:n] - bs.trajectory[:n], axis=1))) * 100
    row = {
        "key": bs.key, "split": bs.split, "object": bs.object_id, "category": bs.category, "part": bs.part,
        "noise_seed": bs.noise_seed, "source": res.source.id, "source_object": res.source.object_id,
        "source_category": res.source.category, "same_category": res.source.category == bs.category,
        "same_instance": res.source.object_id == bs.object_id,
        "retrieval_top": [(r.entry.object_id, round(r.score, 4)) for r in res.retrieved[:3]],
        "contact_err_cm": ce, "traj_err_cm": te, "fitness": float(res.fitness), "scale": float(res.scale),
        "rotation_deg": float(np.degrees(np.arccos(np.clip((np.trace(res.R) - 1) / 2, -1, 1)))),
        "refined": bool(res.static.refined) if res.static is not None else False,
        "ambiguous": bool(getattr(res, "ambiguous", False)),
        "n_candidates": len(getattr(res, "candidates", []) or []),
        "timings": {k: float(v) for k, v in res.timings.items()},
    }
    if bs.parts:
        w, dt, nearest = wrong_part(res.c3d, bs.parts, bs.part)
        row.update(wrong_part=w, target_handle_dist_cm=dt * 100, nearest_part=nearest,
                   part_choice=res.info.get("part_choice", {}), candidates=candidate_rows(res, bs))
    return row


OVERRIDE_CLICK_SALT = 16  # salt of the per-scene click stream of the correction benchmark


def override_clicks(bs: BenchScene, res) -> list[tuple[str, dict[str, Any]]]:
    """The correction benchmark's click chain on one scene (see module doc): (kind, ``override`` keywords)."""
    sc = bs.scene
    rng = np.random.default_rng([int(bs.noise_seed), OVERRIDE_CLICK_SALT])
    obj = sc.point_cloud(np.asarray(res.object_mask, bool))
    gt = np.round(sc.world_to_pixel(bs.contact)).astype(int)
    near = np.clip(gt + rng.integers(-6, 7, 2), 0, [sc.width - 1, sc.height - 1])
    return [("gt", {"pixel": (int(gt[0]), int(gt[1]))}),
            ("random", {"contact": obj[rng.integers(len(obj))]}),
            ("near_gt", {"pixel": (int(near[0]), int(near[1]))})]


def override_rows(pipe, bs: BenchScene, res, corrections: dict[str, Any] | None = None,
                  repeat_full: bool = True) -> list[dict[str, Any]]:
    """One row per click of ``override_clicks``: per mode ("full" and each of ``corrections``, name ->
    ``CorrectionSettings``; default {"fast": the pipeline's}) its errors, time, registration path and
    deviation from "full"."""
    import time as _time

    from afford_studio.perception.pointcloud import rotation_angle_deg

    corrections = corrections if corrections is not None else {"fast": pipe.correction}
    modes: dict[str, Any] = {"full": "full", **corrections}
    chains = {m: res.branch() for m in modes}
    rows = []
    n_gt = len(bs.trajectory)
    for i, (kind, kw) in enumerate(override_clicks(bs, res)):
        out, row = {}, {"key": bs.key, "split": bs.split, "click": kind, "index": i, "modes": {}}
        prev_full = chains["full"]
        for m, corr in modes.items():  # interleaved: every mode sees the same load
            t = _time.perf_counter()
            o = pipe.override(chains[m], correction=corr, **kw)
            dt = _time.perf_counter() - t
            chains[m] = out[m] = o
            n = min(len(o.tau), n_gt)
            row["modes"][m] = {
                "contact_err_cm": float(np.linalg.norm(o.c3d - bs.contact)) * 100,
                "traj_err_cm": float(np.mean(np.linalg.norm(o.tau[:n] - bs.trajectory[:n], axis=1))) * 100,
                "time_s": dt, "icp_s": float(o.timings.get("icp", np.nan)), "fitness": float(o.fitness),
                "path": o.info.get("registration", {}).get("path", "full"), "rotation": o.info.get("rotation"),
            }
        f = out["full"]
        for m in corrections:
            o = out[m]
            n = min(len(o.tau), len(f.tau))
            row["modes"][m]["tau_dev_cm"] = float(np.mean(np.linalg.norm(o.tau[:n] - f.tau[:n], axis=1))) * 100
            row["modes"][m]["rot_dev_deg"] = rotation_angle_deg(np.asarray(o.R) @ np.asarray(f.R).T)
        if repeat_full:  # the same full correction again: how far "full" is from itself (its random subsampling)
            o = pipe.override(prev_full.branch(), correction="full", **kw)
            n = min(len(o.tau), len(f.tau))
            m = min(len(o.tau), n_gt)
            row["full_repeat"] = {"tau_dev_cm": float(np.mean(np.linalg.norm(o.tau[:n] - f.tau[:n], axis=1))) * 100,
                                  "rot_dev_deg": rotation_angle_deg(np.asarray(o.R) @ np.asarray(f.R).T),
                                  "traj_err_cm": float(np.mean(np.linalg.norm(o.tau[:m] - bs.trajectory[:m],
                                                                              axis=1))) * 100}
        rows.append(row)
    return rows


def _boot_mean_ci(x: np.ndarray, n_boot: int = 2000, seed: int = 0) -> list[float]:
    """95 % bootstrap interval of the mean of ``x`` (percentile method, seeded)."""
    x = np.asarray(x, dtype=np.float64)
    if len(x) < 2:
        return [float("nan"), float("nan")]
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), (n_boot, len(x)))].mean(axis=1)
    return [float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))]


def override_metrics(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per mode: errors on the ground-truth clicks, deviation from "full", times, paths (see module doc)."""
    if not rows:
        return {"n_clicks": 0}
    modes = list(rows[0]["modes"])
    gt_rows = [r for r in rows if r["click"] in ("gt", "near_gt")]
    out: dict[str, Any] = {"n_clicks": len(rows), "n_gt_clicks": len(gt_rows), "modes": {}}
    full_t = np.array([r["modes"]["full"]["time_s"] for r in rows])
    for m in modes:
        ce = np.array([r["modes"][m]["contact_err_cm"] for r in gt_rows])
        te = np.array([r["modes"][m]["traj_err_cm"] for r in gt_rows])
        tt = np.array([r["modes"][m]["time_s"] for r in rows])
        paths: dict[str, int] = {}
        for r in rows:
            paths[r["modes"][m]["path"]] = paths.get(r["modes"][m]["path"], 0) + 1
        d: dict[str, Any] = {
            "contact_err_cm_median": float(np.median(ce)) if len(ce) else None,
            "contact_err_cm_mean": float(np.mean(ce)) if len(ce) else None,
            "traj_err_cm_mean": float(np.mean(te)) if len(te) else None,
            "traj_err_cm_mean_ci95": _boot_mean_ci(te),
            "traj_err_cm_median": float(np.median(te)) if len(te) else None,
            "time_s_median": float(np.median(tt)), "time_s_p90": float(np.percentile(tt, 90)),
            "time_ratio_vs_full_median": float(np.median(tt / full_t)),
            "icp_s_median": float(np.nanmedian([r["modes"][m]["icp_s"] for r in rows])),
            "paths": paths,
        }
        if m != "full":
            te_f = np.array([r["modes"]["full"]["traj_err_cm"] for r in gt_rows])
            diff = te - te_f
            dev = np.array([r["modes"][m]["tau_dev_cm"] for r in rows])
            rot = np.array([r["modes"][m]["rot_dev_deg"] for r in rows])
            d.update({
                "traj_err_diff_vs_full_cm_mean": float(np.mean(diff)) if len(diff) else None,
                "traj_err_diff_vs_full_cm_ci95": _boot_mean_ci(diff),
                "tau_dev_vs_full_cm_median": float(np.median(dev)),
                "tau_dev_vs_full_cm_p90": float(np.percentile(dev, 90)),
                "tau_dev_vs_full_cm_max": float(np.max(dev)),
                "rot_dev_vs_full_deg_median": float(np.median(rot)),
                "rot_dev_vs_full_deg_p90": float(np.percentile(rot, 90)),
                "tau_dev_vs_full_cm_random_median": float(np.median([r["modes"][m]["tau_dev_cm"] for r in rows
                                                                      if r["click"] == "random"] or [np.nan])),
            })
        out["modes"][m] = d
    rep = [r["full_repeat"] for r in rows if "full_repeat" in r]
    if rep:
        dv = np.array([x["tau_dev_cm"] for x in rep])
        out["full_repeat"] = {"n": len(rep), "tau_dev_cm_median": float(np.median(dv)),
                              "tau_dev_cm_p90": float(np.percentile(dv, 90)), "tau_dev_cm_max": float(np.max(dv)),
                              "rot_dev_deg_median": float(np.median([x["rot_dev_deg"] for x in rep]))}
        rg = [r for r in gt_rows if "traj_err_cm" in r.get("full_repeat", {})]
        if rg:  # the paired difference of "full" to itself: the noise floor of the modes' differences
            diff = np.array([r["full_repeat"]["traj_err_cm"] - r["modes"]["full"]["traj_err_cm"] for r in rg])
            out["full_repeat"]["traj_err_diff_vs_full_cm_mean"] = float(np.mean(diff))
            out["full_repeat"]["traj_err_diff_vs_full_cm_ci95"] = _boot_mean_ci(diff)
    return out


def _memory_folder(memory_dir) -> tuple[str | os.PathLike, str | None]:
    """Where the benchmark's memory goes: ``memory_dir`` (an existing memory there is replaced, any other
    folder refused), or a new temp folder when None; and the temp folder to delete afterwards (or None)."""
    if memory_dir is None:
        import tempfile

        tmp_mem = tempfile.mkdtemp(prefix="afford-bench-mem-")
        return tmp_mem, tmp_mem
    if Path(memory_dir).exists():
        from afford_studio.affordance.memory import check_memory_output

        check_memory_output(Path(memory_dir), append=False)  # never delete a folder that is not a memory
        shutil.rmtree(memory_dir)
    return memory_dir, None


def _fill_memory(mem, task: str, level: str, src: "SceneSource", jobs_mem, bar) -> None:
    """Add the training instances' scenes (``jobs_mem``) to the benchmark's memory."""
    with mem.batch():
        for c, s, p, ns in jobs_mem:
            bar.set_postfix_str(f"memory {c}-{s}")
            bs = src.get("memory", c, s, p, ns)
            mem.add(task, bs.contact, bs.trajectory, bs.scene, category=c, object_id=bs.object_id,
                    split="seen_instance", part=p, origin="bench", entry_id=f"{task}-{c}-{s}-{ns}",
                    meta={"noise_seed": ns, "level": level})
            bar.update(1)


def _bench_pipelines(mem, task: str, variants: bool | list[str], pipeline_kwargs: dict[str, Any] | None, pipeline):
    """The default pipeline (``pipeline`` reused with ``mem``, or a new one from ``pipeline_kwargs``), warmed up,
    and one pipeline per requested variant sharing its models: ``{"default": ..., variant: ...}``."""
    from afford_studio.affordance.pipeline import TransferPipeline

    kw = dict(pipeline_kwargs or {})
    enc_spec, dense_spec = kw.pop("encoder", None), kw.pop("featurizer", None)
    if pipeline is not None:
        pipe = pipeline
        pipe.memory = mem
    else:
        pipe = TransferPipeline(mem, encoder=enc_spec, featurizer=dense_spec, **kw)
    pipe.warm_up(mem, task)
    pipes = {"default": pipe}
    names = list(VARIANTS) if variants is True else list(variants or [])
    for name in names:
        if name not in VARIANTS:
            raise ValueError(f"unknown variant {name!r}; choose from {sorted(VARIANTS)}")
        pipes[name] = TransferPipeline(mem, encoder=pipe.encoder, featurizer=pipe.static.featurizer,
                                       **{**kw, **VARIANTS[name]})
    return pipes


def _bench_report(out: dict[str, Any], pipes: dict, rows: dict[str, list[dict]], orows: dict[str, list[dict]],
                  overrides: bool) -> None:
    """Add the per-split metrics of the default pipeline and of each variant (and the correction benchmark's,
    with ``overrides``) and the per-scene rows to ``out``."""
    for split in SPLITS:
        m = _metrics([r for r in rows["default"] if r["split"] == split])
        out["splits"][split] = m
        if m["n"]:
            out["meets_targets"][split] = meets_targets(split, m)
    for name in pipes:
        if name == "default":
            continue
        out["variants"][name] = {"settings": VARIANTS[name],
                                 **{split: _metrics([r for r in rows[name] if r["split"] == split]) for split in SPLITS}}
    if overrides:
        out["overrides"] = {name: {split: override_metrics([r for r in orows[name] if r["split"] == split])
                                   for split in SPLITS} for name in pipes}
        out["overrides_all_splits"] = {name: override_metrics(orows[name]) for name in pipes}
        out["per_click"] = orows
        out["loadavg_end"] = list(os.getloadavg())
    out["per_scene"] = rows["default"]
    out["per_scene_variants"] = {k: v for k, v in rows.items() if k != "default"}


def run_transfer_bench(task: str, seed: int = 0, instances: int | None = 5, poses: int = 2, memory_poses: int = 2,
                       level: str = "easy", cache: str | os.PathLike | None = None,
                       variants: bool | list[str] = True, progress: bool = True,
                       pipeline_kwargs: dict[str, Any] | None = None,
                       memory_dir: str | os.PathLike | None = None, set_name: str | None = None,
                       pipeline=None, overrides: bool = False,
                       corrections: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run the benchmark (see module doc) and return the result dict (what ``transfer-bench`` writes).

    ``variants``: True = all of ``VARIANTS``, a list = those names, False = none. ``pipeline``: a built
    ``TransferPipeline`` to reuse (its models); its memory is replaced by this run's. ``overrides``: also the
    correction benchmark (module doc) for the default pipeline and each variant, the modes "full" and
    ``corrections`` (name -> ``CorrectionSettings``; default {"fast": each pipeline's own})."""
    from tqdm import tqdm

    from afford_studio.affordance.memory import AffordanceMemory
    from afford_studio.assets.splits import normalize_task

    task = normalize_task(task)
    if set_name is not None and set_name not in NOISE_SEED_BASE:
        raise ValueError(f"unknown seed set {set_name!r}; choose one of {sorted(NOISE_SEED_BASE)}")
    if set_name is not None and instances is None:
        instances = SET_INSTANCES
    t_start = time.time()
    objs, jobs_mem, jobs = bench_jobs(task, seed, instances or 5, poses, memory_poses, set_name)
    src = SceneSource(task, level, cache)
    memory_dir, tmp_mem = _memory_folder(memory_dir)
    mem = AffordanceMemory(memory_dir)
    bar = tqdm(total=len(jobs_mem) + len(jobs), desc=f"transfer-bench {task} {set_name or f'seed {seed}'} {level}",
               disable=not progress, unit="scene")
    _fill_memory(mem, task, level, src, jobs_mem, bar)
    pipes = _bench_pipelines(mem, task, variants, pipeline_kwargs, pipeline)
    pipe = pipes["default"]
    rows: dict[str, list[dict]] = {name: [] for name in pipes}
    orows: dict[str, list[dict]] = {name: [] for name in pipes}
    for split, c, s, p, ns in jobs:
        bar.set_postfix_str(f"{split} {c}-{s}")
        bs = src.get(split, c, s, p, ns)
        for name, pp in pipes.items():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = pp.transfer(bs.scene, task)
                if overrides:
                    orows[name] += override_rows(pp, bs, res, corrections)
            rows[name].append(_row(bs, res))
        bar.update(1)
    bar.close()
    src.close()
    out: dict[str, Any] = {
        "task": task, "set": set_name, "seed": seed, "level": level, "instances": instances,
        "poses_per_instance": {s: SET_POSES[s] for s in SPLITS} if set_name else poses,
        "memory": {"entries": len(mem), "poses_per_instance": memory_poses,
                   "objects": [f"{c}-{s}" for c, s, _ in objs["seen_instance"]]},
        "objects": {k: [f"{c}-{s}:{p}" for c, s, p in v] for k, v in objs.items()},
        "pipeline": pipe.describe(),
        "targets_cm": {k: {"contact_median": v[0], "traj_mean": v[1]} for k, v in TARGETS_CM.items()},
        "wrong_part_target": WRONG_PART_TARGET,
        "splits": {}, "meets_targets": {}, "variants": {},
    }
    _bench_report(out, pipes, rows, orows, overrides)
    out["wall_s"] = time.time() - t_start
    if tmp_mem:
        shutil.rmtree(tmp_mem, ignore_errors=True)
    return out


def _fmt_row(name: str, m: dict) -> str:
    wr = m.get("wrong_part_rate")
    wi = m.get("wrong_part_wilson95", [float("nan")] * 2)
    wtxt = f"{m.get('wrong_part', 0):3d}/{m['n']:<3d} [{wi[0]*100:4.1f},{wi[1]*100:5.1f}]%" if wr is not None else "-"
    return (f"{name:24s} {m['n']:3d} {m['contact_err_cm_median']:6.2f} {m['contact_err_cm_p90']:6.2f} "
            f"{m['traj_err_cm_mean']:6.2f} {m['retrieval_same_category_rate']:7.2f} {wtxt}")


def summary_table(res: dict[str, Any]) -> str:
    label = f"set {res['set']}" if res.get("set") else f"seed {res['seed']}"
    lines = [f"{res['task']} {label} ({res['level']}), memory {res['memory']['entries']} entries"]
    lines.append(f"{'':24s} {'n':>3s} {'c_med':>6s} {'c_p90':>6s} {'tau':>6s} {'samecat':>7s} wrong part [Wilson 95%]")
    for split, m in res["splits"].items():
        if m.get("n"):
            lines.append(_fmt_row(split, m) + ("  ok" if res["meets_targets"].get(split) else "  MISS"))
    for vname, v in res.get("variants", {}).items():
        for split in SPLITS:
            if v.get(split, {}).get("n"):
                lines.append(_fmt_row(f"  {vname}:{split[:8]}", v[split]))
    t = res["splits"]["seen_instance"].get("timing_s", {})
    lines.append("timing (s, mean): " + ", ".join(f"{k} {v:.3f}" for k, v in t.items()))
    return "\n".join(lines)


def _repeat_text(r: dict[str, Any]) -> str:
    nan = float("nan")
    ci = r.get("traj_err_diff_vs_full_cm_ci95", [nan, nan])
    return (f"rep  {r.get('traj_err_diff_vs_full_cm_mean', nan):+.2f} [{ci[0]:+.2f},{ci[1]:+.2f}] "
            f"dev {r.get('tau_dev_cm_median', nan):.2f}/{r.get('tau_dev_cm_p90', nan):.2f}")


def override_table(res: dict[str, Any]) -> str:
    """The correction benchmark's summary (``overrides`` of a result), one line per pipeline, split and mode."""
    if "overrides" not in res:
        return ""
    lines = [f"corrections ({res['task']}, set {res.get('set')}, {res['level']}): n gt+near_gt / all clicks; on the gt "
             f"clicks contact median, traj mean [95% CI], traj diff vs full, paired mean [95% CI] (cm); every click: tau "
             f"dev vs full median/p90 (cm; full: a second full run, the noise floor), time median (ms), paths"]
    for name, per in res["overrides"].items():
        for split in [*SPLITS, "all"]:
            o = res["overrides_all_splits"][name] if split == "all" else per[split]
            if not o.get("n_clicks"):
                continue
            for m, d in o["modes"].items():
                dev = (f"diff {d['traj_err_diff_vs_full_cm_mean']:+.2f} [{d['traj_err_diff_vs_full_cm_ci95'][0]:+.2f},"
                       f"{d['traj_err_diff_vs_full_cm_ci95'][1]:+.2f}] "
                       f"dev {d['tau_dev_vs_full_cm_median']:.2f}/{d['tau_dev_vs_full_cm_p90']:.2f}" if m != "full"
                       else _repeat_text(o.get("full_repeat", {})))
                ci = d["traj_err_cm_mean_ci95"]
                lines.append(f"  {name[:10]:10s} {split[:15]:15s} {m:8s} n {o['n_gt_clicks']:3d}/{o['n_clicks']:3d} "
                             f"c {d['contact_err_cm_median']:5.2f} tau {d['traj_err_cm_mean']:5.2f} [{ci[0]:5.2f},{ci[1]:5.2f}] "
                             f"{dev} t {1e3 * d['time_s_median']:5.0f} {d['paths']}")
    return "\n".join(lines)


def contact_histogram_png(results: list[dict[str, Any]], path: str | os.PathLike, max_cm: float = 50.0,
                          min_cm: float = 0.05) -> Path:
    """Histogram of contact errors per split (columns) and task (rows), one colour per level, log-spaced bins
    from ``min_cm`` to ``max_cm`` (errors outside go to the end bins); the dashed line is the split's
    median-contact target, the dotted one the 5 cm wrong-part distance. Written atomically."""
    import io as _io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from afford_studio.io import atomic_write_bytes

    tasks = sorted({r["task"] for r in results})
    fig, axes = plt.subplots(len(tasks), len(SPLITS), figsize=(4.2 * len(SPLITS), 2.8 * len(tasks)), squeeze=False)
    bins = np.geomspace(min_cm, max_cm, 31)
    colors = {"easy": "#4c72b0", "median": "#dd8452", "hard": "#c44e52", "none": "#55a868"}
    for i, task in enumerate(tasks):
        for j, split in enumerate(SPLITS):
            ax = axes[i, j]
            for r in results:
                if r["task"] != task:
                    continue
                ce = np.array([x["contact_err_cm"] for x in r["per_scene"] if x["split"] == split])
                if not len(ce):
                    continue
                m = r["splits"][split]
                lab = f"{r['level']} (n={len(ce)}, med {np.median(ce):.2f}, wrong {m.get('wrong_part', 0)})"
                ax.hist(np.clip(ce, min_cm * 1.001, max_cm * 0.999), bins=bins, histtype="step", lw=1.5,
                        color=colors.get(r["level"], None), label=lab)
            ax.axvline(TARGETS_CM[split][0], ls="--", color="k", lw=0.8)
            ax.axvline(WRONG_PART_DIST_M * 100, ls=":", color="gray", lw=0.8)
            ax.set_xscale("log")
            ax.set_title(f"{task} · {split.replace('_', ' ')}", fontsize=9)
            ax.set_xlabel("contact error |c_T - c_GT| (cm)", fontsize=8)
            ax.set_ylabel("scenes", fontsize=8)
            ax.legend(fontsize=6.5)
    sets = sorted({str(r.get("set")) for r in results})
    fig.suptitle(f"transfer-bench contact error, set {'/'.join(sets)}", fontsize=10)
    fig.tight_layout()
    buf = _io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(Path(path), buf.getvalue())
