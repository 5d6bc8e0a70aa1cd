"""Executors for campaigns: ``concurrent.futures``-style, local processes by default, or Dask.

Every campaign function takes ``executor=`` as

* ``None`` or ``"local"``: a pool of ``workers`` local processes (forked from a clean fork
  server, or spawned: safe with numba's threads), each with its BLAS/OpenMP/numba threads
  pinned to 1 — the parallelism is across parts, one part per process at a time.
  ``workers=1`` runs in the calling process (``"inline"``), which keeps numba's own threads;
* ``"dask"``: a ``dask.distributed`` cluster at ``scheduler=`` or ``$DASK_SCHEDULER_ADDRESS``
  (the output directory must be on a file system the workers share); each task pins numba to
  one thread (Dask's nanny already pins BLAS/OpenMP);
* ``"inline"``: the calling process, no parallelism;
* any :class:`concurrent.futures.Executor` (used as is and not shut down), or a
  ``distributed.Client`` (its ``get_executor()``).

The work does not depend on the executor: outputs are bit-identical whichever is used.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

__all__ = ["EXECUTOR_KINDS", "ExecutorHandle", "InlineExecutor", "default_workers",
           "open_executor", "pin_threads", "worker_threads"]

EXECUTOR_KINDS = ("local", "dask", "inline")
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
              "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS", "NUMBA_NUM_THREADS")


class InlineExecutor(cf.Executor):
    """Runs each call at submission in the calling thread (a completed future)."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> cf.Future:
        fut: cf.Future = cf.Future()
        try:
            fut.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # delivered through the future, like a pool would
            if isinstance(exc, KeyboardInterrupt | SystemExit):
                raise
            fut.set_exception(exc)
        return fut


def default_workers() -> int:
    """CPUs available to this process."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)


def pin_threads(n: int = 1) -> None:
    """Limit BLAS/OpenMP (for libraries loaded later) and numba (now) to ``n`` threads."""
    for var in THREAD_ENV:
        os.environ[var] = str(n)
    try:
        import numba

        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    except ImportError:  # pragma: no cover - numba is a dependency
        pass
    try:  # optional: limits BLAS pools that are already loaded
        import threadpoolctl

        threadpoolctl.threadpool_limits(n)
    except ImportError:
        pass


def _init_worker() -> None:
    pin_threads(1)


def worker_threads() -> dict[str, Any]:
    """What a worker runs with: numba's thread count and the thread environment variables
    (``executor.submit(worker_threads).result()`` checks a pool)."""
    import numba

    return {"numba": numba.get_num_threads(), "pid": os.getpid(),
            **{v: os.environ.get(v) for v in THREAD_ENV}}


def _mp_context() -> multiprocessing.context.BaseContext:
    """``forkserver`` where available (workers fork from a clean, single-threaded server that
    has imported fatigue_sim once, so later pools start in milliseconds), else ``spawn``."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["fatigue_sim.dataset"])
        return ctx
    return multiprocessing.get_context("spawn")


@dataclass
class ExecutorHandle:
    """An open executor and what the campaign code needs to know about it."""

    executor: cf.Executor
    kind: str  # "local", "dask", "inline" or "custom"
    workers: int  # parallel slots (best guess for custom executors)
    description: str
    shares_cache: bool  # True: workers see this machine's disk cache (~/.cache/fatigue_sim)
    pin_in_task: bool  # True: tasks pin numba to one thread themselves


def _dask_client(scheduler: str | None) -> Any:
    address = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS")
    if not address:
        raise ValueError("executor 'dask' needs a scheduler address: --scheduler ADDRESS or "
                         "DASK_SCHEDULER_ADDRESS (e.g. tcp://10.0.0.5:8786)")
    try:
        from distributed import Client
    except ImportError:
        raise ValueError("executor 'dask' needs dask.distributed: pip install "
                         "'fatigue_sim[cluster]'") from None
    try:
        return Client(address, timeout="20s")
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"cannot connect to the Dask scheduler at {address}: {exc}") from None


@contextlib.contextmanager
def open_executor(executor: Any = None, workers: int | None = None,
                  scheduler: str | None = None, *, max_tasks: int | None = None
                  ) -> Iterator[ExecutorHandle]:
    """Context manager yielding an :class:`ExecutorHandle` for ``executor`` (see module doc).

    Executors this function creates are shut down on exit (pending work cancelled if the block
    raised); executors passed in are left running.
    """
    if workers is not None:
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    if isinstance(executor, cf.Executor):
        n = getattr(executor, "_max_workers", None) or workers or 1
        yield ExecutorHandle(executor, "custom", int(n), type(executor).__name__,
                             shares_cache=isinstance(executor, cf.ProcessPoolExecutor),
                             pin_in_task=not isinstance(executor, InlineExecutor))
        return
    if executor is not None and type(executor).__name__ == "Client" and hasattr(
            executor, "get_executor"):
        n = sum(executor.nthreads().values()) or 1
        yield ExecutorHandle(executor.get_executor(), "dask", n,
                             f"dask cluster at {executor.scheduler.address}",
                             shares_cache=False, pin_in_task=True)
        return
    kind = "local" if executor is None else executor
    if kind not in EXECUTOR_KINDS:
        raise ValueError(f"executor must be one of {', '.join(EXECUTOR_KINDS)}, a "
                         f"concurrent.futures.Executor or a distributed.Client, got {executor!r}")
    if kind == "dask":
        if workers is not None:
            raise ValueError("workers applies to the local executor; a Dask cluster has its own")
        client = _dask_client(scheduler)
        try:
            n = sum(client.nthreads().values()) or 1
            yield ExecutorHandle(client.get_executor(), "dask", n,
                                 f"dask cluster at {client.scheduler.address} ({n} threads)",
                                 shares_cache=False, pin_in_task=True)
        finally:
            client.close()
        return
    if scheduler is not None:
        raise ValueError("scheduler applies to executor 'dask' only")
    n = default_workers() if workers is None else workers
    if max_tasks is not None:
        n = max(1, min(n, max_tasks))
    if kind == "inline" or n == 1:
        yield ExecutorHandle(InlineExecutor(), "inline", 1, "this process", shares_cache=True,
                             pin_in_task=False)
        return
    pool = cf.ProcessPoolExecutor(max_workers=n, mp_context=_mp_context(),
                                  initializer=_init_worker)
    ok = False
    try:
        yield ExecutorHandle(pool, "local", n, f"{n} local processes", shares_cache=True,
                             pin_in_task=False)
        ok = True
    finally:
        pool.shutdown(wait=True, cancel_futures=not ok)
