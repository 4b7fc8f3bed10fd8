"""PlanRunner on real zenoh sessions with in-process fake agents: streaming, phases, policies."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_for
from supervisor_fake_agent import FakeAgent

from contract import wire
from contract.session import ZenohSettings
from supervisor.client import SupervisorClient
from supervisor.plan import load_plan
from supervisor.runner import EXIT_ABORTED, EXIT_COMPLETED, PlanRunner

FLEET = "rt"
HEAD = """\
name = "t"
rate_hz = 20
sets = 3
initial_tension_n = 2.0
[limits]
tension_min_n = 0.5
tension_max_n = 12.0
"""


@pytest.fixture
def fleet3(zenoh_router):
    agents = [FakeAgent(zenoh_router, FLEET, i) for i in range(3)]
    client = SupervisorClient(FLEET, range(3), ZenohSettings(mode="client", connect=[zenoh_router]))
    try:
        yield zenoh_router, agents, client
    finally:
        client.close()
        for a in agents:
            a.close()


def plan_file(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "plan.toml"
    p.write_text(HEAD + body)
    return p


def test_runner_streams_plan_with_phase_events_and_tracks(fleet3, tmp_path) -> None:
    _, agents, client = fleet3
    plan = load_plan(
        plan_file(
            tmp_path,
            """
[[phase]]
name = "a"
kind = "uniform"
duration_s = 1.0
tension_n = 4.0
[[phase]]
name = "b"
kind = "step"
duration_s = 1.0
to_n = 6.0
sets = [1]
""",
        )
    )
    events: list[wire.SupervisorEvent] = []
    sub = client.session.declare_subscriber(
        wire.supervisor_event_key(FLEET),
        lambda s: events.append(wire.decode("supervisor_event", s.payload.to_bytes())),
    )
    res = PlanRunner(plan, client, start_timeout_s=10).run()
    sub.undeclare()
    assert res.completed and res.exit_code == EXIT_COMPLETED, res.reason
    phases = [e for e in events if e.kind == "phase"]
    assert [(e.detail["name"], e.detail["index"]) for e in phases] == [("a", 0), ("b", 1)]
    assert all(isinstance(e.detail["t0_ns"], int) for e in phases)
    assert phases[1].detail["t0_ns"] - phases[0].detail["t0_ns"] == pytest.approx(1e9, rel=0.3)
    for a in agents:
        assert a.commands[0] == "arm" and a.commands[-1] == "disarm"
        d = np.diff(a.setpoint_seqs)
        assert np.all(d == 1), "per-set sequence numbers are consecutive, none lost"
        assert len(a.setpoint_seqs) >= 40  # 2 s at 20 Hz plus priming
    assert agents[1].setpoint_n == pytest.approx(6.0)
    assert agents[0].setpoint_n == pytest.approx(4.0)
    assert all(s.n > 10 for s in res.stats.values())


def test_hold_policy_pauses_plan_until_the_set_returns(fleet3, tmp_path) -> None:
    _, agents, client = fleet3
    plan = load_plan(
        plan_file(
            tmp_path,
            """
[[phase]]
kind = "ramp"
duration_s = 2.0
to_n = 6.0
""",
        )
    )
    runner = PlanRunner(plan, client, policy="hold", start_timeout_s=10, rearm_every_s=0.2)
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("r", runner.run()))
    th.start()
    time.sleep(0.6)
    agents[2].kill()
    time.sleep(1.0)
    held_at = runner.plan_t_s
    assert runner.holding and 2 in runner.down
    time.sleep(0.5)
    assert runner.plan_t_s == held_at  # plan time stopped
    sp_held = [a.setpoint_n for a in agents[:2]]
    agents[2].start()  # "restarted": back inactive, the runner re-arms it
    th.join(timeout=20)
    res = out["r"]
    assert res.completed, res.reason
    assert res.held_s >= 0.5
    assert agents[2].commands.count("arm") >= 2
    assert all(0.5 < s < 6.0 for s in sp_held)
    assert any("down" in e for e in res.events) and any("back" in e for e in res.events)


def test_flatness_phase_recomputes_without_the_lost_set(fleet3, tmp_path) -> None:
    _, agents, client = fleet3
    plan = load_plan(
        plan_file(
            tmp_path,
            """
