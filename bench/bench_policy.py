"""Batch-1 policy latency: point encoding + 10 DDIM steps, unguided vs guided (cpu preset by default).

Usage: .venv/bin/python bench/bench_policy.py [--json out.json] [--preset cpu|paper] [--threads 2]
Same numbers as `afford-studio bench-policy`.
"""

from __future__ import annotations

import tyro

from afford_studio.policy.commands import bench_policy

if __name__ == "__main__":
    tyro.cli(bench_policy)
