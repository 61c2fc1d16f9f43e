"""Export a replay store for other tools: LeRobot's v3.0 dataset format, written with pyarrow alone.

The ``lerobot`` package cannot be installed next to this project (lerobot 0.4.4 asks for rerun-sdk < 0.27
and torch < 2.11; our code needs rerun-sdk 0.41 and was tested with torch 2.13; docs/interop.md), so the
files are written directly in the layout its ``LeRobotDataset`` / ``LeRobotDatasetMetadata`` read
(codebase version ``v3.0``); :mod:`afford_studio.data.importer` reads such folders back into a store::

    OUT/meta/info.json                                 codebase_version, fps, features, totals, paths
    OUT/meta/stats.json                                per feature: min, max, mean, std, count
    OUT/meta/tasks.parquet                             task text (pandas index) -> task_index
    OUT/meta/episodes/chunk-000/file-000.parquet       one row per episode: episode_index, tasks, length,
                                                       data/chunk_index, data/file_index, dataset_from_index,
                                                       dataset_to_index, meta/episodes/chunk_index, ...
    OUT/data/chunk-000/file-000.parquet                one row per frame (files of <= 100 MB)

Frame features: ``observation.state`` (16,), ``action`` (9,), ``observation.point_cloud`` (N, 3),
``observation.contact`` (3,), ``observation.trajectory`` (8, 3) (when the store has them),
``observation.image`` (h, w, 3) PNG images (stores collected with ``--store-images``), and LeRobot's
``timestamp``, ``frame_index``, ``episode_index``, ``index``, ``task_index``. The task text per episode
comes from its task (``TaskSpec.text``) or ``task_text``. Each episode row also carries our episode info
(object, split, level, seed) under ``info/...``. :func:`read_lerobot` reads such a folder back.
"""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from afford_studio.errors import DatasetError

from afford_studio.io import atomic_folder

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's default)
DATA_FILE_MB = 100  # max size of one data file (LeRobot's default)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
STATE_NAMES = [f"joint_{i}" for i in range(7)] + ["finger_0", "finger_1", "tcp_x", "tcp_y", "tcp_z",
                                                  "tcp_qw", "tcp_qx", "tcp_qy", "tcp_qz"]
ACTION_NAMES = [f"joint_{i}" for i in range(7)] + ["finger_0", "finger_1"]
DEFAULT_FPS = 25.0  # the collector's control rate, for stores that do not record one
FPS_RANGE = (1e-3, 1e4)  # frames per second an export accepts (timestamps stay finite float32)


def _task_text(task) -> str:
    """The instruction of a registered task (``TaskSpec.text``), else the task's name as given."""
    from afford_studio.tasks import get_task

    try:
        return get_task(str(task)).text
    except KeyError:
        return str(task or "demonstration")


class ExportError(DatasetError):
    """The source or the destination of an export is unusable; the message names it."""


#: the exporter's record of the files it wrote into an export folder (relative path -> size in bytes);
#: ``--overwrite`` replaces a folder only when everything in it is listed here, unchanged in size
MANIFEST = ".afford-studio-export.json"


