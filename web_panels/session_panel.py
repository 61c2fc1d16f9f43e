"""Session panel: save / load a named authoring session (atomic JSON under sessions/, autosave), and add a
confirmed correction to the memory as a new entry."""

from __future__ import annotations

import threading

from web_panels import resources
from web_panels.context import TabContext
from web_panels.sessions import SessionError, StudioSession, check_name, list_sessions, load_session, save_session


class SessionPanel:
    def __init__(self, ctx: TabContext, panels: dict):
        self.ctx = ctx
        self.panels = panels
        gui = ctx.client.gui
        self.name = gui.add_text("Session name", "untitled")
        self.save_button = gui.add_button("Save session", icon="device-floppy")
        self.known = gui.add_dropdown("Saved sessions", options=self._options())
        self.load_button = gui.add_button("Load session", icon="folder-open")
        self.autosave = gui.add_checkbox("Autosave", True)
        self.confirm = gui.add_checkbox("Correction confirmed", False)
        self.add_button = gui.add_button("Add confirmed transfer to memory", icon="database-plus")
        self.info = gui.add_markdown("")
        self.save_button.on_click(lambda _: self.save())
        self.load_button.on_click(lambda _: self.load(self.known.value))
        self.add_button.on_click(lambda _: self.add_to_memory())
        self.confirm.on_update(lambda _: setattr(ctx.state.session, "confirmed", bool(self.confirm.value)))
        self._stop = threading.Event()
        ctx.on("closing", self._stop.set)
        threading.Thread(target=self._autosave_loop, daemon=True, name="studio-autosave").start()

    def _options(self):
        return tuple(list_sessions(self.ctx.config.sessions_dir)) or ("(none)",)

    def save(self):
        st = self.ctx.state
        try:
            st.session.name = check_name(self.name.value.strip())
            with self.ctx.lock:
                path = save_session(st.session, self.ctx.config.sessions_dir)
                st.dirty = False
        except (SessionError, OSError) as exc:
            self.ctx.error("Could not save the session", exc)
            return None
        self.known.options = self._options()
        self.info.content = f"saved `{path.name}`"
        return path

    def _autosave_loop(self) -> None:
        while not self._stop.wait(self.ctx.config.autosave_s):
            st = self.ctx.state
            if self.autosave.value and st.dirty and st.session.scene_path:
                try:
                    with self.ctx.lock:
                        save_session(st.session, self.ctx.config.sessions_dir)
                        st.dirty = False
                except Exception as exc:  # keep autosaving later; tell the user once
                    self.ctx.error("Autosave failed", exc)

    def load(self, name: str):
        try:
            check_name(name)
            session = load_session(self.ctx.config.sessions_dir / f"{name}.json")
        except SessionError as exc:
            self.ctx.error("Could not load the session", exc)
            return None
        scene_panel = self.panels["scene"]
        if session.scene_path:
            if scene_panel.load(session.scene_path) is None:
                return None
        with self.ctx.lock:
            self.ctx.state.session = session
            self.ctx.state.dirty = False
        self.name.value = session.name
        self.confirm.value = session.confirmed
        self.info.content = f"loaded `{name}`" + (" — re-run the transfer to redraw it" if session.last_transfer else "")
        if session.source_entry or session.contact_override:
            self._restore_transfer(session)
        return session

    def _restore_transfer(self, session: StudioSession):
        st = self.ctx.state

        def job(report):
            pipe = resources.pipeline(self.ctx.resources)
            res = pipe.transfer(st.scene, session.task, source=session.source_entry) if session.source_entry else pipe.transfer(st.scene, session.task)
            if session.contact_override:
                res = pipe.override(res, contact=session.contact_override)
            return res

        def done(res):
            with self.ctx.lock:
                st.transfer = res
                st.session.contact_override = session.contact_override
            self.ctx.emit("transfer_changed")

        return self.ctx.run_job("Restore transfer", job, on_done=done)

    def add_to_memory(self):
        st = self.ctx.state
        if st.transfer is None or st.scene is None:
            self.ctx.error("Nothing to add", "run (and correct) a transfer first")
            return None
        if not self.confirm.value:
            self.ctx.error("Not confirmed", "tick 'Correction confirmed' first")
            return None
        mem = resources.memory(self.ctx.resources)
        m = st.scene.meta
        try:
            e = mem.add(st.session.task, st.transfer.c3d, st.transfer.tau, st.scene, mask=st.transfer.object_mask,
                        category=str(m.get("category", "studio")), object_id=f"{m.get('category', 'studio')}-{m.get('seed', '')}",
                        split="studio", part=str(m.get("part", "")), origin=f"studio:{st.session.name}")
        except (ValueError, OSError) as exc:
            self.ctx.error("Could not add the entry", exc)
            return None
        self.info.content = f"added memory entry `{e.id}`"
        self.ctx.emit("memory_changed")
        return e
