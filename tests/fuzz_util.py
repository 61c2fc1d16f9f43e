"""Helpers of the fuzz tests: a byte-exact snapshot of a folder, to assert that a refused input changed
nothing on disk."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path


BIG = 64 << 20  # bytes; larger files are fingerprinted, not read whole


def snapshot(root: Path, ignore: tuple[str, ...] = ()) -> dict[str, str]:
    """relative path -> sha1 of the content ('<dir>' for folders, '-> target' for links) of everything
    under ``root`` (``root`` itself missing: {})."""
    root = Path(root)
    out: dict[str, str] = {}
    if not root.exists() and not root.is_symlink():
        return out
    for dirpath, dirnames, filenames in os.walk(root):
        for n in dirnames + filenames:
            p = Path(dirpath) / n
            rel = str(p.relative_to(root))
            if n in ignore:
                continue
            if p.is_symlink():
                out[rel] = "-> " + os.readlink(p)
            elif p.is_dir():
                out[rel] = "<dir>"
            elif not p.is_file():  # a FIFO or a device: never read (it would block or never end)
                out[rel] = "<special>"
            elif p.stat().st_size > BIG:  # a (sparse) huge file: its size, mtime and both ends
                st = p.stat()
                with open(p, "rb") as f:
                    head = f.read(1 << 20)
                    f.seek(max(0, st.st_size - (1 << 20)))
                    tail = f.read()
                out[rel] = f"{st.st_size}:{st.st_mtime_ns}:" + hashlib.sha1(head + tail).hexdigest()
            else:
                out[rel] = hashlib.sha1(p.read_bytes()).hexdigest()
    return out


def refused(argv, capsys, message: str, root) -> str:
    """Run the CLI on ``argv`` and assert the refusal contract: exit 2, one stderr line holding ``message``, no
    traceback, and nothing under ``root`` changed (``snapshot``); returns the line."""
    import pytest

    from afford_studio.cli import main

    before = snapshot(root)
    with pytest.raises(SystemExit) as ex:
        main([str(a) for a in argv])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert ex.value.code == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert message in lines[0], (message, lines[0])
    assert snapshot(root) == before
    return lines[0]