[[phase]]
name = "flat"
kind = "flatness"
duration_s = 2.5
disturbance = "hot-spot"
""",
        )
    )
    calls = []

    def solver(n, disturbance, dead, limits, mean):
        calls.append(tuple(dead))
        if dead:
            out = np.full(n, 7.0)
            out[list(dead)] = 0.5
            return out
        return np.array([5.0, 5.5, 6.0])

    runner = PlanRunner(plan, client, policy="hold", flatness_solver=solver, start_timeout_s=10)
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("r", runner.run()))
    th.start()
    time.sleep(0.8)
    assert agents[1].setpoint_n == pytest.approx(5.5)
    agents[0].kill()
    th.join(timeout=20)
    res = out["r"]
    assert calls[0] == () and (0,) in calls
    assert res.recomputes == 1, res.events
    assert not runner.holding  # flatness phases are not held
    assert agents[1].setpoint_n == pytest.approx(7.0) and agents[2].setpoint_n == pytest.approx(7.0)
    assert res.exit_code == 3  # completed, set 0 still down at the end
    assert res.down_at_end == [0]


FLAT_PLAN = """
[[phase]]
name = "flat"
kind = "flatness"
duration_s = 3.0
disturbance = "hot-spot"
"""


class RecordingSolver:
    """A flatness solver that records its calls; ``cache`` answers :meth:`cached`."""

    def __init__(self, cache: dict[tuple[int, ...], np.ndarray] | None = None) -> None:
        self.calls: list[tuple[int, ...]] = []
        self.lookups: list[tuple[int, ...]] = []
        self.cache = cache or {}

    def __getstate__(self):  # unpicklable: the runner calls it in a thread, calls stay visible
        raise TypeError("RecordingSolver records calls in this process")

    def __call__(self, n, disturbance, dead, limits, mean):
        self.calls.append(tuple(dead))
        if dead:
            out = np.full(n, 7.0)
            out[list(dead)] = 0.5
            return out
        return np.array([5.0, 5.5, 6.0])

    def cached(self, n, disturbance, dead, limits, mean):
        self.lookups.append(tuple(dead))
        return self.cache.get(tuple(dead))


def _run_in_thread(runner: PlanRunner) -> tuple[threading.Thread, dict]:
    out: dict = {}
    th = threading.Thread(target=lambda: out.setdefault("r", runner.run()))
    th.start()
    return th, out


@pytest.mark.parametrize("dead_after_s, recomputed", [(60.0, False), (0.3, True)])
def test_flatness_recompute_waits_dead_after_s_for_a_live_set(
    fleet3, tmp_path, dead_after_s, recomputed
) -> None:
    """A live set tripped to safe (and refusing to arm) is recomputed around only after it
    stayed down ``dead_after_s``: a transient trip must not re-plan the film."""
    _, agents, client = fleet3
    plan = load_plan(plan_file(tmp_path, FLAT_PLAN))
    solver = RecordingSolver()
    runner = PlanRunner(
        plan, client, flatness_solver=solver, start_timeout_s=10, dead_after_s=dead_after_s
    )
    th, out = _run_in_thread(runner)
    time.sleep(1.2)  # past the arm grace time
    agents[0].trip("daq_stale", stuck=True)
    th.join(timeout=20)
    res = out["r"]
    assert any("down" in e and "daq_stale" in e for e in res.events), res.events
    # stuck safe the whole time: it never flickers back into the plan between re-arm tries
    assert not any("[0] back" in e for e in res.events), res.events
    assert ((0,) in solver.calls) is recomputed, solver.calls
    assert res.recomputes == (1 if recomputed else 0)
    want = 7.0 if recomputed else 5.5
    assert agents[1].setpoint_n == pytest.approx(want)


def test_flatness_recompute_uses_the_solver_cache_without_calling_it(fleet3, tmp_path) -> None:
    _, agents, client = fleet3
    plan = load_plan(plan_file(tmp_path, FLAT_PLAN))
    solver = RecordingSolver(cache={(0,): np.array([0.5, 8.0, 8.5])})
    runner = PlanRunner(plan, client, flatness_solver=solver, start_timeout_s=10)
    th, out = _run_in_thread(runner)
    time.sleep(0.8)
    agents[0].kill()
    th.join(timeout=20)
    res = out["r"]
    assert (0,) in solver.lookups and (0,) not in solver.calls, (solver.lookups, solver.calls)
    assert res.recomputes == 1
    assert agents[1].setpoint_n == pytest.approx(8.0) and agents[2].setpoint_n == pytest.approx(8.5)


def test_flatness_recompute_skipped_when_most_sets_are_lost(fleet3, tmp_path) -> None:
    """With more than half the sets lost no plan makes up for them: hold, say so, no solve."""
    _, agents, client = fleet3
    plan = load_plan(plan_file(tmp_path, FLAT_PLAN))
    solver = RecordingSolver()
    runner = PlanRunner(plan, client, flatness_solver=solver, start_timeout_s=10)
    th, out = _run_in_thread(runner)
    wait_for(lambda: agents[2].setpoint_n == pytest.approx(6.0), 20, "the flatness setpoint")
    held = agents[2].setpoint_n
    agents[0].kill()
    agents[1].kill()
    th.join(timeout=20)
    res = out["r"]
    assert all(len(c) < 2 for c in solver.calls), solver.calls
    assert any("holding the setpoints instead of recomputing" in e for e in res.events)
    assert agents[2].setpoint_n == pytest.approx(held)


def test_abort_policy_disarms_and_fails(fleet3, tmp_path) -> None:
    _, agents, client = fleet3
    plan = load_plan(
        plan_file(tmp_path, '[[phase]]\nkind = "uniform"\nduration_s = 5\ntension_n = 3.0\n')
    )
    runner = PlanRunner(plan, client, policy="abort", start_timeout_s=10)
    out = {}
    th = threading.Thread(target=lambda: out.setdefault("r", runner.run()))
    th.start()
    time.sleep(0.5)
    agents[1].hang()  # token stays, state stops: lost after 1 s
    th.join(timeout=20)
    res = out["r"]
    assert res.exit_code == EXIT_ABORTED and "abort" in res.reason
    assert res.plan_t_s < 3.0
    assert agents[0].commands[-1] == "disarm" and agents[0].mode == "inactive"


class SlowSolver:
    """A picklable solver (so the runner spawns a worker process) that never finishes a
    recompute around a lost set; the worker writes its pid to ``marker`` first."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __call__(self, n, disturbance, dead, limits, mean):
        if not dead:
            return np.array([5.0, 5.5, 6.0])
        import os

        tmp = Path(self.marker + ".tmp")
        tmp.write_text(str(os.getpid()))
        tmp.replace(self.marker)  # atomic: the test never reads a half-written pid
        time.sleep(120.0)
        return np.full(n, 7.0)


