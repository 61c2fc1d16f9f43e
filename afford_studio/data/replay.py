"""The demonstration dataset: a zarr **format 2** group in Diffusion Policy's replay-buffer layout.

Diffusion Policy's ``ReplayBuffer`` (``create_from_path`` / ``copy_from_path``) and DP3's datasets open a
store written here unchanged (their code needs zarr 2.x: it calls zarr 2's API, e.g. ``zarr.DirectoryStore``;
the store itself reads in zarr 2.x and 3 alike): a ``.zgroup`` root, ``data/<key>`` arrays chunked
along time and compressed with numcodecs Blosc (zstd), and ``meta/episode_ends``. Keys (exact; other
modules depend on them)::

    data/point_cloud   (T, N, 3)  float32   world frame, workspace crop + FPS
    data/state         (T, 16)    float32   9 joints, TCP position (3), TCP quaternion wxyz (4)
    data/action        (T, 9)     float32   absolute joint position targets (7 arm + 2 fingers)
    data/contact       (T, 3)     float32   the episode's contact point, repeated on every step
    data/trajectory    (T, 8, 3)  float32   the episode's post-contact trajectory, repeated
    data/img           (T, h, w, 3) uint8   optional (``collect --store-images``): small RGB frames
    data/depth         (T, h, w)  float32   optional, with ``img``: metres, 0 = no return
    meta/episode_ends  (E,)       int64     cumulative exclusive ends
    meta/contact       (E, 3)     float32
    meta/trajectory    (E, 8, 3)  float32
    meta/attempt       (E,)       int64     collection attempt index (resume bookkeeping)
    scenes/ep_{i:05d}             group: color (H, W, 3) uint8, depth (H, W) float32 metres,
                                  mask (H, W) uint8; attrs K, cam_to_world, task, category, seed,
                                  split, part, level (+ object_id, noise_seed, attempt)

The first-frame scenes live outside ``meta/`` because Diffusion Policy's ``copy_from_store`` loads every
member of ``meta`` as an array. Stores written before the switch (zarr format 3, scenes under
``meta/scenes``) are read, and resumed, the same way.

Root attrs: ``committed_episodes`` (the commit marker), ``episodes`` (one info dict per episode: task,
category, seed, split, part, level, object_id, noise_seed, attempt, steps, opening, ...), ``failures``
(one info dict per attempt whose demo failed the task test and was discarded), ``format``, and the
recording settings ``fps`` (control rate), ``n_points``, ``camera_resolution`` [width, height] and,
with images, ``image_resolution`` [width, height].

Appending is crash-safe: an episode's rows and per-episode entries are written first, and the episode
counts only once ``committed_episodes`` says so: one write of the root attribute file (``.zattrs``; zarr's
local store writes every file to a temp name and renames it, so the commit is atomic). Opening a store
for writing drops anything past the last committed episode, so a killed collection resumes where it
stopped. Readers treat a store *without* ``committed_episodes`` (one written by other tools, e.g. DP3's
generators) as fully committed.
"""

from __future__ import annotations

from afford_studio.errors import DatasetError
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from afford_studio.data.integrity import (ReplayFormatError, CHUNKS_ATTR, CHUNKS_COMPLETE, all_chunks_written, check_chunks,
                                          check_array_chunks, check_scene_chunks, check_store_files,
                                          chunks_complete, read_array)
from afford_studio.io import to_jsonable

FORMAT = "afford-studio-replay/1"
STEP_KEYS = ("point_cloud", "state", "action", "contact", "trajectory")
IMAGE_KEYS = ("img", "depth")
N_TRAJ = 8
ZARR_FORMAT = 2  # what new stores are written as (Diffusion Policy / DP3 / zarr 2.x readers)
TIME_CHUNK_BYTES = 2_000_000  # ~2 MB chunks along time, Diffusion Policy's target



class DatasetMissing(DatasetError, FileNotFoundError):
    """The store path does not exist (a ``FileNotFoundError`` too, for callers that catch that)."""

    def __init__(self, path, problem):
        DatasetError.__init__(self, path, problem)

    def __str__(self) -> str:
        return Exception.__str__(self)