def _check_export_target(src: Path, out: Path, overwrite: bool, kind: str) -> None:
    """Refuse, before anything is written: source and output that overlap in either direction (the same
    folder, the output inside the source, the source inside the output), an existing output without
    ``overwrite``, and an existing output that this exporter did not write in full: no manifest
    (:data:`MANIFEST`) of ``kind``, or a file or folder the manifest does not list (a user's notes, the
    source itself), which replacing it would delete. ``src`` and ``out`` are resolved paths."""
    if out == src or src in out.parents:
        raise ExportError(out, f"the export must not go inside the source store {src}")
    if out in src.parents:
        raise ExportError(out, f"the source store {src} lies inside this folder; replacing it would delete "
                               "the source (choose another OUT)")
    if not out.exists() and not out.is_symlink():
        return
    if not overwrite:
        raise ExportError(out, "exists (pass --overwrite to replace an earlier export)")
    if out.is_symlink() or not out.is_dir():
        raise ExportError(out, "exists and is not a folder; refusing to replace it")
    from afford_studio.errors import load_json_file

    man_path = out / MANIFEST
    if not man_path.is_file() or man_path.is_symlink():
        what = {"lerobot": "a LeRobot dataset", "dp-zarr2": "a zarr format 2 store"}[kind]
        raise ExportError(out, f"exists and is not {what} this exporter wrote (no {MANIFEST}); refusing to "
                               "replace it (delete it yourself or choose another OUT)")
    man = load_json_file(man_path, ExportError)
    files = man.get("files") if isinstance(man, dict) else None
    if not isinstance(man, dict) or man.get("kind") != kind or not isinstance(files, dict):
        raise ExportError(man_path, f"is not the manifest of an afford-studio {kind} export; refusing to "
                                    "replace the folder")
    dirs = {str(Path(f).parent) for f in files} | {"."}
    dirs |= {str(q) for f in files for q in Path(f).parents}
    for dirpath, dirnames, filenames in os.walk(out):
        here = Path(dirpath)
        for name in dirnames + filenames:
            p = here / name
            rel = str(p.relative_to(out))
            if rel == MANIFEST:
                continue
            if p.is_symlink():
                raise ExportError(p, "is a symlink the export did not write; refusing to replace the folder")
            if p.is_dir():
                if rel not in dirs:
                    raise ExportError(p, "was not written by the export; refusing to replace the folder "
                                         "(move it away or choose another OUT)")
            elif rel not in files:
                raise ExportError(p, "was not written by the export; refusing to replace the folder "
                                     "(move it away or choose another OUT)")
            elif p.stat().st_size != files[rel]:
                raise ExportError(p, "changed since the export wrote it; refusing to replace the folder")


def _write_manifest(folder: Path, kind: str, src: Path) -> None:
    """Record every file just written into ``folder`` (the temp folder of an export) with its size."""
    files = {}
    for dirpath, _dirs, filenames in os.walk(folder):
        for name in filenames:
            p = Path(dirpath) / name
            files[str(p.relative_to(folder))] = p.stat().st_size
    (folder / MANIFEST).write_text(json.dumps({"format": "afford-studio-export", "version": 1, "kind": kind,
                                               "source": str(src), "files": files}, indent=1) + "\n")


def _check_source(root, src: Path, E: int) -> tuple[np.ndarray, int]:
    """The committed episode ends of a replay store, after the checks an export needs: integer, 1-D,
    increasing strictly from > 0, within every ``data/`` array. Returns (ends (E,), frames T)."""
    from afford_studio.data.replay import checked_episode_ends

    ends = checked_episode_ends(root, src, E)
    T = int(ends[-1]) if E else 0
    for name, arr in root["data"].arrays():
        if arr.ndim == 0 or arr.shape[0] < T:
            raise ExportError(src, f"data/{name} holds {arr.shape[0] if arr.ndim else 0} frames but "
                                   f"episode_ends says {T}")
    return ends, T


def _check_finite(src: Path, name: str, v: np.ndarray) -> None:
    """Refuse a float array holding NaN or inf (naming the first bad frame): LeRobot and DP would train on it."""
    if v.dtype.kind == "f" and v.size and not np.all(np.isfinite(v)):
        bad = ~np.isfinite(v.reshape(len(v), -1)).all(axis=1) if v.ndim else np.array([True])
        raise ExportError(src, f"{name} holds NaN or inf (frame {int(np.flatnonzero(bad)[0])}); refusing to export it")


@dataclass
class ExportSummary:
    out: Path
    episodes: int
    frames: int
    fps: float
    features: list[str]
    data_files: int


def _pa():
    import pyarrow as pa
    import pyarrow.parquet as pq

    return pa, pq


def _feature_arrays(root, T: int, src: Path | str = "") -> dict[str, np.ndarray]:
    """Our step arrays under LeRobot feature names, the committed rows only."""
    from afford_studio.data.integrity import read_array

    names = {"state": "observation.state", "action": "action", "point_cloud": "observation.point_cloud",
             "contact": "observation.contact", "trajectory": "observation.trajectory", "img": "observation.image"}
    out = {}
    for k, name in names.items():
        if f"data/{k}" in root:
            a = read_array(root[f"data/{k}"], src, f"data/{k}", T)
            out[name] = a if k == "img" else a.astype(np.float32)
    for need in ("observation.state", "action"):
        if need not in out:
            raise ExportError(src, f"store lacks data/{need.split('.')[-1]}")
    return out