def test_flatness_recompute_cancelled_when_its_phase_ends(fleet3, tmp_path) -> None:
    """A recompute still running when its flatness phase ends is cancelled: its worker
    process is stopped (it took a core for nothing) and its answer is never applied."""
    _, agents, client = fleet3
    plan = load_plan(
        plan_file(
            tmp_path,
            FLAT_PLAN.replace("duration_s = 3.0", "duration_s = 8.0")
            + '[[phase]]\nname = "after"\nkind = "uniform"\nduration_s = 2.0\ntension_n = 4.0\n',
        )
    )
    marker = tmp_path / "worker.pid"
    runner = PlanRunner(
        plan, client, policy="continue", flatness_solver=SlowSolver(str(marker)),
        start_timeout_s=10,
    )  # fmt: skip
    th, out = _run_in_thread(runner)
    time.sleep(0.8)
    agents[0].kill()
    wait_for(marker.exists, 7.0, "the recompute worker process")
    pid = int(marker.read_text())
    assert Path(f"/proc/{pid}").exists()
    th.join(timeout=30)
    res = out["r"]
    assert any("cancelled: phase 'flat' ended" in e for e in res.events), res.events
    assert res.recomputes == 0
    wait_for(lambda: not Path(f"/proc/{pid}").exists(), 10.0, "the worker process to go")
    assert agents[1].setpoint_n == pytest.approx(4.0)


def test_flatness_recompute_cancelled_when_the_run_is_stopped(fleet3, tmp_path) -> None:
    """The operator stops the run (SIGINT in the CLI) inside the flatness phase while a
    recompute runs: its worker process goes too, not only when a phase ends."""
    _, agents, client = fleet3
    plan = load_plan(
        plan_file(tmp_path, FLAT_PLAN.replace("duration_s = 3.0", "duration_s = 60.0"))
    )
    marker = tmp_path / "worker.pid"
    runner = PlanRunner(
        plan, client, policy="continue", flatness_solver=SlowSolver(str(marker)),
        start_timeout_s=10,
    )  # fmt: skip
    stop = threading.Event()
    out: dict = {}
    th = threading.Thread(target=lambda: out.setdefault("r", runner.run(stop)), daemon=True)
    th.start()
    time.sleep(0.8)
    agents[0].kill()
    wait_for(marker.exists, 7.0, "the recompute worker process")
    pid = int(marker.read_text())
    stop.set()
    th.join(timeout=30)
    assert not th.is_alive()
    assert any("cancelled: the run ended" in e for e in out["r"].events), out["r"].events
    wait_for(lambda: not Path(f"/proc/{pid}").exists(), 10.0, "the worker process to go")


def test_flatness_feedback_model_loaded_before_the_plan_starts(
    fleet3, tmp_path, monkeypatch
) -> None:
    """The default flatness loop's model is loaded in a helper thread when the run starts,
    not on entering the flatness-feedback phase while the setpoints stream."""
    from supervisor import flatness_live

    _, _agents, client = fleet3
    calls: list[tuple[float, str]] = []

    class NoModel:
        n_sets = 99  # the loop refuses it: the phase holds, the plan goes on

    def fake_model():
        calls.append((time.monotonic(), threading.current_thread().name))
        return NoModel()

    monkeypatch.setattr(flatness_live, "default_model", fake_model)
    plan = load_plan(
        plan_file(
            tmp_path,
            '[[phase]]\nname = "a"\nkind = "uniform"\nduration_s = 1.0\ntension_n = 4.0\n'
            '[[phase]]\nname = "fb"\nkind = "flatness-feedback"\nduration_s = 0.5\n',
        )
    )
    runner = PlanRunner(plan, client, start_timeout_s=10)
    entered: dict[int, float] = {}
    runner.on_tick = lambda r: entered.setdefault(r.phase_index, time.monotonic())
    res = runner.run()
    assert res.completed, res.events
    assert calls and calls[0][1] == "flatness-prewarm", calls
    assert calls[0][0] < entered[0] < entered[1]
