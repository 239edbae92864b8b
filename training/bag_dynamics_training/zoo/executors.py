# Copyright 2026 bag_dynamics maintainers
# SPDX-License-Identifier: Apache-2.0
"""Where the zoo's stages run: Ray (a local Ray or a cluster) or child processes of the driver.

Both take one-CPU stages (a function and its arguments), run at most ``capacity`` at
once, retry a stage whose worker died (``RETRIES`` times; a stage's own exception is
not retried) and hand back results in the order they finish. The engine drives them
the same way (:mod:`.engine`), so a zoo gives the same data, weights and reports
on either (tests/training/zoo runs one of each).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from typing import Any, Protocol

from bag_dynamics_training.errors import BagDynamicsError
from bag_dynamics_training.zoo.errors import ZooError

RETRIES = 3  # a stage whose worker died is run again this often (then the stage fails)
ENGINES = ("ray", "local")


class WorkerDiedError(BagDynamicsError):
    """A stage's worker process died (killed, out of memory) more often than it is retried."""


class Executor(Protocol):
    capacity: int

    def submit(self, fn: Callable[..., dict], args: tuple) -> object: ...

    def wait(self, handles: Sequence[object], timeout: float) -> object | None: ...

    def result(self, handle: object) -> dict: ...

    def close(self) -> None: ...


class RayExecutor:
    """Stages as Ray tasks of one CPU each; Ray retries a task whose worker died."""

    def __init__(self, address: str | None = None, cpus: int | None = None) -> None:
        import ray

        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        try:
            if address:
                ray.init(address=address, log_to_driver=False, logging_level="ERROR")
            else:
                ray.init(num_cpus=cpus or os.cpu_count() or 1, include_dashboard=False, log_to_driver=False,
                         logging_level="ERROR", object_store_memory=200 * 1024**2)  # fmt: skip
        except Exception as error:  # Ray raises many types (ConnectionError, RuntimeError, ValueError)
            raise ZooError(f"cannot start Ray{f' at {address}' if address else ''}: {error}") from error
        self._ray = ray
        self._remote: dict[Callable, Any] = {}
        self.capacity = max(1, int(ray.cluster_resources().get("CPU", 1)))

    def submit(self, fn: Callable[..., dict], args: tuple) -> object:
        if fn not in self._remote:
            self._remote[fn] = self._ray.remote(num_cpus=1, max_retries=RETRIES)(fn)
        return self._remote[fn].remote(*args)

    def wait(self, handles: Sequence[object], timeout: float) -> object | None:
        ready, _ = self._ray.wait(list(handles), num_returns=1, timeout=timeout)
        return ready[0] if ready else None

    def result(self, handle: object) -> dict:
        try:
            return self._ray.get(handle)
        except Exception as error:  # the stage's own error (as its cause), or its worker died RETRIES times
            raise (getattr(error, "cause", None) or error) from None

    def close(self) -> None:
        self._ray.shutdown()


def _run_stage(send: Connection, fn: Callable[..., dict], args: tuple) -> None:
    """A child's whole life: the stage, then its result or its exception down the pipe."""
    try:
        outcome: tuple[str, Any] = ("result", fn(*args))
    except BaseException as error:
        outcome = ("error", error)
    try:
        send.send(outcome)
    except Exception:  # an exception that does not pickle: its text does
        send.send(("error", RuntimeError(f"{type(outcome[1]).__name__}: {outcome[1]}")))
    send.close()


@dataclass(eq=False)  # a handle: hashed and compared by identity
class _Child:
    fn: Callable[..., dict]
    args: tuple
    process: multiprocessing.process.BaseProcess | None = None
    receive: Connection | None = None
    outcome: tuple[str, Any] | None = None
    deaths: list[int] = field(default_factory=list)  # exit codes of the workers that died


class LocalExecutor:
    """Stages in child processes of this one, ``cpus`` at a time, without Ray.

    Each stage gets a process of its own (forked: the driver's imports come along,
    so a stage starts in milliseconds), which ends with it; one that dies without
    answering is started again, like a Ray task. Closing kills whatever still
    runs (an interrupted zoo resumes from what its stages checkpointed)."""

    def __init__(self, cpus: int | None = None) -> None:
        self.capacity = max(1, int(cpus or os.cpu_count() or 1))
        self._context = multiprocessing.get_context("fork")
        self._children: list[_Child] = []

    def submit(self, fn: Callable[..., dict], args: tuple) -> object:
        child = _Child(fn, args)
        self._start(child)
        self._children.append(child)
        return child

    def _start(self, child: _Child) -> None:
        receive, send = self._context.Pipe(duplex=False)
        child.process = self._context.Process(target=_run_stage, args=(send, child.fn, child.args), daemon=True)
        child.process.start()
        send.close()  # the child's end: once the child exits, the driver's end reads EOF
        child.receive = receive

    def wait(self, handles: Sequence[object], timeout: float) -> object | None:
        children = [h for h in handles if isinstance(h, _Child)]
        for child in children:
            if child.outcome is not None:
                return child
        for ready in wait([c.receive for c in children if c.receive is not None], timeout=timeout):
            child = next(c for c in children if c.receive is ready)
            try:
                child.outcome = child.receive.recv()
            except EOFError:  # died without answering
                child.process.join()
                child.deaths.append(child.process.exitcode)
                child.receive.close()
                if len(child.deaths) > RETRIES:
                    child.outcome = ("error", WorkerDiedError(
                        f"the worker of {child.fn.__name__} died {len(child.deaths)} times (exit codes {child.deaths})"
                    ))  # fmt: skip
                else:
                    self._start(child)
                    continue
            child.receive.close()
            child.process.join()
            return child
        return None

    def result(self, handle: object) -> dict:
        assert isinstance(handle, _Child) and handle.outcome is not None, "result() of a stage wait() did not return"
        self._children.remove(handle)
        kind, value = handle.outcome
        if kind == "error":
            raise value
        return value

    def close(self) -> None:
        for child in self._children:
            if child.process is not None and child.process.is_alive():
                child.process.kill()
        for child in self._children:
            if child.process is not None:
                child.process.join(timeout=10)
            if child.receive is not None:
                child.receive.close()
        self._children.clear()


def check_engine(engine: str, address: str | None = None, cpus: int | None = None) -> None:
    """Refuse an engine that cannot run as asked, before anything starts."""
    if engine not in ENGINES:
        raise BagDynamicsError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    if engine == "local" and address:
        raise BagDynamicsError(f"--address {address} names a Ray cluster: it needs --engine ray")
    if cpus is not None and cpus < 1:
        raise BagDynamicsError(f"--cpus must be >= 1, got {cpus}")


def make_executor(engine: str, *, address: str | None = None, cpus: int | None = None) -> Executor:
    """``ray`` (a local Ray of ``cpus``, or the cluster at ``address``) or ``local`` (``cpus`` child processes)."""
    check_engine(engine, address, cpus)
    return LocalExecutor(cpus) if engine == "local" else RayExecutor(address, cpus)
