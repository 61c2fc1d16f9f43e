"""Evaluation timings: one closed-loop episode broken down (setup, affordance, observe, predict, sim, rerun
logging), the cost of writing an .rrd, and episodes per second with 1 vs K spawn workers (and Ray).

Run: .venv/bin/python bench/bench_eval.py [--checkpoint RUN_DIR] [--workers 2] [--episodes 4] [--ray] [--json OUT]
Without --checkpoint the scripted oracle drives (physics + observation costs only). Numbers only; nothing is
asserted (the machines are shared and noisy).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import tempfile
import time

os.environ.setdefault("RERUN_ANALYTICS", "0")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=None, help="policy run directory (default: the scripted oracle)")
    ap.add_argument("--task", default="PullDrawer")
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--max-steps", type=int, default=0)
    ap.add_argument("--ray", action="store_true", help="also time the Ray backend (local instance)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from afford_studio.eval.episode import PolicySource, RunOptions
    from afford_studio.eval.runner import make_specs, run_episode, run_episodes

    src = PolicySource(kind="checkpoint", path=args.checkpoint) if args.checkpoint else PolicySource(kind="oracle")
    specs = make_specs(args.task, "seen_instance", "easy", args.episodes, seed=0, affordance="gt", max_steps=args.max_steps)
    out: dict[str, object] = {"controller": src.label, "task": args.task, "episodes": args.episodes}

    # one episode, in this process, with and without an .rrd (the second run has the renderer warm)
    run_episode(specs[0], src, RunOptions(keep_trace=False, threads=1))
    t = time.perf_counter()
    r = run_episode(specs[0], src, RunOptions(keep_trace=False, threads=1))
    out["episode_s"] = time.perf_counter() - t
    out["episode_steps"] = r.steps
    out["episode_success"] = r.success
    out["episode_breakdown_s"] = r.timings
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        r2 = run_episode(specs[0], src, RunOptions(keep_trace=False, threads=1, rrd=os.path.join(d, "ep.rrd")))
        out["episode_with_rrd_s"] = time.perf_counter() - t
        out["rrd_mb"] = os.path.getsize(r2.rrd) / 1e6
        out["rrd_log_s"] = r2.timings.get("log")

    # throughput: serial vs a spawn pool (worker start-up included, as in a real eval)
    opts = RunOptions(keep_trace=False)
    for backend, workers in (("serial", 1), ("process", args.workers)):
        t = time.perf_counter()
        res = run_episodes(specs, src, opts, workers=workers, backend=backend, progress=False)
        dt = time.perf_counter() - t
        out[f"{backend}_{workers}_s"] = dt
        out[f"{backend}_{workers}_episodes_per_min"] = 60 * len(res) / dt
        out[f"{backend}_{workers}_successes"] = sum(x.success for x in res)
    if args.ray:
        import ray

        ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
        try:
            t = time.perf_counter()
            res = run_episodes(specs, src, opts, workers=args.workers, backend="ray", progress=False)
            dt = time.perf_counter() - t
        finally:
            ray.shutdown()
        out[f"ray_{args.workers}_s"] = dt
        out[f"ray_{args.workers}_episodes_per_min"] = 60 * len(res) / dt
    for k, v in out.items():
        print(f"{k:32s} {v:.3f}" if isinstance(v, float) else f"{k:32s} {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1, default=str)


if __name__ == "__main__":
    main()
