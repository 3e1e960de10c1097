"""Worker pools fail loudly: a dying worker or a script without a main guard is an error
naming the cause, never a pool that waits forever."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap

import pytest

from tacdex.errors import ConfigError, WorkerError
from tacdex.workers import (
    THREAD_ENV,
    check_not_bootstrapping,
    cpu_scaling,
    round_speedup,
    run_in_workers,
)


def _square(x: int) -> int:
    return x * x


def _fail_on_three(x: int) -> int:
    if x == 3:
        raise ValueError("three is refused")
    return x


def _die(x: int) -> int:
    os._exit(7)  # the worker process vanishes, as when it is killed


def _threads_env(_: int) -> tuple[str | None, ...]:
    return tuple(os.environ.get(k) for k in THREAD_ENV)


def test_results_in_task_order_or_as_they_finish() -> None:
    assert list(run_in_workers(_square, range(6), 2, ordered=True)) == [0, 1, 4, 9, 16, 25]
    assert sorted(run_in_workers(_square, range(6), 2)) == [0, 1, 4, 9, 16, 25]
    assert list(run_in_workers(_square, [], 2)) == []


def test_workers_run_with_one_blas_thread_and_the_caller_keeps_its_own(monkeypatch) -> None:
    monkeypatch.setenv("OMP_NUM_THREADS", "4")
    assert set(run_in_workers(_threads_env, range(2), 2)) == {("1", "1", "1")}
    assert os.environ["OMP_NUM_THREADS"] == "4"


def test_an_exception_in_a_task_reaches_the_caller_as_itself() -> None:
    with pytest.raises(ValueError, match="three is refused"):
        list(run_in_workers(_fail_on_three, range(5), 2, ordered=True))


def test_a_worker_that_dies_is_an_error() -> None:
    with pytest.raises(WorkerError, match="worker process died"):
        list(run_in_workers(_die, range(3), 2))


def _refuse_to_start() -> None:
    raise RuntimeError("this worker cannot start")


def test_a_worker_whose_set_up_fails_is_an_error(capfd) -> None:
    with pytest.raises(WorkerError, match="its own error"):
        list(run_in_workers(_square, range(3), 2, initializer=_refuse_to_start))
    assert "this worker cannot start" in capfd.readouterr().err  # the worker's own report


def test_the_main_process_is_not_bootstrapping() -> None:
    check_not_bootstrapping("this test")  # no error outside a starting worker


def test_a_pool_started_by_a_starting_worker_is_refused(monkeypatch) -> None:
    import multiprocessing

    monkeypatch.setattr(multiprocessing.current_process(), "_inheriting", True, raising=False)
    with pytest.raises(WorkerError, match=r"_square.*while a worker process was starting"):
        list(run_in_workers(_square, range(2), 2))


def test_a_script_without_a_main_guard_gets_a_clear_error(tmp_path) -> None:
    script = tmp_path / "unguarded.py"
    script.write_text(
        textwrap.dedent(
            f"""
            from tacdex.datasets import GeneratorConfig, generate_dataset

            generate_dataset({str(tmp_path / "data")!r}, GeneratorConfig(episodes=2,
                             frames_per_episode=4), workers=2)
            """
        )
    )
    done = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, timeout=240, cwd=tmp_path
    )
    assert done.returncode != 0
    assert "WorkerError" in done.stderr
    assert 'if __name__ == "__main__":' in done.stderr
    assert "was called while a worker process was starting" in done.stderr  # the workers' own


def test_a_round_of_the_hosts_scaling_counts_the_copies_the_host_ran_at_full_speed() -> None:
    # the closed form: copies as fast together as alone give their number; the slowest
    # copy sets the time of the pair; one copy against itself gives one
    assert round_speedup(1.0, [1.0, 1.0], 1.0) == 2.0
    assert round_speedup(0.9, [1.0, 2.0], 1.1) == 1.0
    assert round_speedup(1.0, [1.0], 1.0) == 1.0
    assert round_speedup(1.0, [1.0], 1.2) == pytest.approx(1.1)  # a drifting host
    # the real measurement (its value follows the host's load, so only its kind is checked
    # here; benchmarks/bench_dataset.py reports it)
    r = cpu_scaling(1, steps=200_000, rounds=2)
    assert math.isfinite(r) and r > 0
    with pytest.raises(ConfigError, match="workers"):
        cpu_scaling(0)
