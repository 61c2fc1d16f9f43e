"""afford-studio web app: composes the panels; one independent set of panels and state per browser tab.

Run: ``afford-studio serve --workspace W`` (binds 127.0.0.1:8080 unless --host/--port say otherwise); sessions
live in ``W/sessions`` (drafts in ``W/sessions/.autosave``).

Keyboard: viser 1.1.1 has no Python API for key events, so a small script in an HTML element of the GUI
listens for keys and presses the matching toolbar button (r retrieve, s samples, p run rollout,
Ctrl+S save, Ctrl+Z / Ctrl+Y undo / redo, v reset view, ? help, Esc closes the help dialog); it also keeps
arrow keys on a focused slider or text field from reaching the 3D camera controls.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from pathlib import Path

import viser

from web_panels.context import Resources, StudioConfig, TabContext
from web_panels.scene_panel import ScenePanel
from web_panels.sessions import SessionStore
from web_panels.view import SceneView

log = logging.getLogger("afford_studio.studio")

# key, toolbar button, what it does. The toolbar sits above the tabs, so its buttons are always in the page
# (viser renders only the active tab's panel) and the keys work from any tab.
SHORTCUTS = (
    ("r", "Retrieve", "retrieve + transfer for the Scene tab's task"),
    ("s", "Samples", "draw policy samples at the scene's start (guided and unguided)"),
    ("p", "Run", "run a rollout"),
    ("Ctrl+S", "Save", "save the session under the Session tab's name"),
    ("Ctrl+Z", "Undo", "undo the last contact correction"),
    ("Ctrl+Y", "Redo", "redo it"),
    ("v", "View", "reset the view: frame the target object and the contact"),
    ("?", "Help", "this list (Esc closes it)"),
)

# Runs in the page: viser renders this HTML with innerHTML, where an <img onerror> handler executes once.
_KEYS_JS = r"""
if(!window.__affordKeys){window.__affordKeys=1;
const map={"r":"Retrieve","s":"Samples","p":"Run","v":"View","?":"Help"};
const ctl={"s":"Save","z":"Undo","y":"Redo"};
const press=(label)=>{const b=[...document.querySelectorAll('button')].find(x=>x.getAttribute('role')!=='tab'&&x.textContent.trim()===label);
 if(b&&!b.disabled){b.click();return true}return false};
window.addEventListener('keydown',(e)=>{const t=e.target;const tag=(t&&t.tagName||'').toLowerCase();
 const typing=tag==='input'||tag==='textarea'||(t&&t.isContentEditable);
 const slider=t&&t.getAttribute&&t.getAttribute('role')==='slider';
 if((typing||slider)&&e.key.startsWith('Arrow')){e.stopImmediatePropagation();return}
 if(e.key==='Escape'){const d=document.querySelector('[role=dialog]');if(d){const c=[...d.querySelectorAll('button')].find(x=>x.textContent.trim()==='Close');if(c){c.click();e.preventDefault();e.stopImmediatePropagation()}}return}
 if((e.ctrlKey||e.metaKey)&&ctl[e.key.toLowerCase()]){if(press(ctl[e.key.toLowerCase()])){e.preventDefault();e.stopImmediatePropagation()}return}
 if(typing||e.ctrlKey||e.metaKey||e.altKey)return;
 const l=map[e.key];if(l&&press(l)){e.preventDefault();e.stopImmediatePropagation()}},true);}
