"""Authoring sessions of the studio, kept in the workspace's ``sessions/`` folder.

* A **named session** ``<folder>/<name>.json`` is written only when the user saves (or renames) it.
* Saving over an existing named session needs ``overwrite=True`` (the studio asks first), as rename refuses
  an existing name; a tab saving again under the name it saved or loaded, with the file unchanged since, is
  not asked.
* **Delete** moves the file to ``<folder>/.trash/<name>.<time>.json``; ``undelete`` moves the newest one back
  (never over a session of that name). Only files of that pattern are ever removed from the trash (after
  ``TRASH_MAX_AGE_S``).
* A **draft** ``<folder>/.autosave/<tab-id>.json`` is what autosave writes, one per browser tab, so a tab
  never overwrites a named session or another tab's work; after a page reload the newest draft of a tab that
  is gone is offered for restoring, saying whose tab, how old and which scene; drafts older than
  ``DRAFT_MAX_AGE_S`` expire (are removed when the store opens).
* Every write is atomic (``afford_studio.io``); temp files left by a killed save (``.<name>.json.XXXXXXXX.tmp``,
  the only names this module creates) are removed when the store opens, once they are a minute old.
"""

from __future__ import annotations

import os
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from afford_studio.assets.splits import TASKS
from afford_studio.errors import AffordStudioError, check_regular_file, load_json_file
from afford_studio.io import atomic_write_json

SESSION_VERSION = 2
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")
_TMP = re.compile(r"^\.[A-Za-z0-9][A-Za-z0-9_.-]{0,80}\.json\.[A-Za-z0-9_]{8}\.tmp$")  # mkstemp names of io.py
_TRASHED = re.compile(r"^([A-Za-z0-9][A-Za-z0-9_.-]{0,63})\.(\d{8}-\d{6}-\d{6})\.json$")  # <name>.<time>.json
_DRAFT = re.compile(r"^[A-Za-z0-9_-]{1,64}\.json$")
ORPHAN_AGE_S = 60.0
DRAFT_MAX_AGE_S = 7 * 24 * 3600.0  # drafts of closed tabs older than this are removed
TRASH_MAX_AGE_S = 30 * 24 * 3600.0  # deleted sessions older than this are removed from the trash


class SessionError(AffordStudioError, ValueError):
    """A session file is missing, corrupt, or has a bad name."""


class SessionExists(SessionError):
    """Saving would replace a named session the caller did not say it may replace."""


@dataclass
class StudioSession:
    """Everything a user authored: which scene and task, which memory source, corrections, settings, results."""

    name: str = "untitled"
    scene_path: str | None = None  # relative to the workspace when inside it
    task: str | None = None  # chosen on the Scene tab (from meta.json when present); never inherited
    source_entry: str | None = None  # memory entry id chosen (by retrieval or by hand)
    contact_override: list[float] | None = None  # corrected 3D contact point (world)
    corrections: list[dict[str, Any]] = field(default_factory=list)  # history: {"contact"|"pixel"|"source": ...}
    settings: dict[str, Any] = field(default_factory=dict)  # guidance theta/rate, n samples, seed, controller ...
    last_transfer: dict[str, Any] | None = None  # contact, trajectory, fitness, source
    last_samples: dict[str, Any] | None = None  # TCP paths with/without guidance, per-step activity
    last_rollout: dict[str, Any] | None = None  # success, opening curve, joints, tcp, chunks, rrd path
    confirmed: bool = False  # the user confirmed the correction (may be added to memory)
    version: int = SESSION_VERSION
    saved_at: float = 0.0


def check_name(name: str) -> str:
    if not _NAME.match(name or ""):
        raise SessionError(f"session name {name!r}: use 1-64 letters, digits, '_', '-' or '.', starting with a letter or digit")
    return name


def parse_session(raw: Any, where: str) -> StudioSession:
    """A ``StudioSession`` from JSON data, or a ``SessionError`` naming ``where`` and the problem."""
    if not isinstance(raw, dict):
        raise SessionError(f"{where}: must hold a JSON object")
    unknown = set(raw) - set(StudioSession.__dataclass_fields__)
    if unknown:
        raise SessionError(f"{where}: unknown fields {sorted(unknown)}")
    version = raw.get("version", SESSION_VERSION)
    if not isinstance(version, int) or isinstance(version, bool):
        raise SessionError(f"{where}: version must be an integer")
    if version > SESSION_VERSION:
        raise SessionError(f"{where}: written by a newer afford-studio (version {version})")
    try:
        s = StudioSession(**raw)
    except TypeError as exc:
        raise SessionError(f"{where}: {exc}") from None
    if s.task is not None and s.task not in TASKS:
        raise SessionError(f"{where}: task {s.task!r} is not one of {', '.join(TASKS)}")
    if not isinstance(s.name, str) or not _NAME.match(s.name):  # the name becomes file names (rollouts)
        raise SessionError(f"{where}: session name {str(s.name)[:80]!r} is not a valid session name")
    co = s.contact_override
    if co is not None and not (isinstance(co, list) and len(co) == 3 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) < 1e3 for v in co)):
        raise SessionError(f"{where}: contact_override must be a list of 3 numbers")
    if not isinstance(s.settings, dict) or not isinstance(s.corrections, list):
        raise SessionError(f"{where}: settings must be an object and corrections a list")
    s.version = SESSION_VERSION
    return s


