"""scripts/bootstrap.sh takes the Debian mirror from the machine's apt configuration only: the
``debian_mirror`` function of scripts/apt_mirror.sh run on fixture files (the bootstrap itself is not run)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def mirror(tmp_path, files: dict[str, str], codename: str = "bookworm") -> tuple[int, str]:
    parts = tmp_path / "sources.list.d"
    parts.mkdir(exist_ok=True)
    for name, text in files.items():
        (tmp_path / name if name == "sources.list" else parts / name).write_text(text)
    r = subprocess.run(["bash", "-c", f'. "{ROOT}/scripts/apt_mirror.sh"; debian_mirror "$@"', "_", codename,
                        str(tmp_path / "sources.list"), str(parts)], capture_output=True, text=True, timeout=30)
    return r.returncode, r.stdout.strip()


DEB822 = """Types: deb
# http://snapshot.debian.org/archive/debian-security/20250520T000000Z
URIs: http://security.example.org/debian-security
Suites: bookworm-security
Components: main

Types: deb-src
URIs: http://src.example.org/debian
Suites: bookworm

Types: deb
URIs: http://off.example.org/debian
Suites: bookworm
Enabled: no

Types: deb
URIs: http://mirror.example.org/debian/
 http://second.example.org/debian
Suites: bookworm bookworm-updates
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
"""


def test_deb822_sources(tmp_path):
    assert mirror(tmp_path, {"debian.sources": DEB822}) == (0, "http://mirror.example.org/debian")


def test_suite_on_a_continuation_line(tmp_path):
    text = "Types: deb\nURIs: http://cont.example.org/debian\nSuites: bookworm-updates\n bookworm\n"
    assert mirror(tmp_path, {"x.sources": text}) == (0, "http://cont.example.org/debian")


def test_classic_sources_list(tmp_path):
    text = ("# deb http://commented.example.org/debian bookworm main\n"
            "deb-src http://src.example.org/debian bookworm main\n"
            "deb http://security.example.org/debian-security bookworm-security main\n"
            "deb [arch=amd64 signed-by=/usr/share/keyrings/debian-archive-keyring.gpg] "
            "https://classic.example.org/debian bookworm main contrib\n")
    assert mirror(tmp_path, {"sources.list": text}) == (0, "https://classic.example.org/debian")


def test_list_files_in_parts_dir(tmp_path):
    assert mirror(tmp_path, {"local.list": "deb http://parts.example.org/debian bookworm main\n"}) == \
        (0, "http://parts.example.org/debian")


def test_deb822_wins_over_classic(tmp_path):
    files = {"debian.sources": DEB822, "sources.list": "deb http://classic.example.org/debian bookworm main\n"}
    assert mirror(tmp_path, files)[1] == "http://mirror.example.org/debian"


@pytest.mark.parametrize("files", [{}, {"sources.list": "# nothing\n"},
                                   {"debian.sources": DEB822.replace("bookworm bookworm-updates", "trixie")
                                    .replace("Suites: bookworm\nEnabled", "Suites: trixie\nEnabled")
                                    .replace("Types: deb-src", "Types: rpm")}])
def test_nothing_configured_is_an_error(tmp_path, files):
    assert mirror(tmp_path, files) == (1, "")


def test_bootstrap_has_no_fallback_host():
    text = (ROOT / "scripts/bootstrap.sh").read_text()
    assert "deb.debian.org" not in text and "debian_mirror bookworm" in text
    assert "no apt source for Debian bookworm is configured" in text
    assert subprocess.run(["bash", "-n", str(ROOT / "scripts/bootstrap.sh")]).returncode == 0
