"""Shared studio resources (models loaded once) and per-browser-tab state, events and background jobs."""

from __future__ import annotations

import logging
import sys
import threading
import time
import traceback
from collections import defaultdict
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import viser

from afford_studio._vulkan import PROJECT_ROOT
from web_panels.sessions import StudioSession

log = logging.getLogger("afford_studio.studio")


@dataclass
class StudioConfig:
    """Where the studio reads and writes; every path typed in the browser must fall inside ``roots``."""

    host: str = "127.0.0.1"
    port: int = 8080
    workspace: Path = PROJECT_ROOT / "workspace"
    sessions_dir: Path | None = None  # default <workspace>/sessions: sessions belong to the workspace served
    extra_roots: tuple[Path, ...] = ()
    autosave_s: float = 15.0
    max_points: int = 60000  # point cloud points sent to the browser
    live_fps: float = 4.0  # robot redraws per second during a rollout
    torch_threads: int = 1  # intra-op threads of the studio process: its jobs run side by side, and on few
    # cores OpenMP's spin-waiting threads make every prediction many times slower (0: torch's default)

    def __post_init__(self):
        self.workspace = Path(self.workspace)
        self.sessions_dir = Path(self.sessions_dir) if self.sessions_dir is not None else self.workspace / "sessions"

    @property
    def exports_dir(self) -> Path:
        return self.workspace / "exports"

    @property
    def scenes_dir(self) -> Path:
        return self.workspace / "scenes"

    @property
    def memory_dir(self) -> Path:
        return self.workspace / "memory"

    @property
    def checkpoints_dir(self) -> Path:
        return self.workspace / "checkpoints"

    @property
    def runs_dir(self) -> Path:
        return self.workspace / "runs"

    @property
    def roots(self) -> list[Path]:
        return [self.workspace, self.sessions_dir, *self.extra_roots]  # relative paths resolve in the workspace


class Resources:
    """Heavy objects shared by every tab, created on first use under a lock: transfer pipeline,
    memory, policies. SAPIEN work is serialised by ``sim_lock`` (one renderer per process)."""

    def __init__(self, config: StudioConfig):
        self.config = config
        self._lock = threading.RLock()  # factories may ask for other resources (pipeline -> memory)
        self._cache: dict[str, Any] = {}
        self.sim_lock = threading.Lock()
        self.executor = ThreadPoolExecutor(max_workers=3, thread_name_prefix="studio-job")
        # the parts of one job that run side by side (guided and unguided samples): never the job pool itself,
        # which a job waiting on its parts could fill
        self.compute = ThreadPoolExecutor(max_workers=2, thread_name_prefix="studio-compute")

    def pin_threads(self) -> None:
        """Give the calling thread the configured torch thread count: torch keeps that count per thread, and
        a thread started before the studio set it would otherwise run with torch's default."""
        n = self.config.torch_threads
        if n > 0 and "torch" in sys.modules:
            import torch

            if torch.get_num_threads() != n:
                torch.set_num_threads(n)

    def submit_compute(self, fn: Callable[..., Any], *args) -> Future:
        """Run ``fn(*args)`` on a compute thread with the configured torch thread count."""
        def task():
            self.pin_threads()
            return fn(*args)

        return self.compute.submit(task)

    def get(self, key: str, factory: Callable[[], Any]) -> Any:
        with self._lock:
            if key not in self._cache:
                self._cache[key] = factory()
            return self._cache[key]

    def drop(self, key: str) -> None:
        with self._lock:
            self._cache.pop(key, None)


