"""Foundation timings: SAPIEN RGB-D render per frame, physics step, Panda FK, IK and torch FK.

Run: .venv/bin/python bench/bench_foundation.py [--json OUT]
Numbers only; nothing is asserted (the machines are shared and noisy).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def _timeit(fn, n):
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    from afford_studio.robot.panda import Panda
    from afford_studio.robot.torch_fk import tcp_positions
    from afford_studio.sim.scene import SimConfig, SimScene, render_available

    out: dict[str, float | str] = {}
    panda = Panda()
    rng = np.random.default_rng(0)
    qs = rng.uniform(panda.lower, panda.upper, (200, 9))
    out["fk_us"] = _timeit(lambda: panda.fk(qs[0]), 2000) * 1e6
    targets = [panda.fk(q) for q in qs]
    t = time.perf_counter()
    iters = [panda.ik(T, rng=rng).iters for T in targets]
    out["ik_ms"] = (time.perf_counter() - t) / len(targets) * 1e3
    out["ik_median_iters"] = float(np.median(iters))
    q = torch.tensor(qs[:64], dtype=torch.float32, requires_grad=True)
    out["torch_fk_fwd_bwd_64_ms"] = _timeit(lambda: tcp_positions(q).sum().backward(), 50) * 1e3

    sim = SimScene(SimConfig(render="off"))
    out["physics_1000_steps_ms"] = _timeit(lambda: sim.step(1000), 3) * 1e3
    ok, reason = render_available()
    out["renderer"] = reason
    if ok:
        t = time.perf_counter()
        sim = SimScene()
        sim.capture()
        out["render_first_frame_s"] = time.perf_counter() - t
        out["render_frame_ms"] = _timeit(sim.capture, 10) * 1e3
    for k, v in out.items():
        print(f"{k:28s} {v:.3f}" if isinstance(v, float) else f"{k:28s} {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
