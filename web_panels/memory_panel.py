"""Memory panel: browse entries (task, category, thumbnail, object cloud, contact, trajectory), filter them,
retrieve the top-k for the current scene (for the task chosen on the Scene tab) with scores, and pick a
different source by hand. When the transfer result says it is ambiguous (``ambiguous`` + ``candidates``),
the candidates are listed."""

from __future__ import annotations

import numpy as np

from afford_studio.assets.splits import TASKS
from web_panels import resources
from web_panels.context import TabContext


class MemoryPanel:
    def __init__(self, ctx: TabContext, panels: dict):
        self.ctx = ctx
        self.panels = panels
        gui = ctx.client.gui
        self.task = ctx.dropdown("Browse task", options=("all", *TASKS),
                                     hint="filters this list only; retrieval uses the task chosen on the Scene tab")
        self.category = ctx.dropdown("Category", options=("all",))
        self.entry = ctx.dropdown("Entry", options=("(none)",))
        self.thumb = gui.add_image(np.full((60, 80, 3), 230, np.uint8), label="entry crop")
        self.details = gui.add_markdown("")
        with gui.add_folder("Retrieval for the current scene"):
            self.retrieve_button = gui.add_button("Retrieve + transfer", icon="search")
            self.hits = gui.add_markdown("*load a scene, then retrieve*")
            self.use_button = gui.add_button("Use selected entry as source", icon="hand-finger")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
        self.task.on_update(lambda _: self.refresh())
        self.category.on_update(lambda _: self.refresh(keep_category=True))
        self.entry.on_update(lambda _: self.show_entry())
        self.retrieve_button.on_click(lambda _: self.retrieve())
        self.use_button.on_click(lambda _: self.use_selected())
        ctx.on("memory_changed", lambda: self.refresh(keep_category=True))
        ctx.on("scene_changed", lambda: setattr(self.hits, "content", "*retrieve for this scene*"))
        ctx.on("task_changed", lambda: setattr(self.hits, "content", f"*retrieve for task {ctx.state.session.task}*"))
        self.refresh()

    @property
    def memory(self):
        return resources.memory(self.ctx.resources)

    def filtered(self):
        task = None if self.task.value == "all" else self.task.value
        cat = self.category.value
        return [e for e in self.memory.by_task(task) if cat == "all" or e.category == cat]

    def refresh(self, keep_category: bool = False) -> None:
        task = None if self.task.value == "all" else self.task.value
        cats = sorted({e.category for e in self.memory.by_task(task)})
        if not keep_category:
            self.category.options = ("all", *cats)
        entries = self.filtered()
        self.entry.options = tuple(e.id for e in entries) or ("(none)",)
        self.show_entry()

    def show_entry(self) -> None:
        eid = self.entry.value
        if eid not in self.memory:
            self.details.content = f"{len(self.memory)} entries in {self.ctx.config.memory_dir.name}/"
            return
        e = self.memory[eid]
        try:
            scene = e.scene
        except Exception as exc:
            self.ctx.error(f"memory entry {eid} is unreadable", exc)
            return
        ys, xs = np.nonzero(scene.mask > 0)
        crop = scene.color[max(ys.min() - 10, 0): ys.max() + 10, max(xs.min() - 10, 0): xs.max() + 10]
        step = max(1, crop.shape[1] // 200)
        self.thumb.image = np.ascontiguousarray(crop[::step, ::step])
        self.details.content = (f"**{e.id}**  \ntask {e.task} · category {e.category} · object {e.object_id} · "
                                f"split {e.split} · part {e.part}  \norigin {e.origin}")
        with self.ctx.lock:
            self.ctx.state.preview_entry = eid
        if self.ctx.state.transfer is None:  # with a transfer, the inset shows the source it used
            self.ctx.changed("source")

    # ------------------------------------------------------------------ retrieval and transfer
    def retrieve(self):
        st = self.ctx.state
        if st.scene is None:
            self.ctx.error("No scene", "load or capture a scene first")
            return None
        scene, task = st.scene, st.session.task
        if task is None:
            self.ctx.error("No task", "choose the scene's task on the Scene tab first")
            return None

        def job(report):
            report(0.05, "loading the transfer models (once per server)")
            pipe = resources.pipeline(self.ctx.resources)
            report(0.3, f"retrieving {task} entries, segmenting parts, ICP, trajectory")
            return pipe.transfer(scene, task)

        return self.ctx.run_job("Transfer", job, on_done=self._set_result, progress=self.progress)

    def use_selected(self):
        st = self.ctx.state
        eid = self.entry.value
        if st.transfer is None:
            self.ctx.error("No transfer yet", "run 'Retrieve + transfer' first")
            return None
        if eid not in self.memory:
            self.ctx.error("No entry selected", "choose an entry in the list")
            return None
        if self.memory[eid].task != st.session.task:
            self.ctx.error("Wrong task", f"{eid} is a {self.memory[eid].task} entry; the scene is {st.session.task}")
            return None
        return self.panels["contact"]._override(dict(source=eid), "source pick")

    def _set_result(self, res) -> None:
        with self.ctx.lock:
            st = self.ctx.state
            st.retrieved = list(res.retrieved)
            st.history, st.hist_i = [res], 0
            st.session.corrections = []
        rows = "\n".join(f"| {i + 1} | {r.id} | {r.entry.category} | {r.score:.3f} |" for i, r in enumerate(res.retrieved))
        self.hits.content = (f"retrieved among **{res.task}** entries (the Scene tab's task)\n\n"
                             f"| # | entry | category | cosine |\n|---|---|---|---|\n{rows}\n\nsource: **{res.source.id}**"
                             + self._ambiguity(res))
        self.panels["contact"].apply(res)

    @staticmethod
    def _ambiguity(res) -> str:
        """The transfer's ambiguity flag and candidate list, when the transfer result carries them."""
        if not getattr(res, "ambiguous", False):
            return ""
        cands = getattr(res, "candidates", None) or []
        lines = []
        for i, c in enumerate(cands):
            d = c.description or {}
            what = ", ".join(f"{k} {v}" for k, v in d.items() if isinstance(v, (str, int)))
            lines.append(f"- candidate {i + 1}: score {c.score:.3f}" + (f" ({what})" if what else ""))
        return ("\n\n**ambiguous transfer**: two or more parts fit about equally; the other candidates are the "
                "lime markers in the 3D view (click one to use it):\n" + "\n".join(lines))