"""


class Studio:
    """The server, shared resources, and a ``TabContext`` with its panels per connected client."""

    def __init__(self, config: StudioConfig | None = None, default_scene: Path | None = None):
        self.config = config or StudioConfig()
        if self.config.torch_threads > 0:
            import torch

            torch.set_num_threads(self.config.torch_threads)  # see StudioConfig.torch_threads
        for d in (self.config.scenes_dir, self.config.sessions_dir, self.config.memory_dir):
            d.mkdir(parents=True, exist_ok=True)
        self.resources = Resources(self.config)
        self.sessions = SessionStore(self.config.sessions_dir)  # removes orphan temp files of killed saves
        self.instance = uuid.uuid4().hex[:8]  # tab ids of this server run: <instance>-<client id>
        self.default_scene = default_scene
        self.tabs: dict[int, TabContext] = {}
        self.panels: dict[int, dict[str, object]] = {}
        self._ready: dict[int, threading.Event] = {}
        self.server = viser.ViserServer(host=self.config.host, port=self.config.port, label="afford-studio", verbose=False)
        self.server.scene.set_up_direction("+z")
        self.server.scene.world_axes.visible = False
        self.server.on_client_connect(self._on_connect)
        self.server.on_client_disconnect(self._on_disconnect)

    def live_tab_ids(self) -> set[str]:
        return {c.tab_id for c in list(self.tabs.values())}

    def _on_connect(self, client: viser.ClientHandle) -> None:
        ev = self._ready.setdefault(client.client_id, threading.Event())
        ctx = TabContext(client, self.resources, tab_id=f"{self.instance}-{client.client_id}")
        ctx.sessions = self.sessions
        ctx.live_tabs = self.live_tab_ids
        ctx.view = SceneView(ctx)
        self.tabs[client.client_id] = ctx
        client.gui.configure_theme(control_width="large", dark_mode=False)
        client.gui.add_markdown("### afford-studio\nAffordDP: transferable affordances + guided diffusion")
        ctx.status_md = client.gui.add_markdown("<small>ready · press ? for keyboard shortcuts</small>")
        ctx.jobs_md = client.gui.add_markdown("")  # the running jobs' progress, whichever tab is open
        self._keyboard(client)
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
            panels["scene"].load_default(self.default_scene)  # never over a scene the user loaded first
        ev.set()

    def _keyboard(self, client: viser.ClientHandle) -> None:
        """The main-flow toolbar (two rows of buttons above the tabs), its keyboard shortcuts and the help overlay."""
        import html as _html

        def act(label: str) -> None:
            panels = self.panels.get(client.client_id, {})
            ctx = self.tabs.get(client.client_id)
            fns = {
                "Retrieve": lambda: panels["memory"].retrieve(),
                "Samples": lambda: panels["samples"].sample(),
                "Run": lambda: panels["rollout"].run(),
                "Save": lambda: panels["session"].save(),
                "Undo": lambda: panels["contact"].undo(),
                "Redo": lambda: panels["contact"].redo(),
                "View": lambda: ctx.view.reset_camera(),
                "Help": lambda: self._help(client),
            }
            try:
                fns[label]()
            except KeyError as exc:
                if ctx is not None:
                    ctx.error(f"{label} is unavailable", f"its panel failed to build ({exc})")

        for title, row in (("Flow", SHORTCUTS[:4]), ("Edit", SHORTCUTS[4:])):
            group = client.gui.add_button_group(title, options=tuple(b for _, b, _ in row))
            group.on_click(lambda ev: act(ev.target.value))
        js = _html.escape(_KEYS_JS.replace("\n", " "), quote=True)
        client.gui.add_html(f'<img src="data:," style="display:none" onerror="{js}">')

    def _help(self, client: viser.ClientHandle) -> None:
        with client.gui.add_modal("Keyboard shortcuts") as modal:
            client.gui.add_markdown("| key | button | action |\n|---|---|---|\n"
                                    + "\n".join(f"| {k} | {b} | {a} |" for k, b, a in SHORTCUTS)
                                    + "\n\nArrow keys on a focused slider or text field move it, not the camera.")
            client.gui.add_button("Close").on_click(lambda _: modal.close())

    def _optional_panels(self):
        """Panels beyond the scene panel, in tab order: (key, title, icon, factory(ctx, panels))."""
        from web_panels import registry

        return registry.PANELS

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        ctx = self.tabs.pop(client.client_id, None)
        panels = self.panels.pop(client.client_id, None)
        self._ready.pop(client.client_id, None)
        if ctx is not None:
            sp = (panels or {}).get("session")
            if sp is not None:
                sp.autosave_now()  # the draft is what a reload offers back
            ctx.emit("closing")

    def wait_for_tab(self, client_id: int, timeout: float = 30.0) -> TabContext:
        ev = self._ready.setdefault(client_id, threading.Event())
        if not ev.wait(timeout):
            raise TimeoutError(f"tab {client_id} did not finish building its panels")
        return self.tabs[client_id]

    def stop(self) -> None:
        self.server.stop()
        self.resources.executor.shutdown(wait=False, cancel_futures=True)
        self.resources.compute.shutdown(wait=False, cancel_futures=True)


def serve_forever(studio: Studio) -> None:
    host, port = studio.config.host, studio.server.get_port()
    from web_panels.serve import studio_urls

    print(f"afford-studio is up: {' or '.join(studio_urls(host, port))}  (Ctrl-C stops it)")
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        studio.stop()
