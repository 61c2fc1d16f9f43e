"""Evaluation throughput, old path vs new path, in one run: episodes per minute of the scripted oracle and of
a checkpoint through ``run_episodes`` with K spawn workers, and their ratio; plus a cProfile table of one
episode of each path (where the time goes) and the cost of an .rrd.

Old path = ``RunOptions(fast=False)``: every episode builds its SAPIEN scene from nothing (render system
included: its first frame costs 5-14 s on lavapipe) and observes through the 640x480 default-shader
capture camera, exactly as the runner did before the fast path. New path = the default: each worker keeps
its render system (``ScenePool``; a new PhysX world per episode) and renders clouds with a depth-only
camera at the resolution the checkpoint was trained on (640x480 for the shipped checkpoints, which record
no resolution), cropped on the depth image. New path with ``--slots K`` (default 2 and 4): each worker runs K
episodes side by side in K sub-scenes and batches their policy calls into one forward pass
(``run_episodes(slots=K)``).

Run: .venv/bin/python bench/bench_eval.py [--checkpoint checkpoints/PullDrawer] [--workers 2] [--episodes 8]
     [--task PullDrawer] [--slots 2,4] [--skip-profile] [--rrd] [--ray] [--json OUT]
     .venv/bin/python bench/bench_eval.py --oracle-check [--per-cell 10] [--workers 2] [--json OUT]
       (the scripted oracle through the runner's new path on 2 tasks x 3 splits x 3 levels, one pool:
       successes per cell and in all, and episodes per minute)
Worker start-up is included in each throughput (as in a real evaluation). Each row also reports the CPU
seconds its workers used per episode (all threads, start-up included), which depends much less than wall
time on what else shares the cores. Numbers only; nothing is asserted (the machines are shared and noisy:
the load average is printed with every row).
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import io
import json
import os
import pstats
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RERUN_ANALYTICS", "0")

ROOT = Path(__file__).resolve().parents[1]


def _load() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "n/a"


def profile_table(fn, top: int = 12) -> tuple[float, str]:
    """Run ``fn()`` under cProfile; the wall time and the ``top`` functions by own time."""
    pr = cProfile.Profile()
    t = time.perf_counter()
    pr.enable()
    fn()
    pr.disable()
    wall = time.perf_counter() - t
    buf = io.StringIO()
    st = pstats.Stats(pr, stream=buf)
    st.sort_stats("tottime")
    rows = []
    for (file, line, name), (cc, nc, tt, ct, _) in sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:top]:
        where = name if file == "~" else f"{Path(file).name}:{line}({name})"
        rows.append(f"    {tt:8.3f} s {100 * tt / wall:5.1f}%  {nc:7d} calls  {where}")
    return wall, "\n".join(rows)


def throughput(specs, src, opts, workers: int, slots: int = 1) -> dict:
    from afford_studio.eval.runner import run_episodes

    load = _load()
    cpu0 = _children_cpu()
    t = time.perf_counter()
    res = run_episodes(specs, src, opts, workers=workers, backend="process", progress=False, slots=slots)
    dt = time.perf_counter() - t
    cpu = _children_cpu() - cpu0  # the pool's workers have exited and been waited for: all their threads' CPU
    return {"s": dt, "episodes_per_min": 60 * len(res) / dt, "successes": sum(r.success for r in res),
            "cpu_s_per_episode": cpu / max(1, len(res)),
            "errors": sum(r.error is not None for r in res), "outcomes": [r.outcome() for r in res],
            "load_before": load, "load_after": _load(), "slots": slots,
            "phase_s": _phases(res)}


def _children_cpu() -> float:
    """User + system CPU seconds of this process's finished, waited-for children (every thread: torch,
    PhysX, lavapipe's render threads). Less sensitive than wall time to what else shares the cores."""
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _phases(results) -> dict:
    """Mean seconds per episode in each runner phase (setup, observe, predict, sim, ...)."""
    keys = sorted({k for r in results for k in r.timings})
    n = max(1, len(results))
    return {k: round(sum(r.timings.get(k, 0.0) for r in results) / n, 3) for k in keys}


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=str(ROOT / "checkpoints" / "PullDrawer"),
                    help="policy folder for the checkpoint rows ('' to skip them)")
    ap.add_argument("--task", default="PullDrawer")
    ap.add_argument("--episodes", type=int, default=8, help="episodes per throughput row")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--slots", default="2,4", help="sub-scenes per worker of the batched rows, comma separated ('' = none)")
    ap.add_argument("--max-steps", type=int, default=0)
    ap.add_argument("--skip-profile", action="store_true")
    ap.add_argument("--rrd", action="store_true", help="also time one episode writing an .rrd")
    ap.add_argument("--ray", action="store_true", help="also time the Ray backend (local instance), new path")
    ap.add_argument("--also-obs", default=None, metavar="WxH",
                    help="add a checkpoint row on the new path with the observation camera at WxH (e.g. 320x240: "
                         "what a checkpoint trained on clouds of that camera costs)")
    ap.add_argument("--oracle-check", action="store_true", help="run the 180-episode oracle check instead")
    ap.add_argument("--per-cell", type=int, default=10)
    ap.add_argument("--json", default=None)
    return ap


