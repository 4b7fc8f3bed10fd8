"""Shared fixtures: free loopback ports, an in-process zenoh router, real child processes.

Processes started by tests are tracked and killed by PID at teardown, and every wait has a
timeout, so a failing test never leaves a process behind.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from contract.net import free_port, loopback_endpoint

__all__ = [
    "BIN",
    "REPO",
    "free_port",
    "poll_until",
    "rrd_chunks",
    "wait_for",
]  # tests import these from conftest

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent

# NI device claims (actuator_agent/daq/claim.py) are file locks shared by every process on the
# machine; the suite's fake devices must not collide with another run's (or a real host's)
if "SMA_DAQ_LOCK_DIR" not in os.environ:
    import tempfile

    os.environ["SMA_DAQ_LOCK_DIR"] = tempfile.mkdtemp(prefix="sma-daq-locks-test-")
# the simulated plant's output keys (contract.ao_auth): the suite's processes share a directory
# of their own, not the user's ~/.cache
if "SMA_SIM_KEY_DIR" not in os.environ:
    import tempfile

    os.environ["SMA_SIM_KEY_DIR"] = tempfile.mkdtemp(prefix="sma-sim-keys-test-")


def rrd_chunks(rrd: Path) -> dict[str, list]:
    """A saved .rrd read back: entity path -> its chunks as Arrow record batches."""
    import warnings

    import rerun.chunk as rchunk

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out: dict[str, list] = {}
        for ch in rchunk.RrdReader(str(rrd)).stream().to_chunks():
            out.setdefault(ch.entity_path, []).append(ch.to_record_batch())
    return out


def launched_agent_config(fleet_file: Path, out_dir: Path, set_index: int = 0) -> object:
    """The agent config a set gets from the launcher: its agent file written from the fleet
    file (valid TOML) and read back by the agent's own loader."""
    import tomllib

    from actuator_agent.runtime.config import load_agent_config
    from supervisor.fleet_config import load_fleet
    from supervisor.launcher import agent_file_text

    fleet = load_fleet(fleet_file)
    text = agent_file_text(fleet, fleet.sets[set_index], ["tcp/127.0.0.1:7001"])
    tomllib.loads(text)
    p = out_dir / "agent.toml"
    p.write_text(text)
    return load_agent_config(p)


def poll_until(pred: Callable[[], object], timeout_s: float, poll_s: float = 0.02) -> object:
    """Poll ``pred`` until it returns something truthy (returned); None after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        v = pred()
        if v:
            return v
        time.sleep(poll_s)
    return None


def wait_for(
    pred: Callable[[], object], timeout_s: float, what: str, poll_s: float = 0.02
) -> object:
    """Poll ``pred`` until it returns something truthy; fail the test after ``timeout_s``."""
    v = poll_until(pred, timeout_s, poll_s)
    if not v:
        pytest.fail(f"timed out after {timeout_s} s waiting for {what}")
    return v


@pytest.fixture
def endpoint() -> str:
    """A fresh ``tcp/127.0.0.1:<port>`` endpoint."""
    return loopback_endpoint()


@pytest.fixture
def zenoh_router(endpoint: str) -> Iterator[str]:
    """An in-process zenoh router listening on a free loopback port; yields its endpoint."""
    from contract.session import open_router

    with open_router([endpoint]):
        yield endpoint


@pytest.fixture
def h(zenoh_router: str):
    """test_node's in-process agent Harness on the test router (shared by the node tests;
    a module may define its own ``h``)."""
    from test_node import Harness

    hh = Harness(zenoh_router)
    try:
        yield hh
    finally:
        hh.close()


@pytest.fixture
def zsession(zenoh_router: str):
    """A peer session connected to the test router."""
    from contract.session import open_session

    with open_session([zenoh_router]) as s:
        yield s


class Procs:
    """Start console scripts / python modules as real processes; kill them all at teardown."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[subprocess.Popen] = []

    def start(
        self, *argv: str, name: str | None = None, env: dict | None = None
    ) -> subprocess.Popen:
        exe = argv[0]
        cmd = [str(BIN / exe), *argv[1:]] if (BIN / exe).exists() else list(argv)
        name = name or f"{Path(exe).name}-{len(self.procs)}"
        out = open(self.tmp / f"{name}.log", "wb")  # noqa: SIM115 - closed with the process
        p = subprocess.Popen(
            cmd,
            stdout=out,
            stderr=subprocess.STDOUT,
            cwd=REPO,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
            start_new_session=True,
        )
        p.log_path = self.tmp / f"{name}.log"  # type: ignore[attr-defined]
        self.procs.append(p)
        return p

    @staticmethod
    def log(p: subprocess.Popen) -> str:
        return Path(p.log_path).read_text(errors="replace")  # type: ignore[attr-defined]

    def stop(self, p: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        if p.poll() is None:
            try:
                os.kill(p.pid, sig)
            except ProcessLookupError:
                pass
            try:
                p.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=5)
        return p.returncode

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGCONT)
                    os.kill(p.pid, signal.SIGTERM)
                    p.wait(timeout=5)
                except (ProcessLookupError, subprocess.TimeoutExpired):
                    pass
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(timeout=5)


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Procs]:
    """Real child processes, killed by PID at teardown."""
    pr = Procs(tmp_path)
    try:
        yield pr
    finally:
        pr.close()


@pytest.fixture(autouse=True)
def _restore_zenoh_runtime():
    """``sma-agent run`` (in-process via CliRunner) sets ZENOH_RUNTIME to the agents'
    single-worker runtime; left set, it is inherited by every router and supervisor a later
    test starts, and those stall when one push blocks. Restore it after each test."""
    before = os.environ.get("ZENOH_RUNTIME")
    yield
    if os.environ.get("ZENOH_RUNTIME") != before:
        if before is None:
            os.environ.pop("ZENOH_RUNTIME", None)
        else:
            os.environ["ZENOH_RUNTIME"] = before