@dataclass
class TabState:
    """Live state of one browser tab (not shared with other tabs). Every scene layer is drawn from this
    (``web_panels.view``); panels change it and call ``ctx.changed(...)``."""

    session: StudioSession = field(default_factory=StudioSession)
    scene: Any = None  # RGBDScene
    scene_path: Path | None = None
    retrieved: list[Any] = field(default_factory=list)  # retrieval hits
    transfer: Any = None  # TransferResult (the current one, = history[hist_i])
    history: list[Any] = field(default_factory=list)  # TransferResults: auto transfer then each correction
    hist_i: int = -1
    preview: dict[str, Any] | None = None  # a click's contact + the trajectory moved onto it, until recomputed
    samples: dict[str, Any] = field(default_factory=dict)  # "guided"/"unguided" -> PredictResult (this session only)
    samples_view: dict[str, Any] | None = None  # what the samples layer draws (JSON-able; saved in the session)
    rollout: Any = None  # EpisodeResult of the last rollout (this session only)
    rollout_view: dict[str, Any] | None = None  # what the rollout layer draws (JSON-able; saved in the session)
    rollout_obs: list | None = None  # its per-chunk observations [(step, point_cloud, state)] (loaded on demand)
    rollout_obs_for: Any = None  # the rollout_view those observations belong to
    live: dict[str, Any] | None = None  # a running rollout: opening, tcp, object joints so far
    robot_q: Any = None  # (9,) joints the robot is drawn at
    replay_k: int | None = None  # rollout replay step shown
    preview_entry: str | None = None  # memory entry shown when there is no transfer
    dirty: bool = False