def load_session(path: Path, root: Path | None = None) -> StudioSession:
    """Read one session file; with ``root``, a file that resolves (through symlinks) outside ``root`` is
    refused, as is anything but a regular file."""
    if not path.is_file():
        raise SessionError(f"{path}: session file is missing")
    check_regular_file(path, SessionError, root=root)
    raw = load_json_file(path, SessionError)  # size / nesting limits, typed errors
    return parse_session(raw, str(path))


def save_session(session: StudioSession, folder: Path, name: str | None = None) -> Path:
    """Write ``<folder>/<name>.json`` atomically; the old file survives a crash."""
    name = check_name(name or session.name)
    session.saved_at = time.time()
    return atomic_write_json(folder / f"{name}.json", asdict(session))


def list_sessions(folder: Path) -> list[str]:
    if not folder.is_dir():
        return []
    return sorted(p.stem for p in folder.glob("*.json") if not p.name.startswith(".") and _NAME.match(p.stem))


@dataclass
class Draft:
    """An autosaved draft of one tab."""

    tab_id: str
    path: Path
    mtime: float
    session: StudioSession


class SessionStore:
    """Named sessions, per-tab drafts and the trash under one folder (the workspace's ``sessions/``). One
    store serves every tab of a studio; its lock makes check-then-write (save, rename, delete) atomic
    between tabs."""

    def __init__(self, folder: Path, draft_max_age_s: float = DRAFT_MAX_AGE_S, trash_max_age_s: float = TRASH_MAX_AGE_S):
        import threading

        self.folder = Path(folder)
        self.drafts_dir = self.folder / ".autosave"
        self.trash_dir = self.folder / ".trash"
        self.drafts_dir.mkdir(parents=True, exist_ok=True)
        self.draft_max_age_s = draft_max_age_s
        self.trash_max_age_s = trash_max_age_s
        self._lock = threading.RLock()
        self.removed_orphans = self.clean_orphans()
        self.expired_drafts = self.expire_drafts()
        self.expired_trash = self.expire_trash()

    # ------------------------------------------------------------------ housekeeping
    def clean_orphans(self, min_age_s: float = ORPHAN_AGE_S) -> list[Path]:
        """Remove temp files of killed atomic writes (our own mkstemp names only, at least ``min_age_s`` old)."""
        removed = []
        now = time.time()
        for d in (self.folder, self.drafts_dir, self.trash_dir):
            if not d.is_dir():
                continue
            for p in d.glob(".*.tmp"):
                try:
                    if _TMP.match(p.name) and p.is_file() and not p.is_symlink() and now - p.stat().st_mtime >= min_age_s:
                        p.unlink()
                        removed.append(p)
                except OSError:
                    pass
        return removed

    def expire_drafts(self, exclude: set[str] = frozenset()) -> list[Path]:
        """Remove drafts (our ``<tab-id>.json`` names, regular files) last written over ``draft_max_age_s`` ago."""
        return self._expire(self.drafts_dir, _DRAFT, self.draft_max_age_s, exclude)

    def expire_trash(self) -> list[Path]:
        return self._expire(self.trash_dir, _TRASHED, self.trash_max_age_s)

    @staticmethod
    def _expire(folder: Path, pattern, max_age_s: float, exclude: set[str] = frozenset()) -> list[Path]:
        removed = []
        if not folder.is_dir():
            return removed
        now = time.time()
        for p in folder.glob("*.json"):
            try:
                if (pattern.match(p.name) and p.stem not in exclude and p.is_file() and not p.is_symlink()
                        and now - p.stat().st_mtime > max_age_s):
                    p.unlink()
                    removed.append(p)
            except OSError:
                pass
        return removed

    # ------------------------------------------------------------------ named sessions
    def path(self, name: str) -> Path:
        return self.folder / f"{check_name(name)}.json"

    def names(self) -> list[str]:
        return list_sessions(self.folder)

    def stamp(self, name: str) -> float | None:
        """The named session file's modification time (None: there is none): what a tab remembers of the file
        it saved or loaded, to tell later whether someone else has written it since."""
        try:
            return self.path(name).stat().st_mtime_ns
        except OSError:
            return None

    def save(self, session: StudioSession, name: str, overwrite: bool = False, mine: float | None = None) -> Path:
        """Write the named session. An existing file is replaced only with ``overwrite`` or when its stamp is
        ``mine`` (the caller wrote or read exactly that file); else ``SessionExists``."""
        name = check_name(name)
        with self._lock:
            now = self.stamp(name)
            if now is not None and not overwrite and now != mine:
                raise SessionExists(f"{self.path(name)}: a session named {name!r} exists already "
                                    "(saved by another tab or earlier); choose another name or confirm the overwrite")
            session.name = name
            return save_session(session, self.folder, name)

    def load(self, name: str) -> StudioSession:
        return load_session(self.path(name), root=self.folder)

    def rename(self, old: str, new: str) -> Path:
        with self._lock:
            src, dst = self.path(old), self.path(new)
            if not src.is_file():
                raise SessionError(f"{src}: session file is missing")
            if dst.exists():
                raise SessionExists(f"{dst}: a session named {new!r} exists already")
            s = load_session(src, root=self.folder)
            s.name = new
            out = save_session(s, self.folder, new)
            src.unlink()
            return out

    def delete(self, name: str) -> Path:
        """Move the named session to the trash (``.trash/<name>.<time>.json``); returns the trashed file."""
        with self._lock:
            p = self.path(name)
            if not p.is_file() or p.is_symlink():
                raise SessionError(f"{p}: session file is missing")
            load_session(p, root=self.folder)  # only move what parses as a session of ours
            self.trash_dir.mkdir(parents=True, exist_ok=True)
            t = time.time()
            stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(t)) + f"-{int(t * 1e6) % 1000000:06d}"
            dst = self.trash_dir / f"{name}.{stamp}.json"
            os.replace(p, dst)
            return dst

    def trashed(self, name: str | None = None) -> list[tuple[str, Path]]:
        """(name, file) of the trashed sessions (of ``name`` only, when given), newest first."""
        if not self.trash_dir.is_dir():
            return []
        out = []
        for p in self.trash_dir.glob("*.json"):
            m = _TRASHED.match(p.name)
            if m and p.is_file() and not p.is_symlink() and (name is None or m.group(1) == name):
                out.append((m.group(2), m.group(1), p))
        return [(n, p) for _, n, p in sorted(out, reverse=True)]

    def undelete(self, name: str) -> Path:
        """Move the newest trashed session ``name`` back; refused when a session of that name exists now."""
        with self._lock:
            dst = self.path(name)
            found = self.trashed(name)
            if not found:
                raise SessionError(f"no deleted session named {name!r} in {self.trash_dir}")
            if dst.exists():
                raise SessionExists(f"{dst}: a session named {name!r} exists again; rename it first")
            load_session(found[0][1], root=self.folder)  # only restore what parses
            os.replace(found[0][1], dst)
            return dst

    # ------------------------------------------------------------------ drafts
    def draft_path(self, tab_id: str) -> Path:
        if not re.match(r"^[A-Za-z0-9_-]{1,64}$", tab_id):
            raise SessionError(f"bad tab id {tab_id!r}")
        return self.drafts_dir / f"{tab_id}.json"

    def save_draft(self, session: StudioSession, tab_id: str) -> Path:
        session.saved_at = time.time()
        return atomic_write_json(self.draft_path(tab_id), asdict(session))

    def drafts(self, exclude: set[str] = frozenset()) -> list[Draft]:
        """Readable drafts no older than ``draft_max_age_s``, newest first (unreadable ones are skipped,
        never deleted)."""
        out = []
        now = time.time()
        for p in self.drafts_dir.glob("*.json"):
            if p.stem in exclude:
                continue
            try:
                mtime = p.stat().st_mtime
                if now - mtime > self.draft_max_age_s:
                    continue
                out.append(Draft(p.stem, p, mtime, load_session(p, root=self.folder)))
            except (SessionError, OSError):
                continue
        return sorted(out, key=lambda d: d.mtime, reverse=True)

    def discard_draft(self, tab_id: str) -> None:
        try:
            self.draft_path(tab_id).unlink()
        except FileNotFoundError:
            pass


def age_text(seconds: float) -> str:
    """'40 s', '12 min', '3 h', '2 days': how long ago, for the UI."""
    s = max(0.0, float(seconds))
    if s < 90:
        return f"{s:.0f} s"
    if s < 90 * 60:
        return f"{s / 60:.0f} min"
    if s < 36 * 3600:
        return f"{s / 3600:.0f} h"
    return f"{s / 86400:.0f} days"


def describe_draft(d: Draft, now: float | None = None) -> str:
    """Whose draft, how old, which scene: 'tab 3f2a…-7 (closed) · 50 min ago · scene demo · OpenDoor · …'."""
    now = time.time() if now is None else now
    return f"tab {d.tab_id} (closed) · {age_text(now - d.mtime)} ago · " + describe(d.session)


def describe(s: StudioSession) -> str:
    """One line for the UI: scene, task, source, whether corrected, when saved."""
    scene = f"scene {Path(s.scene_path).name}" if s.scene_path else "no scene"
    when = time.strftime("%H:%M:%S", time.localtime(s.saved_at)) if s.saved_at else "?"
    corr = f", {len(s.corrections)} correction(s)" if s.corrections else ""
    return f"{scene} · {s.task or 'no task'} · source {s.source_entry or '-'}{corr} · {when}"

