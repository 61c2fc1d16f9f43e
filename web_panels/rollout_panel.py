"""Rollout panel: run a SAPIEN rollout with the current (corrected) affordance; the robot moves in the 3D view
while it runs (a few frames per second, from ``run_episode``'s ``progress(StepUpdate)``), the opening is
plotted over time, each result links to its own ``.rrd``; scrub the replay and draw policy samples at that
state ("Samples here"); per chunk, whether guidance acted and how near the chunk came to the contact.

Replay: **Play** / **Pause** walks the replay slider through the finished rollout at the chosen speed (1x:
the control rate, 25 steps a second; a few redraws a second, several steps each at higher speeds); the
line under the plot reads the opening at the replay step (the plot's legend shows the values under the
mouse). **Download recording** sends the rollout's ``.rrd`` to the browser (a file of the workspace's runs/,
at most ``MAX_DOWNLOAD_BYTES``)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from web_panels import resources
from web_panels.context import TabContext
from web_panels.inputs import parse_int
from web_panels.paths import PathNotAllowed, confined_child, safe_stem


def rollout_view(res, live: dict | None = None) -> dict:
    """What the rollout layer, plot and table show, from an EpisodeResult (plain lists: saved in sessions) and
    what the live updates recorded: the object (catalog key, pose, joint names) and its joints per step
    (``object_q[k]`` at step k, aligned with ``joints``), and the file of the per-chunk observations."""
    d = {k: v for k, v in res.to_dict().items() if k != "spec"}
    d.update(task=res.spec.task, opening=list(map(float, res.opening)), joints=[list(map(float, q)) for q in res.joints],
             tcp=[list(map(float, p)) for p in res.tcp], chunks=[c.to_dict() for c in res.chunks])
    live = live or {}
    if live.get("object") and live.get("object_q"):
        oq = list(live["object_q"])
        n = len(d["joints"])
        oq = ([live.get("object_q0") or oq[0]] + oq)[:n]  # step 0 (before the first update) = the reset state
        d.update(object=live["object"], object_q=oq)
    if live.get("obs_file"):
        d["obs_file"] = live["obs_file"]
        d["obs_steps"] = [int(o[0]) for o in live.get("obs", [])]
    return d


def seat_line(view: dict) -> str:
    """The result's line for a drop-down door's grasp the executor seated deeper (``eval.controllers.GraspSeat``)."""
    seat = (view.get("held") or {}).get("seat") or {}
    delta = float(seat.get("delta_cm") or 0.0)
    return (f"  \nthe grasp was seated {delta:.1f} cm deeper on the drop-down door's bar (the policy closed at its "
            "outer face)" if delta > 0 else "")


MIN_STEPS, MAX_STEPS = 10, 1000
SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x")
PLAY_FPS = 8.0  # replay redraws per second while playing
MAX_DOWNLOAD_BYTES = 512 * 1024 * 1024


def play_steps(speed: str, control_hz: float, fps: float = PLAY_FPS) -> float:
    """Replay steps per redraw at ``speed`` ("2x": twice the control rate)."""
    return float(speed.rstrip("x")) * control_hz / fps


def recording_bytes(path, roots) -> tuple[str, bytes]:
    """(file name, contents) of a rollout's ``.rrd`` for a download: resolved inside the roots, a regular file
    starting like a rerun recording, at most ``MAX_DOWNLOAD_BYTES``; ``PathNotAllowed`` / ``ValueError``
    otherwise."""
    import os
    import stat

    from web_panels.paths import resolve_inside

    real = resolve_inside(str(path), roots)
    st = os.stat(real)
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{real} is not a file")
    if st.st_size > MAX_DOWNLOAD_BYTES:
        raise ValueError(f"{real} is {st.st_size / 2**20:.0f} MiB, over the {MAX_DOWNLOAD_BYTES / 2**20:.0f} MiB a "
                         "download sends; open it with `afford-studio replay`")
    with open(real, "rb") as f:
        data = f.read(MAX_DOWNLOAD_BYTES + 1)
    if not data.startswith(b"RRF"):
        raise ValueError(f"{real} is not a rerun recording")
    return real.name, data
OPENING_UNITS = {"OpenDoor": ("°", 180.0 / np.pi, 10.0), "PullDrawer": ("cm", 100.0, 5.0)}  # unit, scale, least range


def opening_text(value: float, task: str | None) -> str:
    """An opening in the plot's unit: a door's angle in degrees, a drawer's travel in cm."""
    unit, scale, _ = OPENING_UNITS.get(task or "", ("", 1.0, 1.0))
    return f"{value * scale:.1f} {unit}".strip()


