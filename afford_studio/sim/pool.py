"""Reusable renderers: create SAPIEN's render system once per worker, build each episode's scene on it.

Creating a scene and rendering its first frame costs 5-14 s on lavapipe, nearly all of it the render
system (its pipelines and resources are per render system); a scene built on a kept render system
renders its first frame in well under a second. A ``ScenePool`` keeps the render systems a worker has
made, keyed by ``SimConfig.scene_key()``, and builds every ``SimScene`` it lends on one of them. Each
episode still gets a new PhysX world (robot, ground and object loaded again, ~0.1 s), so the physics of
a pooled episode is bit for bit that of a scene built from nothing whatever ran before it::

    pool = ScenePool()
    env = TaskEnv(task, entry, level, seed, sim_config, scenes=pool)   # acquires a scene on reset()
    ...
    env.close()                                                          # scene emptied, renderer kept
    pool.close()                                                         # renderers dropped
"""

from __future__ import annotations

import threading

from afford_studio.sim.scene import SimConfig, SimScene


class ScenePool:
    """Kept render systems of one process; lends new ``SimScene``s built on them (thread-safe)."""

    def __init__(self, max_idle: int = 2):
        self.max_idle = int(max_idle)  # idle render systems kept per key; more are dropped when handed back
        self._idle: dict[str, list] = {}
        self._lock = threading.Lock()
        self.built = 0  # scenes that had to create a render system (the benchmark reports it)
        self.reused = 0  # scenes built on a kept one
        self.closed = False

    def acquire(self, config: SimConfig) -> SimScene:
        """A new scene for ``config`` (robot, ground, lights, cameras; no objects), on a kept render
        system when the pool has one for ``config.scene_key()``."""
        if self.closed:
            raise RuntimeError("ScenePool is closed")
        with self._lock:
            idle = self._idle.get(config.scene_key(), [])
            rs = idle.pop() if idle else None
        sim = SimScene(config, render_system=rs)
        with self._lock:
            if rs is None:
                self.built += 1
            else:
                self.reused += 1
        return sim

    def release(self, sim: SimScene) -> None:
        """Take back a lent scene: it is emptied and closed, its render system kept for the next one."""
        key = sim.config.scene_key()
        rs = sim.release_render_system()
        if rs is None:
            return
        with self._lock:
            idle = self._idle.setdefault(key, [])
            if not self.closed and len(idle) < self.max_idle:
                idle.append(rs)

    def close(self) -> None:
        """Drop every kept render system; scenes still lent are closed when they come back."""
        with self._lock:
            self.closed = True
            self._idle.clear()

    def __enter__(self) -> "ScenePool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
