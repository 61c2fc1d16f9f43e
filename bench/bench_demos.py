"""Demo throughput (demos per minute with K workers, old path vs new path, and a profile of one demo) and
expert success rates per noise level.

Run:
  .venv/bin/python bench/bench_demos.py timing  [--task PullDrawer] [--episodes 8] [--workers 2] [--n-points 512]
                                                [--width 640 --height 480] [--obs-width 320 --obs-height 240]
  .venv/bin/python bench/bench_demos.py success [--task OpenDoor] [--split train] [--levels easy median hard] [--per-object 10]
  add --json OUT to either. Numbers only; nothing is asserted (the machines are shared and noisy).

``timing`` runs ``collect_demos`` itself into temporary stores (a rendered point cloud every control step).
Old path = ``fast=False``: each attempt builds its scene from nothing and renders clouds with the 640x480
capture camera (the collector before this change kept one scene per object and worker, so its real cost
lay between the two rows); new path = the default: a kept renderer per worker and a 320x240 depth-only
observation camera.
``success`` runs the expert physics-only (its actions do not depend on rendering) and counts task
successes per level, which is what decides which demos ``collect`` keeps.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from afford_studio.assets.splits import TASKS


def timing(args) -> dict:
    """Demos per minute through ``collect_demos`` itself (``--workers`` spawn workers, start-up included),
    old path vs new path on the same attempts, plus a cProfile table of one demo of each path."""
    import os
    import tempfile

    from afford_studio.assets.splits import normalize_split, normalize_task
    from afford_studio.data.collect import CollectSpec, DemoWorker, collect_demos

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_eval import _load, profile_table

    out: dict = {"task": args.task, "episodes": args.episodes, "workers": args.workers, "n_points": args.n_points,
                 "capture": f"{args.width}x{args.height}", "obs": f"{args.obs_width}x{args.obs_height}",
                 "cpus": os.cpu_count(), "load_before": _load()}
    print(f"bench_demos timing: {args.task}/{args.split}/{args.level}, {args.episodes} demos a row, {args.workers} workers, "
          f"{args.n_points} points, load {out['load_before']}", flush=True)
    paths = {"old": False, "new": True}
    if not args.skip_profile:
        for name, fast in paths.items():
            spec = CollectSpec(normalize_task(args.task), normalize_split(args.split), args.level, 0,
                               args.n_points, args.width, args.height, obs_width=args.obs_width,
                               obs_height=args.obs_height, fast=fast)
            w = DemoWorker()
            try:
                w.run(spec, 1)  # warm-up (the new path's renderer is kept from here on)
                box = {}
                wall, table = profile_table(lambda: box.setdefault("r", w.run(spec, 0)))
            finally:
                w.close()
            status, payload = box["r"]
            steps = len(payload.action) if status == "ok" else 0
            out[f"profile_{name}"] = {"wall_s": wall, "status": status, "steps": steps}
            print(f"\n{name} path: one demo {wall:.2f} s ({status}, {steps} steps)\n  cProfile, by own time:\n{table}", flush=True)
    print("\nthroughput (collect_demos, spawn workers, start-up included):", flush=True)
    with tempfile.TemporaryDirectory() as d:
        for name, fast in paths.items():
            s = collect_demos(args.task, args.split, args.episodes, args.level, os.path.join(d, f"{name}.zarr"), seed=0,
                              workers=args.workers, n_points=args.n_points, width=args.width, height=args.height,
                              progress=False, obs_width=args.obs_width, obs_height=args.obs_height, fast=fast)
            rate = 60.0 * s["new"] / s["seconds"]
            out[name] = {"demos_per_min": rate, "seconds": s["seconds"], "new": s["new"], "failures": s["failures"]}
            print(f"  {name} path: {rate:6.2f} demos/min ({s['new']} demos, {s['failures']} failed attempts, "
                  f"{s['seconds']:.1f} s)", flush=True)
    out["ratio"] = out["new"]["demos_per_min"] / out["old"]["demos_per_min"]
    out["load_after"] = _load()
    print(f"  ratio new/old: {out['ratio']:.2f}x; load average after: {out['load_after']}")
    return out


def success(args) -> dict:
    from afford_studio.assets.splits import task_splits
    from afford_studio.demos.expert import run_expert
    from afford_studio.sim.scene import SimConfig
    from afford_studio.sim.tasks import TaskEnv

    out = {}
    for task in args.tasks:
        entries = task_splits(task, args.split)
        for level in args.levels:
            rows, t0 = {}, time.perf_counter()
            for e in entries:
                env = TaskEnv(task, e, level, seed=0, sim_config=SimConfig(render="off"))
                ok = 0
                for ep in range(args.per_object):
                    ok += int(run_expert(env, reset_seed=1000 + ep).success)
                rows[e.object_id] = ok / args.per_object
                env.close()
            rate = float(np.mean(list(rows.values())))
            out[f"{task}/{args.split}/{level}"] = {"success_rate": rate, "per_object": rows, "episodes": args.per_object * len(entries),
                                                  "seconds": time.perf_counter() - t0}
            print(f"{task:10s} {args.split:16s} {level:7s} {rate:6.1%}  " + " ".join(f"{k}={v:.0%}" for k, v in rows.items()), flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["timing", "success"])
    ap.add_argument("--task", default="PullDrawer")
    ap.add_argument("--tasks", nargs="+", default=list(TASKS))
    ap.add_argument("--split", default="train")
    ap.add_argument("--level", default="easy")
    ap.add_argument("--levels", nargs="+", default=["easy", "median", "hard"])
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--obs-width", type=int, default=320)
    ap.add_argument("--obs-height", type=int, default=240)
    ap.add_argument("--skip-profile", action="store_true")
    ap.add_argument("--per-object", type=int, default=10)
    ap.add_argument("--n-points", type=int, default=512)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    res = timing(args) if args.mode == "timing" else success(args)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
