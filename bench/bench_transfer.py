"""Timing of the affordance-transfer pipeline (not a test): end-to-end transfer on a 640x480 scene with the
models loaded, per stage, and the manual-override recompute.

    .venv/bin/python bench/bench_transfer.py [--task OpenDoor] [--repeats 10] [--json out.json]

Targets: transfer <= 1 s, override <= 0.3 s on 2 CPU cores. Reports the machine's load average too: on a
shared 2-core machine the numbers move with whatever else runs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--task", default="OpenDoor")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--json", default=None)
    ap.add_argument("--no-mask", action="store_true", help="drop the target masks: time the geometric segmenter too")
    args = ap.parse_args()

    from afford_studio.affordance.memory import AffordanceMemory
    from afford_studio.affordance.pipeline import TransferPipeline
    from afford_studio.assets.splits import task_splits
    from afford_studio.sim.scene import SimScene
    from afford_studio.sim.tasks import render_task_scene

    keep = SimScene()
    keep.capture()
    train = task_splits(args.task, "seen_instance")
    test = task_splits(args.task, "unseen_instance")[:3]
    tmp = tempfile.mkdtemp(prefix="bench-transfer-")
    mem = AffordanceMemory(Path(tmp) / "memory")
    for e in train:
        for ns in (0, 1):
            ts = render_task_scene(args.task, e.category, e.seed, noise_seed=ns, part=e.part)
            mem.add(args.task, ts.contact, ts.trajectory, ts.scene, category=e.category, object_id=e.object_id)
    targets = [render_task_scene(args.task, e.category, e.seed, noise_seed=5, part=e.part) for e in test]
    if args.no_mask:
        for ts in targets:
            ts.scene.mask = None
    del keep
    t0 = time.perf_counter()
    pipe = TransferPipeline(mem)
    pipe.warm_up(mem, args.task)
    t_load = time.perf_counter() - t0
    # warm: source caches of every entry a target may pick
    for ts in targets:
        pipe.transfer(ts.scene, args.task)
    tot, ovr, stages = [], [], {}
    load0 = os.getloadavg()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i in range(args.repeats):
            ts = targets[i % len(targets)]
            t = time.perf_counter()
            res = pipe.transfer(ts.scene, args.task)
            tot.append(time.perf_counter() - t)
            for k, v in res.timings.items():
                stages.setdefault(k, []).append(v)
            t = time.perf_counter()
            pipe.override(res, contact=ts.contact)
            ovr.append(time.perf_counter() - t)
    out = {
        "task": args.task, "target_masks": not args.no_mask, "image": [int(targets[0].scene.width), int(targets[0].scene.height)],
        "memory_entries": len(mem), "model_load_s": t_load, "repeats": args.repeats,
        "transfer_s": {"median": float(np.median(tot)), "p90": float(np.percentile(tot, 90)), "max": float(np.max(tot))},
        "override_s": {"median": float(np.median(ovr)), "p90": float(np.percentile(ovr, 90)), "max": float(np.max(ovr))},
        "stages_s_median": {k: float(np.median(v)) for k, v in stages.items()},
        "loadavg_before_after": [list(load0), list(os.getloadavg())], "cpus": os.cpu_count(),
        "targets": {"transfer_s": 1.0, "override_s": 0.3},
    }
    print(json.dumps(out, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