def opening_plot(rv: dict | None, task: str | None, k: int | None):
    """The opening plot's (data, scales, axes) for a rollout view or live record ``rv`` (None: empty):
    steps on x; the opening in degrees (doors) or cm (drawers) on y, whose range is at least the task's
    least range (10° / 5 cm), so sub-millimetre noise never fills the height; a marker at replay step ``k``.
    A run stopped before its first step plots a flat line over steps 0-1, not an empty chart."""
    unit, scale, least = OPENING_UNITS.get(task or "", ("", 1.0, 1.0))
    op = np.asarray((rv or {}).get("opening") or [], np.float64) * scale
    steps = (rv or {}).get("steps")  # a live record's step per value (a finished view's "steps" is their count)
    x = (np.asarray(steps, np.float64) if isinstance(steps, (list, tuple)) and len(steps) == len(op)
         else np.arange(len(op), dtype=np.float64))
    if len(op) < 2:  # nothing (or one value) recorded: a flat line over two steps keeps the axes readable
        v = float(op[0]) if len(op) else 0.0
        x, op = np.array([0.0, 1.0]), np.array([v, v])
    mark = np.full(len(op), np.nan)
    if k is not None and len(op):
        i = int(np.argmin(np.abs(x - k)))
        mark[i] = op[i]
    lo, hi = min(0.0, float(op.min())), max(least, float(op.max()) * 1.1)
    scales = {"x": {"time": False, "range": [float(x[0]), float(max(x[-1], x[0] + 1))]}, "y": {"range": [lo, hi]}}
    axes = ({"label": "control step"}, {"label": f"opening ({unit})" if unit else "opening", "size": 52})
    return (x, op, mark), scales, axes


def contact_line(view: dict) -> str:
    """Which contact the rollout's controller was given, and from where (a rollout run before Retrieve
    transfers on its own: this says where it put the contact)."""
    c = view.get("contact")
    if not c:
        return ""
    src = {"given": "this tab's transfer", "transfer": "transferred by the rollout itself (no Retrieve in this tab)",
           "gt": "the simulator's ground truth"}.get(str(view.get("affordance_source", "")), str(view.get("affordance_source", "")) or "?")
    err = view.get("contact_error")
    return (f"  \ncontact used: `{np.round(np.asarray(c, float), 3).tolist()}` ({src})"
            + (f" · {100 * float(err):.1f} cm from the ground truth" if err is not None else ""))


def rollout_outcome(res) -> tuple[str, str, str]:
    """The notification a finished rollout gets: (title, body, colour). Green only for a success."""
    err = getattr(res, "error", None)
    if err:
        last = str(err).splitlines()[-1]
        return ("Rollout stopped", last, "yellow") if "stopped" in last else ("Rollout failed", last, "red")
    if not getattr(res, "success", False):
        return "Rollout done: failure", f"after {res.steps} steps, max opening {res.max_opening:.3f}", "yellow"
    return "Rollout done: success", f"after {res.steps} steps", "green"