def _profile(specs, sources: dict, old, new, out: dict) -> None:
    """Where the time goes: one episode of each path in this process (a warm-up episode first, so the new
    path's kept renderer exists; the old path pays its renderer every episode by design)."""
    from afford_studio.eval.resources import RolloutResources
    from afford_studio.eval.runner import run_episode

    for name, src in sources.items():
        for path, opts in (("old", old), ("new", new)):
            with RolloutResources() as res:
                run_episode(specs[1], src, opts, resources=res)
                r_box = {}
                wall, table = profile_table(lambda: r_box.setdefault("r", run_episode(specs[0], src, opts, resources=res)))
            r = r_box["r"]
            out[f"profile_{name}_{path}"] = {"wall_s": wall, "steps": r.steps, "success": r.success, "timings": r.timings}
            print(f"\n{name} / {path} path: one episode {wall:.2f} s, {r.steps} steps, success {r.success}; "
                  f"runner timings {r.timings}\n  cProfile, by own time:\n{table}", flush=True)


def _rrd_cost(specs, sources: dict, new, out: dict) -> None:
    """The cost of one oracle episode writing an .rrd, and the file's size."""
    from afford_studio.eval.resources import RolloutResources
    from afford_studio.eval.runner import run_episode

    with tempfile.TemporaryDirectory() as d, RolloutResources() as res:
        t = time.perf_counter()
        r2 = run_episode(specs[0], sources["oracle"], dataclasses.replace(new, rrd=os.path.join(d, "ep.rrd")), resources=res)
        out["episode_with_rrd_s"] = time.perf_counter() - t
        out["rrd_mb"] = os.path.getsize(r2.rrd) / 1e6
        out["rrd_log_s"] = r2.timings.get("log")


def _throughput_rows(specs, sources: dict, old, new, args, out: dict) -> None:
    """Throughput, old vs new (and batched sub-scenes), same specs, same machine, one after the other."""
    print("\nthroughput (spawn pool, worker start-up included; mean seconds per episode by phase):", flush=True)
    paths = [("old", old, 1), ("new", new, 1)]
    for k in [int(x) for x in str(args.slots).split(",") if x.strip()]:
        if k > 1:
            paths.append((f"new_slots{k}", new, k))
    for name, src in sources.items():
        row = {}
        for path, opts, slots in paths:
            row[path] = throughput(specs, src, opts, args.workers, slots)
            r = row[path]
            print(f"  {name:10s} {path:9s} path: {r['episodes_per_min']:6.2f} episodes/min ({r['s']:.1f} s, "
                  f"{r['cpu_s_per_episode']:.1f} CPU s an episode, "
                  f"{r['successes']}/{args.episodes} successes, {r['errors']} errors; load {r['load_before']} -> "
                  f"{r['load_after']})\n{'':14s}per episode: {r['phase_s']}", flush=True)
        out[name] = {p: {k: v for k, v in row[p].items() if k != "outcomes"} for p in row}
        for path, _, _ in paths[1:]:
            same = [a["success"] for a in row["old"]["outcomes"]] == [b["success"] for b in row[path]["outcomes"]]
            ratio = row[path]["episodes_per_min"] / row["old"]["episodes_per_min"]
            cpu_ratio = row["old"]["cpu_s_per_episode"] / max(1e-9, row[path]["cpu_s_per_episode"])
            print(f"  {name:10s} ratio {path}/old: {ratio:.2f}x episodes/min, {cpu_ratio:.2f}x CPU per episode  "
                  f"(same success per episode: {same})", flush=True)
            out[name]["ratio" if path == "new" else f"ratio_{path}"] = ratio
            out[name]["cpu_ratio" if path == "new" else f"cpu_ratio_{path}"] = cpu_ratio
            out[name]["same_success_per_episode" if path == "new" else f"same_success_{path}"] = same
        if name == "checkpoint" and args.also_obs:
            w, h = (int(x) for x in args.also_obs.lower().split("x"))
            r = throughput(specs, src, dataclasses.replace(new, obs_resolution=(w, h)), args.workers)
            out[name][f"new_obs_{w}x{h}"] = {k: v for k, v in r.items() if k != "outcomes"}
            out[name][f"ratio_obs_{w}x{h}"] = r["episodes_per_min"] / row["old"]["episodes_per_min"]
            print(f"  {name:10s} new path, observation camera {w}x{h} (not what this checkpoint was trained on): "
                  f"{r['episodes_per_min']:6.2f} episodes/min ({r['s']:.1f} s, {r['successes']}/{args.episodes} "
                  f"successes), ratio to old {out[name][f'ratio_obs_{w}x{h}']:.2f}x", flush=True)


