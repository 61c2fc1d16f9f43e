"""Session panel: named sessions (save with a confirmation, list, refresh, load, rename, delete), the tab's
autosave draft (``<sessions>/.autosave/<tab-id>.json``, never a named session), restoring the last draft after
a page reload, and adding a confirmed correction to the memory as a new entry.

Saving under a name that holds a session this tab did not write or read (another tab's, an earlier one) asks
first in a dialog (Overwrite / Cancel), as rename refuses an existing name; delete asks too and moves the file
to ``sessions/.trash/``, from where "Undo delete" brings it back. A restorable draft says whose tab it was, how
old it is and its scene.

Loading restores everything (scene, task, source, corrections, settings, samples, rollout) or nothing: the
scene, task and source are checked and the transfer recomputed before the tab's state is touched."""

from __future__ import annotations

import threading
import time
from pathlib import Path

from web_panels import resources
from web_panels.context import TabContext
from web_panels.sessions import SessionError, SessionExists, StudioSession, check_name, describe, describe_draft

NONE = "(none)"


class SessionPanel:
    def __init__(self, ctx: TabContext, panels: dict, store, live_tabs=lambda: set()):
        self.ctx = ctx
        self.panels = panels
        self.store = store
        self.live_tabs = live_tabs
        gui = ctx.client.gui
        self.name = gui.add_text("Session name", "untitled")
        self.save_button = gui.add_button("Save session", icon="device-floppy", hint="shortcut: Ctrl+S")
        self.known = ctx.dropdown("Saved sessions", options=self._options())
        self.refresh_button = gui.add_button("Refresh list", icon="refresh")
        self.load_button = gui.add_button("Load session", icon="folder-open")
        with gui.add_folder("Rename / delete", expand_by_default=False):
            self.new_name = gui.add_text("New name", "")
            self.rename_button = gui.add_button("Rename selected", icon="pencil")
            self.delete_button = gui.add_button("Delete selected", icon="trash", color="red",
                                                hint="asks first; the file goes to sessions/.trash/")
            self.undelete_button = gui.add_button("Undo delete", icon="arrow-back-up", disabled=True)
        self.autosave = gui.add_checkbox("Autosave draft", True, hint=f"to sessions/.autosave/{ctx.tab_id}.json")
        self.draft_info = gui.add_markdown("")
        self.restore_button = gui.add_button("Restore last draft", icon="history", visible=False)
        self.confirm = gui.add_checkbox("Correction confirmed", False)
        self.add_button = gui.add_button("Add confirmed transfer to memory", icon="database-plus")
        self.info = gui.add_markdown("")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.save_button.on_click(lambda _: self.save())
        self.refresh_button.on_click(lambda _: self.refresh())
        self.load_button.on_click(lambda _: self.load(self.known.value))
        self.rename_button.on_click(lambda _: self.rename(self.known.value, self.new_name.value.strip()))
        self.delete_button.on_click(lambda _: self.ask_delete(self.known.value))
        self.undelete_button.on_click(lambda _: self.undelete())
        self.restore_button.on_click(lambda _: self.restore_draft())
        self.add_button.on_click(lambda _: self.add_to_memory())
        self.confirm.on_update(lambda _: setattr(ctx.state.session, "confirmed", bool(self.confirm.value)))
        self.draft = None
        self.dialog = None  # the open confirmation dialog: (kind, name, confirm button, cancel button, modal)
        self.last_deleted: str | None = None
        self._mine: dict[str, int] = {}  # session name -> the file's stamp when this tab saved or loaded it
        self._stop = threading.Event()
        ctx.on("closing", self._stop.set)
        self.offer_draft()
        threading.Thread(target=self._autosave_loop, daemon=True, name="studio-autosave").start()

    # ------------------------------------------------------------------ lists
    def _options(self):
        return tuple(self.store.names()) or (NONE,)

    def refresh(self) -> None:
        self.known.options = self._options()

    def offer_draft(self) -> None:
        """Offer the newest draft of a tab that is gone (a reloaded page) for restoring."""
        drafts = self.store.drafts(exclude={self.ctx.tab_id, *self.live_tabs()})
        drafts = [d for d in drafts if d.session.scene_path]
        self.draft = drafts[0] if drafts else None
        if self.draft is None:
            self.restore_button.visible = False
            self.draft_info.content = ""
            return
        self.restore_button.visible = True
        text = describe_draft(self.draft)
        self.draft_info.content = f"unsaved draft of {text}"
        self.ctx.notify("Restore a draft?", f"{text} — Session tab, 'Restore last draft'", color="blue")

    # ------------------------------------------------------------------ saving
    def save(self, overwrite: bool = False):
        """Save the tab's work as the named session (the name field), off the UI thread with a spinner, then a
        confirmation. A name holding a session this tab did not write or read opens the Overwrite / Cancel
        dialog instead (``overwrite``: its Overwrite button). Returns the job's future (its result: the saved
        path) or None when refused or asked."""
        st = self.ctx.state
        try:
            name = check_name(self.name.value.strip())
        except SessionError as exc:
            self.ctx.error("Could not save the session", exc)
            return None
        if not overwrite and self.store.stamp(name) not in (None, self._mine.get(name)):
            self._ask("overwrite", name, f"A session named **{name}** exists already (saved by another tab or "
                      f"earlier: {self._describe_file(name)}). Overwrite it with this tab's work?", "Overwrite")
            return None

        def job(report):
            with self.ctx.lock:
                try:
                    path = self.store.save(st.session, name, overwrite=overwrite, mine=self._mine.get(name))
                except SessionExists:
                    return None  # written by someone else between the check and now: asked in done()
                self._mine[name] = self.store.stamp(name)
                self.store.save_draft(st.session, self.ctx.tab_id)
                st.dirty = False
            return path

        def done(path) -> None:
            if path is None:
                self._ask("overwrite", name, f"A session named **{name}** was just saved by another tab. "
                          "Overwrite it with this tab's work?", "Overwrite")
                return
            self.refresh()
            self.known.value = name
            self.info.content = f"saved **{name}** at {time.strftime('%H:%M:%S')} → `sessions/{path.name}`"
            self.ctx.notify("Session saved", f"{name} → sessions/{path.name}", color="green")

        return self.ctx.run_job("Save session", job, on_done=done, progress=self.progress)

    def _describe_file(self, name: str) -> str:
        try:
            return describe(self.store.load(name))
        except SessionError as exc:
            return f"unreadable: {exc}"

    def _ask(self, kind: str, name: str, text: str, verb: str) -> None:
        """A dialog with ``text`` and two buttons: ``verb`` (runs the action for ``name``) and Cancel."""
        self._close_dialog()
        gui = self.ctx.client.gui
        with gui.add_modal("Overwrite the session?" if kind == "overwrite" else "Delete the session?") as modal:
            gui.add_markdown(text)
            yes = gui.add_button(verb, color="red" if kind == "delete" else None)
            no = gui.add_button("Cancel")
        self.dialog = (kind, name, yes, no, modal)

        def confirm(_):
            if self.dialog is None or self.dialog[2] is not yes:
                return
            self._close_dialog()
            if kind == "overwrite":
                if self.name.value.strip() == name:
                    self.save(overwrite=True)
            else:
                self.delete(name)

        yes.on_click(confirm)
        no.on_click(lambda _: self._close_dialog())

    def _close_dialog(self) -> None:
        d, self.dialog = self.dialog, None
        if d is not None:
            try:
                d[4].close()
            except Exception:
                pass

    def _autosave_loop(self) -> None:
        # a reloaded page may connect before the server has seen the old tab go: look for its draft again
        for delay in (1.0, 3.0):
            if self._stop.wait(delay):
                return
            if self.draft is None and not self.ctx.state.session.corrections:
                self.offer_draft()
        while not self._stop.wait(self.ctx.config.autosave_s):
            self.autosave_now()

    def autosave_now(self) -> Path | None:
        st = self.ctx.state
        if not (self.autosave.value and st.dirty and st.session.scene_path):
            return None
        try:
            with self.ctx.lock:
                p = self.store.save_draft(st.session, self.ctx.tab_id)
                st.dirty = False
            return p
        except Exception as exc:  # keep autosaving later; tell the user
            self.ctx.error("Autosave failed", exc)
            return None

    # ------------------------------------------------------------------ rename / delete
    def rename(self, old: str, new: str):
        try:
            check_name(new)
            path = self.store.rename(old, new)
        except (SessionError, OSError) as exc:
            self.ctx.error("Could not rename the session", exc)
            return None
        if old in self._mine:
            self._mine[new] = self.store.stamp(new)
            del self._mine[old]
        if self.ctx.state.session.name == old:
            self.ctx.state.session.name = new
            self.name.value = new
        self.refresh()
        self.known.value = new
        self.info.content = f"renamed **{old}** → **{new}**"
        return path

    def ask_delete(self, name: str) -> None:
        """The Delete button: a dialog first (Delete / Cancel)."""
        try:
            check_name(name)
            if not self.store.path(name).is_file():
                raise SessionError(f"{self.store.path(name)}: session file is missing")
        except SessionError as exc:
            self.ctx.error("Could not delete the session", exc)
            return
        self._ask("delete", name, f"Delete the session **{name}** ({self._describe_file(name)})? It moves to "
                  "`sessions/.trash/`; **Undo delete** brings it back.", "Delete")

    def delete(self, name: str):
        """Move the named session to the trash (after the dialog); returns the trashed file."""
        try:
            path = self.store.delete(name)
        except (SessionError, OSError) as exc:
            self.ctx.error("Could not delete the session", exc)
            return None
        self._mine.pop(name, None)
        self.last_deleted = name
        self.undelete_button.disabled = False
        self.refresh()
        self.info.content = f"deleted **{name}** (moved to `sessions/.trash/{path.name}`; Undo delete brings it back)"
        self.ctx.notify("Session deleted", f"{name} → sessions/.trash/ (Undo delete on the Session tab)", color="yellow")
        return path

    def undelete(self):
        name = self.last_deleted
        if name is None:
            self.ctx.error("Nothing to undo", "no session was deleted in this tab")
            return None
        try:
            path = self.store.undelete(name)
        except (SessionError, OSError) as exc:
            self.ctx.error("Could not undo the delete", exc)
            return None
        self.last_deleted = None
        self.undelete_button.disabled = True
        self.refresh()
        self.known.value = name
        self.info.content = f"restored the deleted session **{name}**"
        return path

    # ------------------------------------------------------------------ loading
    def load(self, name: str):
        try:
            stamp = self.store.stamp(name)
            session = self.store.load(name)
        except SessionError as exc:
            self.ctx.error("Could not load the session", exc)
            return None
        return self.restore(session, f"session {name}", after=lambda: self._mine.__setitem__(name, stamp))

    def restore_draft(self):
        d = self.draft
        if d is None:
            self.ctx.error("No draft", "there is no draft to restore")
            return None

        def after():
            self.store.discard_draft(d.tab_id)  # this tab's own draft holds it from now on
            self.draft = None
            self.restore_button.visible = False
            self.draft_info.content = ""

        return self.restore(d.session, f"draft of {time.strftime('%H:%M:%S', time.localtime(d.mtime))}", after)

    def restore(self, session: StudioSession, what: str, after=None):
        """Everything or nothing: check scene, task and source, recompute the transfer, then apply it all."""
        scene_panel = self.panels["scene"]
        mem = resources.memory(self.ctx.resources)

        def job(report):
            if not session.scene_path:
                raise SessionError(f"{what}: it names no scene")
            try:
                scene, folder = scene_panel.read(session.scene_path)
            except ValueError as exc:
                raise SessionError(f"{what}: its scene cannot be loaded ({exc})") from None
            if session.source_entry and session.source_entry not in mem:
                raise SessionError(f"{what}: its source entry {session.source_entry!r} is not in the memory "
                                   f"({self.ctx.config.memory_dir.name}/); nothing was changed")
            obs_file = (session.last_rollout or {}).get("obs_file") if isinstance(session.last_rollout, dict) else None
            if obs_file:  # the rollout's recorded observations ("Samples here"), confined like every path
                from web_panels.paths import PathNotAllowed, resolve_inside

                try:
                    obs_path = resolve_inside(str(obs_file), self.ctx.config.roots)
                except PathNotAllowed as exc:
                    raise SessionError(f"{what}: its rollout's observation file is refused ({exc})") from None
                if not obs_path.is_file():
                    raise SessionError(f"{what}: its rollout's observation file {obs_path} is missing; nothing was changed")
            if session.contact_override:  # the same bounds a memory entry's contact must respect
                import numpy as np

                from afford_studio.affordance.memory import CONTACT_MARGIN_M, scene_bounds

                lo, hi = scene_bounds(scene)
                c = np.asarray(session.contact_override, dtype=np.float64)
                if np.any(c < lo) or np.any(c > hi):
                    raise SessionError(f"{what}: its contact {np.round(c, 3).tolist()} lies outside the scene's bounds "
                                       f"{np.round(lo, 2).tolist()}..{np.round(hi, 2).tolist()} (margin "
                                       f"{CONTACT_MARGIN_M:g} m); nothing was changed")
            if (session.source_entry or session.contact_override) and session.task is None:
                raise SessionError(f"{what}: it has a transfer but no task")
            res = base = None
            if session.source_entry or session.contact_override:
                report(0.4, "recomputing the transfer")
                pipe = resources.pipeline(self.ctx.resources)
                base = pipe.transfer(scene, session.task, source=session.source_entry) if session.source_entry \
                    else pipe.transfer(scene, session.task)
                res = pipe.override(base, contact=session.contact_override) if session.contact_override else base
            return scene, folder, base, res

        def done(out):
            scene, folder, base, res = out
            self._apply(session, scene, folder, base, res)
            self.info.content = f"restored {what}: {describe(session)}"
            if after is not None:
                after()

        return self.ctx.run_job("Restore session", job, on_done=done, progress=self.progress)

    def _apply(self, session: StudioSession, scene, folder, base, res) -> None:
        st = self.ctx.state
        self.panels["scene"].set_scene(scene, folder, task=session.task)
        with self.ctx.lock:
            st.session = session
            st.session.scene_path = self.panels["scene"]._rel(folder)
            if res is not None:
                st.history = [base] if res is base else [base, res]
                st.hist_i = len(st.history) - 1
                st.retrieved = list(res.retrieved)
            st.samples_view = session.last_samples
            st.rollout_view = session.last_rollout
            if st.rollout_view and st.rollout_view.get("joints"):
                n = len(st.rollout_view["joints"]) - 1
                k = st.rollout_view.get("replay_k")
                st.replay_k = min(max(int(k), 0), n) if isinstance(k, int) else n  # the replay step it was saved at
            st.dirty = True
        self.name.value = session.name
        self.confirm.value = session.confirmed
        sp = self.panels.get("samples")
        if sp is not None:
            sets = session.settings or {}
            for key, h in (("theta", sp.theta), ("rate", sp.rate), ("n_samples", sp.n), ("seed", sp.seed)):
                if key in sets:
                    h.value = str(sets[key]) if h is sp.seed else sets[key]
        if res is not None:
            cp = self.panels["contact"]
            cp._log = list(session.corrections)
            st.hist_i = len(st.history) - 1
            corr = list(session.corrections)
            cp.apply(res)
            st.session.corrections = corr
        if sp is not None and st.samples_view:
            n = len(st.samples_view["tcp"].get("guided", [])) - 1
            sp.step.max = max(n, 1)
            sp.step.value = st.samples_view.get("step_shown", n)
            sp.step.disabled = False
            sp.show()
        rp = self.panels.get("rollout")
        if rp is not None and st.rollout_view:
            rp.show(st.rollout_view)
        self.autosave_now()

    # ------------------------------------------------------------------ memory
    def add_to_memory(self):
        """The confirmed correction as a new memory entry (features are computed: a background job)."""
        st = self.ctx.state
        if st.transfer is None or st.scene is None:
            self.ctx.error("Nothing to add", "run (and correct) a transfer first")
            return None
        if not self.confirm.value:
            self.ctx.error("Not confirmed", "tick 'Correction confirmed' first")
            return None
        mem = resources.memory(self.ctx.resources)
        m, task, tr, scene, name = st.scene.meta, st.session.task, st.transfer, st.scene, st.session.name

        def job(report):
            return mem.add(task, tr.c3d, tr.tau, scene, mask=tr.object_mask,
                           category=str(m.get("category", "studio")), object_id=f"{m.get('category', 'studio')}-{m.get('seed', '')}",
                           split="studio", part=str(m.get("part", "")), origin=f"studio:{name}")

        def done(e) -> None:
            self.info.content = f"added memory entry `{e.id}`"
            self.ctx.emit("memory_changed")

        return self.ctx.run_job("Add to memory", job, on_done=done, progress=self.progress)
