"""Confine every path the studio reads or writes to its allowed roots.

Paths typed in the browser (:func:`resolve_inside`), the files inside an allowed folder
(:func:`check_files_inside`: a ``color.png`` symlink pointing outside the roots is refused) and file names
built from session data (:func:`confined_child`: a session ``name`` like ``../../x`` cannot make a rollout
write outside the workspace) are all resolved, symlinks included, before the check.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from afford_studio.errors import MAX_PATH_CHARS, AffordStudioError


class PathNotAllowed(AffordStudioError, ValueError):
    """A path resolves outside every allowed root (or is no usable path at all)."""

    def __init__(self, message: str):
        super().__init__(message)


def _inside(real: Path, roots: list[Path]) -> bool:
    for root in roots:
        r = Path(os.path.realpath(root))
        if real == r or r in real.parents:
            return True
    return False


def resolve_inside(text: str, roots: list[Path]) -> Path:
    """Resolve ``text`` (absolute, or relative to the first root) and require it inside a root.

    Symlinks and ``..`` are resolved before the check, so neither can escape a root."""
    text = (text or "").strip()
    if not text:
        raise PathNotAllowed("empty path")
    if "\x00" in text:
        raise PathNotAllowed("path contains a NUL byte")
    if len(text) > MAX_PATH_CHARS:
        raise PathNotAllowed(f"path is {len(text)} characters long (limit {MAX_PATH_CHARS})")
    p = Path(os.path.expanduser(text))
    if not p.is_absolute():
        p = roots[0] / p
    real = Path(os.path.realpath(p))
    if _inside(real, roots):
        return real
    raise PathNotAllowed(f"{text[:200]!r} is outside the allowed folders ({', '.join(str(r) for r in roots)})")


def check_files_inside(folder: Path, roots: list[Path]) -> Path:
    """Require every entry of ``folder`` (files and sub-folders, one level, symlinks resolved) inside the
    roots; returns the folder. Call it on a folder ``resolve_inside`` accepted before reading its files."""
    folder = Path(os.path.realpath(folder))
    if not _inside(folder, roots):
        raise PathNotAllowed(f"{folder} is outside the allowed folders")
    if folder.is_dir():
        for p in folder.iterdir():
            real = Path(os.path.realpath(p))
            if not _inside(real, roots):
                raise PathNotAllowed(f"{p} is a link to {real}, outside the allowed folders; refusing to read it")
    return folder


_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def safe_stem(name: str, default: str = "untitled") -> str:
    """A file-name stem made from free text (a session name): letters, digits, '_', '-', '.' only, no
    leading dot, at most 64 characters."""
    stem = _UNSAFE.sub("_", str(name or "")).strip("._")[:64]
    return stem or default


def confined_child(folder: Path, filename: str) -> Path:
    """``folder / filename`` after checking that it resolves to a direct child of ``folder`` (no separator,
    no ``..``, no symlink leading elsewhere)."""
    if not filename or "/" in filename or "\x00" in filename or filename in (".", "..") or os.sep in filename:
        raise PathNotAllowed(f"{filename[:80]!r} is not a plain file name")
    base = Path(os.path.realpath(folder))
    real = Path(os.path.realpath(base / filename))
    if real.parent != base:
        raise PathNotAllowed(f"{filename[:80]!r} resolves to {real}, outside {base}")
    return real


def find_scene_folders(roots: list[Path], limit: int = 200) -> list[Path]:
    """Scene folders (holding camera.json) under the roots, newest first."""
    found: list[Path] = []
    for root in roots:
        if not root.is_dir():
            continue
        for cam in root.rglob("camera.json"):
            if any(part.startswith(".") for part in cam.parent.relative_to(root).parts):
                continue  # temp folders of atomic writes
            found.append(cam.parent)
    found.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    return found[:limit]


MAX_TREE_ENTRIES = 200_000


def check_tree_inside(folder: Path, roots: list[Path], limit: int = MAX_TREE_ENTRIES) -> Path:
    """Require every entry under ``folder`` (all levels; symlinked files and folders resolved and followed)
    inside the roots; returns the resolved folder. For a store whose ``data/``, ``meta/`` or ``scenes/`` (or
    any file in them) may be a link to elsewhere: call it before reading anything of it. More than ``limit``
    entries is refused too (the walk stays bounded)."""
    top = Path(os.path.realpath(folder))
    if not _inside(top, roots):
        raise PathNotAllowed(f"{folder} resolves to {top}, outside the allowed folders")
    seen = {top}
    stack = [top]
    n = 0
    while stack:
        d = stack.pop()
        try:
            entries = list(os.scandir(d))
        except OSError as exc:
            raise PathNotAllowed(f"{d} cannot be listed ({exc.strerror or exc})") from None
        for ent in entries:
            n += 1
            if n > limit:
                raise PathNotAllowed(f"{folder} holds more than {limit} entries; refusing to walk it")
            real = Path(os.path.realpath(ent.path))
            if not _inside(real, roots):
                raise PathNotAllowed(f"{ent.path} is a link to {real}, outside the allowed folders; refusing to read it")
            if real.is_dir() and real not in seen:
                seen.add(real)
                stack.append(real)
    return top
