"""Named authoring sessions saved as JSON under ``sessions/`` (atomic writes, autosave)."""

from __future__ import annotations

import json
import os
import re
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from afford_studio.errors import AffordStudioError, load_json_file

SESSION_VERSION = 1
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class SessionError(AffordStudioError, ValueError):
    """A session file is missing, corrupt, or has a bad name."""


@dataclass
class StudioSession:
    """Everything a user authored: which scene, which memory source, corrections, settings, results."""

    name: str = "untitled"
    scene_path: str | None = None  # relative to the scenes root when inside it
    task: str = "OpenDoor"
    source_entry: str | None = None  # memory entry id chosen (by retrieval or by hand)
    contact_override: list[float] | None = None  # corrected 3D contact point (world)
    settings: dict[str, Any] = field(default_factory=dict)  # guidance theta/rate, n samples, variant ...
    last_transfer: dict[str, Any] | None = None  # contact, trajectory, fitness, source
    last_samples: dict[str, Any] | None = None  # TCP paths with/without guidance
    last_rollout: dict[str, Any] | None = None  # success, opening curve, rrd path
    confirmed: bool = False  # the user confirmed the correction (may be added to memory)
    version: int = SESSION_VERSION
    saved_at: float = 0.0


def check_name(name: str) -> str:
    if not _NAME.match(name or ""):
        raise SessionError(f"session name {name!r}: use 1-64 letters, digits, '_', '-' or '.', starting with a letter or digit")
    return name


def save_session(session: StudioSession, folder: Path) -> Path:
    """Write ``<folder>/<name>.json`` atomically (temp file + rename); the old file survives a crash."""
    check_name(session.name)
    folder.mkdir(parents=True, exist_ok=True)
    session.saved_at = time.time()
    path = folder / f"{session.name}.json"
    fd, tmp = tempfile.mkstemp(prefix=f".{session.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(asdict(session), f, indent=1, default=_default)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_session(path: Path) -> StudioSession:
    if not path.is_file():
        raise SessionError(f"{path}: session file is missing")
    raw = load_json_file(path, SessionError)  # size / nesting limits, typed errors
    if not isinstance(raw, dict):
        raise SessionError(f"{path}: must hold a JSON object")
    known = set(StudioSession.__dataclass_fields__)
    unknown = set(raw) - known
    if unknown:
        raise SessionError(f"{path}: unknown fields {sorted(unknown)}")
    if not isinstance(raw.get("version", SESSION_VERSION), int) or isinstance(raw.get("version"), bool):
        raise SessionError(f"{path}: version must be an integer")
    if raw.get("version", SESSION_VERSION) > SESSION_VERSION:
        raise SessionError(f"{path}: written by a newer afford-studio (version {raw['version']})")
    try:
        s = StudioSession(**raw)
    except TypeError as exc:
        raise SessionError(f"{path}: {exc}") from None
    if not isinstance(s.name, str) or not _NAME.match(s.name):  # the name becomes file names (rollouts)
        raise SessionError(f"{path}: session name {str(s.name)[:80]!r} is not a valid session name")
    co = s.contact_override
    if co is not None and not (isinstance(co, list) and len(co) == 3 and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and abs(v) < 1e3 for v in co)):
        raise SessionError(f"{path}: contact_override must have 3 numbers")
    return s


def list_sessions(folder: Path) -> list[str]:
    if not folder.is_dir():
        return []
    return sorted(p.stem for p in folder.glob("*.json") if not p.name.startswith("."))


def _default(o):
    import numpy as np

    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o)}")