def _zarr():
    import zarr

    return zarr


def compressor(zarr_format: int = 2):
    """The codec of every array: Blosc zstd level 3 with byte shuffle (DP3's generators' choice), as the
    numcodecs codec zarr 2 readers expect, or as zarr 3's own codec for older format-3 stores."""
    if zarr_format == 3:
        from zarr.codecs import BloscCodec

        return BloscCodec(cname="zstd", clevel=3, shuffle="shuffle")
    import numcodecs

    return numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.SHUFFLE)


def _fmt(group) -> int:
    return int(group.metadata.zarr_format)


def is_store(path: str | os.PathLike) -> bool:
    """Whether ``path`` holds a zarr group of either format."""
    p = Path(path)
    return (p / ".zgroup").is_file() or (p / "zarr.json").is_file()


def committed_count(root) -> int:
    """Episodes a reader may use: our commit marker, or every episode of a store that has none."""
    c = root.attrs.get("committed_episodes")
    n = int(root["meta/episode_ends"].shape[0]) if "meta/episode_ends" in root else 0
    return n if c is None else min(int(c), n)


def _scenes_group(root):
    """The group holding the first-frame scenes (``scenes``, or ``meta/scenes`` in older stores), or None."""
    for name in ("scenes", "meta/scenes"):
        if name in root:
            return root[name]
    return None


@dataclass
class Episode:
    """One finished demonstration, ready to append."""

    point_cloud: np.ndarray  # (T, N, 3)
    state: np.ndarray  # (T, 16)
    action: np.ndarray  # (T, 9)
    contact: np.ndarray  # (3,)
    trajectory: np.ndarray  # (8, 3)
    scene: dict[str, Any]  # color, depth, mask, K, cam_to_world, meta (dict)
    info: dict[str, Any]  # task, category, seed, split, part, level, object_id, noise_seed, attempt, ...
    img: np.ndarray | None = None  # (T, h, w, 3) uint8, only in stores created with images
    depth: np.ndarray | None = None  # (T, h, w) float32 metres

    @property
    def length(self) -> int:
        return int(len(self.action))


