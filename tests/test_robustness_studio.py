"""The studio refuses a session whose contact lies far outside its scene (a hand-edited or hostile file):
one message naming the session, the tab's scene unchanged."""

from __future__ import annotations

import numpy as np

from tests.test_studio_sessions import _new_tab, two_tab_studio  # noqa: F401 (the fixture)
from tests.viser_client import FakeBrowser, wait_until
from web_panels.sessions import StudioSession


def test_session_with_a_contact_80_m_away_is_refused(two_tab_studio):  # noqa: F811
    st = two_tab_studio
    b = FakeBrowser(st.server.get_port())
    try:
        ctx, p = _new_tab(st, set())
        b.set_value(p["scene"].path, "scenes/two")
        wait_until(lambda: p["scene"].path.value == "scenes/two")
        b.click(p["scene"].load_button)
        wait_until(lambda: ctx.state.scene is not None)
        st.sessions.save(StudioSession(scene_path="scenes/one", task="OpenDoor", contact_override=[80.0, 0.0, 0.4]),
                         "far")
        p["session"].refresh()
        b.set_value(p["session"].known, "far")
        wait_until(lambda: p["session"].known.value == "far")
        n = len(ctx.errors)
        b.click(p["session"].load_button)
        wait_until(lambda: len(ctx.errors) > n, what="one clear message")
        msg = ctx.errors[-1]
        assert "far" in msg and "[80.0, 0.0, 0.4] lies outside the scene's bounds" in msg and "nothing was changed" in msg
        assert ctx.state.scene_path.name == "two" and len(ctx.errors) == n + 1
        assert np.isclose(ctx.state.scene.cam_to_world[0, 3], 0.5)
    finally:
        b.close()
