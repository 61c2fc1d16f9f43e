"""The affordance memory M = {(task, affordance (c, tau), appearance feature z, object cloud P, source scene)} on disk.

Layout of a memory folder::

    index.json                      committed entry ids + their light metadata (replaced atomically)
    entries/<id>/entry.json         the entry's metadata: task, contact (3,), trajectory (N, 3), ids, meta
    entries/<id>/points.npy         object point cloud P (M, 3) float32, world frame
    entries/<id>/scene/             the source RGB-D scene folder (color/depth/mask/camera/meta, see rgbd.py)
    entries/<id>/feat-<enc>.npy     appearance feature z per encoder (computed on demand, cached)
    features-<enc>.npz              consolidated feature cache (ids + matrix) for fast retrieval

Atomicity: an entry is written in full into ``entries/.tmp-<id>-<pid>-<hex>`` and renamed into place, then
``index.json`` is rewritten atomically (:mod:`afford_studio.io`). The index is the commit record: an entry
folder not in the index (a crash between the rename and the index write) is ignored at load, and temp
folders are never read. Removal drops the id from the index first, then deletes the folder.

Concurrency: every change of the index happens under ``<memory>/.lock`` (:class:`afford_studio.io.FileLock`,
``fcntl.flock``): the writer takes the lock, re-reads ``index.json`` (entries other processes committed
meanwhile are merged in, entries they removed dropped), applies its own additions/removals and writes the
index. Two ``memory add`` or ``memory build --append`` at once therefore both keep their entries. A
:meth:`AffordanceMemory.batch` (``build``) writes its entry folders without holding the lock and commits
them all in one locked step at the end.

Repair (:meth:`AffordanceMemory.repair`, ``afford-studio memory repair``) never deletes an entry that is
complete on disk: an entry folder missing from the index whose ``entry.json``, ``points.npy`` and scene load
is put back in the index; only temp folders of dead processes, half-written folders and stray temp files are
deleted. Entry ids are validated like session names (:func:`check_entry_id`), so no id reaches outside
``entries/``.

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

from afford_studio.errors import AffordStudioError, check_regular_file, load_json_file
from afford_studio.io import FileLock, atomic_write_bytes, atomic_write_json, pid_alive
from afford_studio.perception.pointcloud import voxel_downsample
from afford_studio.perception.rgbd import RGBDScene, SceneFileError, load_scene, save_scene

log = logging.getLogger(__name__)

FORMAT = "afford-studio-memory"
VERSION = 1
MAX_POINTS = 8192
#: how long a writer waits for another process's lock on the index (a build commits in one short step)
LOCK_TIMEOUT_S = 600.0
#: a contact must lie within this margin (m) of the scene's bounds (its cloud and the camera); the trajectory
#: within TRAJECTORY_REACH_M of the contact
CONTACT_MARGIN_M = 1.0
TRAJECTORY_REACH_M = 3.0
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


class MemoryEntryWarning(UserWarning):
    """An entry of the memory is unreadable and was skipped."""


class MemoryFolderError(AffordStudioError, RuntimeError):
    """A memory folder cannot be used at all (not a memory, unwritable), or a request on it is invalid
    (a bad entry id, an entry that does not exist)."""


MemoryError_ = MemoryFolderError  # the older name


class EntryUnreadable(AffordStudioError, RuntimeError):
    def __init__(self, entry_id: str, path: str | Path, problem: str):
        self.entry_id = entry_id
        super().__init__(path, problem)
        self.args = (f"memory entry {entry_id!r} ({path}): {problem}",)

    def __str__(self) -> str:
        return self.args[0]


def _slug(s: Any) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", str(s)).strip("_.") or "x"


def check_entry_id(entry_id: Any, where: str | Path = "--entry") -> str:
    """An entry id is 1-128 letters, digits, '_', '-' or '.', starting with a letter or digit (like a
    session name), so it always names a folder directly inside ``entries/``."""
    if not isinstance(entry_id, str) or not _ID.match(entry_id):
        raise MemoryFolderError(where, f"entry id {str(entry_id)[:80]!r}: use 1-128 letters, digits, '_', '-' or "
                                       "'.', starting with a letter or digit")
    return entry_id


def is_memory_folder(path: Path) -> bool:
    """True when ``path`` holds an afford-studio memory (an ``index.json`` of our format, or an ``entries/``
    folder and nothing but memory files)."""
    path = Path(path)
    if not path.is_dir():
        return False
    try:  # bounded, regular files only: an index.json linked to /dev/zero or a FIFO is never read
        idx = load_json_file(path / "index.json", MemoryFolderError)
        if isinstance(idx, dict) and idx.get("format") == FORMAT:
            return True
    except AffordStudioError:
        pass
    names = {p.name for p in path.iterdir()}
    return "entries" in names and all(_is_memory_file(n) for n in names)


def _is_memory_file(name: str) -> bool:
    """A name the memory itself writes at its top level (its index, entries, lock, feature caches, the temp
    files of their atomic writes)."""
    return name in ("entries", "index.json", ".lock") or (name.startswith("features-") and name.endswith(".npz")) or \
        name.startswith(".index.json.") or (name.startswith(".features-") and name.endswith(".tmp"))


def foreign_files(out: Path) -> list[str]:
    """What a memory folder holds that the memory did not write (relative names, sorted): anything at the
    top level but its own files, and anything in ``entries/`` but entry folders and writers' temp / old
    folders. A build that replaces the memory whole would delete these, so it refuses instead."""
    out = Path(out)
    extra = sorted(n for n in (p.name for p in out.iterdir()) if not _is_memory_file(n))
    ent = out / "entries"
    if ent.is_symlink():
        extra.append("entries (a symlink)")
    elif ent.is_dir():
        for p in sorted(ent.iterdir()):
            n = p.name
            if p.is_symlink() or not p.is_dir() or not (_ID.match(n) or n.startswith((".tmp-", ".old-"))):
                extra.append(f"entries/{n}")
    return extra


def check_memory_output(out: Path, append: bool) -> None:
    """Refuse an output that ``memory build`` must not replace: an existing folder that is not a memory
    (it would be deleted) or a file. ``UsageError`` names it; nothing is touched."""
    from afford_studio.errors import UsageError

    out = Path(out)
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise UsageError(out, "--out exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not is_memory_folder(out):
        raise UsageError(out, "--out is a non-empty folder that is not an afford-studio memory; refusing to "
                              + ("add to" if append else "replace") + " it (choose another --out)")
    if out.is_dir() and not append and any(out.iterdir()):
        extra = foreign_files(out)
        if extra:
            raise UsageError(out, f"--out holds {len(extra)} file(s) the memory did not write ("
                                  + ", ".join(extra[:5]) + ("..." if len(extra) > 5 else "")
                                  + "); a build without --append replaces the memory whole and would delete "
                                    "them: move them away, or use --append")


def _atomic_save_npy(path: Path, arr: np.ndarray) -> None:
    import io

    buf = io.BytesIO()
    np.save(buf, arr)
    atomic_write_bytes(path, buf.getvalue())


#: largest .npy file of an entry read (points, features); an entry's cloud is at most MAX_POINTS x 3 floats
MAX_NPY_BYTES = 64 * 1024 * 1024


def load_entry_npy(path: Path, memory_root: Path | None = None) -> np.ndarray:
    """``np.load`` (no pickles) of an entry's array after the checks every read inside a root gets: a
    regular file (a FIFO would block, ``/dev/zero`` never ends), inside the memory after resolving links,
    at most ``MAX_NPY_BYTES``. Raises ``MemoryFolderError`` naming the file."""
    check_regular_file(path, MemoryFolderError, root=memory_root)
    size = os.stat(path).st_size
    if size > MAX_NPY_BYTES:
        raise MemoryFolderError(path, f"is {size} bytes, larger than the {MAX_NPY_BYTES} byte limit for an entry's array")
    return np.load(path, allow_pickle=False)


#: largest consolidated feature cache read (``features-<enc>.npz``): ids + an (N, D) float32 matrix; 512 MiB
#: holds e.g. 170k entries of a 768-wide encoder
MAX_FEATURE_CACHE_BYTES = 512 * 1024 * 1024


def load_feature_cache(path: Path, memory_root: Path) -> dict[str, np.ndarray]:
    """id -> feature row of a ``features-<enc>.npz`` cache, or {} when there is none. The cache is only a
    speed-up, so the caller recomputes what this cannot give; what it refuses (``MemoryFolderError`` naming
    the file) is never read past its checks: not a regular file (a FIFO would block, ``/dev/zero`` never
    ends), resolving outside the memory, larger than ``MAX_FEATURE_CACHE_BYTES`` on disk or once its
    members are inflated (a small deflated zip can expand without bound), not an ``ids`` / ``Z`` pair of
    matching length, pickled objects."""
    import zipfile

    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return {}
    check_regular_file(path, MemoryFolderError, root=memory_root)
    size = os.stat(path).st_size
    if size > MAX_FEATURE_CACHE_BYTES:
        raise MemoryFolderError(path, f"is {size} bytes, larger than the {MAX_FEATURE_CACHE_BYTES} byte limit "
                                      "for a feature cache")
    try:
        with open(path, "rb") as f, zipfile.ZipFile(f) as zf:
            infos = zf.infolist()
            names = sorted(i.filename for i in infos)
            if names != ["Z.npy", "ids.npy"]:
                raise MemoryFolderError(path, f"holds {names[:4]}, not the ids.npy and Z.npy of a feature cache")
            inflated = sum(i.file_size for i in infos)
            if inflated > MAX_FEATURE_CACHE_BYTES:
                raise MemoryFolderError(path, f"inflates to {inflated} bytes, larger than the "
                                              f"{MAX_FEATURE_CACHE_BYTES} byte limit for a feature cache")
            ids = np.load(zf.open("ids.npy"), allow_pickle=False)
            Z = np.load(zf.open("Z.npy"), allow_pickle=False)
    except MemoryFolderError:
        raise
    except Exception as exc:  # a cut or flipped zip, a member that is not an array, a pickled array
        raise MemoryFolderError(path, f"is not a readable feature cache ({exc.__class__.__name__}: "
                                      f"{str(exc)[:120]})") from None
    if ids.ndim != 1 or ids.dtype.kind != "U" or Z.ndim != 2 or Z.shape[0] != ids.shape[0] or Z.dtype.kind != "f":
        raise MemoryFolderError(path, f"holds ids {ids.dtype}{list(ids.shape)} and features {Z.dtype}"
                                      f"{list(Z.shape)}, not N ids and an N x D float matrix")
    return {str(i): v for i, v in zip(ids.tolist(), Z)}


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
            self._check_scene_inside()
            try:
                sc = load_scene(self.path / "scene")
            except SceneFileError as exc:
                raise EntryUnreadable(self.id, exc.path, exc.problem) from None
            # cached only once complete: a scene without its mask must fail every time, not only the first
            # (a later e.mask on a cached maskless scene was the TypeError that broke every transfer)
            if sc.mask is None or not np.any(sc.mask > 0):
                raise EntryUnreadable(self.id, self.path / "scene" / "mask.png",
                                      "mask.png is missing" if sc.mask is None else "the object mask is empty")
            self._scene = sc
        return self._scene

    def _check_scene_inside(self) -> None:
        """The entry's ``scene/`` folder and every file in it resolve inside the memory (``entries/<id>/``
        two levels up): a link out of it would read any scene, or any file, on the machine."""
        root = os.path.realpath(self.path.parent.parent)
        folder = self.path / "scene"
        for f in [folder, *(sorted(folder.iterdir()) if folder.is_dir() and not folder.is_symlink() else [])]:
            real = os.path.realpath(f)
            if os.path.commonpath([real, root]) != root:
                raise EntryUnreadable(self.id, f, f"resolves to {real}, outside the memory {root}")

    @property
    def mask(self) -> np.ndarray:
        return self.scene.mask > 0

    @property
    def points(self) -> np.ndarray:
        """Object point cloud P (M, 3) float32, world frame."""
        if self._points is None:
            p = self.path / "points.npy"
            try:
                pts = load_entry_npy(p, self.path.parent.parent)
            except MemoryFolderError as exc:
                raise EntryUnreadable(self.id, p, exc.problem) from None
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
        if np.abs(c).max() > 1e3 or np.abs(tau).max() > 1e3:
            raise ValueError("contact/trajectory lie more than 1 km from the origin")
        for key in ("id", "task"):
            if not isinstance(d.get(key), str):
                raise ValueError(f"{key} must be a string")
        check_entry_id(d["id"])
        if not isinstance(d.get("meta", {}), dict):
            raise ValueError("meta must be an object")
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


def scene_bounds(scene: RGBDScene, margin: float = CONTACT_MARGIN_M) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned world bounds (lo (3,), hi (3,)) of the scene's cloud and camera, grown by ``margin``."""
    sub = RGBDScene(color=scene.color[::4, ::4], depth=scene.depth[::4, ::4], K=scene.K.copy(),
                    cam_to_world=scene.cam_to_world, dist=scene.dist)
    sub.K[:2] /= 4.0  # (pixel u at 4u' + 0: same rays, a quarter of the pixels; distortion acts on normalized rays)
    pts = np.concatenate([sub.point_cloud(), np.asarray(scene.cam_to_world, np.float64)[None, :3, 3]])
    return pts.min(0) - margin, pts.max(0) + margin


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
        self._added: list[str] = []  # ids written since the last commit (merged into the index under the lock)
        self._removed: set[str] = set()
        self._feat_cache: dict[str, tuple[list[str], np.ndarray]] = {}
        self.lock = FileLock(self.root / ".lock", timeout=LOCK_TIMEOUT_S)
        if len(os.fspath(self.root)) > 4096:
            raise MemoryFolderError(os.fspath(self.root)[:80] + "...", "path is too long")
        if not self.root.exists():
            if not create:
                raise MemoryFolderError(self.root, "memory folder does not exist")
            self.entries_dir.mkdir(parents=True, exist_ok=True)
            with self.lock:
                if not self.index_path.exists():
                    self._write_index_now(self._entries)
        elif not self.root.is_dir():
            raise MemoryFolderError(self.root, "not a folder")
        else:
            if not self.entries_dir.exists() and not create and not self.index_path.exists():
                raise MemoryFolderError(self.root, "not an afford-studio memory (no index.json, no entries/)")
            self.entries_dir.mkdir(exist_ok=True)
            self._load()

    # ------------------------------------------------------------------ loading
    def check_confined(self) -> None:
        """Refuse (``MemoryFolderError``) a memory whose ``entries/`` is a symlink or resolves outside it:
        writing, removing or repairing through it would change another folder."""
        if self.entries_dir.is_symlink() or self.entries_dir.resolve().parent != self.root.resolve():
            raise MemoryFolderError(self.entries_dir, "is a symlink (or resolves outside the memory); refusing to "
                                                      "write, remove or repair through it")

    def skip(self, entry_id: str, where: Path | str, problem: str) -> None:
        """Record an unreadable entry (``skipped``) and warn once with a ``MemoryEntryWarning``."""
        msg = f"skipping memory entry {entry_id!r} ({where}): {problem}"
        first = self.skipped.get(entry_id) != problem
        self.skipped[entry_id] = problem
        if first:
            warnings.warn(msg, MemoryEntryWarning, stacklevel=3)
            log.warning(msg)

    def _read_index_ids(self) -> list[str] | None:
        """Ids listed by ``index.json`` (None: missing or unreadable)."""
        if not self.index_path.exists() and not self.index_path.is_symlink():
            return None
        # not a regular file inside the memory (a folder, a FIFO, a link to /dev/zero or out of the memory):
        # refused, never read and never "rebuilt" over
        check_regular_file(self.index_path, MemoryFolderError, root=self.root)
        try:
            idx = load_json_file(self.index_path, MemoryFolderError)
            if not isinstance(idx, dict) or idx.get("format") != FORMAT or not isinstance(idx.get("entries"), list):
                raise ValueError("not an afford-studio memory index")
            ids = []
            for e in idx["entries"]:
                eid = e.get("id") if isinstance(e, dict) else None
                try:
                    ids.append(check_entry_id(eid, self.index_path))
                except MemoryFolderError as exc:
                    self.skip(str(eid)[:80], self.index_path, exc.problem)
            return ids
        except Exception as exc:
            warnings.warn(f"{self.index_path} is unreadable ({exc}); rebuilding it from the entry folders",
                          MemoryEntryWarning, stacklevel=4)
            return None

    def _load(self) -> None:
        ids = self._read_index_ids()
        if ids is not None:
            self._load_ids(ids)
            return
        if not self.index_path.exists() and not any(p for p in self.entries_dir.iterdir() if not p.name.startswith(".")):
            return
        if not self.index_path.exists():
            warnings.warn(f"{self.index_path} is missing; rebuilding it from the entry folders", MemoryEntryWarning, stacklevel=3)
        with self.lock:
            ids = self._read_index_ids()  # another process may have rebuilt it meanwhile
            if ids is None:
                ids = self._scan_ids()
                self._load_ids(ids)
                self._write_index_now(self._entries)
            else:
                self._load_ids(ids)

    def _scan_ids(self) -> list[str]:
        return sorted(p.name for p in self.entries_dir.iterdir()
                      if p.is_dir() and not p.is_symlink() and _ID.match(p.name))

    def _read_entry(self, eid: str) -> MemoryEntry | None:
        d = self.entries_dir / eid
        ej = d / "entry.json"
        if d.is_symlink() or not d.is_dir():
            self.skip(eid, d, "entry folder is missing" if not d.is_symlink() else "entry folder is a symlink")
            return None
        try:
            check_regular_file(ej, MemoryFolderError, root=self.root)  # never read through a link out of it
            e = MemoryEntry.from_light(load_json_file(ej, MemoryFolderError), d)
            if e.id != eid:
                raise ValueError(f"entry.json names id {e.id!r}")
        except MemoryFolderError as exc:
            self.skip(eid, ej, "entry.json is missing" if exc.problem == "file is missing" else exc.problem)
            return None
        except Exception as exc:
            self.skip(eid, ej, f"entry.json is unreadable ({exc.__class__.__name__}: {exc})")
            return None
        return e

    def _load_ids(self, ids: list[str]) -> None:
        for eid in ids:
            e = self._read_entry(eid)
            if e is not None:
                self._entries[eid] = e

    def _write_index_now(self, entries: dict[str, MemoryEntry]) -> None:
        data = {"format": FORMAT, "version": VERSION, "written": time.time(),
                "entries": [{"id": e.id, "task": e.task, "category": e.category, "object_id": e.object_id,
                             "split": e.split} for e in entries.values()]}
        atomic_write_json(self.index_path, data)

    def _merge_disk(self) -> None:
        """Under the lock: take the index on disk as the truth for entries this object did not touch."""
        disk = self._read_index_ids()
        if disk is None:
            return
        merged: dict[str, MemoryEntry] = {}
        for eid in disk:
            if eid in self._removed:
                continue
            if eid in self._entries:
                merged[eid] = self._entries[eid]
            else:
                e = self._read_entry(eid)
                if e is not None:
                    merged[eid] = e
        for eid in self._added:
            if eid in self._entries and eid not in self._removed:
                merged[eid] = self._entries[eid]
        self._entries = merged

    def _write_index(self) -> None:
        """Commit this object's additions/removals: lock, merge with the index on disk, write it."""
        if self._defer_index:
            return
        with self.lock:
            self._merge_disk()
            self._write_index_now(self._entries)
        self._added.clear()
        self._removed.clear()

    def reload(self) -> None:
        """Re-read the index from disk (entries other processes added or removed)."""
        with self.lock:
            self._merge_disk()

    @contextmanager
    def batch(self):
        """Defer the index commit to the end of the block (each entry folder is still written atomically; a
        crash inside the block leaves complete entry folders that ``repair`` puts back in the index)."""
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
        try:
            contact = np.asarray(contact, dtype=np.float64).reshape(3)
            trajectory = np.asarray(trajectory, dtype=np.float64)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ValueError(f"contact must be 3 numbers and trajectory (N, 3) numbers ({exc})") from None
        if trajectory.ndim != 2 or trajectory.shape[1] != 3 or len(trajectory) < 1:
            raise ValueError(f"trajectory must be (N, 3), got {trajectory.shape}")
        if not (np.all(np.isfinite(contact)) and np.all(np.isfinite(trajectory))):
            raise ValueError("contact and trajectory must be finite numbers")
        if mask is None:
            if scene.mask is None:
                raise ValueError("the entry needs an object mask (scene.mask or mask=)")
            mask = scene.mask > 0
        mask = np.asarray(mask).astype(bool)
        if mask.shape != scene.depth.shape or not np.any(mask & (scene.depth > 0)):
            raise ValueError("object mask is empty or does not match the scene size")
        if entry_id is None:
            entry_id = f"{_slug(task)}-{_slug(object_id or category or 'obj')}-{secrets.token_hex(3)}"
        entry_id = check_entry_id(_slug(entry_id)[:128])
        if entry_id in self._entries and not overwrite:
            raise ValueError(f"entry {entry_id!r} already exists")
        e = MemoryEntry(id=entry_id, task=task, contact=contact, trajectory=trajectory, category=str(category),
                        object_id=str(object_id), split=str(split), part=str(part or ""), origin=origin,
                        created=time.time(), meta=dict(meta or {}))
        pts = object_points(scene, mask) if points is None else np.asarray(points, dtype=np.float32)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not np.all(np.isfinite(pts)):
            raise ValueError(f"object points must be a finite non-empty (M, 3) array, got {pts.shape}")
        lo, hi = scene_bounds(scene)
        if np.any(contact < lo) or np.any(contact > hi):
            raise ValueError(f"contact {np.round(contact, 4).tolist()} lies outside the scene's bounds "
                             f"{np.round(lo, 3).tolist()}..{np.round(hi, 3).tolist()} (margin {CONTACT_MARGIN_M} m)")
        if np.linalg.norm(trajectory - contact, axis=1).max() > TRAJECTORY_REACH_M:
            raise ValueError(f"trajectory reaches more than {TRAJECTORY_REACH_M} m from the contact")
        src = RGBDScene(color=scene.color, depth=scene.depth, K=scene.K, cam_to_world=scene.cam_to_world,
                        mask=mask.astype(np.uint8) * 255, meta=dict(scene.meta), dist=scene.dist)
        self.check_confined()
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
            atomic_write_json(tmp / "entry.json", e.light())
            old = None
            with self.lock:  # the existence check and the rename are one step against other writers
                if final.exists() or final.is_symlink():
                    if not overwrite:
                        raise ValueError(f"entry {entry_id!r} already exists (written by another process)")
                    old = self.entries_dir / f".old-{entry_id}-{os.getpid()}-{secrets.token_hex(2)}"
                    os.replace(final, old)
                os.replace(tmp, final)
                e.path = final
                e._points = pts
                self._entries[entry_id] = e
                self._added.append(entry_id)
                self._removed.discard(entry_id)
                self.skipped.pop(entry_id, None)
                self._write_index()
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return e

    def remove(self, entry_id: str) -> None:
        """Remove an entry: out of the index first (atomic, under the lock), then its folder.

        ``entry_id`` must be a valid id naming an entry of this memory (``MemoryFolderError`` otherwise);
        only a real folder directly inside ``entries/`` is ever deleted (never a symlink's target)."""
        check_entry_id(entry_id)
        self.check_confined()
        with self.lock:
            self._merge_disk()
            d = self.entries_dir / entry_id
            on_disk = d.is_dir() and not d.is_symlink() and (d / "entry.json").is_file()
            if entry_id not in self._entries and entry_id not in self.skipped and not on_disk:
                raise MemoryFolderError(self.root, f"no entry {entry_id!r} in this memory")
            self._entries.pop(entry_id, None)
            self.skipped.pop(entry_id, None)
            self._removed.add(entry_id)
            self._write_index()
            for enc, (ids, Z) in list(self._feat_cache.items()):
                if entry_id in ids:
                    self._feat_cache.pop(enc)
            if d.is_symlink():
                d.unlink()
            elif d.is_dir() and d.resolve().parent == self.entries_dir.resolve():
                shutil.rmtree(d, ignore_errors=True)

    def _complete_on_disk(self, eid: str) -> MemoryEntry | None:
        """The entry in ``entries/<eid>`` when its entry.json, points.npy and scene (with mask) all load."""
        e = self._read_entry(eid)
        if e is None:
            return None
        try:
            e.points
            e.scene
        except (EntryUnreadable, AffordStudioError, OSError, ValueError):
            return None
        e._scene = None
        return e

    def repair(self) -> list[str]:
        """Clean up after a crash, under the lock; returns what was done, one line per item.

        * an entry folder the index does not list but that is complete on disk is put back in the index
          ("recovered <id>"), never deleted;
        * temp folders of processes that are no longer running, ``.old-*`` folders, half-written entry
          folders (no loadable entry.json) and stray temp files are deleted;
        * index entries whose folder is gone are dropped from the index.
        """
        done: list[str] = []
        self.check_confined()  # never follow entries/ out of the memory
        with self.lock:
            self._merge_disk()
            for p in sorted(self.entries_dir.iterdir()):
                name = p.name
                if p.is_symlink():
                    p.unlink()  # the link itself, never its target
                    done.append(f"deleted symlink {name}")
                    continue
                if name.startswith(".tmp-"):
                    try:
                        pid = int(name.rsplit("-", 2)[-2])
                    except (ValueError, IndexError):
                        pid = -1
                    if pid > 0 and pid != os.getpid() and pid_alive(pid):
                        continue  # another process is writing this entry right now
                    shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
                    done.append(f"deleted {name}")
                    continue
                if name.startswith(".old-") and p.is_dir():  # an entry replaced by a writer that died
                    shutil.rmtree(p, ignore_errors=True)
                    done.append(f"deleted {name}")
                    continue
                if name.startswith(".") and name.endswith(".tmp") and p.is_file():  # a killed atomic write
                    p.unlink(missing_ok=True)
                    done.append(f"deleted {name}")
                    continue
                if name.startswith("."):
                    done.append(f"kept {name} (not a memory leftover)")
                    continue
                if not p.is_dir() or not _ID.match(name) or name in self._entries:
                    continue
                e = self._complete_on_disk(name)
                if e is not None:
                    self._entries[name] = e
                    self._added.append(name)
                    self.skipped.pop(name, None)
                    done.append(f"recovered {name}")
                elif not (p / "entry.json").exists() and not any(p.iterdir()):
                    p.rmdir()
                    done.append(f"deleted empty folder {name}")
                else:
                    done.append(f"kept incomplete {name} (not in the index; inspect or remove it by hand)")
            for eid in [i for i in self.skipped if i not in self._entries]:
                if not (self.entries_dir / eid).exists():
                    self._removed.add(eid)
                    self.skipped.pop(eid)
                    done.append(f"dropped missing {eid} from the index")
            for p in self.root.glob(".*.tmp"):  # temp files of the index / feature cache writes only
                if _is_memory_file(p.name) and (p.is_symlink() or p.is_file()):
                    p.unlink(missing_ok=True)
                    done.append(f"deleted {p.name}")
            self._write_index()
        return done

    # ------------------------------------------------------------------ features
    def entry_feature(self, e: MemoryEntry, encoder) -> np.ndarray:
        """z of one entry for ``encoder`` (cached in the entry folder); raises ``EntryUnreadable``."""
        p = e.path / f"feat-{_slug(encoder.name)}.npy"
        if p.exists():
            try:
                z = load_entry_npy(p, self.root)
                if z.shape == (encoder.dim,) and np.all(np.isfinite(z)):
                    return z.astype(np.float32)
            except Exception:
                pass  # recompute below
        from afford_studio.perception.features import make_crop

        sc = e.scene
        crop, _ = make_crop(sc.color, sc.mask > 0, size=getattr(encoder, "crop_size", 224))
        z = encoder.embed([crop])[0].astype(np.float32)
        if not np.all(np.isfinite(z)):
            raise EntryUnreadable(e.id, p, "the appearance feature is not finite")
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
            try:
                cached = load_feature_cache(cache_path, self.root)
            except MemoryFolderError as exc:
                log.warning("%s; recomputing the features", exc)
                cached = {}
            changed = False
            for eid in ids_all:
                if eid in cached and cached[eid].shape == (encoder.dim,) and np.all(np.isfinite(cached[eid])):
                    continue
                if eid in cached:
                    log.warning("feature cache %s: row of %r is not finite; recomputing it", cache_path, eid)
                    cached.pop(eid)
                try:
                    cached[eid] = self.entry_feature(self._entries[eid], encoder)
                    changed = True
                except EntryUnreadable as exc:
                    self.skip(eid, exc.path, exc.problem)
            ids = [i for i in ids_all if i in cached]
            Z = np.stack([cached[i] for i in ids]).astype(np.float32) if ids else np.zeros((0, encoder.dim), np.float32)
            if changed or set(cached) != set(ids):
                try:
                    import io

                    buf = io.BytesIO()
                    np.savez(buf, ids=np.array(ids, dtype=str), Z=Z)
                    atomic_write_bytes(cache_path, buf.getvalue())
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
