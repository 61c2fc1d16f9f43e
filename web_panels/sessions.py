"""Authoring sessions of the studio, kept in the workspace's ``sessions/`` folder.

* A **named session** ``<folder>/<name>.json`` is written only when the user saves (or renames) it.
* A **draft** ``<folder>/.autosave/<tab-id>.json`` is what autosave writes, one per browser tab, so a tab
  never overwrites a named session or another tab's work; after a page reload the newest draft of a tab that
  is gone is offered for restoring.
* Every write is atomic (``afford_studio.io``); temp files left by a killed save (``.<name>.json.XXXXXXXX.tmp``,
  the only names this module creates) are removed when the store opens, once they are a minute old.
"""

from __future__ import annotations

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
ORPHAN_AGE_S = 60.0


class SessionError(AffordStudioError, ValueError):
    """A session file is missing, corrupt, or has a bad name."""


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
    """Named sessions and per-tab drafts under one folder (the workspace's ``sessions/``)."""

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.drafts_dir = self.folder / ".autosave"
        self.drafts_dir.mkdir(parents=True, exist_ok=True)
        self.removed_orphans = self.clean_orphans()

    # ------------------------------------------------------------------ housekeeping
    def clean_orphans(self, min_age_s: float = ORPHAN_AGE_S) -> list[Path]:
        """Remove temp files of killed atomic writes (our own mkstemp names only, at least ``min_age_s`` old)."""
        removed = []
        now = time.time()
        for d in (self.folder, self.drafts_dir):
            for p in d.glob(".*.tmp"):
                try:
                    if _TMP.match(p.name) and p.is_file() and not p.is_symlink() and now - p.stat().st_mtime >= min_age_s:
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

    def save(self, session: StudioSession, name: str) -> Path:
        session.name = check_name(name)
        return save_session(session, self.folder, name)

    def load(self, name: str) -> StudioSession:
        return load_session(self.path(name), root=self.folder)

    def rename(self, old: str, new: str) -> Path:
        src, dst = self.path(old), self.path(new)
        if not src.is_file():
            raise SessionError(f"{src}: session file is missing")
        if dst.exists():
            raise SessionError(f"{dst}: a session named {new!r} exists already")
        s = load_session(src, root=self.folder)
        s.name = new
        out = save_session(s, self.folder, new)
        src.unlink()
        return out

    def delete(self, name: str) -> Path:
        p = self.path(name)
        if not p.is_file() or p.is_symlink():
            raise SessionError(f"{p}: session file is missing")
        load_session(p, root=self.folder)  # only delete what parses as a session of ours
        p.unlink()
        return p

    # ------------------------------------------------------------------ drafts
    def draft_path(self, tab_id: str) -> Path:
        if not re.match(r"^[A-Za-z0-9_-]{1,64}$", tab_id):
            raise SessionError(f"bad tab id {tab_id!r}")
        return self.drafts_dir / f"{tab_id}.json"

    def save_draft(self, session: StudioSession, tab_id: str) -> Path:
        session.saved_at = time.time()
        return atomic_write_json(self.draft_path(tab_id), asdict(session))

    def drafts(self, exclude: set[str] = frozenset()) -> list[Draft]:
        """Readable drafts, newest first (unreadable ones are skipped, never deleted)."""
        out = []
        for p in self.drafts_dir.glob("*.json"):
            if p.stem in exclude:
                continue
            try:
                out.append(Draft(p.stem, p, p.stat().st_mtime, load_session(p, root=self.folder)))
            except (SessionError, OSError):
                continue
        return sorted(out, key=lambda d: d.mtime, reverse=True)

    def discard_draft(self, tab_id: str) -> None:
        try:
            self.draft_path(tab_id).unlink()
        except FileNotFoundError:
            pass


def describe(s: StudioSession) -> str:
    """One line for the UI: scene, task, source, whether corrected, when saved."""
    scene = Path(s.scene_path).name if s.scene_path else "no scene"
    when = time.strftime("%H:%M:%S", time.localtime(s.saved_at)) if s.saved_at else "?"
    corr = f", {len(s.corrections)} correction(s)" if s.corrections else ""
    return f"{scene} · {s.task or 'no task'} · source {s.source_entry or '-'}{corr} · {when}"

