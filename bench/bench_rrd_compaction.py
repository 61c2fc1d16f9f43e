"""What `rerun rrd optimize` (run by every RolloutLogger on close) does to a rollout recording: size and chunk
count of the same oracle rollout before and after, and the time the compaction takes.

Run:
  .venv/bin/python bench/bench_rrd_compaction.py [--task PullDrawer] [--seed 1] [--out runs/bench_rrd] [--json OUT]
Numbers only; nothing is asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="PullDrawer")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default="runs/bench_rrd")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    import afford_studio.eval.rerun_log as rl
    from afford_studio.eval.episode import PolicySource, RunOptions
    from afford_studio.eval.rerun_log_view import optimize_rrd
    from afford_studio.eval.runner import make_specs, run_episode
    from rerun.chunk import RrdReader

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    raw, opt = out / "raw.rrd", out / "optimized.rrd"
    keep = rl.optimize_rrd
    rl.optimize_rrd = lambda path: None  # the logger writes the file as streamed
    try:
        spec = make_specs(args.task, "seen_instance", "easy", 1, seed=args.seed, affordance="gt")[0]
        r = run_episode(spec, PolicySource(kind="oracle"), RunOptions(rrd=str(raw)))
    finally:
        rl.optimize_rrd = keep
    shutil.copy(raw, opt)
    t0 = time.perf_counter()
    ok = optimize_rrd(opt)
    seconds = time.perf_counter() - t0

    def chunks(p):
        return sum(1 for _ in RrdReader(str(p)).stream().to_chunks())

    res = {"task": args.task, "steps": r.steps, "optimized": ok, "optimize_s": round(seconds, 2),
           "raw_mib": round(os.path.getsize(raw) / 2**20, 2), "raw_chunks": chunks(raw),
           "optimized_mib": round(os.path.getsize(opt) / 2**20, 2), "optimized_chunks": chunks(opt)}
    res["size_ratio"] = round(res["optimized_mib"] / res["raw_mib"], 3)
    print(json.dumps(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