class TabContext:
    """What a panel sees: its tab's viser client, state, an event bus and a background job runner."""

    def __init__(self, client: viser.ClientHandle, resources: Resources, tab_id: str | None = None):
        self.client = client
        self.resources = resources
        self.config = resources.config
        self.tab_id = tab_id or f"tab-{client.client_id}"  # names this tab's autosave draft
        self.state = TabState()
        self.view = None  # web_panels.view.SceneView, set by the app
        self.status_md = None  # status line (server-side time of each action)
        self.jobs_md = None  # the running jobs' progress, above the tabs (every tab's long job shows there)
        self.running: dict[str, tuple[float, str]] = {}  # job name -> (fraction, text) of the jobs running now
        self.timings: dict[str, float] = {}  # action -> last server-side seconds (status line, bench)
        self.lock = threading.RLock()  # guards self.state
        self._subs: dict[str, list[Callable[..., None]]] = defaultdict(list)
        self.jobs: dict[str, Future] = {}
        self.errors: list[str] = []  # last error messages (for tests and the status line)
        self.last_outcome: dict[str, tuple[str, str, str]] = {}  # job name -> its last final notification

    # ------------------------------------------------------------------ events
    def on(self, event: str, fn: Callable[..., None]) -> None:
        self._subs[event].append(fn)

    def emit(self, event: str, **kw) -> None:
        for fn in list(self._subs[event]):
            try:
                fn(**kw)
            except Exception as exc:  # a broken panel must not take the tab down
                self.error(f"{event} handler failed", exc)

    def changed(self, *layers: str) -> None:
        """State changed: redraw these layers (all when none is named) from the state."""
        if self.view is not None:
            self.view.redraw(*layers)

    def record(self, action: str, seconds: float) -> None:
        """Server-side time of an action, shown in the status line."""
        self.timings[action] = seconds
        if self.status_md is not None:
            try:
                extra = ""
                if action == "Correct contact" and "Contact preview" in self.timings:  # click -> preview -> recomputed
                    extra = f" · its preview {1000 * self.timings['Contact preview']:.0f} ms"
                self.status_md.content = f"<small>last: **{action}** {1000 * seconds:.0f} ms (server){extra}</small>"
            except Exception:
                pass

    def job_line(self) -> str:
        """The running jobs and their progress, e.g. "Rollout 45% (rollout step 120/300) · Sampling 55%"."""
        items = sorted(self.running.items())
        return " · ".join(f"**{n}** {100 * f:.0f}%" + (f" ({t})" if t else "") for n, (f, t) in items)

    def _show_jobs(self) -> None:
        if self.jobs_md is None:
            return
        line = self.job_line()
        try:
            self.jobs_md.content = f"<small>running: {line}</small>" if line else ""
        except Exception:  # the tab is gone
            pass

    # ------------------------------------------------------------------ messages
    def notify(self, title: str, body: str = "", color: str | None = None, loading: bool = False):
        try:
            return self.client.add_notification(title, body, loading=loading, with_close_button=True,
                                                auto_close_seconds=None if loading else 6.0, color=color)
        except Exception:  # client gone
            log.info("%s: %s", title, body)
            return None

    def error(self, title: str, exc: BaseException | str) -> None:
        msg = str(exc) if not isinstance(exc, str) else exc
        self.errors.append(f"{title}: {msg}")
        if not isinstance(exc, str) and not isinstance(exc, (ValueError, FileNotFoundError, KeyError)):
            log.error("%s\n%s", title, "".join(traceback.format_exception(exc)))
        self.notify(title, msg, color="red")

    def dropdown(self, label: str, options, **kwargs):
        """``client.gui.add_dropdown`` that refuses values outside its options: viser takes whatever string a
        client sends, so a first update callback puts the first option back (with a notification) before any
        panel callback reads the value."""
        h = self.client.gui.add_dropdown(label, options=options, **kwargs)

        @h.on_update
        def _(_):
            opts = tuple(h.options)
            if h.value not in opts and opts:
                bad = str(h.value)[:80]
                h.value = opts[0]
                self.error(f"{label}: not an option", f"{bad!r} is not one of the choices; reset to {opts[0]!r}")

        return h

    # ------------------------------------------------------------------ background work
    def run_job(self, name: str, fn: Callable[[Callable[[float, str], None]], Any],
                on_done: Callable[[Any], None] | None = None, progress: Any = None,
                outcome: Callable[[Any], tuple[str, str, str]] | None = None) -> Future | None:
        """Run ``fn(report)`` off the UI thread; ``report(fraction, text)`` moves ``progress``.

        One job per name at a time per tab; errors become red notifications, never a dead server. The final
        notification is a green "<name> done" unless ``outcome(result)`` gives its (title, body, colour): a
        stopped or failed rollout is no green "done"."""
        running = self.jobs.get(name)
        if running is not None and not running.done():
            self.notify(f"{name} is already running", "wait for it to finish")
            return None
        note = self.notify(f"{name}…", "", loading=True)
        t0 = time.perf_counter()

        self.running[name] = (0.0, "")
        self._show_jobs()

        def report(frac: float, text: str = "") -> None:
            self.running[name] = (float(max(0.0, min(1.0, frac))), str(text)[:120])
            self._show_jobs()
            if progress is not None:
                try:
                    progress.value = float(max(0.0, min(100.0, 100.0 * frac)))
                    progress.visible = True
                except Exception:
                    pass
            if note is not None and text:
                try:
                    note.body = text
                except Exception:
                    pass

        def work():
            try:
                self.resources.pin_threads()
                out = fn(report)
            except Exception as exc:
                self.running.pop(name, None)
                self._show_jobs()
                if note is not None:
                    note.remove()
                self.error(f"{name} failed", exc)
                raise
            finally:
                if progress is not None:
                    try:
                        progress.visible = False
                    except Exception:
                        pass
            if on_done is not None:
                try:
                    on_done(out)
                except Exception as exc:
                    if note is not None:
                        note.remove()
                    self.running.pop(name, None)
                    self._show_jobs()
                    self.error(f"{name}: showing the result failed", exc)
                    raise
            if note is not None:
                note.remove()
            self.running.pop(name, None)
            self._show_jobs()
            dt = time.perf_counter() - t0
            self.record(name, dt)
            title, body, color = outcome(out) if outcome is not None else (f"{name} done", "", "green")
            self.last_outcome[name] = (title, body, color)
            self.notify(title, f"{body} · {dt:.2f} s" if body else f"{dt:.2f} s", color=color)
            return out

        fut = self.resources.executor.submit(work)
        self.jobs[name] = fut
        return fut