class ObservingPlan:
    """A scripted controller (the expert) that observes like the task's policy: the policy's ``n_obs``,
    ``n_points`` and camera resolution, with point clouds. The plan ignores them; the rollout records them,
    so "Samples here" at a state of an expert rollout conditions the policy on the clouds it would have seen."""

    def __init__(self, inner, policy_cfg):
        from afford_studio.eval.controllers import checkpoint_obs_resolution

        self.inner = inner
        self.label = inner.label
        self.n_action = inner.n_action
        self.uses_affordance = inner.uses_affordance
        self.n_obs = int(policy_cfg.n_obs)
        self.n_points = int(policy_cfg.n_points)
        self.needs_points = True
        self.obs_resolution = checkpoint_obs_resolution(policy_cfg)

    def reset(self, env, affordance, seed: int) -> None:
        self.inner.reset(env, affordance, seed)

    def act(self, history: list, affordance):
        return self.inner.act(history, affordance)


def save_observations(path: Path, obs: list) -> Path:
    """Per-chunk observations [(step, point_cloud (n_obs, N, 3), state (n_obs, S))] -> ``path`` (.npz, atomic)."""
    from afford_studio.io import atomic_write_with

    steps = np.asarray([o[0] for o in obs], np.int64)
    pc = np.stack([o[1] for o in obs]).astype(np.float32)  # (C, n_obs, N, 3)
    st = np.stack([o[2] for o in obs]).astype(np.float32)  # (C, n_obs, S)

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, steps=steps, point_cloud=pc, state=st)

    return atomic_write_with(path, write)


def load_observations(path: Path) -> list:
    """``save_observations``' file back as [(step, point_cloud, state)]; a typed error for a bad file."""
    from web_panels.sessions import SessionError

    try:
        with np.load(path, allow_pickle=False) as z:
            steps, pc, st = z["steps"], z["point_cloud"], z["state"]
    except (OSError, KeyError, ValueError) as exc:
        raise SessionError(f"{path}: not a rollout observation file ({exc})") from exc
    if pc.ndim != 4 or pc.shape[-1] != 3 or st.ndim != 3 or not (len(steps) == len(pc) == len(st)):
        raise SessionError(f"{path}: observation arrays of shapes {pc.shape}, {st.shape}, {steps.shape} do not fit")
    return [(int(k), pc[i], st[i]) for i, k in enumerate(steps)]


