"""What a rollout worker keeps between episodes, as explicit objects with ``close()``.

``RolloutResources`` = a ``ScenePool`` (SAPIEN render systems: the 5-14 s first frame of a scene is paid
once per worker), a ``ControllerCache`` (policy networks loaded once per checkpoint) and a
``TransferCache`` (one ``TransferPipeline`` per affordance memory folder). ``run_episode(..., resources=r)``
uses the ones it is given; without, the fast path uses ``process_resources()``, the instance of this
process (a worker of the process pool or Ray holds it for its whole life; it is closed at exit, or by
``close_process_resources()``).
"""

from __future__ import annotations

import atexit
import threading
from pathlib import Path
from typing import Any

from afford_studio.eval.controllers import ControllerCache
from afford_studio.sim.pool import ScenePool


class TransferCache:
    """``TransferPipeline``s by resolved memory folder, built on first use (models load lazily)."""

    def __init__(self):
        self._pipes: dict[str, Any] = {}
        self._lock = threading.Lock()

    def get(self, memory: str):
        from afford_studio.affordance.memory import AffordanceMemory
        from afford_studio.affordance.pipeline import TransferPipeline

        key = str(Path(memory).resolve())
        with self._lock:
            p = self._pipes.get(key)
            if p is None:
                p = TransferPipeline(AffordanceMemory(key, create=False))
                self._pipes[key] = p
        return p

    def close(self) -> None:
        with self._lock:
            self._pipes.clear()


class RolloutResources:
    """Scenes, controllers and transfer pipelines one worker reuses across episodes."""

    def __init__(self, max_idle_scenes: int = 2):
        self.scenes = ScenePool(max_idle=max_idle_scenes)
        self.controllers = ControllerCache()
        self.transfers = TransferCache()

    def close(self) -> None:
        self.scenes.close()
        self.controllers.close()
        self.transfers.close()

    def __enter__(self) -> "RolloutResources":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


_PROCESS: RolloutResources | None = None
_PROCESS_LOCK = threading.Lock()


def process_resources() -> RolloutResources:
    """This process's ``RolloutResources`` (made on first use, closed when the process exits)."""
    global _PROCESS
    with _PROCESS_LOCK:
        if _PROCESS is None:
            _PROCESS = RolloutResources()
            atexit.register(close_process_resources)
        return _PROCESS


def close_process_resources() -> None:
    """Close this process's resources (a later ``process_resources()`` makes new ones)."""
    global _PROCESS
    with _PROCESS_LOCK:
        r, _PROCESS = _PROCESS, None
    if r is not None:
        r.close()
