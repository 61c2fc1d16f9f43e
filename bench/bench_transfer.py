"""Timing of the affordance-transfer pipeline (not a test): end-to-end transfer on a 640x480 scene with the
models loaded, per stage, and the manual-override recompute.

    .venv/bin/python bench/bench_transfer.py [--task OpenDoor] [--repeats 10] [--json out.json] [--compare legacy]

Targets: full transfer (segment, retrieve, static + part choice, parts, ICP, trajectory) <= 1 s and a
correction recompute (``override``) <= 0.3 s on 2 CPU cores, models loaded. ``--compare`` times other
``part_choice`` settings on the same targets in the same run, interleaved (same load), and reports the ratio.
Reports the machine's load average too: on a shared 2-core machine the numbers move with whatever else runs.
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
    ap.add_argument("--compare", nargs="*", default=[], choices=["feature", "legacy"],
                    help="also time these part_choice settings, interleaved with the default")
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
    pipes = {"parts": pipe}
    for name in args.compare:
        pipes[name] = TransferPipeline(mem, encoder=pipe.encoder, featurizer=pipe.static.featurizer, part_choice=name)
    # warm: source caches of every entry a target may pick
    for pp in pipes.values():
        for ts in targets:
            pp.transfer(ts.scene, args.task)
    tot = {n: [] for n in pipes}
    ovr = {n: [] for n in pipes}
    stages: dict[str, dict[str, list[float]]] = {n: {} for n in pipes}
    load0 = os.getloadavg()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for i in range(args.repeats):
            ts = targets[i % len(targets)]
            for name, pp in pipes.items():  # interleaved: every setting sees the same load
                t = time.perf_counter()
                res = pp.transfer(ts.scene, args.task)
                tot[name].append(time.perf_counter() - t)
                for k, v in res.timings.items():
                    stages[name].setdefault(k, []).append(v)
                t = time.perf_counter()
                pp.override(res, contact=ts.contact)
                ovr[name].append(time.perf_counter() - t)

    def stats(v):
        return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "max": float(np.max(v))}

    out = {
        "task": args.task, "target_masks": not args.no_mask, "image": [int(targets[0].scene.width), int(targets[0].scene.height)],
        "memory_entries": len(mem), "model_load_s": t_load, "repeats": args.repeats,
        "transfer_s": stats(tot["parts"]), "override_s": stats(ovr["parts"]),
        "stages_s_median": {k: float(np.median(v)) for k, v in stages["parts"].items()},
        "compare": {n: {"transfer_s": stats(tot[n]), "override_s": stats(ovr[n]),
                        "stages_s_median": {k: float(np.median(v)) for k, v in stages[n].items()},
                        "transfer_ratio_vs_parts": float(np.median(tot[n]) / np.median(tot["parts"]))}
                    for n in pipes if n != "parts"},
        "loadavg_before_after": [list(load0), list(os.getloadavg())], "cpus": os.cpu_count(),
        "targets": {"transfer_s": 1.0, "override_s": 0.3},
        "meets_targets": bool(np.median(tot["parts"]) <= 1.0 and np.median(ovr["parts"]) <= 0.3),
    }
    print(json.dumps(out, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
