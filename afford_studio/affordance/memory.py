"""The affordance memory M = {(task, affordance (c, tau), appearance feature z, object cloud P, source scene)} on disk.

Layout of a memory folder::

    index.json                      committed entry ids + their light metadata (replaced atomically)
    entries/<id>/entry.json         the entry's metadata: task, contact (3,), trajectory (N, 3), ids, meta
    entries/<id>/points.npy         object point cloud P (M, 3) float32, world frame
    entries/<id>/scene/             the source RGB-D scene folder (color/depth/mask/camera/meta, see rgbd.py)
    entries/<id>/feat-<enc>.npy     appearance feature z per encoder (computed on demand, cached)
    features-<enc>.npz              consolidated feature cache (ids + matrix) for fast retrieval

Atomicity: an entry is written in full into ``entries/.tmp-<id>-<pid>`` and renamed into place, then
``index.json`` is rewritten to a temp file and ``os.replace``d. The index is the commit record: an entry
folder not in the index (a crash between the rename and the index write) is ignored, and temp folders are
never read; ``repair()`` deletes both. Removal drops the id from the index first, then deletes the folder.

Robustness: an entry whose folder or ``entry.json`` is missing or unreadable is skipped at load with a
``MemoryEntryWarning`` naming it; an entry whose heavy files (scene, points, feature) turn out unreadable
later is skipped by retrieval with the same warning. A corrupt ``index.json`` is rebuilt from the entry
folders (with a warning). Loading reads ``index.json`` plus each small ``entry.json``; arrays and scenes
load lazily on first use.
"""

from __future__ import annotations

import json
import logging
import os
import re
import secrets
import shutil
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from afford_studio.perception.pointcloud import voxel_downsample
from afford_studio.perception.rgbd import RGBDScene, SceneFileError, load_scene, save_scene

log = logging.getLogger(__name__)

FORMAT = "afford-studio-memory"
VERSION = 1
MAX_POINTS = 8192


class MemoryEntryWarning(UserWarning):
    """An entry of the memory is unreadable and was skipped."""


class MemoryError_(RuntimeError):
    """A memory folder cannot be used at all (not a memory, unwritable)."""


class EntryUnreadable(RuntimeError):
    def __init__(self, entry_id: str, path: str | Path, problem: str):
        self.entry_id, self.path, self.problem = entry_id, str(path), problem
        super().__init__(f"memory entry {entry_id!r} ({path}): {problem}")


def _slug(s: Any) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(s)).strip("_") or "x"


def _fsync_write(path: Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{secrets.token_hex(2)}")
    try:
        _fsync_write(tmp, data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _atomic_save_npy(path: Path, arr: np.ndarray) -> None:
    import io

    buf = io.BytesIO()
    np.save(buf, arr)
    _atomic_write(path, buf.getvalue())


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


@dataclass
class MemoryEntry:
    """One memory entry. ``scene``, ``points`` and features load lazily from ``path``."""

    id: str
    task: str
    contact: np.ndarray  # (3,) world
    trajectory: np.ndarray  # (N, 3) world, waypoint 0 = contact
    category: str = ""
    object_id: str = ""  # instance id (e.g. "<category>/<seed>")
    split: str = ""
    part: str = ""
    origin: str = ""  # where it came from: "demo:<zarr>#<ep>", "studio", "render"
    created: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)
    path: Path | None = None
    _scene: RGBDScene | None = field(default=None, repr=False)
    _points: np.ndarray | None = field(default=None, repr=False)

    # ------------------------------------------------------------------ lazy heavy data
    @property
    def scene(self) -> RGBDScene:
        """The source RGB-D scene (with its object mask)."""
        if self._scene is None:
            if self.path is None:
                raise EntryUnreadable(self.id, "<memory>", "entry has no folder")
            try:
                self._scene = load_scene(self.path / "scene")
            except SceneFileError as exc:
                raise EntryUnreadable(self.id, exc.path, exc.problem) from None
            if self._scene.mask is None:
                raise EntryUnreadable(self.id, self.path / "scene" / "mask.png", "the scene has no object mask")
        return self._scene

    @property
    def mask(self) -> np.ndarray:
        return self.scene.mask > 0

    @property
    def points(self) -> np.ndarray:
        """Object point cloud P (M, 3) float32, world frame."""
        if self._points is None:
            p = self.path / "points.npy"
            try:
                pts = np.load(p, allow_pickle=False)
            except Exception as exc:
                raise EntryUnreadable(self.id, p, f"unreadable ({exc.__class__.__name__}: {exc})") from None
            if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
                raise EntryUnreadable(self.id, p, f"must be a finite (M, 3) array, got {pts.shape}")
            self._points = pts
        return self._points

    def light(self) -> dict[str, Any]:
        return {
            "id": self.id, "task": self.task, "category": self.category, "object_id": self.object_id,
            "split": self.split, "part": self.part, "origin": self.origin, "created": self.created,
            "contact": np.asarray(self.contact).tolist(), "trajectory": np.asarray(self.trajectory).tolist(),
            "meta": self.meta,
        }

    @classmethod
    def from_light(cls, d: dict[str, Any], path: Path | None) -> "MemoryEntry":
        c = np.asarray(d["contact"], dtype=np.float64)
        tau = np.asarray(d["trajectory"], dtype=np.float64)
        if c.shape != (3,) or tau.ndim != 2 or tau.shape[1] != 3 or len(tau) < 1:
            raise ValueError(f"contact must be (3,) and trajectory (N, 3); got {c.shape} and {tau.shape}")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(tau))):
            raise ValueError("contact/trajectory contain NaN or inf")
        return cls(id=str(d["id"]), task=str(d["task"]), contact=c, trajectory=tau,
                   category=str(d.get("category", "")), object_id=str(d.get("object_id", "")),
                   split=str(d.get("split", "")), part=str(d.get("part", "")), origin=str(d.get("origin", "")),
                   created=float(d.get("created", 0.0)), meta=dict(d.get("meta", {})), path=path)


