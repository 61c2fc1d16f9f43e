"""Confine paths typed in the browser to the studio's allowed roots."""

from __future__ import annotations

import os
from pathlib import Path


class PathNotAllowed(ValueError):
    """A path typed by a user resolves outside every allowed root."""


def resolve_inside(text: str, roots: list[Path]) -> Path:
    """Resolve ``text`` (absolute, or relative to the first root) and require it inside a root.

    Symlinks and ``..`` are resolved before the check, so neither can escape a root."""
    text = (text or "").strip()
    if not text:
        raise PathNotAllowed("empty path")
    if "\x00" in text:
        raise PathNotAllowed("path contains a NUL byte")
    p = Path(os.path.expanduser(text))
    if not p.is_absolute():
        p = roots[0] / p
    real = Path(os.path.realpath(p))
    for root in roots:
        r = Path(os.path.realpath(root))
        if real == r or r in real.parents:
            return real
    raise PathNotAllowed(f"{text!r} is outside the allowed folders ({', '.join(str(r) for r in roots)})")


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
