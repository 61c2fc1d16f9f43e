"""afford-studio web app: composes the panels; one independent set of panels and state per browser tab.

Run: ``afford-studio serve`` (binds 127.0.0.1:8080 unless --host/--port say otherwise).
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import viser

from web_panels.context import Resources, StudioConfig, TabContext
from web_panels.scene_panel import ScenePanel

log = logging.getLogger("afford_studio.studio")


class Studio:
    """The server, shared resources, and a ``TabContext`` with its panels per connected client."""

    def __init__(self, config: StudioConfig | None = None, default_scene: Path | None = None):
        self.config = config or StudioConfig()
        for d in (self.config.scenes_dir, self.config.sessions_dir, self.config.memory_dir):
            d.mkdir(parents=True, exist_ok=True)
        self.resources = Resources(self.config)
        self.default_scene = default_scene
        self.tabs: dict[int, TabContext] = {}
        self.panels: dict[int, dict[str, object]] = {}
        self._ready: dict[int, threading.Event] = {}
        self.server = viser.ViserServer(host=self.config.host, port=self.config.port, label="afford-studio", verbose=False)
        self.server.scene.set_up_direction("+z")
        self.server.scene.world_axes.visible = False
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    def _on_connect(self, client: viser.ClientHandle) -> None:
        ev = self._ready.setdefault(client.client_id, threading.Event())
        ctx = TabContext(client, self.resources)
        self.tabs[client.client_id] = ctx
        client.gui.configure_theme(control_width="large", dark_mode=False)
        client.gui.add_markdown("### afford-studio\nAffordDP: transferable affordances + guided diffusion")
        tabs = client.gui.add_tab_group()
        panels: dict[str, object] = {}
        with tabs.add_tab("Scene", icon="photo"):
            panels["scene"] = ScenePanel(ctx)
        for name, title, icon, factory in self._optional_panels():
            with tabs.add_tab(title, icon=icon):
                try:
                    panels[name] = factory(ctx, panels)
                except Exception as exc:
                    ctx.error(f"{title} panel unavailable", exc)
        self.panels[client.client_id] = panels
        client.camera.position = (-0.6, -1.6, 1.4)
        client.camera.look_at = (0.6, 0.0, 0.4)
        if self.default_scene is not None and (self.default_scene / "camera.json").exists():
            panels["scene"].load(str(self.default_scene))
        ev.set()

    def _optional_panels(self):
        """Panels beyond the scene panel, in tab order: (key, title, icon, factory(ctx, panels))."""
        from web_panels import registry

        return registry.PANELS

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        ctx = self.tabs.pop(client.client_id, None)
        self.panels.pop(client.client_id, None)
        self._ready.pop(client.client_id, None)
        if ctx is not None:
            ctx.emit("closing")

    def wait_for_tab(self, client_id: int, timeout: float = 30.0) -> TabContext:
        ev = self._ready.setdefault(client_id, threading.Event())
        if not ev.wait(timeout):
            raise TimeoutError(f"tab {client_id} did not finish building its panels")
        return self.tabs[client_id]

    def stop(self) -> None:
        self.server.stop()
        self.resources.executor.shutdown(wait=False, cancel_futures=True)


def serve_forever(studio: Studio) -> None:
    host, port = studio.config.host, studio.server.get_port()
    from web_panels.serve import studio_urls

    print(f"afford-studio is up: {' or '.join(studio_urls(host, port))}  (Ctrl-C stops it)")
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        studio.stop()
