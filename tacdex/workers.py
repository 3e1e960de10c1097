"""Worker processes: the spawned process pools of the dataset commands and the trials.

Every pool here starts its processes with ``spawn`` (a fresh interpreter each: no state,
threads or pybullet connections inherited from the caller) and one BLAS / OpenMP thread
each (:func:`single_threaded_children`). A spawned process re-imports the main module, so
a script that calls a parallel tacdex function at its top level without an ``if __name__
== "__main__":`` guard would start it again in every worker: :func:`check_not_bootstrapping`
turns that into a clear error in the worker, and a worker that dies turns into a
:class:`~tacdex.errors.WorkerError` in the caller instead of a pool that waits forever.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import multiprocessing
import os
import statistics
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from tacdex.errors import ConfigError, WorkerError

T = TypeVar("T")

#: Thread-pool variables set to 1 for spawned workers: each worker is one core's worth of
#: work; BLAS / OpenMP threads on top of that fight over the cores (measured here: a single
#: generation worker burnt 1.6 s of CPU per second of wall time, and 2 workers gained 12 %
#: instead of 57 %).
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

_GUARD = (
    "a script that runs tacdex in worker processes must start it under "
    '`if __name__ == "__main__":` (each spawned worker imports the script again)'
)


@contextlib.contextmanager
def single_threaded_children() -> Iterator[None]:
    """Processes started inside this context get one BLAS / OpenMP thread each."""
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update({k: "1" for k in THREAD_ENV})
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def check_not_bootstrapping(what: str) -> None:
    """Raise :class:`WorkerError` when called while this process is a spawned worker
    still importing its parent's main module (``what`` names the call)."""
    # the flag multiprocessing itself reads to refuse starting processes at that moment
    if getattr(multiprocessing.current_process(), "_inheriting", False):
        raise WorkerError(f"{what} was called while a worker process was starting: {_GUARD}")


def run_in_workers(
    fn: Callable[[Any], T],
    tasks: Iterable[Any],
    workers: int,
    *,
    initializer: Callable[..., None] | None = None,
    initargs: tuple = (),
    ordered: bool = False,
) -> Iterator[T]:
    """``fn(task)`` for every task in ``workers`` spawned processes.

    Results come as they finish (``ordered``: in task order). A worker that dies (killed,
    out of memory, or a script without a main guard) raises :class:`WorkerError`; an
    exception raised by ``fn`` reaches the caller as itself. Tasks not started yet are
    cancelled when the caller stops early. A worker ends at once when the pool is done
    with it (:func:`_exit_now`), as :class:`multiprocessing.pool.Pool` terminates its own.
    """
    check_not_bootstrapping(f"a tacdex worker pool ({getattr(fn, '__qualname__', fn)})")
    tasks = list(tasks)
    if not tasks:
        return
    ctx = multiprocessing.get_context("spawn")
    with single_threaded_children():  # the processes start as tasks are submitted
        pool = ProcessPoolExecutor(
            min(workers, len(tasks)),
            mp_context=ctx,
            initializer=_start_worker,
            initargs=(initializer, initargs),
        )
        futures = [pool.submit(fn, task) for task in tasks]
    try:
        for future in futures if ordered else as_completed(futures):
            yield future.result()
    except BrokenProcessPool as exc:
        raise WorkerError(
            f"a worker process died before finishing its task ({exc}); its own error, if it "
            f"raised one, is printed above; if this is a script, {_GUARD}"
        ) from None
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _start_worker(initializer: Callable[..., None] | None, initargs: tuple) -> None:
    """A worker's set-up: it ends at once when its tasks are done (:func:`_exit_now`),
    then ``initializer``."""
    atexit.register(_exit_now)
    if initializer is not None:
        initializer(*initargs)


def _exit_now() -> None:
    """End a finished worker without tearing its interpreter down: the pool holds its
    results, and the teardown (the estimators' compiled loops, pybullet, OpenCV) took
    0.5-1 s of CPU per worker, in every call."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(0)


def _spin(task: tuple[float, int]) -> float:
    """Wait until wall-clock time ``task[0]`` (s since the epoch), then run ``task[1]``
    steps of a pure-Python loop; the loop's duration (s)."""
    start, n = task
    delay = start - time.time()
    if delay > 0:
        time.sleep(delay)
    t0 = time.perf_counter()
    x = 0
    for i in range(n):
        x += i * i
    return time.perf_counter() - t0


def cpu_scaling(workers: int = 2, steps: int = 3_000_000, rounds: int = 5) -> float:
    """How much this host speeds up ``workers`` processes over one, now: the speed-up of
    ``workers`` copies of a pure-CPU loop run at once in ``workers`` processes over one
    copy in one (``workers`` on idle, dedicated cores; less on a shared or throttled
    machine, and no parallel code can beat it there). The median of ``rounds``, each
    timing one copy alone, then ``workers`` started together, then one alone again (about
    0.2 s each).

    Benchmarks measure it beside their own speed-ups, which are only comparable between
    runs on hosts that gave the same.
    """
    if not (isinstance(workers, int) and workers >= 1):
        raise ConfigError("workers", workers, "an integer >= 1")
    ctx = multiprocessing.get_context("spawn")
    ratios = []
    with single_threaded_children(), ProcessPoolExecutor(workers, mp_context=ctx) as pool:
        list(pool.map(_spin, [(0.0, 1)] * workers))  # every process started
        for _ in range(rounds):
            # one copy alone before and after the copies together, all from a short sleep
            # (the host's speed drifts; a loop right after another runs differently)
            start = time.time() + 0.05  # after every task has reached its process
            before = pool.submit(_spin, (start, steps)).result()
            start = time.time() + 0.05
            together = list(pool.map(_spin, [(start, steps)] * workers))
            start = time.time() + 0.05
            after = pool.submit(_spin, (start, steps)).result()
            ratios.append(round_speedup(before, together, after))
    return float(statistics.median(ratios)) if ratios else math.nan


def round_speedup(before_s: float, together_s: Sequence[float], after_s: float) -> float:
    """One round of :func:`cpu_scaling`: the work of ``len(together_s)`` copies over the
    time the slowest of them took, against one copy's mean time alone before and after
    (s): the number of copies when they ran as fast together as alone."""
    return len(together_s) * 0.5 * (before_s + after_s) / max(max(together_s), 1e-9)