def object_points(scene: RGBDScene, mask: np.ndarray, voxel: float = 0.004, max_points: int = MAX_POINTS,
                  seed: int = 0) -> np.ndarray:
    """World-frame object cloud from a masked scene: voxel-downsampled, capped at ``max_points``."""
    pts = scene.point_cloud(mask.astype(bool))
    pts = voxel_downsample(pts, voxel)
    if len(pts) > max_points:
        pts = pts[np.sort(np.random.default_rng(seed).choice(len(pts), max_points, replace=False))]
    return pts.astype(np.float32)


class AffordanceMemory:
    """A memory folder (see the module doc). Open with ``AffordanceMemory(path)``; ``create=False`` requires
    it to exist."""

    def __init__(self, path: str | os.PathLike, create: bool = True):
        self.root = Path(path)
        self.entries_dir = self.root / "entries"
        self.index_path = self.root / "index.json"
        self._entries: dict[str, MemoryEntry] = {}
        self.skipped: dict[str, str] = {}  # id -> reason
        self._defer_index = 0
        self._feat_cache: dict[str, tuple[list[str], np.ndarray]] = {}
        if not self.root.exists():
            if not create:
                raise MemoryError_(f"{self.root}: memory folder does not exist")
            self.entries_dir.mkdir(parents=True, exist_ok=True)
            self._write_index()
        elif not self.root.is_dir():
            raise MemoryError_(f"{self.root}: not a folder")
        else:
            self.entries_dir.mkdir(exist_ok=True)
            self._load()

    # ------------------------------------------------------------------ loading
    def _warn(self, entry_id: str, where: Path | str, problem: str) -> None:
        msg = f"skipping memory entry {entry_id!r} ({where}): {problem}"
        self.skipped[entry_id] = problem
        warnings.warn(msg, MemoryEntryWarning, stacklevel=3)
        log.warning(msg)

    def _load(self) -> None:
        ids: list[str]
        if not self.index_path.exists():
            if any(p for p in self.entries_dir.iterdir() if not p.name.startswith(".")):
                warnings.warn(f"{self.index_path} is missing; rebuilding it from the entry folders", MemoryEntryWarning, stacklevel=3)
                ids = self._scan_ids()
                self._load_ids(ids)
                self._write_index()
            return
        try:
            idx = json.loads(self.index_path.read_text())
            if not isinstance(idx, dict) or idx.get("format") != FORMAT:
                raise ValueError("not an afford-studio memory index")
            ids = [str(e["id"]) for e in idx["entries"]]
        except Exception as exc:
            warnings.warn(f"{self.index_path} is unreadable ({exc}); rebuilding it from the entry folders",
                          MemoryEntryWarning, stacklevel=3)
            ids = self._scan_ids()
            self._load_ids(ids)
            self._write_index()
            return
        self._load_ids(ids)

    def _scan_ids(self) -> list[str]:
        return sorted(p.name for p in self.entries_dir.iterdir() if p.is_dir() and not p.name.startswith("."))

    def _load_ids(self, ids: list[str]) -> None:
        for eid in ids:
            d = self.entries_dir / eid
            ej = d / "entry.json"
            if not d.is_dir():
                self._warn(eid, d, "entry folder is missing")
                continue
            try:
                e = MemoryEntry.from_light(json.loads(ej.read_text()), d)
                if e.id != eid:
                    raise ValueError(f"entry.json names id {e.id!r}")
            except FileNotFoundError:
                self._warn(eid, ej, "entry.json is missing")
                continue
            except Exception as exc:
                self._warn(eid, ej, f"entry.json is unreadable ({exc.__class__.__name__}: {exc})")
                continue
            self._entries[eid] = e

    def _write_index(self) -> None:
        if self._defer_index:
            return
        self.root.mkdir(parents=True, exist_ok=True)
        data = {"format": FORMAT, "version": VERSION, "written": time.time(),
                "entries": [{"id": e.id, "task": e.task, "category": e.category, "object_id": e.object_id,
                             "split": e.split} for e in self._entries.values()]}
        _atomic_write(self.index_path, json.dumps(data, indent=1).encode())

    @contextmanager
    def batch(self):
        """Defer index writes to the end of the block (each entry is still written atomically; a crash inside
        the block loses only the entries of the block)."""
        self._defer_index += 1
        try:
            yield self
        finally:
            self._defer_index -= 1
            if not self._defer_index:
                self._write_index()

    # ------------------------------------------------------------------ access
    def __len__(self) -> int:
        return len(self._entries)

    def __iter__(self) -> Iterator[MemoryEntry]:
        return iter(list(self._entries.values()))

    def __contains__(self, entry_id: str) -> bool:
        return entry_id in self._entries

    def __getitem__(self, entry_id: str) -> MemoryEntry:
        return self._entries[entry_id]

    @property
    def entries(self) -> list[MemoryEntry]:
        return list(self._entries.values())

    def tasks(self) -> list[str]:
        return sorted({e.task for e in self._entries.values()})

    def by_task(self, task: str | None) -> list[MemoryEntry]:
        return [e for e in self._entries.values() if task is None or e.task == task]

    # ------------------------------------------------------------------ writing
    def add(self, task: str, contact: np.ndarray, trajectory: np.ndarray, scene: RGBDScene,
            mask: np.ndarray | None = None, *, category: str = "", object_id: str = "", split: str = "",
            part: str = "", origin: str = "", meta: dict[str, Any] | None = None, entry_id: str | None = None,
            encoder=None, points: np.ndarray | None = None, overwrite: bool = False) -> MemoryEntry:
        """Add one entry (atomically). ``mask`` defaults to ``scene.mask``; ``encoder`` (a ``GlobalEncoder``)
        computes and stores z now (otherwise on first retrieval)."""
        contact = np.asarray(contact, dtype=np.float64).reshape(3)
        trajectory = np.asarray(trajectory, dtype=np.float64)
        if trajectory.ndim != 2 or trajectory.shape[1] != 3:
            raise ValueError(f"trajectory must be (N, 3), got {trajectory.shape}")
        if mask is None:
            if scene.mask is None:
                raise ValueError("the entry needs an object mask (scene.mask or mask=)")
            mask = scene.mask > 0
        mask = np.asarray(mask).astype(bool)
        if mask.shape != scene.depth.shape or not np.any(mask & (scene.depth > 0)):
            raise ValueError("object mask is empty or does not match the scene size")
        if entry_id is None:
            entry_id = f"{_slug(task)}-{_slug(object_id or category or 'obj')}-{secrets.token_hex(3)}"
        entry_id = _slug(entry_id)
        if entry_id in self._entries and not overwrite:
            raise ValueError(f"entry {entry_id!r} already exists")
        e = MemoryEntry(id=entry_id, task=task, contact=contact, trajectory=trajectory, category=str(category),
                        object_id=str(object_id), split=str(split), part=str(part or ""), origin=origin,
                        created=time.time(), meta=dict(meta or {}))
        pts = object_points(scene, mask) if points is None else np.asarray(points, dtype=np.float32)
        src = RGBDScene(color=scene.color, depth=scene.depth, K=scene.K, cam_to_world=scene.cam_to_world,
                        mask=mask.astype(np.uint8) * 255, meta=dict(scene.meta))
        final = self.entries_dir / entry_id
        tmp = self.entries_dir / f".tmp-{entry_id}-{os.getpid()}-{secrets.token_hex(2)}"
        tmp.mkdir(parents=True)
        try:
            save_scene(src, tmp / "scene")
            _atomic_save_npy(tmp / "points.npy", pts)
            if encoder is not None:
                from afford_studio.perception.features import make_crop

                crop, _ = make_crop(src.color, mask, size=getattr(encoder, "crop_size", 224))
                _atomic_save_npy(tmp / f"feat-{_slug(encoder.name)}.npy", encoder.embed([crop])[0])
            _atomic_write(tmp / "entry.json", json.dumps(e.light(), indent=1, default=_json_default).encode())
            old = None
            if final.exists():
                old = self.entries_dir / f".old-{entry_id}-{os.getpid()}"
                os.replace(final, old)
            os.replace(tmp, final)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        e.path = final
        e._points = pts
        self._entries[entry_id] = e
        self.skipped.pop(entry_id, None)
        self._write_index()
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return e

    def remove(self, entry_id: str) -> None:
        """Remove an entry: out of the index first (atomic), then its folder."""
        if entry_id not in self._entries and not (self.entries_dir / entry_id).exists():
            raise KeyError(entry_id)
        self._entries.pop(entry_id, None)
        self.skipped.pop(entry_id, None)
        self._write_index()
        for enc, (ids, Z) in list(self._feat_cache.items()):
            if entry_id in ids:
                self._feat_cache.pop(enc)
        shutil.rmtree(self.entries_dir / entry_id, ignore_errors=True)

    def repair(self) -> list[str]:
        """Delete temp folders and entry folders the index does not list (crash leftovers); returns their names."""
        gone = []
        for p in self.entries_dir.iterdir():
            if p.name.startswith(".") or (p.is_dir() and p.name not in self._entries and p.name not in self.skipped):
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
                gone.append(p.name)
        for p in self.root.glob(".*.tmp-*"):
            p.unlink(missing_ok=True)
            gone.append(p.name)
        return gone

    # ------------------------------------------------------------------ features
    def entry_feature(self, e: MemoryEntry, encoder) -> np.ndarray:
        """z of one entry for ``encoder`` (cached in the entry folder); raises ``EntryUnreadable``."""
        p = e.path / f"feat-{_slug(encoder.name)}.npy"
        if p.exists():
            try:
                z = np.load(p, allow_pickle=False)
                if z.shape == (encoder.dim,) and np.all(np.isfinite(z)):
                    return z.astype(np.float32)
            except Exception:
                pass  # recompute below
        from afford_studio.perception.features import make_crop

        sc = e.scene
        crop, _ = make_crop(sc.color, sc.mask > 0, size=getattr(encoder, "crop_size", 224))
        z = encoder.embed([crop])[0].astype(np.float32)
        try:
            _atomic_save_npy(p, z)
        except OSError as exc:  # read-only memory: keep it in RAM only
            log.info("could not cache feature %s: %s", p, exc)
        return z

    def features(self, encoder, task: str | None = None) -> tuple[list[MemoryEntry], np.ndarray]:
        """Entries (of ``task``) with readable features and their (N, D) matrix. Unreadable entries are skipped
        with a ``MemoryEntryWarning``. Uses the consolidated ``features-<enc>.npz`` cache."""
        key = _slug(encoder.name)
        ids_all = list(self._entries)
        if key not in self._feat_cache:
            cache_path = self.root / f"features-{key}.npz"
            cached: dict[str, np.ndarray] = {}
            if cache_path.exists():
                try:
                    with np.load(cache_path, allow_pickle=False) as z:
                        for i, v in zip(z["ids"].tolist(), z["Z"]):
                            cached[str(i)] = v
                except Exception as exc:
                    log.warning("feature cache %s unreadable (%s); recomputing", cache_path, exc)
            changed = False
            for eid in ids_all:
                if eid in cached and cached[eid].shape == (encoder.dim,):
                    continue
                try:
                    cached[eid] = self.entry_feature(self._entries[eid], encoder)
                    changed = True
                except EntryUnreadable as exc:
                    self._warn(eid, exc.path, exc.problem)
            ids = [i for i in ids_all if i in cached]
            Z = np.stack([cached[i] for i in ids]).astype(np.float32) if ids else np.zeros((0, encoder.dim), np.float32)
            if changed or set(cached) != set(ids):
                try:
                    import io

                    buf = io.BytesIO()
                    np.savez(buf, ids=np.array(ids, dtype=str), Z=Z)
                    _atomic_write(cache_path, buf.getvalue())
                except OSError as exc:
                    log.info("could not write feature cache %s: %s", cache_path, exc)
            self._feat_cache[key] = (ids, Z)
        ids, Z = self._feat_cache[key]
        if set(ids) - set(self._entries) or set(self._entries) - set(ids) - set(self.skipped):
            self._feat_cache.pop(key)  # entries changed since: rebuild
            return self.features(encoder, task)
        sel = [k for k, i in enumerate(ids) if i in self._entries and (task is None or self._entries[i].task == task)]
        return [self._entries[ids[k]] for k in sel], Z[sel]

    def invalidate_features(self) -> None:
        self._feat_cache.clear()
