"""Studio latency, server side: a click on the cloud -> ray pick -> corrected contact -> re-segmented part,
ICP and transferred trajectory (the same calls the contact panel makes). Goal: <= 300 ms on 2 cores.

Run: .venv/bin/python bench/bench_studio.py [--workspace DIR] [--clicks 10] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workspace", default=None, help="a prepared workspace (default: a fresh temporary one)")
    ap.add_argument("--clicks", type=int, default=10)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from afford_studio.affordance.memory import AffordanceMemory
    from afford_studio.affordance.pipeline import TransferPipeline
    from afford_studio.perception.rgbd import load_scene
    from afford_studio.workspace import prepare_workspace
    from afford_studio.perception.pointcloud import ray_pick

    root = Path(args.workspace) if args.workspace else Path(tempfile.mkdtemp(prefix="afford-bench-"))
    ws = prepare_workspace(root)
    scene = load_scene(ws.demo_scene)
    pipe = TransferPipeline(AffordanceMemory(ws.memory))
    t = time.perf_counter()
    base = pipe.transfer(scene, "OpenDoor")
    first = time.perf_counter() - t
    t = time.perf_counter()
    base = pipe.transfer(scene, "OpenDoor")
    warm = time.perf_counter() - t
    obj = scene.point_cloud(scene.mask > 0)
    origin = scene.cam_to_world[:3, 3]
    rng = np.random.default_rng(0)
    pts = scene.point_cloud()  # the panel back-projects the scene once
    lat, stages = [], []
    for _ in range(args.clicks):
        target = obj[rng.integers(len(obj))]
        t = time.perf_counter()
        i = ray_pick(pts, origin, target - origin)
        res = pipe.override(base, contact=pts[i])
        lat.append(time.perf_counter() - t)
        stages.append(res.timings)
    out = {"transfer_first_s": first, "transfer_warm_s": warm, "click_to_trajectory_ms_median": 1e3 * float(np.median(lat)),
           "click_to_trajectory_ms_p90": 1e3 * float(np.percentile(lat, 90)),
           "stage_ms_median": {k: 1e3 * float(np.median([s.get(k, 0.0) for s in stages])) for k in stages[0]}}
    print(json.dumps(out, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
