"""Test-wide set-up: every ROS participant of the tests stays on this machine, in its own domain."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path

import pytest

from iocs_bringup.processes import reserve_domain

# Before anything imports rclpy: localhost-only discovery and a domain of this test session that no
# other process on the machine uses (reserved for the whole session, see iocs_bringup.processes).
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
_SESSION_DOMAIN = reserve_domain()
os.environ['ROS_DOMAIN_ID'] = str(_SESSION_DOMAIN.domain_id)

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = REPO / 'config' / 'scenarios'
# A convergence box [px] that scenario A never enters (its errors settle at 1.4-4.8 mm, 0.6-1.9 px): a
# lock-step run of it goes on for about 1000 ticks, until it is taken for a deadlock. Tests that act on
# a running run use it: it converges at tick 188, which the events executor reaches in about a second.
NEVER_BOX_PX = 0.1


@pytest.fixture
def scenario_path() -> Path:
    return SCENARIOS / 'paper_static.yaml'


@pytest.fixture
def context(domain_id):
    """An rclpy context of its own on the test's domain, shut down after the test."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture
def domain_id() -> Iterator[int]:
    """A ROS_DOMAIN_ID for one test's processes that nothing else on the machine uses."""
    with reserve_domain() as claim:
        yield claim.domain_id


@pytest.fixture
def second_domain_id() -> Iterator[int]:
    """Another free ROS_DOMAIN_ID, for tests that run two systems."""
    with reserve_domain() as claim:
        yield claim.domain_id


def processes_mentioning(marker: str) -> list[int]:
    """PIDs of live processes whose command line contains ``marker``."""
    out = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmdline = (entry / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
            state = (entry / 'stat').read_text().split()[2]
        except OSError:
            continue
        if marker in cmdline and state != 'Z' and int(entry.name) != os.getpid():
            out.append(int(entry.name))
    return out


def spin_until(executor, condition, seconds: float = 10.0) -> bool:
    """Spin ``executor`` until ``condition()`` holds or ``seconds`` pass; returns the condition."""
    import time

    end = time.monotonic() + seconds
    while time.monotonic() < end and not condition():
        executor.spin_once(timeout_sec=0.02)
    return bool(condition())


@contextlib.contextmanager
def spinning_in_background(executor) -> Iterator[None]:
    """Spin ``executor`` in a thread while the block runs (e.g. a test's camera during a whole run)."""
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.01)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=5)


@pytest.fixture
def spawn() -> Iterator[list[subprocess.Popen]]:
    """Processes a test starts; all are ended when it finishes, also when it fails."""
    procs: list[subprocess.Popen] = []
    yield procs
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
    for proc in procs:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
