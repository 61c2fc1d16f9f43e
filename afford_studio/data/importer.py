"""``dataset import``: a LeRobot v3.0 dataset or a Diffusion Policy / DP3 zarr store of any shapes, into
our replay-store layout (zarr format 2, ``data/<key>`` + ``meta/episode_ends``), so that ``train``,
``dataset view`` and ``dataset export`` take it.

Sources:

* a LeRobot v3.0 folder (``meta/info.json`` with ``codebase_version`` v3.0 and ``features``, frames in
  ``data/chunk-*/file-*.parquet``): the layout :func:`afford_studio.data.export.export_lerobot` writes,
  and LeRobot's own writer (lists of variable length, video features, other feature names). Episodes come
  from the frames' ``episode_index`` (ordered by ``index``), task texts from ``meta/tasks.parquet``;
* a zarr replay buffer (Diffusion Policy's / DP3's ``data/<key>`` + ``meta/episode_ends``), checked by
  :func:`afford_studio.data.layout.inspect_store`.

The mapping ``target=source`` (``--map state=observation.state``) says which source feature (LeRobot) or
array (zarr) fills each of our keys: ``state`` (T, D) and ``action`` (T, A) (required), ``point_cloud``
(T, N, 3 + C), ``contact`` (T, 3), ``trajectory`` (T, L, 3) (optional). Unmapped keys default to the
source's own name when it has one (LeRobot: ``observation.state``, ``action``, ``observation.point_cloud``,
``observation.contact``, ``observation.trajectory``; zarr: the same key). A 1-wide feature stored flat
(T,) becomes (T, 1). Anything else that does not fit (a video or image feature, a cloud that is not
(T, N, >= 3), a contact that is not (T, 3), non-numbers, NaN or inf, a source key that is not there) is
refused with one line naming it. A store whose arrays are ours in full (state 16, action 9, contact,
trajectory (T, 8, 3), clouds (T, N, 3)) is written as an afford-studio store (``format`` attribute and
per-episode ``meta`` arrays, so the collector may append to it); any other as a plain replay buffer, which
every reader of ours accepts. The output is built under a temp name and swapped in whole; an existing
output is replaced only with ``overwrite`` and only when it is an earlier import (root attribute ``imported_from``).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from afford_studio.errors import DatasetError, UsageError

TARGETS = ("state", "action", "point_cloud", "contact", "trajectory")
REQUIRED = ("state", "action")
LEROBOT_DEFAULTS = {"state": "observation.state", "action": "action", "point_cloud": "observation.point_cloud",
                    "contact": "observation.contact", "trajectory": "observation.trajectory"}
MAX_PARQUET_BYTES = 8 * 1024**3  # refuse sources larger than this (everything is held in memory)


@dataclass
class ImportSummary:
    out: Path
    source_kind: str  # "lerobot" or "zarr"
    episodes: int
    frames: int
    mapping: dict[str, str]  # target -> source
    shapes: dict[str, tuple[int, ...]]  # target -> per-frame shape
    ours: bool


def parse_maps(maps: list[str] | None) -> dict[str, str]:
    """``["state=observation.state", ...]`` -> {target: source}; refuses a malformed or unknown entry."""
    out: dict[str, str] = {}
    for m in maps or []:
        if "=" not in m:
            raise UsageError("--map", f"{m!r} must be TARGET=SOURCE (e.g. state=observation.state)")
        t, s = (x.strip() for x in m.split("=", 1))
        if t not in TARGETS:
            raise UsageError("--map", f"unknown target {t!r} in {m!r}; targets are {', '.join(TARGETS)}")
        if not s:
            raise UsageError("--map", f"{m!r} names no source")
        if t in out and out[t] != s:
            raise UsageError("--map", f"{t} mapped twice ({out[t]!r} and {s!r})")
        out[t] = s
    return out


# ----------------------------------------------------------------------------- LeRobot v3 source
def _lerobot_info(folder: Path) -> dict[str, Any]:
    from afford_studio.errors import load_json_file

    info = load_json_file(folder / "meta" / "info.json", DatasetError)
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict):
        raise DatasetError(folder / "meta" / "info.json", "is not a LeRobot info.json (no features object)")
    v = info.get("codebase_version")
    if v != "v3.0":
        raise DatasetError(folder / "meta" / "info.json", f"codebase_version {v!r}: only LeRobot v3.0 datasets "
                                                           "are read (convert older ones with LeRobot's converter)")
    return info


def _column_array(col, n_rows: int, shape: list[int], name: str, where: Path) -> np.ndarray:
    """A parquet column of (nested) lists or scalars -> (n_rows, *shape) float array."""
    import pyarrow as pa

    col = col.combine_chunks() if hasattr(col, "combine_chunks") else col
    flat = col
    while pa.types.is_list(flat.type) or pa.types.is_large_list(flat.type) or pa.types.is_fixed_size_list(flat.type):
        if flat.null_count:
            raise DatasetError(where, f"feature {name!r} has missing values")
        flat = flat.flatten()
    if not (pa.types.is_floating(flat.type) or pa.types.is_integer(flat.type) or pa.types.is_boolean(flat.type)):
        raise DatasetError(where, f"feature {name!r} holds {flat.type}, not numbers")
    if flat.null_count:
        raise DatasetError(where, f"feature {name!r} has missing values")
    vals = flat.to_numpy(zero_copy_only=False)
    per = int(np.prod(shape)) if shape else 1
    if vals.size != n_rows * per:
        raise DatasetError(where, f"feature {name!r} holds {vals.size} values for {n_rows} frames, its shape "
                                  f"{shape} says {n_rows * per}")
    return vals.reshape([n_rows] + ([] if shape == [1] else list(shape)))


def read_lerobot_source(folder: str | os.PathLike, mapping: dict[str, str]):
    """Arrays by target key (T, ...), episode ends (E,), task text per episode, fps, and the mapping used."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    folder = Path(folder)
    info = _lerobot_info(folder)
    feats: dict[str, Any] = info["features"]
    used = {t: mapping.get(t, LEROBOT_DEFAULTS[t]) for t in TARGETS}
    used = {t: s for t, s in used.items() if t in mapping or s in feats}
    for t in REQUIRED:
        if t not in used:
            raise DatasetError(folder, f"has no feature {LEROBOT_DEFAULTS[t]!r} for {t}; map one with --map "
                                       f"{t}=FEATURE (features: {', '.join(sorted(feats))})")
    for t, s in used.items():
        if s not in feats:
            raise DatasetError(folder, f"has no feature {s!r} (mapped to {t}; features: {', '.join(sorted(feats))})")
        ft = feats[s]
        shape = ft.get("shape") if isinstance(ft, dict) else None
        if not isinstance(shape, list) or not shape or not all(
                isinstance(d, int) and not isinstance(d, bool) and d > 0 for d in shape):
            raise DatasetError(folder / "meta" / "info.json", f"feature {s!r} has no valid shape (a list of "
                                                               f"positive integers), got {str(shape)[:60]}")
        dt = ft.get("dtype")
        if dt in ("video", "image", "string"):
            raise DatasetError(folder, f"feature {s!r} is a {dt} feature; {t} needs numbers")
    files = sorted((folder / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        raise DatasetError(folder, "has no data/chunk-*/file-*.parquet frame files")
    if sum(f.stat().st_size for f in files) > MAX_PARQUET_BYTES:
        raise DatasetError(folder, f"frame files exceed {MAX_PARQUET_BYTES / 1024**3:g} GiB (everything is held in memory)")
    cols = sorted(set(used.values()) | {"episode_index"} | ({"index"} if "index" in feats else set())
                  | ({"task_index"} if "task_index" in feats else set()))
    try:
        table = pa.concat_tables([pq.read_table(f, columns=cols) for f in files])
    except Exception as exc:  # a damaged file, a column LeRobot's info promises but the files lack
        raise DatasetError(folder, f"frame files cannot be read ({exc.__class__.__name__}: "
                                   f"{' '.join(str(exc).split())[:200]})") from None
    if "index" in cols:
        order = np.argsort(np.asarray(table.column("index").to_numpy(zero_copy_only=False)), kind="stable")
        table = table.take(pa.array(order))
    ep = np.asarray(table.column("episode_index").to_numpy(zero_copy_only=False), dtype=np.int64)
    if len(ep) == 0:
        raise DatasetError(folder, "holds no frames")
    if np.any(np.diff(ep) < 0):
        raise DatasetError(folder, "episode_index is not sorted by frame index (episodes interleave)")
    change = np.flatnonzero(np.diff(ep)) + 1
    ends = np.concatenate([change, [len(ep)]]).astype(np.int64)
    arrays = {}
    for t, s in used.items():
        shape = list(feats[s]["shape"])
        arrays[t] = _column_array(table.column(s), len(table), shape, s, folder).astype(np.float32)
    tasks = _lerobot_tasks(folder, table, ends)
    fps = info.get("fps")
    return arrays, ends, tasks, (float(fps) if isinstance(fps, (int, float)) and fps > 0 else None), used


def _lerobot_tasks(folder: Path, table, ends: np.ndarray) -> list[str | None]:
    """The task text of each episode (its first frame's task_index in meta/tasks.parquet), None if unknown."""
    import pyarrow.parquet as pq

    path = folder / "meta" / "tasks.parquet"
    if "task_index" not in table.column_names or not path.is_file():
        return [None] * len(ends)
    try:
        t = pq.read_table(path)
        names = t.column_names
        text_col = "task" if "task" in names else ("__index_level_0__" if "__index_level_0__" in names else None)
        if text_col is None or "task_index" not in names:
            return [None] * len(ends)
        lookup = dict(zip(t.column("task_index").to_pylist(), t.column(text_col).to_pylist()))
    except Exception:
        return [None] * len(ends)
    ti = table.column("task_index").to_numpy(zero_copy_only=False)
    starts = np.concatenate([[0], ends[:-1]])
    return [lookup.get(int(ti[s])) for s in starts]


# ----------------------------------------------------------------------------- zarr source
def read_zarr_source(path: str | os.PathLike, mapping: dict[str, str]):
    from afford_studio.data.layout import inspect_store

    layout = inspect_store(path, need=())
    used = {t: mapping.get(t, t) for t in TARGETS}
    used = {t: s for t, s in used.items() if t in mapping or s in layout.shapes}
    for t in REQUIRED:
        if t not in used:
            raise DatasetError(layout.path, f"has no data/{t}; map an array with --map {t}=KEY "
                                            f"(arrays: {', '.join(sorted(layout.shapes))})")
    for t, s in used.items():
        if s not in layout.shapes:
            raise DatasetError(layout.path, f"has no array data/{s} (mapped to {t}; arrays: "
                                            f"{', '.join(sorted(layout.shapes))})")
    arrays = {}
    for t, s in used.items():
        a = layout.read(s)
        if not (np.issubdtype(a.dtype, np.number) or a.dtype == np.bool_):
            raise DatasetError(layout.path, f"data/{s} holds {a.dtype}, not numbers")
        arrays[t] = a.astype(np.float32)
    infos = layout.attrs.get("episodes") if isinstance(layout.attrs.get("episodes"), list) else []
    tasks = [i.get("task") if isinstance(i, dict) else None for i in infos[: layout.n_episodes]]
    tasks += [None] * (layout.n_episodes - len(tasks))
    fps = layout.attrs.get("fps")
    return arrays, layout.ends, tasks, (float(fps) if isinstance(fps, (int, float)) and fps > 0 else None), used


# ----------------------------------------------------------------------------- checks and writing
def check_arrays(arrays: dict[str, np.ndarray], used: dict[str, str], where: Path) -> dict[str, np.ndarray]:
    """Shape-check (and flat 1-wide -> (T, 1)) every mapped array; refusals name target and source."""
    out = {}
    for t, a in arrays.items():
        src = used[t]
        if a.ndim == 1 and t in ("state", "action"):
            a = a[:, None]
        expect = {"state": "(T, D)", "action": "(T, A)", "point_cloud": "(T, N, 3 + C)", "contact": "(T, 3)",
                  "trajectory": "(T, L, 3)"}[t]
        ok = {"state": a.ndim == 2, "action": a.ndim == 2,
              "point_cloud": a.ndim == 3 and a.shape[2] >= 3 and a.shape[1] > 0,
              "contact": a.ndim == 2 and a.shape[1] == 3,
              "trajectory": a.ndim == 3 and a.shape[2] == 3 and a.shape[1] > 0}[t]
        if not ok:
            hint = ""
            if t == "point_cloud" and a.ndim == 2 and a.shape[1] % 3 == 0:
                hint = " (a flattened cloud? give its feature the shape [N, 3])"
            raise DatasetError(where, f"{src!r} has per-frame shape {list(a.shape[1:])}; {t} must be {expect}{hint}")
        if not np.all(np.isfinite(a)):
            raise DatasetError(where, f"{src!r} (mapped to {t}) holds NaN or inf")
        out[t] = np.ascontiguousarray(a, dtype=np.float32)
    return out


def _is_ours(arrays: dict[str, np.ndarray]) -> bool:
    from afford_studio.data.replay import N_TRAJ

    return (set(TARGETS) <= set(arrays) and arrays["state"].shape[1] == 16 and arrays["action"].shape[1] == 9
            and arrays["point_cloud"].shape[2] == 3 and arrays["trajectory"].shape[1] == N_TRAJ)


def import_dataset(src: str | os.PathLike, out: str | os.PathLike, maps: list[str] | None = None,
                   overwrite: bool = False) -> ImportSummary:
    """Import ``src`` (a LeRobot v3.0 folder or a zarr store) into a new store ``out`` (see the module doc)."""
    import zarr

    from afford_studio.data.replay import FORMAT, _time_chunks, compressor, is_store
    from afford_studio.io import atomic_folder, to_jsonable

    mapping = parse_maps(maps)
    s, o = Path(src), Path(out)
    if not s.exists():
        raise DatasetError(s, "does not exist")
    if s.is_dir() and (s / "meta" / "info.json").is_file():
        kind = "lerobot"
    elif s.is_dir() and is_store(s):
        kind = "zarr"
    else:
        raise DatasetError(s, "is neither a LeRobot v3.0 dataset (meta/info.json) nor a zarr replay store")
    res_o, res_s = o.resolve(), s.resolve()
    if res_o == res_s or res_s in res_o.parents or res_o in res_s.parents:
        raise UsageError(o, f"the output must not overlap the source {s}")
    if o.exists() or o.is_symlink():
        if not overwrite:
            raise UsageError(o, "exists (pass --overwrite to replace an earlier import)")
        if o.is_symlink() or not o.is_dir() or not _is_import(o):
            raise UsageError(o, "exists and is not an earlier dataset import; refusing to replace it")
    reader = read_lerobot_source if kind == "lerobot" else read_zarr_source
    arrays, ends, tasks, fps, used = reader(s, mapping)
    arrays = check_arrays(arrays, used, s)
    T = int(ends[-1])
    for t, a in arrays.items():
        if len(a) < T:
            raise DatasetError(s, f"{used[t]!r} has {len(a)} frames, the episodes need {T}")
        arrays[t] = a[:T]
    ours = _is_ours(arrays)
    E = len(ends)
    starts = np.concatenate([[0], ends[:-1]]).astype(np.int64)
    infos = [{"task": tasks[e], "source_episode": e, "steps": int(ends[e] - starts[e])} for e in range(E)]
    with atomic_folder(o) as tmp:
        tmp.chmod(0o755)
        root = zarr.open_group(str(tmp), mode="w", zarr_format=2)
        data, meta = root.require_group("data"), root.require_group("meta")
        for t, a in arrays.items():
            data.create_array(t, shape=a.shape, chunks=_time_chunks(a.shape, 4), dtype="float32",
                              compressors=compressor(2))[...] = a
        meta_arrays: dict[str, np.ndarray] = {"episode_ends": ends.astype(np.int64)}
        if ours:  # the collector's per-episode arrays, so the store is ours in full
            meta_arrays.update(contact=arrays["contact"][starts], trajectory=arrays["trajectory"][starts],
                               attempt=np.arange(E, dtype=np.int64))
        for k, v in meta_arrays.items():
            meta.create_array(k, shape=v.shape, chunks=(1024,) + v.shape[1:], dtype=v.dtype,
                              compressors=compressor(2))[...] = v
        attrs: dict[str, Any] = {"imported_from": {"source": str(res_s), "kind": kind, "mapping": used},
                                 "committed_episodes": E, "episodes": infos}
        if fps is not None:
            attrs["fps"] = fps
        if ours:
            root.require_group("scenes")
            attrs.update({"format": FORMAT, "n_points": int(arrays["point_cloud"].shape[1]), "failures": []})
        root.attrs.update(to_jsonable(attrs))
    return ImportSummary(res_o, kind, E, T, used, {t: tuple(a.shape[1:]) for t, a in arrays.items()}, ours)


def _is_import(path: Path) -> bool:
    """An earlier output of :func:`import_dataset` (a zarr 2 group whose root attributes say so)."""
    try:
        attrs = json.loads((path / ".zattrs").read_text()) if (path / ".zattrs").is_file() else {}
    except (OSError, ValueError):
        return False
    return isinstance(attrs, dict) and "imported_from" in attrs and (path / ".zgroup").is_file()