def _arrow_type(pa, shape: tuple[int, ...]):
    """Fixed-size nested lists of float32 for a (d,) / (a, b) feature (datasets' Sequence / Array2D)."""
    t = pa.float32()
    for d in reversed(shape):
        t = pa.list_(t, int(d))
    return t


def _column(pa, a: np.ndarray):
    """A (T, ...) float32 array as a fixed-size-list arrow column (zero-copy flatten)."""
    flat = pa.array(np.ascontiguousarray(a, dtype=np.float32).reshape(-1))
    for d in reversed(a.shape[1:]):
        flat = pa.FixedSizeListArray.from_arrays(flat, int(d))
    return flat


def _png(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(img, dtype=np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def _stats(a: np.ndarray) -> dict[str, list]:
    """LeRobot's per-feature statistics over frames (axis 0); images per channel in [0, 1]."""
    if a.dtype == np.uint8:  # (T, h, w, 3): per channel, shape (3, 1, 1) like LeRobot's image stats
        x = a.reshape(-1, 3).astype(np.float64) / 255.0
        r = lambda v: v.reshape(3, 1, 1).tolist()  # noqa: E731
        return {"min": r(x.min(0)), "max": r(x.max(0)), "mean": r(x.mean(0)), "std": r(x.std(0)), "count": [len(a)]}
    x = a.astype(np.float64)
    return {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
            "std": x.std(0).tolist(), "count": [len(a)]}


def _features(arrays: dict[str, np.ndarray], fps: float) -> dict[str, dict[str, Any]]:
    feats: dict[str, dict[str, Any]] = {}
    for name, a in arrays.items():
        if name == "observation.image":
            feats[name] = {"dtype": "image", "shape": list(a.shape[1:]), "names": ["height", "width", "channel"]}
            continue
        names = {"observation.state": STATE_NAMES, "action": ACTION_NAMES}.get(name)
        if names is not None and (a.ndim != 2 or len(names) != a.shape[1]):  # another robot's widths
            names = None
        if names is None and a.ndim == 2:
            names = ["x", "y", "z"] if a.shape[1] == 3 else None
        if a.ndim == 3:
            names = ["point", "xyz"] if name == "observation.point_cloud" else ["waypoint", "xyz"]
        feats[name] = {"dtype": "float32", "shape": list(a.shape[1:]), "names": names}
    for k, dt in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                  ("index", "int64"), ("task_index", "int64")):
        feats[k] = {"dtype": dt, "shape": [1], "names": None}
    return feats


def _write_tasks(pa, pq, path: Path, tasks: list[str]) -> None:
    """meta/tasks.parquet as pandas writes ``DataFrame({"task_index": ...}, index=tasks)`` (LeRobot reads it
    with ``pd.read_parquet`` and looks tasks up by index)."""
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()),
                      "__index_level_0__": pa.array(tasks, pa.string())})
    pandas_meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode", "numpy_type": "object",
             "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    pq.write_table(table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()}), path)


def _export_fps(fps: float | None, settings: dict, src: Path) -> float:
    """The export's frame rate: ``--fps`` when given (checked), else the store's own, else ``DEFAULT_FPS``."""
    if fps is not None and not (np.isfinite(fps) and FPS_RANGE[0] <= fps <= FPS_RANGE[1]):
        raise ExportError("--fps", f"must be a finite rate in [{FPS_RANGE[0]:g}, {FPS_RANGE[1]:g}] frames per second, "
                                   f"got {fps}")
    try:
        fps = float(fps if fps is not None else settings["fps"] or DEFAULT_FPS)
    except (TypeError, ValueError):
        raise ExportError(src, f"the store's fps attribute {settings['fps']!r} is not a number") from None
    if not (np.isfinite(fps) and FPS_RANGE[0] <= fps <= FPS_RANGE[1]):
        raise ExportError(src, f"the store's fps {fps} is not a finite rate in [{FPS_RANGE[0]:g}, {FPS_RANGE[1]:g}]; "
                               "pass --fps")
    return fps