def _ray_row(specs, sources: dict, new, workers: int, out: dict) -> None:
    """The oracle on the new path through the Ray backend (a local instance)."""
    from afford_studio.eval.runner import run_episodes

    import ray

    ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        t = time.perf_counter()
        res = run_episodes(specs, sources["oracle"], new, workers=workers, backend="ray", progress=False)
        dt = time.perf_counter() - t
    finally:
        ray.shutdown()
    out["ray_oracle_new_episodes_per_min"] = 60 * len(res) / dt
    print(f"  oracle     new path on Ray: {60 * len(res) / dt:.2f} episodes/min")


def main() -> None:
    args = _parser().parse_args()
    if args.oracle_check:
        return oracle_check(args)

    from afford_studio.eval.episode import PolicySource, RunOptions
    from afford_studio.eval.runner import make_specs

    specs = make_specs(args.task, "seen_instance", "easy", args.episodes, seed=0, affordance="gt", max_steps=args.max_steps)
    sources = {"oracle": PolicySource(kind="oracle")}
    if args.checkpoint:
        sources["checkpoint"] = PolicySource(kind="checkpoint", path=args.checkpoint)
    old = RunOptions(keep_trace=False, threads=1, fast=False)
    new = RunOptions(keep_trace=False, threads=1)
    out: dict[str, object] = {"task": args.task, "episodes": args.episodes, "workers": args.workers,
                              "cpus": os.cpu_count(), "load_before": _load()}
    print(f"bench_eval: {args.task}, {args.episodes} episodes a row, {args.workers} workers, "
          f"{os.cpu_count()} CPUs, load {out['load_before']}", flush=True)
    if not args.skip_profile:
        _profile(specs, sources, old, new, out)
    if args.rrd:
        _rrd_cost(specs, sources, new, out)
    _throughput_rows(specs, sources, old, new, args, out)
    if args.ray:
        _ray_row(specs, sources, new, args.workers, out)
    out["load_after"] = _load()
    print(f"load average after: {out['load_after']}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=str))


def oracle_check(args) -> None:
    from afford_studio.eval.episode import PolicySource, RunOptions
    from afford_studio.eval.runner import make_specs, run_episodes

    cells = [(t, sp, lv) for t in ("OpenDoor", "PullDrawer") for sp in ("seen_instance", "unseen_instance", "unseen_category")
             for lv in ("easy", "median", "hard")]
    specs = [s for t, sp, lv in cells for s in make_specs(t, sp, lv, args.per_cell, seed=0, affordance="gt")]
    print(f"oracle check: {len(specs)} episodes, {args.workers} workers, new path, load {_load()}", flush=True)
    t = time.perf_counter()
    res = run_episodes(specs, PolicySource(kind="oracle"), RunOptions(keep_trace=False), workers=args.workers,
                       backend="process", progress=False)
    dt = time.perf_counter() - t
    out = {"episodes": len(res), "successes": sum(r.success for r in res), "errors": sum(r.error is not None for r in res),
           "seconds": dt, "episodes_per_min": 60 * len(res) / dt, "load_after": _load(), "cells": {}}
    for i, (t_, sp, lv) in enumerate(cells):
        rs = res[i * args.per_cell:(i + 1) * args.per_cell]
        out["cells"][f"{t_}/{sp}/{lv}"] = sum(r.success for r in rs)
        print(f"  {t_:10s} {sp:16s} {lv:7s} {sum(r.success for r in rs)}/{len(rs)}")
    print(f"oracle: {out['successes']}/{out['episodes']} succeeded, {out['errors']} errors, {dt:.0f} s "
          f"({out['episodes_per_min']:.1f} episodes/min), load after {out['load_after']}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