def _time_chunks(shape: tuple[int, ...], itemsize: int) -> tuple[int, ...]:
    """Chunk only along time, ~``TIME_CHUNK_BYTES`` per chunk (Diffusion Policy's rule)."""
    row = itemsize * int(np.prod(shape[1:], dtype=np.int64)) if len(shape) > 1 else itemsize
    return (max(1, min(4096, TIME_CHUNK_BYTES // max(row, 1))),) + tuple(shape[1:])


def _create_arrays(root, n_points: int, image_hw: tuple[int, int] | None) -> None:
    data = root.require_group("data")
    meta = root.require_group("meta")
    spec = {
        "point_cloud": ((0, n_points, 3), "float32"),
        "state": ((0, 16), "float32"),
        "action": ((0, 9), "float32"),
        "contact": ((0, 3), "float32"),
        "trajectory": ((0, N_TRAJ, 3), "float32"),
    }
    if image_hw is not None:
        h, w = image_hw
        spec["img"] = ((0, h, w, 3), "uint8")
        spec["depth"] = ((0, h, w), "float32")
    for k, (shape, dt) in spec.items():
        if k not in data:
            data.create_array(k, shape=shape, chunks=_time_chunks(shape, np.dtype(dt).itemsize), dtype=dt,
                              fill_value=0, compressors=compressor(_fmt(root)))
    mspec = {
        "episode_ends": ((0,), "int64"),
        "contact": ((0, 3), "float32"),
        "trajectory": ((0, N_TRAJ, 3), "float32"),
        "attempt": ((0,), "int64"),
    }
    for k, (shape, dt) in mspec.items():
        if k not in meta:
            meta.create_array(k, shape=shape, chunks=(1024,) + shape[1:], dtype=dt, fill_value=0,
                              compressors=compressor(_fmt(root)))
    root.require_group("scenes")


class ReplayWriter:
    """Append-only writer; ``ReplayWriter(path)`` creates the store or resumes a committed one.

    ``image_hw`` (h, w): create the store with per-step ``img`` / ``depth`` arrays (only when creating;
    a resumed store keeps what it has, and every appended episode must match it). ``settings``: recording
    settings stored in the root attributes when the store is created (``fps``, ``camera_resolution``).
    """

    def __init__(self, path: str | os.PathLike, n_points: int | None = None, image_hw: tuple[int, int] | None = None,
                 settings: dict[str, Any] | None = None):
        zarr = _zarr()
        self.path = str(path)
        if Path(self.path).exists() and not Path(self.path).is_dir():
            raise ReplayFormatError(f"{self.path}: exists and is not a folder (a zarr store is a folder)")
        if is_store(self.path):
            check_store_files(self.path)  # never append through a FIFO, a device or a link out of the store
            self.root = zarr.open_group(self.path, mode="r+")
            if self.root.attrs.get("format") != FORMAT:
                raise ReplayFormatError(f"{self.path} is not an afford-studio replay store "
                                        f"(format {self.root.attrs.get('format')!r}); refusing to append to it")
            pc = self.root["data/point_cloud"]
            if n_points is not None and pc.shape[1] != n_points:
                raise ReplayFormatError(f"{self.path} holds {pc.shape[1]}-point clouds, asked for {n_points}")
            self.n_points = int(pc.shape[1])
            have = tuple(self.root["data/img"].shape[1:3]) if "data/img" in self.root else None
            if image_hw is not None and have != tuple(image_hw):
                raise ReplayFormatError(f"{self.path} stores images {have or 'not at all'}; asked for {tuple(image_hw)}")
            self.image_hw = have
            self._truncate_uncommitted()
        else:
            if Path(self.path).is_dir() and any(Path(self.path).iterdir()):
                raise ReplayFormatError(f"{self.path}: a non-empty folder that is not a zarr store; refusing to write into it")
            if n_points is None:
                raise ValueError("n_points is needed to create a new store")
            self.root = zarr.open_group(self.path, mode="w", zarr_format=ZARR_FORMAT)
            self.n_points = int(n_points)
            self.image_hw = None if image_hw is None else (int(image_hw[0]), int(image_hw[1]))
            _create_arrays(self.root, self.n_points, self.image_hw)
            attrs: dict[str, Any] = {"format": FORMAT, "n_points": self.n_points, **(settings or {})}
            if self.image_hw is not None:
                attrs["image_resolution"] = [self.image_hw[1], self.image_hw[0]]
            attrs.update({"committed_episodes": 0, "episodes": [], "failures": []})
            # every chunk is written (all_chunks_written), so readers may treat a missing one as lost
            attrs[CHUNKS_ATTR] = CHUNKS_COMPLETE
            self.root.attrs.update(to_jsonable(attrs))

    # ------------------------------------------------------------------ state
    @property
    def step_keys(self) -> tuple[str, ...]:
        return STEP_KEYS + (IMAGE_KEYS if self.image_hw is not None else ())

    @property
    def n_episodes(self) -> int:
        return int(self.root.attrs.get("committed_episodes", 0))

    @property
    def n_steps(self) -> int:
        E = self.n_episodes
        return int(self.root["meta/episode_ends"][E - 1]) if E else 0

    def attempts_done(self, **match) -> set[int]:
        """Attempt ids already stored (successes) or recorded as failed, among episodes / failures whose
        info matches every ``key=value`` of ``match`` (e.g. task, split, level, collect_seed)."""
        def ok(d):
            return all(d.get(k) == v for k, v in match.items())

        eps = self.root.attrs.get("episodes", [])[: self.n_episodes]
        fails = self.root.attrs.get("failures", [])
        return {int(e["attempt"]) for e in eps if "attempt" in e and ok(e)} | {int(f["attempt"]) for f in fails if ok(f)}

    def _truncate_uncommitted(self) -> None:
        E, T = self.n_episodes, self.n_steps
        for k in self.step_keys:
            a = self.root[f"data/{k}"]
            if a.shape[0] != T:
                a.resize((T,) + a.shape[1:])
        for k in ("episode_ends", "contact", "trajectory", "attempt"):
            a = self.root[f"meta/{k}"]
            if a.shape[0] != E:
                a.resize((E,) + a.shape[1:])
        scenes = _scenes_group(self.root)
        for name in list(scenes.group_keys()) if scenes is not None else []:
            if name.startswith("ep_") and int(name[3:]) >= E:
                del scenes[name]
        eps = self.root.attrs.get("episodes", [])
        if len(eps) != E:
            self.root.attrs["episodes"] = eps[:E]

    # ------------------------------------------------------------------ writing
    def append(self, ep: Episode) -> int:
        """Write one episode and commit it; returns its index. Every chunk is stored, also one of zeros."""
        with all_chunks_written():
            return self._append(ep)

    def _append(self, ep: Episode) -> int:
        E, T0 = self.n_episodes, self.n_steps
        L = ep.length
        if L == 0:
            raise ValueError("empty episode")
        if ep.point_cloud.shape[1:] != (self.n_points, 3):
            raise ValueError(f"point cloud shape {ep.point_cloud.shape}, store holds {self.n_points} points")
        if (ep.img is None) != (self.image_hw is None):
            raise ValueError(f"{self.path}: store {'has' if self.image_hw else 'has no'} per-step images, the episode "
                             f"{'has none' if ep.img is None else 'has some'}")
        step_data = {
            "point_cloud": np.asarray(ep.point_cloud, dtype=np.float32),
            "state": np.asarray(ep.state, dtype=np.float32),
            "action": np.asarray(ep.action, dtype=np.float32),
            "contact": np.repeat(np.asarray(ep.contact, dtype=np.float32)[None], L, axis=0),
            "trajectory": np.repeat(np.asarray(ep.trajectory, dtype=np.float32)[None], L, axis=0),
        }
        if self.image_hw is not None:
            h, w = self.image_hw
            step_data["img"] = np.asarray(ep.img, dtype=np.uint8)
            step_data["depth"] = np.asarray(ep.depth, dtype=np.float32)
            if step_data["img"].shape[1:] != (h, w, 3) or step_data["depth"].shape[1:] != (h, w):
                raise ValueError(f"images {step_data['img'].shape} / depth {step_data['depth'].shape}, store holds "
                                 f"({h}, {w})")
        for k, v in step_data.items():
            if len(v) != L:
                raise ValueError(f"{k} has {len(v)} steps, action has {L}")
        for k, v in step_data.items():
            a = self.root[f"data/{k}"]
            a.resize((T0 + L,) + a.shape[1:])
            a[T0 : T0 + L] = v
        per_ep = {
            "contact": np.asarray(ep.contact, dtype=np.float32)[None],
            "trajectory": np.asarray(ep.trajectory, dtype=np.float32)[None],
            "attempt": np.array([int(ep.info.get("attempt", E))], dtype=np.int64),
            "episode_ends": np.array([T0 + L], dtype=np.int64),
        }
        for k, v in per_ep.items():
            a = self.root[f"meta/{k}"]
            a.resize((E + 1,) + a.shape[1:])
            a[E : E + 1] = v
        self._write_scene(E, ep)
        info = to_jsonable({**ep.info, "steps": L})
        eps = list(self.root.attrs.get("episodes", []))[:E] + [info]
        # single atomic write of the root attribute file = the commit
        self.root.attrs.update({"episodes": eps, "committed_episodes": E + 1})
        return E

    def _write_scene(self, i: int, ep: Episode) -> None:
        scenes = _scenes_group(self.root)
        if scenes is None:
            scenes = self.root.require_group("scenes")
        name = f"ep_{i:05d}"
        if name in scenes:
            del scenes[name]
        g = scenes.create_group(name)
        sc = ep.scene
        color = np.asarray(sc["color"], dtype=np.uint8)
        depth = np.asarray(sc["depth"], dtype=np.float32)
        mask = np.asarray(sc["mask"] if sc.get("mask") is not None else np.zeros(depth.shape), dtype=np.uint8)
        for k, v in (("color", color), ("depth", depth), ("mask", mask)):
            a = g.create_array(k, shape=v.shape, chunks=v.shape, dtype=v.dtype, compressors=compressor(_fmt(self.root)))
            a[...] = v
        meta = dict(sc.get("meta", {}))
        attrs = {k: ep.info.get(k) for k in ("task", "category", "seed", "split", "part", "level", "object_id", "noise_seed", "attempt")}
        attrs.update({"K": np.asarray(sc["K"]).tolist(), "cam_to_world": np.asarray(sc["cam_to_world"]).tolist(), "meta": meta})
        g.attrs.update(to_jsonable(attrs))

    def record_failure(self, info: dict) -> None:
        """Count a failed attempt (its info must hold ``attempt``); atomic like an append."""
        fails = list(self.root.attrs.get("failures", []))
        fails.append(to_jsonable(info))
        self.root.attrs["failures"] = fails


# ----------------------------------------------------------------------------- reading
def open_replay(path: str | os.PathLike):
    """The zarr group (format 2 or 3), read-only; a typed error naming the path when it is not a replay
    buffer (no group, or no ``data`` / ``meta/episode_ends``)."""
    p = Path(path)
    if not p.exists():
        raise DatasetMissing(p, "dataset does not exist")
    if not is_store(p):
        raise ReplayFormatError(f"{p}: not a zarr group (no .zgroup or zarr.json)")
    check_store_files(p)  # no FIFO / device / link out of the store / huge metadata file reaches zarr
    try:
        root = _zarr().open_group(str(p), mode="r")
    except Exception as exc:  # a damaged .zattrs / .zgroup / zarr.json
        raise ReplayFormatError(p, f"not a readable zarr store ({exc.__class__.__name__}: "
                                   f"{' '.join(str(exc).split())[:160]})") from None
    try:  # every group's and array's metadata read once here: a damaged .zarray / .zattrs is one error
        members = "data" in root and "meta/episode_ends" in root
        if members:
            for group in ("data", "meta"):
                [(a.shape, a.dtype, dict(a.attrs)) for _n, a in root[group].arrays()]
    except Exception as exc:
        raise ReplayFormatError(p, f"its zarr metadata cannot be read ({exc.__class__.__name__}: "
                                   f"{' '.join(str(exc).split())[:160]})") from None
    if not members:
        raise ReplayFormatError(f"{p}: not a replay buffer (needs data/<key> arrays and meta/episode_ends)")
    return root


def store_settings(root) -> dict[str, Any]:
    """The recording settings of a store: fps, n_points, camera_resolution, image_resolution (None when a
    store, e.g. one from another tool, does not say), and the point count read from the data."""
    a = root.attrs
    pc = root["data/point_cloud"] if "data/point_cloud" in root else None
    return {"fps": a.get("fps"), "n_points": a.get("n_points", None if pc is None else int(pc.shape[1])),
            "camera_resolution": a.get("camera_resolution"), "image_resolution": a.get("image_resolution"),
            "format": a.get("format")}


def checked_episode_ends(root, path: str | os.PathLike, E: int) -> np.ndarray:
    """The first ``E`` entries of ``meta/episode_ends`` (int64) after checking what every reader relies on:
    a 1-D integer array, increasing strictly from > 0. ``ReplayFormatError`` naming the store otherwise."""
    a = root["meta/episode_ends"]
    if a.ndim != 1 or np.dtype(a.dtype).kind not in "iu":
        raise ReplayFormatError(path, f"meta/episode_ends must be a 1-D integer array, got {a.dtype} {a.shape}")
    ends = read_array(a, path, "meta/episode_ends", E).astype(np.int64)
    if len(ends) and (ends[0] <= 0 or np.any(np.diff(ends) <= 0)):
        raise ReplayFormatError(path, f"meta/episode_ends must increase strictly from > 0, got {ends[:8].tolist()}")
    check_chunks(root, path, int(ends[-1]) if len(ends) else 0, int(E))  # lost / oversized chunk files
    return ends


def episode_infos(zarr_path: str | os.PathLike) -> list[dict]:
    """One dict per committed episode: task, category, seed, split, part, level, object_id, noise_seed,
    attempt, steps, opening, episode, start, end (only the last four for a store without our attributes)."""
    root = open_replay(zarr_path)
    E = committed_count(root)
    ends = checked_episode_ends(root, zarr_path, E)
    infos = list(root.attrs.get("episodes", []))[:E]
    out = []
    for i in range(E):
        d = dict(infos[i]) if i < len(infos) else {}
        d["episode"] = i
        d["start"] = int(ends[i - 1]) if i else 0
        d["end"] = int(ends[i])
        d.setdefault("steps", d["end"] - d["start"])
        out.append(d)
    return out


def load_episode_scene(zarr_path: str | os.PathLike, episode: int):
    """The first-frame RGB-D scene of ``episode`` as an ``RGBDScene`` (mask = object pixels)."""
    from afford_studio.perception.rgbd import RGBDScene

    root = open_replay(zarr_path)
    E = committed_count(root)
    if not 0 <= episode < E:
        raise IndexError(f"episode {episode} not in {zarr_path} ({E} episodes)")
    name = f"ep_{episode:05d}"
    try:
        scenes = _scenes_group(root)
        found = scenes is not None and name in scenes
        if found:
            g = scenes[name]
            attrs = dict(g.attrs)
            arrays = {k: a for k, a in g.arrays()}
    except Exception as exc:  # a damaged .zgroup / .zattrs / .zarray of the scene
        raise ReplayFormatError(zarr_path, f"scenes/{name}: its zarr metadata cannot be read ({exc.__class__.__name__}: "
                                           f"{' '.join(str(exc).split())[:160]})") from None
    if not found:
        raise ReplayFormatError(f"{zarr_path}: episode {episode} has no stored scene (scenes/{name})")
    missing = [k for k in ("color", "depth", "mask") if k not in arrays]
    if missing or "K" not in attrs or "cam_to_world" not in attrs:
        raise ReplayFormatError(zarr_path, f"scenes/{name} lacks {missing or 'its K / cam_to_world attributes'}")
    check_scene_chunks(root, zarr_path, g)
    meta_raw = attrs.pop("meta", {})
    meta = dict(meta_raw) if isinstance(meta_raw, dict) else {}
    try:
        K = np.asarray(attrs.pop("K"), dtype=np.float64).reshape(3, 3)
        T = np.asarray(attrs.pop("cam_to_world"), dtype=np.float64).reshape(4, 4)
    except (TypeError, ValueError) as exc:
        raise ReplayFormatError(zarr_path, f"scenes/{name}: K / cam_to_world are not 3x3 / 4x4 numbers ({exc})") from None
    meta.update(attrs)
    if "meta/contact" in root:
        if "meta/trajectory" not in root:
            raise ReplayFormatError(zarr_path, "has meta/contact but no meta/trajectory")
        for k in ("meta/contact", "meta/trajectory"):  # a lost chunk would read back as a contact at the origin
            check_array_chunks(zarr_path, k, root[k], episode + 1, chunks_complete(root))
        meta["contact"] = read_array(root["meta/contact"], zarr_path, "meta/contact", episode + 1)[episode].tolist()
        meta["trajectory"] = read_array(root["meta/trajectory"], zarr_path, "meta/trajectory",
                                        episode + 1)[episode].tolist()
    color, depth, mask = (read_array(arrays[k], zarr_path, f"{g.path}/{k}") for k in ("color", "depth", "mask"))
    return RGBDScene(color=color, depth=depth, K=K, cam_to_world=T, mask=mask, meta=meta)


def load_arrays(zarr_path: str | os.PathLike, keys=STEP_KEYS) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The committed rows of the step arrays ``keys`` that the store has (missing keys are left out) and
    the episode ends (E,)."""
    root = open_replay(zarr_path)
    E = committed_count(root)
    ends = np.asarray(root["meta/episode_ends"][:E], dtype=np.int64)
    T = int(ends[-1]) if E else 0
    return {k: np.asarray(root[f"data/{k}"][:T]) for k in keys if f"data/{k}" in root}, ends