def _file_plan(starts: np.ndarray, ends: np.ndarray, per_file: int) -> np.ndarray:
    """The data file of each episode: whole episodes per file, a new file once the next would pass
    ``per_file`` rows (``DATA_FILE_MB``)."""
    file_of = np.zeros(len(starts), dtype=np.int64)
    f, rows = 0, 0
    for e in range(len(starts)):
        n = int(ends[e] - starts[e])
        if rows and rows + n > per_file:
            f, rows = f + 1, 0
        file_of[e] = f
        rows += n
    return file_of


def _frame_columns(pa, arrays: dict[str, np.ndarray], lo: int, hi: int, frame_index: np.ndarray,
                   episode_index: np.ndarray, task_of: np.ndarray, fps: float) -> dict[str, Any]:
    """The columns of frames ``lo:hi`` of one data file: the features (images as PNG structs) and LeRobot's
    bookkeeping columns."""
    cols: dict[str, Any] = {}
    for name, a in arrays.items():
        if name == "observation.image":
            cols[name] = pa.array([{"bytes": _png(im), "path": None} for im in a[lo:hi]],
                                  pa.struct([("bytes", pa.binary()), ("path", pa.string())]))
        else:
            cols[name] = _column(pa, a[lo:hi])
    cols["timestamp"] = pa.array((frame_index[lo:hi] / fps).astype(np.float32))
    cols["frame_index"] = pa.array(frame_index[lo:hi])
    cols["episode_index"] = pa.array(episode_index[lo:hi])
    cols["index"] = pa.array(np.arange(lo, hi, dtype=np.int64))
    cols["task_index"] = pa.array(task_of[episode_index[lo:hi]])
    return cols


