"""The fleet's plant loop compiled ahead of time, and ``sma-sim fleet`` without numba.

- The ahead-of-time ``fleet_run`` (sim.fleet_aot, numba.pycc with the JIT's flags) gives
  bit-identical states and attachment displacements to the JIT kernel: coupled film, a dead
  set, NaN and over-range volts, and uncoupled sets.
- A real ``sma-sim fleet`` with the build: its plant process maps neither numba nor LLVM
  nor a zenoh shared-memory pool;
  its one child is the lean membrane worker (no zenoh, numba or LLVM mapped; no
  multiprocessing resource tracker), which still serves MembraneState; a SIGKILLed plant
  process does not leave the worker behind.

The build goes to the usual cache (``$SMA_AOT_DIR`` or ~/.cache/sma/aot), so it is compiled
once per source and machine (tens of seconds), as ``sma-sim build-kernels`` does.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_for

from contract import wire
from contract.session import open_session
from sim import fleet_aot
from sim.fleet import SimFleet
from sim.fleet_kernel import fleet_run

FLEET = "fleetaot"
N = 8


@pytest.fixture(scope="module")
def aot_run():
    fleet_aot.build()
    run = fleet_aot.load()
    assert run is not None
    return run


def _film_stiffness(n: int) -> np.ndarray:
    """A symmetric positive definite stiffness (N/m) for the coupling sweep."""
    rng = np.random.default_rng(3)
    m = rng.normal(size=(n, n)) * 200.0
    return m @ m.T + np.eye(n) * 5e3


@pytest.mark.parametrize("coupled", [True, False])
def test_aot_fleet_run_is_bit_identical_to_the_jit(aot_run, coupled) -> None:
    n = 20
    kw = {"boundary_stiffness_n_per_m": _film_stiffness(n)} if coupled else {"membrane": False}
    jit, aot = SimFleet(n_sets=n, **kw), SimFleet(n_sets=n, **kw, kernel=aot_run)
    jit.set_dead(7)
    aot.set_dead(7)
    assert np.array_equal(jit._states, aot._states) and np.array_equal(jit._u, aot._u)
    for k in range(400):  # 4 s of simulated time, heating and cooling through the loops
        v = np.clip(3.5 + 3.6 * np.sin(k / 40 + np.arange(n)), -1.0, 7.5)
        if k % 97 == 0:
            v[5] = np.nan
        jit.advance(v, 0.01)
        aot.advance(v, 0.01)
        assert np.array_equal(jit._states, aot._states), k
        assert np.array_equal(jit._u, aot._u), k
    assert jit.temperatures_c.max() > 60.0  # the run did heat the wires
    # the kernel as SimFleet calls it directly, once more
    s1, s2 = jit._states.copy(), jit._states.copy()
    u1, u2 = jit._u.copy(), jit._u.copy()
    args = (jit._p, np.full(n, 4.0), jit._alive)
    rest = (jit._k, jit._offset, jit._a_t, 25, jit.dt_s, coupled)
    fleet_run(s1, *args, u1, *rest)
    aot_run(s2, *args, u2, *rest)
    assert np.array_equal(s1, s2) and np.array_equal(u1, u2)


def test_build_key_follows_the_kernel_source(tmp_path, monkeypatch) -> None:
    """A changed kernel source gives another module path: a stale build is never loaded."""
    monkeypatch.setenv(fleet_aot.ENV_DIR, str(tmp_path))
    assert fleet_aot.load() is None  # nothing built in an empty cache
    key = fleet_aot.build_key()
    assert fleet_aot.module_path().parent == tmp_path / key
    real = Path.read_bytes

    def edited(self):
        data = real(self)
        return data + b"# edited\n" if self.name == "fleet_kernel.py" else data

    monkeypatch.setattr(Path, "read_bytes", edited)
    assert fleet_aot.build_key() != key


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for t in Path(f"/proc/{pid}/task").iterdir():
        out += [int(c) for c in (t / "children").read_text().split()]
    return out


def _mapped(pid: int, pkg: str) -> bool:
    return f"site-packages/{pkg}/" in Path(f"/proc/{pid}/maps").read_text()


@pytest.mark.processes
@pytest.mark.slow
def test_sim_fleet_plant_process_without_numba_and_a_lean_worker(
    aot_run, procs, zenoh_router
) -> None:
    ep = zenoh_router
    ai: set[int] = set()
    mem: list[wire.MembraneState] = []
    lock = threading.Lock()

    def on_ai(smp):
        m = wire.decode_for_key(str(smp.key_expr), smp.payload.to_bytes())
        with lock:
            ai.add(m.set_id)

    with open_session([ep], mode="client") as s:
        s.declare_subscriber(f"sma/{FLEET}/set/*/daq/ai", on_ai)
        s.declare_subscriber(
            wire.membrane_state_key(FLEET),
            lambda smp: mem.append(wire.decode_for_key(str(smp.key_expr), smp.payload.to_bytes())),
        )
        fleet = procs.start(
            "sma-sim", "fleet", "--fleet", FLEET, "--sets", str(N), "--connect", ep,
            "--mesh-div", "30", "--membrane-hz", "2", "--json", name="fleet",
        )  # fmt: skip
        wait_for(lambda: len(ai) == N, 90, "AI from every set")
        wait_for(lambda: mem, 60, "a MembraneState from the worker")
        # the plant process: the ahead-of-time loop, no numba, no LLVM, and no zenoh
        # shared-memory pool although it published MembraneState (over 3 KB) already
        for pkg in ("numba", "llvmlite"):
            assert not _mapped(fleet.pid, pkg), pkg
        assert ".zenoh" not in Path(f"/proc/{fleet.pid}/maps").read_text()
        kids = _children(fleet.pid)
        assert len(kids) == 1, kids  # the membrane worker only: no resource tracker
        worker = kids[0]
        cmd = Path(f"/proc/{worker}/cmdline").read_bytes().split(b"\0")
        assert b"sim.membrane_worker" in cmd
        assert not any(b"resource_tracker" in c or b"spawn_main" in c for c in cmd)
        # the worker runs at the lowest priority (FleetServerConfig.membrane_nice, capped)
        nice = int(Path(f"/proc/{worker}/stat").read_text().rsplit(")", 1)[1].split()[16])
        assert nice == 19
        # the worker solves the film: scipy yes, but no zenoh, numba or LLVM
        assert _mapped(worker, "scipy")
        for pkg in ("zenoh", "numba", "llvmlite"):
            assert not _mapped(worker, pkg), pkg
        assert mem[-1].grid_n > 0 and len(mem[-1].tensions_n) == N
        assert procs.stop(fleet, signal.SIGTERM) == 0
    counters = json.loads(next(ln for ln in procs.log(fleet).splitlines() if ln.startswith("{")))
    assert counters["kernels"] == "aot"
    assert counters["membrane_sent"] >= 1
    wait_for(lambda: not Path(f"/proc/{worker}").exists(), 10, "the worker to exit")


@pytest.mark.processes
@pytest.mark.slow
def test_killed_plant_process_takes_its_worker_along(aot_run, procs, zenoh_router) -> None:
    fleet = procs.start(
        "sma-sim", "fleet", "--fleet", FLEET, "--sets", "8", "--connect", zenoh_router,
        "--mesh-div", "20", "--membrane-hz", "2", name="fleet-kill",
    )  # fmt: skip
    wait_for(lambda: "sets served" in procs.log(fleet), 90, "the fleet to serve")
    (worker,) = _children(fleet.pid)
    os.kill(fleet.pid, signal.SIGKILL)
    fleet.wait(10)
    t0 = time.monotonic()
    wait_for(lambda: not _alive(worker), 15, "the orphaned worker to exit")
    assert time.monotonic() - t0 < 15


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_fleet_cli_kernels_aot_without_a_build_fails_clearly(tmp_path, monkeypatch) -> None:
    """``--kernels aot`` with nothing built for this source: a one-line error naming the
    missing module and the build command, before anything is started."""
    from click.testing import CliRunner

    from sim.cli_fleet import fleet

    monkeypatch.setenv(fleet_aot.ENV_DIR, str(tmp_path))
    r = CliRunner().invoke(
        fleet, ["--fleet", "x", "--connect", "tcp/127.0.0.1:1", "--kernels", "aot"]
    )
    assert r.exit_code == 2, r.output
    assert "sma-sim build-kernels" in r.output and str(tmp_path) in r.output
    assert "Traceback" not in r.output
