"""Shared fixtures: a rendering-capable SAPIEN check and temp dirs."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("RERUN_ANALYTICS", "0")
os.environ.setdefault("TQDM_DISABLE", "1")


@pytest.fixture(scope="session")
def render_ok():
    from afford_studio.sim.scene import render_available

    ok, reason = render_available()
    if not ok:
        pytest.skip(reason)
    return True