def _episode_columns(pa, infos: list[dict], texts: list[str], arrays: dict[str, np.ndarray], starts: np.ndarray,
                     ends: np.ndarray, file_of: np.ndarray) -> dict[str, Any]:
    """The episodes metadata table (one file): where each episode lies, our episode info, and LeRobot's
    per-episode stats columns."""
    E = len(starts)
    ep_cols: dict[str, Any] = {
        "episode_index": pa.array(np.arange(E, dtype=np.int64)),
        "tasks": pa.array([[t] for t in texts], pa.list_(pa.string())),
        "length": pa.array(ends - starts),
        "data/chunk_index": pa.array(file_of // CHUNKS_SIZE),
        "data/file_index": pa.array(file_of % CHUNKS_SIZE),
        "dataset_from_index": pa.array(starts),
        "dataset_to_index": pa.array(ends),
        "meta/episodes/chunk_index": pa.array(np.zeros(E, dtype=np.int64)),
        "meta/episodes/file_index": pa.array(np.zeros(E, dtype=np.int64)),
    }
    for k in ("task", "category", "object_id", "split", "level", "seed", "noise_seed", "attempt"):
        vals = [i.get(k) for i in infos]
        if any(v is not None for v in vals):
            ep_cols[f"info/{k}"] = pa.array([None if v is None else str(v) for v in vals], pa.string())
    for name, a in arrays.items():
        if name == "observation.image":
            continue
        for stat in ("min", "max", "mean"):
            fn = getattr(np, stat)
            ep_cols[f"stats/{name}/{stat}"] = pa.array(
                [np.asarray(fn(a[s:t], axis=0), dtype=np.float64).reshape(-1).tolist() for s, t in zip(starts, ends)],
                pa.list_(pa.float64()))
        ep_cols[f"stats/{name}/count"] = pa.array([[int(t - s)] for s, t in zip(starts, ends)], pa.list_(pa.int64()))
    return ep_cols


def export_lerobot(src: str | os.PathLike, out: str | os.PathLike, task_text: str | None = None,
                   fps: float | None = None, overwrite: bool = False, robot_type: str = "franka_panda") -> ExportSummary:
    """Write the committed episodes of replay store ``src`` as a LeRobot v3.0 dataset folder ``out``.

    Everything is validated before anything is written; ``out`` is built under a temp name and swapped in
    whole. An existing ``out`` is replaced only with ``overwrite`` and only if it is a LeRobot dataset
    (has ``meta/info.json``)."""
    from afford_studio.data.replay import committed_count, episode_infos, open_replay, store_settings

    from afford_studio.data.layout import inspect_store

    pa, pq = _pa()
    inspect_store(src)  # a missing, damaged or inconsistent store: one DatasetError naming it
    src, out = Path(src).resolve(), Path(out).resolve()
    root = open_replay(src)
    _check_export_target(src, out, overwrite, "lerobot")
    E = committed_count(root)
    if E == 0:
        raise ExportError(src, "holds no committed episodes")
    _ends, T = _check_source(root, src, E)
    infos = episode_infos(src)
    settings = store_settings(root)
    fps = _export_fps(fps, settings, src)
    arrays = _feature_arrays(root, T, src)
    for name, a in arrays.items():
        _check_finite(src, f"data/{name.split('.')[-1]}", a)
    features = _features(arrays, fps)

    texts = [task_text or _task_text(i.get("task")) for i in infos]
    tasks = list(dict.fromkeys(texts))
    task_of = np.array([tasks.index(t) for t in texts], dtype=np.int64)
    starts = np.array([i["start"] for i in infos], dtype=np.int64)
    ends = np.array([i["end"] for i in infos], dtype=np.int64)
    episode_index = np.repeat(np.arange(E, dtype=np.int64), ends - starts)
    frame_index = np.arange(T, dtype=np.int64) - np.repeat(starts, ends - starts)

    row_bytes = sum(a[0].nbytes for a in arrays.values()) + 40
    file_of = _file_plan(starts, ends, max(1, int(DATA_FILE_MB * 1e6 // row_bytes)))
    n_files = int(file_of[-1]) + 1
    with atomic_folder(out) as tmp:
        tmp.chmod(0o755)  # a dataset folder others read, not a private temp folder
        (tmp / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
        for f in range(n_files):
            eps = np.flatnonzero(file_of == f)
            lo, hi = int(starts[eps[0]]), int(ends[eps[-1]])
            cols = _frame_columns(pa, arrays, lo, hi, frame_index, episode_index, task_of, fps)
            path = tmp / DATA_PATH.format(chunk_index=f // CHUNKS_SIZE, file_index=f % CHUNKS_SIZE)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.table(cols), path)
        ep_cols = _episode_columns(pa, infos, texts, arrays, starts, ends, file_of)
        pq.write_table(pa.table(ep_cols), tmp / EPISODES_PATH.format(chunk_index=0, file_index=0))
        _write_tasks(pa, pq, tmp / "meta" / "tasks.parquet", tasks)
        stats = {name: _stats(a) for name, a in arrays.items()}
        for k, v in (("timestamp", frame_index / fps), ("frame_index", frame_index), ("episode_index", episode_index),
                     ("index", np.arange(T)), ("task_index", task_of[episode_index])):
            stats[k] = _stats(np.asarray(v, dtype=np.float64)[:, None])
        (tmp / "meta" / "stats.json").write_text(json.dumps(stats, indent=1))
        info = {
            "codebase_version": CODEBASE_VERSION, "robot_type": robot_type, "total_episodes": E, "total_frames": T,
            "total_tasks": len(tasks), "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILE_MB,
            "video_files_size_in_mb": 200, "fps": fps, "splits": {"train": f"0:{E}"}, "data_path": DATA_PATH,
            "video_path": None, "features": features,
            "afford_studio": {"source": str(src), "n_points": settings["n_points"],
                              "camera_resolution": settings["camera_resolution"]},
        }
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=2))
        _write_manifest(tmp, "lerobot", src)
    return ExportSummary(out, E, T, fps, list(features), n_files)


def read_lerobot(folder: str | os.PathLike) -> tuple[dict[str, np.ndarray], np.ndarray, dict[str, Any], list[str]]:
    """Read a LeRobot v3.0 folder (as written by :func:`export_lerobot`) back: frame arrays by feature name
    ((T, ...) numpy; images decoded to (T, h, w, 3) uint8), episode ends (E,), info.json, and the task text
    of each episode."""
    from PIL import Image

    pa, pq = _pa()
    folder = Path(folder)
    info_path = folder / "meta" / "info.json"
    if not info_path.is_file():
        raise ExportError(f"{folder}: not a LeRobot dataset (no meta/info.json)")
    info = json.loads(info_path.read_text())
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise ExportError(f"{folder}: codebase_version {info.get('codebase_version')!r}, expected {CODEBASE_VERSION}")
    table = pa.concat_tables([pq.read_table(p) for p in sorted((folder / "data").glob("chunk-*/file-*.parquet"))])
    out: dict[str, np.ndarray] = {}
    for name, ft in info["features"].items():
        col = table.column(name).combine_chunks()
        if ft["dtype"] == "image":
            out[name] = np.stack([np.asarray(Image.open(io.BytesIO(v["bytes"]))) for v in col.to_pylist()])
        elif ft["shape"] == [1]:
            out[name] = col.to_numpy()
        else:
            flat = col
            for _ in ft["shape"]:
                flat = flat.flatten()
            out[name] = flat.to_numpy().reshape([len(table)] + ft["shape"])
    eps = pq.read_table(folder / EPISODES_PATH.format(chunk_index=0, file_index=0))
    ends = eps.column("dataset_to_index").to_numpy()
    tasks = [t[0] for t in eps.column("tasks").to_pylist()]
    return out, ends, info, tasks


def export_zarr2(src: str | os.PathLike, out: str | os.PathLike, overwrite: bool = False) -> ExportSummary:
    """Copy a replay store of either zarr format (stores written before the switch are format 3) into a
    zarr format 2 store with Diffusion Policy's / DP3's layout and Blosc compression: the committed
    episodes only, every ``data/`` and ``meta/`` array, the first-frame scenes under ``scenes/``, and
    the root attributes. Built under a temp name and swapped in whole."""
    import zarr

    from afford_studio.data.integrity import all_chunks_written, check_scene_chunks, read_array
    from afford_studio.data.layout import inspect_store
    from afford_studio.data.replay import _scenes_group, committed_count, compressor, open_replay

    inspect_store(src, need=())  # a missing, damaged or inconsistent store: one DatasetError naming it
    src, out = Path(src).resolve(), Path(out).resolve()
    root = open_replay(src)
    _check_export_target(src, out, overwrite, "dp-zarr2")
    E = committed_count(root)
    if E == 0:
        raise ExportError(src, "holds no committed episodes")
    ends, T = _check_source(root, src, E)

    def copy(dst_group, name, a, rows):
        v = read_array(a, src, f"{a.path}", rows)
        _check_finite(src, f"{dst_group.path}/{name}".lstrip("/"), v)  # inside the temp folder: nothing at OUT yet
        chunks = (a.chunks[0],) + tuple(v.shape[1:]) if v.ndim else ()
        with all_chunks_written():  # the copied ``chunks: complete`` attribute stays true
            d = dst_group.create_array(name, shape=v.shape, chunks=chunks or None, dtype=v.dtype,
                                       compressors=compressor(2))
            d[...] = v

    with atomic_folder(out) as tmp:
        tmp.chmod(0o755)
        dst = zarr.open_group(str(tmp), mode="w", zarr_format=2)
        for group, rows in (("data", T), ("meta", E)):
            g = dst.require_group(group)
            for name, a in root[group].arrays():
                copy(g, name, a, rows)
        scenes = _scenes_group(root)
        if scenes is not None:
            sg = dst.require_group("scenes")
            for name in sorted(scenes.group_keys()):
                if name.startswith("ep_") and int(name[3:]) < E:
                    check_scene_chunks(root, src, scenes[name])
                    g = sg.create_group(name)
                    for k, a in scenes[name].arrays():
                        copy(g, k, a, None)
                    g.attrs.update(dict(scenes[name].attrs))
        attrs = dict(root.attrs)
        if "committed_episodes" in attrs:
            attrs["committed_episodes"] = E
            attrs["episodes"] = list(attrs.get("episodes", []))[:E]
        dst.attrs.update(attrs)
        _write_manifest(tmp, "dp-zarr2", src)
    return ExportSummary(out, E, T, float(root.attrs.get("fps") or DEFAULT_FPS), sorted(root["data"].array_keys()), 1)
