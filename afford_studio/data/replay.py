"""The demonstration dataset: a zarr v3 group in Diffusion Policy's replay-buffer layout.

Keys (exact; other modules depend on them)::

    data/point_cloud   (T, N, 3)  float32   world frame, workspace crop + FPS
    data/state         (T, 16)    float32   9 joints, TCP position (3), TCP quaternion wxyz (4)
    data/action        (T, 9)     float32   absolute joint position targets (7 arm + 2 fingers)
    data/contact       (T, 3)     float32   the episode's contact point, repeated on every step
    data/trajectory    (T, 8, 3)  float32   the episode's post-contact trajectory, repeated
    meta/episode_ends  (E,)       int64     cumulative exclusive ends
    meta/contact       (E, 3)     float32
    meta/trajectory    (E, 8, 3)  float32
    meta/attempt       (E,)       int64     collection attempt index (resume bookkeeping)
    meta/scenes/ep_{i:05d}        group: color (H, W, 3) uint8, depth (H, W) float32 metres,
                                  mask (H, W) uint8; attrs K, cam_to_world, task, category, seed,
                                  split, part, level (+ object_id, noise_seed, attempt)

Root attrs: ``committed_episodes`` (the commit marker), ``episodes`` (one info dict per episode:
task, category, seed, split, part, level, object_id, noise_seed, attempt, steps, opening, ...),
``failures`` (one info dict per attempt whose demo failed the task test and was discarded), ``format``.

Appending is crash-safe: an episode's rows and per-episode entries are written first, and the episode
counts only once ``committed_episodes`` (one atomic file write of the root ``zarr.json``) says so.
Opening a store for writing drops anything past the last committed episode.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from afford_studio.io import to_jsonable

FORMAT = "afford-studio-replay/1"
STEP_KEYS = ("point_cloud", "state", "action", "contact", "trajectory")
N_TRAJ = 8


def _zarr():
    import zarr

    return zarr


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

    @property
    def length(self) -> int:
        return int(len(self.action))


def _create_arrays(root, n_points: int) -> None:
    data = root.require_group("data")
    meta = root.require_group("meta")
    T = 256
    spec = {
        "point_cloud": ((0, n_points, 3), (T, n_points, 3), "float32"),
        "state": ((0, 16), (1024, 16), "float32"),
        "action": ((0, 9), (1024, 9), "float32"),
        "contact": ((0, 3), (1024, 3), "float32"),
        "trajectory": ((0, N_TRAJ, 3), (1024, N_TRAJ, 3), "float32"),
    }
    for k, (shape, chunks, dt) in spec.items():
        if k not in data:
            data.create_array(k, shape=shape, chunks=chunks, dtype=dt, fill_value=0)
    mspec = {
        "episode_ends": ((0,), (1024,), "int64"),
        "contact": ((0, 3), (1024, 3), "float32"),
        "trajectory": ((0, N_TRAJ, 3), (1024, N_TRAJ, 3), "float32"),
        "attempt": ((0,), (1024,), "int64"),
    }
    for k, (shape, chunks, dt) in mspec.items():
        if k not in meta:
            meta.create_array(k, shape=shape, chunks=chunks, dtype=dt, fill_value=0)
    meta.require_group("scenes")


class ReplayWriter:
    """Append-only writer; ``ReplayWriter(path)`` creates the store or resumes a committed one."""

    def __init__(self, path: str | os.PathLike, n_points: int | None = None):
        zarr = _zarr()
        self.path = str(path)
        exists = Path(self.path).exists() and (Path(self.path) / "zarr.json").exists()
        if exists:
            self.root = zarr.open_group(self.path, mode="r+")
            if self.root.attrs.get("format") != FORMAT:
                raise ValueError(f"{self.path} is not an afford-studio replay store (format {self.root.attrs.get('format')!r})")
            pc = self.root["data/point_cloud"]
            if n_points is not None and pc.shape[1] != n_points:
                raise ValueError(f"{self.path} holds {pc.shape[1]}-point clouds, asked for {n_points}")
            self.n_points = int(pc.shape[1])
            self._truncate_uncommitted()
        else:
            if n_points is None:
                raise ValueError("n_points is needed to create a new store")
            self.root = zarr.open_group(self.path, mode="w", zarr_format=3)
            self.n_points = int(n_points)
            _create_arrays(self.root, self.n_points)
            self.root.attrs.update({"format": FORMAT, "committed_episodes": 0, "episodes": [], "failures": []})

    # ------------------------------------------------------------------ state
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
        for k in STEP_KEYS:
            a = self.root[f"data/{k}"]
            if a.shape[0] != T:
                a.resize((T,) + a.shape[1:])
        for k in ("episode_ends", "contact", "trajectory", "attempt"):
            a = self.root[f"meta/{k}"]
            if a.shape[0] != E:
                a.resize((E,) + a.shape[1:])
        scenes = self.root["meta/scenes"]
        for name in list(scenes.group_keys()):
            if name.startswith("ep_") and int(name[3:]) >= E:
                del scenes[name]
        eps = self.root.attrs.get("episodes", [])
        if len(eps) != E:
            self.root.attrs["episodes"] = eps[:E]

    # ------------------------------------------------------------------ writing
    def append(self, ep: Episode) -> int:
        """Write one episode and commit it; returns its index."""
        E, T0 = self.n_episodes, self.n_steps
        L = ep.length
        if L == 0:
            raise ValueError("empty episode")
        if ep.point_cloud.shape[1:] != (self.n_points, 3):
            raise ValueError(f"point cloud shape {ep.point_cloud.shape}, store holds {self.n_points} points")
        step_data = {
            "point_cloud": np.asarray(ep.point_cloud, dtype=np.float32),
            "state": np.asarray(ep.state, dtype=np.float32),
            "action": np.asarray(ep.action, dtype=np.float32),
            "contact": np.repeat(np.asarray(ep.contact, dtype=np.float32)[None], L, axis=0),
            "trajectory": np.repeat(np.asarray(ep.trajectory, dtype=np.float32)[None], L, axis=0),
        }
        for k, v in step_data.items():
            if len(v) != L:
                raise ValueError(f"{k} has {len(v)} steps, action has {L}")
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
        # single atomic write of the root zarr.json = the commit
        self.root.attrs.update({"episodes": eps, "committed_episodes": E + 1})
        return E

    def _write_scene(self, i: int, ep: Episode) -> None:
        scenes = self.root["meta/scenes"]
        name = f"ep_{i:05d}"
        if name in scenes:
            del scenes[name]
        g = scenes.create_group(name)
        sc = ep.scene
        color = np.asarray(sc["color"], dtype=np.uint8)
        depth = np.asarray(sc["depth"], dtype=np.float32)
        mask = np.asarray(sc["mask"] if sc.get("mask") is not None else np.zeros(depth.shape), dtype=np.uint8)
        for k, v in (("color", color), ("depth", depth), ("mask", mask)):
            a = g.create_array(k, shape=v.shape, chunks=v.shape, dtype=v.dtype)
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
    """The zarr group, read-only."""
    return _zarr().open_group(str(path), mode="r")


def episode_infos(zarr_path: str | os.PathLike) -> list[dict]:
    """One dict per committed episode: task, category, seed, split, part, level, object_id, noise_seed,
    attempt, steps, opening, start, end."""
    root = open_replay(zarr_path)
    E = int(root.attrs.get("committed_episodes", 0))
    ends = np.asarray(root["meta/episode_ends"][:E])
    out = []
    for i, info in enumerate(list(root.attrs.get("episodes", []))[:E]):
        d = dict(info)
        d["episode"] = i
        d["start"] = int(ends[i - 1]) if i else 0
        d["end"] = int(ends[i])
        out.append(d)
    return out


def load_episode_scene(zarr_path: str | os.PathLike, episode: int):
    """The first-frame RGB-D scene of ``episode`` as an ``RGBDScene`` (mask = object pixels)."""
    from afford_studio.perception.rgbd import RGBDScene

    root = open_replay(zarr_path)
    E = int(root.attrs.get("committed_episodes", 0))
    if not 0 <= episode < E:
        raise IndexError(f"episode {episode} not in {zarr_path} ({E} episodes)")
    g = root[f"meta/scenes/ep_{episode:05d}"]
    attrs = dict(g.attrs)
    meta = dict(attrs.pop("meta", {}) or {})
    K = np.asarray(attrs.pop("K"), dtype=np.float64)
    T = np.asarray(attrs.pop("cam_to_world"), dtype=np.float64)
    meta.update(attrs)
    meta["contact"] = np.asarray(root["meta/contact"][episode]).tolist()
    meta["trajectory"] = np.asarray(root["meta/trajectory"][episode]).tolist()
    return RGBDScene(color=np.asarray(g["color"][...]), depth=np.asarray(g["depth"][...]), K=K, cam_to_world=T,
                     mask=np.asarray(g["mask"][...]), meta=meta)


def load_arrays(zarr_path: str | os.PathLike, keys=STEP_KEYS) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """All committed step arrays in memory and the episode ends."""
    root = open_replay(zarr_path)
    E = int(root.attrs.get("committed_episodes", 0))
    ends = np.asarray(root["meta/episode_ends"][:E], dtype=np.int64)
    T = int(ends[-1]) if E else 0
    return {k: np.asarray(root[f"data/{k}"][:T]) for k in keys}, ends