class RolloutPanel:
    def __init__(self, ctx: TabContext, panels: dict):
        from viser import uplot

        from afford_studio.eval.runner import DEFAULT_MAX_STEPS

        self.ctx = ctx
        self.panels = panels
        self.default_steps = DEFAULT_MAX_STEPS
        gui = ctx.client.gui
        self.controller = ctx.dropdown("Controller", options=("policy checkpoint", "scripted expert (oracle)"))
        self.guidance = ctx.dropdown("Guidance", options=("default", "on", "off"))
        self.max_steps = gui.add_text("Max control steps", str(self._task_steps()),
                                      hint=f"a whole number, {MIN_STEPS} to {MAX_STEPS}; defaults to the task's own limit")
        self.run_button = gui.add_button("Run rollout", icon="player-play", hint="shortcut: p")
        self.stop_button = gui.add_button("Stop", icon="player-stop", color="red")
        self.progress = gui.add_progress_bar(0.0, visible=False, animated=False)
        self.result = gui.add_markdown("*no rollout yet*")
        data, scales, axes = opening_plot(None, None, None)
        self.plot = gui.add_uplot(data, (uplot.Series(label="control step"),
                                         uplot.Series(label="opening", stroke="rgb(220,30,60)", width=2),
                                         uplot.Series(label="replay step", stroke="rgb(20,20,20)", width=0,
                                                      points={"show": True, "size": 10, "fill": "rgb(20,20,20)"})),
                                  title="opening over time", aspect=2.2, scales=scales, axes=axes,
                                  cursor={"show": True, "x": True, "y": False})
        self.readout = gui.add_markdown("")
        self.replay = gui.add_slider("Replay step", 0, 1, 1, 0, disabled=True)
        self.play_button = gui.add_button("Play", icon="player-play", disabled=True,
                                          hint="play / pause the replay of the finished rollout")
        self.speed = ctx.dropdown("Replay speed", options=SPEEDS, initial_value="1x",
                                  hint="1x = the control rate (25 steps a second)")
        self.here_button = gui.add_button("Samples here", icon="wand", disabled=True,
                                          hint="policy samples with the robot at this replay step (Samples tab)")
        self.chunks = gui.add_markdown("")
        self.viewer_button = gui.add_button("Open in rerun web viewer", icon="external-link", disabled=True)
        self.viewer_link = gui.add_markdown("")
        self.download_button = gui.add_button("Download recording (.rrd)", icon="download", disabled=True)
        self._stop = False
        self._play_stop: threading.Event | None = None  # set: the playing replay stops
        self._play_thread: threading.Thread | None = None
        self.downloads: list[str] = []  # file names sent to the browser (tests)
        self._viewer = None
        self._start_lock = threading.Lock()
        self.run_button.on_click(lambda _: self.run())
        self.stop_button.on_click(lambda _: setattr(self, "_stop", True))
        self.replay.on_update(lambda _: self._replay())
        self.here_button.on_click(lambda _: self.samples_here())
        self.viewer_button.on_click(lambda _: self.open_viewer())
        self.play_button.on_click(lambda _: self.toggle_play())
        self.download_button.on_click(lambda _: self.download())
        ctx.on("closing", self._close_viewer)
        ctx.on("closing", self.pause)
        ctx.on("scene_changed", self._cleared)
        ctx.on("task_changed", lambda: setattr(self.max_steps, "value", str(self._task_steps())))

    def _task_steps(self) -> int:
        return int(self.default_steps.get(self.ctx.state.session.task or "", 300))

    def _cleared(self) -> None:
        self.pause()
        self._close_viewer()
        self.max_steps.value = str(self._task_steps())
        self.show(None)

    def spec(self):
        from afford_studio.eval.episode import EpisodeSpec

        st = self.ctx.state
        if st.scene is None:
            raise ValueError("load or capture a simulator scene first")
        if st.session.task is None:
            raise ValueError("choose the scene's task on the Scene tab first")
        m = st.scene.meta
        if "category" not in m or "seed" not in m:
            raise ValueError("this scene was not captured from the simulator (no category/seed in meta.json)")
        tr = st.transfer
        given = tr is not None
        return EpisodeSpec(task=st.session.task, category=str(m["category"]), instance=int(m["seed"]),
                           split=str(m.get("split", "custom")), level=str(m.get("level", "easy")),
                           seed=int(m.get("noise_seed", 0)), part=m.get("part"),
                           affordance="given" if given else "transfer",
                           contact=tuple(map(float, tr.c3d)) if given else None,
                           trajectory=tuple(tuple(map(float, w)) for w in tr.tau) if given else None,
                           max_steps=parse_int(self.max_steps.value, "Max control steps", MIN_STEPS, MAX_STEPS))

    def run(self):
        """The Run button / ``p``: start a rollout, or refuse (a notification, nothing else) while one runs."""
        with self._start_lock:  # two clicks arrive on two of viser's threads: one of them starts the rollout
            running = self.ctx.jobs.get("Rollout")
            if running is not None and not running.done():
                self.ctx.notify("Rollout is already running", "wait for it to finish, or press Stop")
                return None  # before anything of the tab's state is touched: the running rollout keeps its view
            return self._start()

    def _start(self):
        from afford_studio.eval.episode import RunOptions
        from afford_studio.eval.runner import run_episode

        try:
            spec = self.spec()
        except ValueError as exc:
            self.ctx.error("Cannot start a rollout", exc)
            return None
        ckpt = self.ctx.config.checkpoints_dir / spec.task
        source = self._controller_source(ckpt)
        if source is None:
            return None
        try:
            rrd = recording_path(self.ctx)
        except PathNotAllowed as exc:
            self.ctx.error("Cannot start a rollout", exc)
            return None
        opts = RunOptions(memory=str(self.ctx.config.memory_dir), rrd=str(rrd))
        self.pause()
        self._stop = False
        self._close_viewer()
        live = {"tcp": [], "opening": [], "chunks": [], "steps": [], "object_q": [], "obs": []}
        from afford_studio.eval.runner import find_entry

        entry = find_entry(spec)
        obj_key = {"category": entry.category, "seed": int(entry.seed)}
        obs_path = Path(rrd).with_suffix(".obs.npz")
        with self.ctx.lock:  # the result and its view go together: both cleared until this run ends
            self.ctx.state.live = live
            self.ctx.state.rollout_view = None
            self.ctx.state.rollout = None
        self.show(None)
        self.started = time.perf_counter()
        self.first_frame_s = None
        period = 1.0 / max(self.ctx.config.live_fps, 0.1)
        last = [0.0]

        def job(report):
            ctrl = source
            if source.kind == "oracle" and ckpt.exists():  # record the clouds the policy would see ("Samples here")
                from afford_studio.eval.controllers import load_controller

                ctrl = ObservingPlan(load_controller(source), resources.policy(self.ctx.resources, spec.task).cfg)

            def on_step(u):
                self._record_live_step(u, live, obj_key, report, period, last)

            with self.ctx.resources.sim_lock:
                res = run_episode(spec, ctrl, opts, progress=on_step, should_stop=lambda: self._stop)
            if live["obs"]:
                try:
                    live["obs_file"] = str(save_observations(obs_path, live["obs"]))
                except OSError as exc:
                    self.ctx.error("Could not save the rollout's observations", exc)
            return res

        return self.ctx.run_job("Rollout", job, on_done=lambda res: self._done(res, live), progress=self.progress,
                                outcome=rollout_outcome)

    def _controller_source(self, ckpt: Path):
        """The rollout's controller: the tab's policy checkpoint (with its guidance) or the scripted expert;
        None, with a notification, when the policy is chosen and ``ckpt`` is missing."""
        from afford_studio.eval.episode import PolicySource

        if not self.controller.value.startswith("policy"):
            return PolicySource(kind="oracle")
        if not ckpt.exists():
            self.ctx.error("No policy checkpoint", f"{ckpt} is missing; choose the scripted expert or train one")
            return None
        return PolicySource(kind="checkpoint", path=str(ckpt), guidance=self.guidance.value)

    def _record_live_step(self, u, live: dict, obj_key: dict, report, period: float, last: list) -> None:
        """One rollout step into the live record (the object's joints, what the controller observed, the
        opening, the TCP, the chunk) and, a few times a second, a live frame in the 3D view."""
        from afford_studio.pipelines import observation_from_history

        if u.max_steps:
            report(u.step / u.max_steps, f"{u.phase} step {u.step}/{u.max_steps} · opening {u.opening:.3f}")
        if u.phase != "rollout" or u.q is None:
            return
        if u.object_qpos is not None:
            if "object" not in live:
                live["object"] = dict(obj_key, joints=list(u.object_qpos),
                                      pose=np.asarray(u.object_pose, float).tolist() if u.object_pose is not None else None)
            live["object_q"].append([float(u.object_qpos.get(j, 0.0)) for j in live["object"]["joints"]])
        if u.observation:  # what the controller was given for this chunk (clouds only when it observes them)
            o1 = observation_from_history(u.observation)
            if np.any(o1["point_cloud"]):
                live["obs"].append((u.chunk.step, o1["point_cloud"][0], o1["state"][0]))
        live["steps"].append(u.step)
        live["opening"].append(float(u.opening))
        if u.tcp is not None:
            live["tcp"].append(np.asarray(u.tcp, float).reshape(-1)[:3].tolist())
        if u.chunk is not None:
            live["chunks"].append(u.chunk.to_dict())
        now = time.perf_counter()
        if now - last[0] >= period:  # a few frames per second
            last[0] = now
            if self.first_frame_s is None:
                self.first_frame_s = now - self.started
            self._live_frame(u.q, live)

    def _live_frame(self, q, live) -> None:
        with self.ctx.lock:
            self.ctx.state.robot_q = [float(x) for x in np.asarray(q).reshape(-1)]
        self.ctx.changed("robot", "object", "rollout")
        self.live_frames = getattr(self, "live_frames", 0) + 1
        self._plot(live, None)
        self.result.content = f"*running*: step {live['steps'][-1]} · opening {live['opening'][-1]:.3f}"

    def _done(self, res, live: dict) -> None:
        """The finished rollout (``live``: what this run recorded, whatever the tab's state holds now)."""
        view = rollout_view(res, live)
        with self.ctx.lock:
            st = self.ctx.state
            st.live = None
            st.rollout_view = view
            st.rollout_obs, st.rollout_obs_for = list((live or {}).get("obs", [])), view
            st.session.last_rollout = view
            st.replay_k = len(view["joints"]) - 1 if view["joints"] else None
            st.dirty = True
        self.show(view)
        with self.ctx.lock:  # last: whoever waits for the result finds the panel already showing it
            self.ctx.state.rollout = res

    def show(self, view: dict | None) -> None:
        """Result text, plot, chunk table and replay slider from a rollout view (None: nothing yet)."""
        if view is None:
            self.result.content = "*no rollout yet*"
            self._plot(None, None)
            self.replay.disabled = True
            self.play_button.disabled = True
            self.download_button.disabled = True
            self.readout.content = ""
            self.here_button.disabled = True
            self.viewer_button.disabled = True
            self.viewer_link.content = ""
            self.chunks.content = ""
            self.ctx.changed("rollout")
            return
        unit = "rad" if view.get("task") == "OpenDoor" else "m"
        op = view.get("opening") or [0.0]
        self.result.content = (f"**{'SUCCESS' if view['success'] else 'failure'}** after {view['steps']} steps · "
                               f"max opening {max(op):.3f} {unit} ({opening_text(max(op), view.get('task'))}) · "
                               f"grasped {view['ever_grasped']} · "
                               f"guided chunks {view['guidance_chunks']}/{view['n_chunks']}"
                               + contact_line(view)
                               + (f"  \nthe routed checkpoint's **{view['route']}** member acted" if view.get("route") else "")
                               + ("  \nthe gripper was turned a quarter about its approach: the handle bar lies across the "
                                  "door's hinge" if ((view.get("posture") or {}).get("roll") or {}).get("turned") else "")
                               + seat_line(view)
                               + (f"  \nerror: {view['error'].splitlines()[-1]}" if view.get("error") else ""))
        self._plot(view, self.ctx.state.replay_k)
        rows = [f"| {c['step']} | {'yes' if c['guidance_active'] else 'no'} | {c.get('guided_iterations', 0)} | "
                f"{c['min_contact_dist']:.3f} |" if c.get("min_contact_dist") is not None else
                f"| {c['step']} | {'yes' if c['guidance_active'] else 'no'} | {c.get('guided_iterations', 0)} | - |"
                for c in view.get("chunks", [])]
        if rows:
            self.chunks.content = ("per chunk: did guidance act, and how near the predicted TCP came to c\n\n"
                                   "| step | guided | iterations | min dist (m) |\n|---|---|---|---|\n" + "\n".join(rows[:40])
                                   + (f"\n\n… {len(rows) - 40} more" if len(rows) > 40 else ""))
        else:
            self.chunks.content = ""
        if view.get("joints"):
            n = len(view["joints"]) - 1
            self.replay.max = max(n, 1)
            self.replay.value = min(self.ctx.state.replay_k if self.ctx.state.replay_k is not None else n, n)
            self.replay.disabled = False
            self.play_button.disabled = False
            self.here_button.disabled = False
            self._replay()
        rrd = view.get("rrd") or ""
        self.viewer_button.disabled = not rrd
        self.download_button.disabled = not rrd
        self.viewer_link.content = f"recording of this rollout: `{rrd}`" if rrd else ""
        self.ctx.changed("rollout")

    def _replay(self) -> None:
        rv = self.ctx.state.rollout_view
        if not rv or not rv.get("joints") or self.ctx.state.live is not None:
            return
        k = min(int(self.replay.value), len(rv["joints"]) - 1)
        with self.ctx.lock:
            self.ctx.state.replay_k = k
            self.ctx.state.robot_q = rv["joints"][k]
            if rv.get("replay_k") != k:
                rv["replay_k"] = k  # saved with the session: a restore shows the same state
                self.ctx.state.dirty = True
        self.ctx.changed("robot", "object", "rollout")
        self._plot(rv, k)
        op = rv.get("opening") or []
        if op:
            v = float(op[min(k, len(op) - 1)])
            self.readout.content = (f"<small>replay step **{k}** / {len(rv['joints']) - 1} · opening "
                                    f"**{opening_text(v, rv.get('task'))}**</small>")

    # ------------------------------------------------------------------ replay playback and download
    @property
    def playing(self) -> bool:
        return self._play_thread is not None and self._play_thread.is_alive()

    def toggle_play(self) -> None:
        """The Play / Pause button."""
        if self.playing:
            self.pause()
        else:
            self.play()

    def play(self) -> None:
        """Walk the replay slider from its step (from 0 when at the end) to the end at the chosen speed."""
        rv = self.ctx.state.rollout_view
        if not rv or not rv.get("joints") or self.ctx.state.live is not None:
            self.ctx.error("Nothing to replay", "run a rollout (and let it finish) first")
            return
        from afford_studio.sim.scene import SimConfig

        last = len(rv["joints"]) - 1
        if int(self.replay.value) >= last:
            self.replay.value = 0
        stop = threading.Event()
        per_frame = play_steps(self.speed.value if self.speed.value in SPEEDS else "1x", SimConfig().control_hz)

        def loop() -> None:
            pos = float(self.replay.value)
            while not stop.wait(1.0 / PLAY_FPS):
                if self.ctx.state.rollout_view is not rv:
                    break  # another rollout or session replaced this one
                pos = min(pos + per_frame, last)
                if int(pos) != int(self.replay.value):
                    self.replay.value = int(pos)  # its callback moves robot, object and plot marker
                if pos >= last:
                    break
            self._set_play_label("Play")

        self._play_stop = stop
        self._play_thread = threading.Thread(target=loop, name="studio-replay", daemon=True)
        self._set_play_label("Pause")
        self._play_thread.start()

    def pause(self) -> None:
        """Stop a playing replay where it is (waits for its thread, so the slider stays put afterwards)."""
        stop, t = self._play_stop, self._play_thread
        if stop is not None:
            stop.set()
        if t is not None and t.is_alive() and t is not threading.current_thread():
            t.join(timeout=5.0)
        self._set_play_label("Play")

    def _set_play_label(self, label: str) -> None:
        try:
            self.play_button.label = label
            self.play_button.icon = "player-pause" if label == "Pause" else "player-play"
        except Exception:  # the tab is gone
            pass

    def download(self) -> None:
        """Send the shown rollout's ``.rrd`` to the browser as a file download."""
        rv = self.ctx.state.rollout_view
        if not rv or not rv.get("rrd"):
            self.ctx.error("No recording", "run a rollout first")
            return
        try:
            name, data = recording_bytes(rv["rrd"], self.ctx.config.roots)
        except (PathNotAllowed, ValueError, OSError) as exc:
            self.ctx.error("Cannot download the recording", exc)
            return
        self.ctx.client.send_file_download(name, data, save_immediately=True)
        self.downloads.append(name)

    def _plot(self, rv: dict | None, k: int | None) -> None:
        data, scales, axes = opening_plot(rv, (rv or {}).get("task") or self.ctx.state.session.task, k)
        try:
            self.plot.data = data
            if self.plot.scales != scales:
                self.plot.scales = scales
            if self.plot.axes != axes:
                self.plot.axes = axes
        except Exception:  # the tab is gone
            pass

    def observations(self) -> list:
        """The shown rollout's per-chunk observations [(step, point_cloud (n_obs, N, 3), state (n_obs, S))]:
        kept from the run, or read back from its ``.obs.npz`` (a restored session), confined to the roots."""
        st = self.ctx.state
        rv = st.rollout_view or {}
        if st.rollout_obs is not None and st.rollout_obs_for is rv:
            return st.rollout_obs
        obs = []
        if rv.get("obs_file"):
            from web_panels.paths import resolve_inside

            obs = load_observations(resolve_inside(str(rv["obs_file"]), self.ctx.config.roots))
        with self.ctx.lock:
            st.rollout_obs, st.rollout_obs_for = obs, rv
        return obs

    def samples_here(self):
        """Policy samples at the replay state: conditioned on the observation the rollout's controller got at
        the last chunk at or before the replay step (the policy observes at chunk starts); the replay moves
        to that step so robot, object and samples show the same state."""
        rv = self.ctx.state.rollout_view
        if not rv or not rv.get("joints"):
            self.ctx.error("No rollout", "run a rollout first")
            return None
        k = min(int(self.replay.value), len(rv["joints"]) - 1)
        try:
            obs = self.observations()
        except (PathNotAllowed, ValueError, OSError) as exc:
            self.ctx.error("Cannot read the rollout's observations", exc)
            return None
        at = [o for o in obs if o[0] <= k]
        if not at:
            self.ctx.error("No observation recorded", "this rollout recorded no policy observations (run one with a "
                           "policy checkpoint for the task in the workspace)" if not obs else
                           f"no chunk started at or before step {k}")
            return None
        s, pc, state = at[-1]
        if s != k:
            self.replay.value = s  # moves the robot and object there (_replay)
            self._replay()
        obs1 = {"point_cloud": np.asarray(pc, np.float32)[None], "state": np.asarray(state, np.float32)[None]}
        return self.panels["samples"].sample(observation=obs1, label=f"rollout step {s}")

    def open_viewer(self):
        """Serve this rollout's .rrd in rerun's web viewer on 127.0.0.1 (a background job: it starts a server)."""
        from afford_studio.eval.rerun_log import RerunWebViewer

        rv = self.ctx.state.rollout_view
        if not rv or not rv.get("rrd"):
            return None
        self._close_viewer()

        def job(report):
            viewer = RerunWebViewer(rv["rrd"], bind="127.0.0.1")
            try:
                return viewer, viewer.start()
            except Exception:
                viewer.stop()
                raise

        def done(out) -> None:
            self._viewer, url = out
            self.viewer_link.content = f"[open this rollout's recording in rerun]({url})  \n`{rv['rrd']}`"

        return self.ctx.run_job("Open recording", job, on_done=done)

    def _close_viewer(self) -> None:
        if self._viewer is not None:
            self._viewer.stop()
            self._viewer = None


def recording_path(ctx: TabContext) -> Path:
    """``<workspace>/runs/<session name>-<time>.rrd``; the session name comes from a file, so it is made a
    plain file name and the result confined to runs/ (``PathNotAllowed`` otherwise)."""
    runs = ctx.config.runs_dir
    runs.mkdir(parents=True, exist_ok=True)
    return confined_child(runs, f"{safe_stem(ctx.state.session.name)}-{time.strftime('%Y%m%d-%H%M%S')}.rrd")
