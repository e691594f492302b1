"""Fixtures for tests that start real ROS 2 nodes as separate processes over Fast DDS."""

from __future__ import annotations

import itertools
import os
import subprocess
from pathlib import Path

import pytest

from vehicle_sysid.closed_loop import start_node, stop_process

_DOMAINS = itertools.count(20 + os.getpid() % 40 * 4)


def _ros_available() -> str | None:
    try:
        import rclpy  # noqa: F401
        import vehicle_sysid_msgs.msg  # noqa: F401
    except ImportError as err:
        return str(err)
    return None


@pytest.fixture(autouse=True)
def ros(monkeypatch):
    """Skip (or, under scripts/test.sh, fail) when the ROS 2 environment is missing."""
    why = _ros_available()
    if why:
        if os.environ.get('VEHICLE_SYSID_REQUIRE_ROS') == '1':
            pytest.fail(f'ROS 2 environment missing ({why}); run scripts/test.sh')
        pytest.skip(f'ROS 2 environment missing ({why}); run scripts/test.sh')
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


@pytest.fixture
def domain(monkeypatch) -> int:
    """A ROS_DOMAIN_ID of its own for each test, so concurrent runs do not hear each other."""
    value = next(_DOMAINS) % 200 + 1
    monkeypatch.setenv('ROS_DOMAIN_ID', str(value))
    return value


class Nodes:
    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[tuple[subprocess.Popen, Path]] = []

    def start(self, module: str, **params) -> subprocess.Popen:
        log = self.tmp / f'{module}-{len(self.procs)}.log'
        proc = start_node(module, params, log, dict(os.environ))
        self.procs.append((proc, log))
        return proc

    def log(self, proc: subprocess.Popen) -> str:
        return next(log for p, log in self.procs if p is proc).read_text()

    def stop(self, proc: subprocess.Popen, timeout: float = 10.0) -> int:
        return stop_process(proc, timeout)

    def stop_all(self) -> None:
        for proc, _ in reversed(self.procs):
            self.stop(proc)


@pytest.fixture
def nodes(tmp_path, domain):
    n = Nodes(tmp_path)
    yield n
    n.stop_all()


def pytest_collection_modifyitems(config, items):
    """Tests of separate processes over DDS on a 2-core machine get one retry.

    Their timing (discovery, scheduling) is the operating system's; a failure that
    repeats is still a failure.  Retries are reported by pytest ("R" in the progress line).
    """
    here = Path(__file__).parent
    for item in items:
        if here in Path(str(item.fspath)).parents:
            item.add_marker(pytest.mark.flaky(reruns=1, reruns_delay=2))
