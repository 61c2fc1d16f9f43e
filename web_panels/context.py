"""Shared studio resources (models loaded once) and per-browser-tab state, events and background jobs."""

from __future__ import annotations

import logging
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
    sessions_dir: Path = PROJECT_ROOT / "sessions"
    extra_roots: tuple[Path, ...] = ()
    autosave_s: float = 15.0
    max_points: int = 60000  # point cloud points sent to the browser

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
    """Live state of one browser tab (not shared with other tabs)."""

    session: StudioSession = field(default_factory=StudioSession)
    scene: Any = None  # RGBDScene
    scene_path: Path | None = None
    retrieved: list[Any] = field(default_factory=list)  # retrieval hits
    transfer: Any = None  # TransferResult
    samples: dict[str, Any] = field(default_factory=dict)  # "guided"/"unguided" -> PredictResult
    rollout: Any = None
    dirty: bool = False


class TabContext:
    """What a panel sees: its tab's viser client, state, an event bus and a background job runner."""

    def __init__(self, client: viser.ClientHandle, resources: Resources):
        self.client = client
        self.resources = resources
        self.config = resources.config
        self.state = TabState()
        self.lock = threading.RLock()  # guards self.state
        self._subs: dict[str, list[Callable[..., None]]] = defaultdict(list)
        self.jobs: dict[str, Future] = {}
        self.errors: list[str] = []  # last error messages (for tests and the status line)

    # ------------------------------------------------------------------ events
    def on(self, event: str, fn: Callable[..., None]) -> None:
        self._subs[event].append(fn)

    def emit(self, event: str, **kw) -> None:
        for fn in list(self._subs[event]):
            try:
                fn(**kw)
            except Exception as exc:  # a broken panel must not take the tab down
                self.error(f"{event} handler failed", exc)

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

    # ------------------------------------------------------------------ background work
    def run_job(self, name: str, fn: Callable[[Callable[[float, str], None]], Any],
                on_done: Callable[[Any], None] | None = None, progress: Any = None) -> Future | None:
        """Run ``fn(report)`` off the UI thread; ``report(fraction, text)`` moves ``progress``.

        One job per name at a time per tab; errors become red notifications, never a dead server."""
        running = self.jobs.get(name)
        if running is not None and not running.done():
            self.notify(f"{name} is already running", "wait for it to finish")
            return None
        note = self.notify(f"{name}…", "", loading=True)
        t0 = time.perf_counter()

        def report(frac: float, text: str = "") -> None:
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
                out = fn(report)
            except Exception as exc:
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
            if note is not None:
                note.remove()
            if on_done is not None:
                try:
                    on_done(out)
                except Exception as exc:
                    self.error(f"{name}: showing the result failed", exc)
                    raise
            self.notify(f"{name} done", f"{time.perf_counter() - t0:.2f} s", color="green")
            return out

        fut = self.resources.executor.submit(work)
        self.jobs[name] = fut
        return fut
