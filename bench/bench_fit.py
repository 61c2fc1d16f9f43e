"""Open-loop fit of trained checkpoints on a demo dataset: TCP error of sampled chunks vs the demos.

Usage: .venv/bin/python bench/bench_fit.py [--data runs/os_PullDrawer.zarr] [--checkpoints DIR [DIR ...]]
Prints one line per checkpoint (a run folder, a checkpoint folder or a .safetensors file). Defaults: the
shipped PullDrawer policy on the demos it was trained from (see checkpoints/README.md for the collect command).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import tyro

from afford_studio.policy.checkpoint import load_policy
from afford_studio.policy.fit import open_loop_fit


@dataclass
class Args:
    data: str = "runs/os_PullDrawer.zarr"
    checkpoints: tuple[str, ...] = ("checkpoints/PullDrawer",)
    windows: int = 40
    seed: int = 0


def main(args: Args) -> None:
    from pathlib import Path

    torch.set_num_threads(1)
    if not Path(args.data).exists():
        print(f"bench_fit: no dataset at {args.data}; collect it first (checkpoints/README.md), skipped")
        return
    for ck in args.checkpoints:
        pol = load_policy(ck)
        r = open_loop_fit(pol, args.data, args.windows, args.seed)
        print(f"{ck}: {pol.cfg.prediction_type} {r.windows} windows  TCP error mean {r.tcp_mean_m * 100:.2f} cm "
              f"median {r.tcp_median_m * 100:.2f} max {r.tcp_max_m * 100:.2f}; joints {r.joint_mean_rad:.3f} rad; "
              f"fingers {r.gripper_mean_m * 1000:.1f} mm")


if __name__ == "__main__":
    main(tyro.cli(Args))
