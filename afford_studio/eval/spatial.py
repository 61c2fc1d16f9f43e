"""Spatial generalization map (paper: PullDrawer, 1000 random object positions, count of successes).

``sample_positions`` draws object positions uniformly in a rectangle of the table plane (seeded);
``plot_spatial_map`` draws them as a scatter (green = success, red = failure) with the positions of the
training demonstrations overlaid (black crosses), and writes a PNG.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np


def sample_positions(n: int, center: Sequence[float], half_extent: Sequence[float], seed: int = 0) -> np.ndarray:
    """(n, 2) world x, y positions uniform in ``center +- half_extent``."""
    rng = np.random.default_rng(seed)
    c = np.asarray(center, dtype=float).reshape(2)
    h = np.asarray(half_extent, dtype=float).reshape(2)
    return c + rng.uniform(-1.0, 1.0, size=(int(n), 2)) * h


def plot_spatial_map(
    positions: np.ndarray,
    success: np.ndarray,
    out_png: str | os.PathLike,
    demo_positions: np.ndarray | None = None,
    title: str = "Spatial generalization",
    robot_xy: Sequence[float] | None = (0.0, 0.0),
) -> str:
    """Scatter of object positions coloured by success, demo positions overlaid; returns the PNG path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    success = np.asarray(success, dtype=bool).reshape(-1)
    if len(positions) != len(success):
        raise ValueError(f"{len(positions)} positions but {len(success)} success flags")
    fig, ax = plt.subplots(figsize=(6.4, 5.6), dpi=120)
    k = int(success.sum())
    ax.scatter(positions[~success, 0], positions[~success, 1], s=14, c="#d62728", alpha=0.7, label=f"failure ({len(success) - k})")
    ax.scatter(positions[success, 0], positions[success, 1], s=14, c="#2ca02c", alpha=0.85, label=f"success ({k})")
    if demo_positions is not None and len(demo_positions):
        d = np.asarray(demo_positions, dtype=float).reshape(-1, 2)
        ax.scatter(d[:, 0], d[:, 1], s=60, marker="x", c="k", linewidths=1.6, label=f"demonstrations ({len(d)})")
    if robot_xy is not None:
        ax.scatter([robot_xy[0]], [robot_xy[1]], s=120, marker="s", c="#555555", label="robot base")
    ax.set_xlabel("object x (m, world)")
    ax.set_ylabel("object y (m, world)")
    ax.set_title(f"{title}: {k}/{len(success)} successes")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    out_png = str(out_png)
    Path(out_png).parent.mkdir(parents=True, exist_ok=True)
    from afford_studio.io import atomic_write_with

    # atomic, and tagged so a later run knows the file is its own (it replaces nothing else)
    atomic_write_with(out_png, lambda tmp: fig.savefig(tmp, format="png", metadata={"Software": "afford-studio spatial-map"}))
    plt.close(fig)
    return out_png
