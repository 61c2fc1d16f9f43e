"""Reading rerun recordings back with rerun's own reader (``rerun.chunk.RrdReader``): entity summaries and
scalar series, for tests, ``afford-studio replay`` and the closing checks. Nothing is imported at module
load beyond the standard library and numpy."""

from __future__ import annotations

import os
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from afford_studio.eval.rerun_log_view import quiet_rerun


@dataclass
class EntityInfo:
    """What an ``.rrd`` holds for one entity path (summed over its chunks)."""

    rows: int = 0
    static_rows: int = 0
    components: set[str] = field(default_factory=set)
    timelines: set[str] = field(default_factory=set)


def read_rrd(path: str | os.PathLike) -> dict[str, EntityInfo]:
    """Entity path -> rows, components and timelines, read with rerun's own reader (``rerun.chunk.RrdReader``)."""
    quiet_rerun()
    from rerun.chunk import RrdReader

    out: dict[str, EntityInfo] = defaultdict(EntityInfo)
    for chunk in RrdReader(str(path)).stream().to_chunks():
        rb = chunk.to_record_batch()
        info = out[chunk.entity_path]
        if chunk.is_static:
            info.static_rows += rb.num_rows
        else:
            info.rows += rb.num_rows
        for name in rb.schema.names:
            if ":" in name:
                info.components.add(name)
        info.timelines.update(chunk.timeline_names if not callable(chunk.timeline_names) else chunk.timeline_names())
    return dict(out)


def read_scalars(path: str | os.PathLike, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(step, value) arrays of one Scalars entity, sorted by step."""
    quiet_rerun()
    from rerun.chunk import RrdReader

    entity = "/" + entity.lstrip("/")
    steps, vals = [], []
    for chunk in RrdReader(str(path)).stream().to_chunks():
        if chunk.entity_path != entity:
            continue
        rb = chunk.to_record_batch()
        if "Scalars:scalars" not in rb.schema.names or "step" not in rb.schema.names:
            continue
        s = rb.column("step").to_pylist()
        v = rb.column("Scalars:scalars").to_pylist()
        for si, vi in zip(s, v):
            if vi:
                steps.append(int(si))
                vals.append(float(vi[0]))
    order = np.argsort(steps, kind="stable")
    return np.asarray(steps)[order], np.asarray(vals)[order]


def summarize_rrd(path: str | os.PathLike) -> str:
    """A short human-readable table of the entities in an ``.rrd``."""
    info = read_rrd(path)
    lines = [f"{path}: {len(info)} entities"]
    for ep in sorted(info):
        i = info[ep]
        comps = ", ".join(sorted(c.split(":")[0] for c in i.components))
        lines.append(f"  {ep:60s} rows {i.rows:5d} static {i.static_rows:3d}  {sorted(set(comps.split(', ')))}")
    return "\n".join(lines)


def missing_entities(entities: Iterable[str], info: dict[str, EntityInfo]) -> list[str]:
    """The entity paths of ``entities`` missing from ``info`` (helper for tests and the replay summary)."""
    have = set(info)
    return [e for e in entities if "/" + e.lstrip("/") not in have]
