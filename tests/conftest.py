"""Shared fixtures: an isolated DDS domain, rclpy contexts, child processes."""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from support import ProcessPool

# One torch thread per process, children included: torch's pool stalls when another process holds a core
# (measured here: the two overfitting tests took 271 s with 2 threads beside a busy core, 18 s with 1).
os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_configure(config: pytest.Config) -> None:
    import torch

    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))
    try:
        import bag_dynamics_msgs.msg  # noqa: F401
    except ImportError:
        pytest.exit(
            "the built workspace is not on the path: run the tests with `bash scripts/test.sh` "
            "(or `source scripts/env.sh` first)",
            returncode=2,
        )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under pytest-xdist (scripts/test.sh runs one worker per core and one more) the tests marked ``serial``
    (several busy processes of their own, or an answer they time: Ray, the main job, lifecycle
    changes and signals under load, concurrent clients, the closed loop) run one at a time on one
    worker: two of them at once would put four busy processes on two cores and stretch every stop
    and answer they wait for. The other tests, DDS ones included, share the other workers."""
    for item in items:
        if item.get_closest_marker("serial"):
            item.add_marker(pytest.mark.xdist_group("serial"))


@pytest.fixture(scope="session")
def ros_domain() -> Iterator[int]:
    """Reserve a ROS_DOMAIN_ID no other test run on this machine uses, and keep
    discovery on localhost, for this process and every child it starts."""
    import domain_coordinator

    with domain_coordinator.domain_id() as domain:
        saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS")}
        os.environ["ROS_DOMAIN_ID"] = str(domain)
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        os.environ["ROS_STATIC_PEERS"] = ""
        try:
            yield domain
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


@pytest.fixture
def rclpy_context(ros_domain: int) -> Iterator[object]:
    """An initialised rclpy context of its own, shut down after the test."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        context.try_shutdown()


@pytest.fixture
def processes() -> Iterator[ProcessPool]:
    pool = ProcessPool()
    try:
        yield pool
    finally:
        pool.stop_all()


@pytest.fixture(scope="module")
def module_processes() -> Iterator[ProcessPool]:
    """Child processes shared by the tests of one module (a node that only serves requests)."""
    pool = ProcessPool()
    try:
        yield pool
    finally:
        pool.stop_all()
