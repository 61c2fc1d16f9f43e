"""Run one picklable function over many picklable items: in this process, in a spawn process pool, or on Ray.

``run_many(fn, items, workers=K, backend="process"|"ray"|"serial")`` returns the results in the order of
``items`` whatever order they finish in. ``fn`` must be a module-level function (pickled by reference) and
must make its result depend on the item only (seed everything from it), so the three backends agree.
Each worker limits torch/BLAS to ``threads_per_worker`` threads (default 1), which also keeps floating point
reductions identical between backends.

This module imports neither torch nor ray at import time: spawn workers unpickle the initializer first and
set the thread variables before the episode code (and torch) is imported.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from typing import Any, Callable, Literal, Sequence, TypeVar

T = TypeVar("T")
R = TypeVar("R")

Backend = Literal["serial", "process", "ray"]
BACKENDS: tuple[str, ...] = ("serial", "process", "ray")

_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


def limit_threads(n: int) -> None:
    """Limit BLAS/OpenMP and torch intra-op threads of the current process to ``n``."""
    for v in _THREAD_VARS:
        os.environ[v] = str(n)
    import sys

    if "torch" in sys.modules:  # only if already imported; importing torch here would be wasteful
        torch = sys.modules["torch"]
        try:
            torch.set_num_threads(n)
        except Exception:
            pass


def _worker_init(threads: int, env: dict[str, str]) -> None:
    os.environ.update(env)
    limit_threads(threads)


def _call_limited(fn: Callable, item: Any, threads: int):
    limit_threads(threads)
    return fn(item)


@dataclass
class Progress:
    """Running counts handed to a progress callback after each finished item."""

    done: int
    total: int
    successes: int
    elapsed_s: float

    @property
    def rate(self) -> float:
        return self.successes / self.done if self.done else 0.0

    @property
    def eta_s(self) -> float:
        return self.elapsed_s / self.done * (self.total - self.done) if self.done else float("nan")


def _default_success(result: Any) -> bool:
    if isinstance(result, dict):
        return bool(result.get("success", False))
    return bool(getattr(result, "success", False))


class _Tracker:
    """tqdm bar with the running success rate as postfix, plus an optional callback."""

    def __init__(self, total: int, desc: str, show: bool, callback, success_of, count_of=None):
        self.total, self.done, self.successes = total, 0, 0
        self.count_of = count_of or (lambda result: 1)
        self.t0 = time.perf_counter()
        self.callback = callback
        self.success_of = success_of
        self.bar = None
        if show:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc=desc, unit="ep", dynamic_ncols=True)

    def update(self, result: Any) -> None:
        self.done += int(self.count_of(result))
        self.successes += int(self.success_of(result))
        if self.bar is not None:
            self.bar.set_postfix_str(f"success {self.successes}/{self.done} = {100.0 * self.successes / self.done:.1f}%")
            self.bar.update(int(self.count_of(result)))
        if self.callback is not None:
            self.callback(Progress(self.done, self.total, self.successes, time.perf_counter() - self.t0))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_many(
    fn: Callable[[T], R],
    items: Sequence[T],
    *,
    workers: int = 1,
    backend: Backend = "process",
    address: str | None = None,
    threads_per_worker: int = 1,
    progress: bool = True,
    desc: str = "episodes",
    callback: Callable[[Progress], None] | None = None,
    success_of: Callable[[R], bool] = _default_success,
    ray_runtime_env: dict | None = None,
    env: dict[str, str] | None = None,
    count_of: Callable[[R], int] | None = None,
) -> list[R]:
    """``[fn(x) for x in items]`` on the chosen backend, results in input order, with a progress bar.

    backend ``serial`` runs in this process (``workers`` ignored); ``process`` uses a spawn
    ``ProcessPoolExecutor`` with ``workers`` processes (``workers <= 1`` falls back to ``serial``);
    ``ray`` submits one task per item to the cluster at ``address`` (``None``: an already initialised Ray,
    else a new local instance with ``workers`` CPUs; ``"auto"``: the running cluster on this machine),
    each task asking for ``threads_per_worker`` CPUs. ``count_of``: how many units an item and its result
    count for in the progress (default 1; ``len`` for groups of episodes). An exception in ``fn`` propagates (wrap ``fn`` to
    turn failures into results instead).
    """
    items = list(items)
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; choose one of {BACKENDS}")
    env = dict(env or {})
    total = len(items) if count_of is None else sum(int(count_of(x)) for x in items)
    tracker = _Tracker(total, desc, progress, callback, success_of, count_of)
    try:
        if backend == "ray":
            return _run_ray(fn, items, workers, address, threads_per_worker, tracker, ray_runtime_env, env)
        if backend == "serial" or workers <= 1 or len(items) <= 1:
            out = []
            for x in items:
                r = fn(x)
                out.append(r)
                tracker.update(r)
            return out
        return _run_pool(fn, items, workers, threads_per_worker, tracker, env)
    finally:
        tracker.close()


def _run_pool(fn, items, workers, threads, tracker, env) -> list:
    ctx = mp.get_context("spawn")
    results: list[Any] = [None] * len(items)
    with cf.ProcessPoolExecutor(
        max_workers=min(workers, len(items)), mp_context=ctx, initializer=_worker_init, initargs=(threads, env)
    ) as pool:
        futs = {pool.submit(_call_limited, fn, x, threads): i for i, x in enumerate(items)}
        try:
            for f in cf.as_completed(futs):
                r = f.result()
                results[futs[f]] = r
                tracker.update(r)
        except BaseException:
            for f in futs:
                f.cancel()
            raise
    return results


def _run_ray(fn, items, workers, address, threads, tracker, runtime_env, env) -> list:
    import ray

    started = False
    if not ray.is_initialized():
        kw: dict[str, Any] = dict(include_dashboard=False, log_to_driver=True)
        rt = dict(runtime_env or {})
        if env:
            rt.setdefault("env_vars", {}).update(env)
        if rt:
            kw["runtime_env"] = rt
        if address is None:
            kw["num_cpus"] = max(1, workers)
        else:
            kw["address"] = address
        ray.init(**kw)
        started = True
    try:
        remote = ray.remote(num_cpus=threads)(_call_limited)
        refs = [remote.remote(fn, x, threads) for x in items]
        index = {r: i for i, r in enumerate(refs)}
        results: list[Any] = [None] * len(items)
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                r = ray.get(ref)
                results[index[ref]] = r
                tracker.update(r)
        return results
    finally:
        if started:
            ray.shutdown()
