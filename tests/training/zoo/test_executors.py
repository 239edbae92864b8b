"""The local engine without Ray: stages in child processes, results as they finish, a stage's own
error handed back (not retried), a worker that dies started again, and nothing left running."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from bag_dynamics_training.errors import BagDynamicsError
from bag_dynamics_training.zoo.executors import RETRIES, LocalExecutor, WorkerDiedError, make_executor


def _sleep_then(seconds: float, value: int) -> dict:
    time.sleep(seconds)
    return {"value": value, "pid": os.getpid()}


def _count_and_fail(marker: Path) -> dict:
    with marker.open("a") as f:
        f.write("x")
    raise ValueError(f"stage failed in {os.getpid()}")


def _die_until(marker: Path, deaths: int) -> dict:
    """Kill its own worker the first ``deaths`` times (SIGKILL: no answer, no cleanup)."""
    with marker.open("a") as f:
        f.write("x")
    if len(marker.read_text()) <= deaths:
        os.kill(os.getpid(), signal.SIGKILL)
    return {"attempts": len(marker.read_text())}


def _drain(executor: LocalExecutor, handles: list, timeout: float = 60.0) -> list:
    done, deadline = [], time.monotonic() + timeout
    while handles:
        assert time.monotonic() < deadline, "stages did not finish"
        ready = executor.wait(handles, timeout=0.5)
        if ready is not None:
            handles.remove(ready)
            done.append(executor.result(ready))
    return done


def test_results_come_back_as_stages_finish_each_in_its_own_process():
    executor = LocalExecutor(cpus=2)
    try:
        handles = [executor.submit(_sleep_then, (1.0, 1)), executor.submit(_sleep_then, (0.0, 2))]
        results = _drain(executor, handles)
    finally:
        executor.close()
    assert [r["value"] for r in results] == [2, 1]
    assert len({r["pid"] for r in results} | {os.getpid()}) == 3
    assert executor.capacity == 2


def test_a_stages_own_error_is_handed_back_and_not_retried(tmp_path):
    executor = LocalExecutor(cpus=1)
    marker = tmp_path / "calls"
    try:
        handle = executor.submit(_count_and_fail, (marker,))
        assert executor.wait([handle], timeout=30) is handle
        with pytest.raises(ValueError, match="stage failed in"):
            executor.result(handle)
    finally:
        executor.close()
    assert marker.read_text() == "x"


def test_a_worker_that_dies_is_started_again(tmp_path):
    executor = LocalExecutor(cpus=1)
    try:
        (result,) = _drain(executor, [executor.submit(_die_until, (tmp_path / "twice", 2))])
        assert result == {"attempts": 3}
        with pytest.raises(WorkerDiedError, match=rf"_die_until died {RETRIES + 1} times \(exit codes \[-9,"):
            _drain(executor, [executor.submit(_die_until, (tmp_path / "always", 99))])
        assert len((tmp_path / "always").read_text()) == RETRIES + 1
    finally:
        executor.close()


def test_close_kills_what_still_runs():
    executor = LocalExecutor(cpus=2)
    handle = executor.submit(_sleep_then, (60.0, 0))
    process = handle.process
    assert process.is_alive()
    started = time.monotonic()
    executor.close()
    assert not process.is_alive() and time.monotonic() - started < 10


def test_engines_are_checked():
    with pytest.raises(BagDynamicsError, match="engine must be one of ray, local, got 'dask'"):
        make_executor("dask")
    with pytest.raises(BagDynamicsError, match="--address auto names a Ray cluster: it needs --engine ray"):
        make_executor("local", address="auto")
    with pytest.raises(BagDynamicsError, match="--cpus must be >= 1, got 0"):
        make_executor("local", cpus=0)
