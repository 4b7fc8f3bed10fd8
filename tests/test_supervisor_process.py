"""Real processes on loopback: 20 agents (zenoh-sim) against `sma-sim fleet`, the launcher,
`sma-supervisor run`: tracking per set, an agent killed and restarted, the supervisor killed.

One test on purpose: starting 20 agents and the fleet simulator is the expensive part, so
every property is checked on the same fleet. Figures (RMS per set, detection and 0 V times)
are printed (run with -s to see them) and written to <tmp>/figures.json.
"""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path

import pytest
from conftest import wait_for

from contract import wire
from sim.plant_params import PlantParams
from supervisor.client import SupervisorClient
from supervisor.fleet_config import load_fleet
from supervisor.launcher import Launcher

N = 20
DAMAGE_C = PlantParams().damage_temperature_c
FLEET = "proc20"
TUNED_GAINS = "{ kp_v_per_n = 7.52, ki_v_per_ns = 6.62, kt_v_per_n3 = 1.61 }"
PLAN = """\
name = "proc"
rate_hz = 10
sets = 20
initial_tension_n = 3.0
[limits]
tension_min_n = 0.5
tension_max_n = 12.0
slew_n_per_s = 5.0
[[phase]]
name = "uniform-4"
kind = "uniform"
duration_s = {d1}
tension_n = 4.0
[[phase]]
name = "step-5"
kind = "uniform"
duration_s = {d2}
tension_n = 5.0
"""


def _fleet_file(tmp: Path, ep: str) -> Path:
    text = f'fleet = "{FLEET}"\n[zenoh]\nconnect = ["{ep}"]\nmode = "client"\ninsecure = true\n'
    text += '[supervisor]\npolicy = "hold"\nhold_timeout_s = 60.0\nrestart_backoff_s = 0.2\n'
    # feedback only: identifying 20 models first would double the test's time (the demo
    # runs ff+pi-p3 with identified models)
    text += '[defaults]\ndaq = "zenoh-sim"\ncontroller = "pi-p3"\n'
    # the gains of the documented tuning procedure (actuator_agent/lab/tuning.py, PI-P3 under the
    # 0.1 V command-noise bound), not the agent's conservative fallback (kp 0.8, ki 0.5)
    text += f"gains = {TUNED_GAINS}\n"
    # a 3 s setpoint watchdog: the run process on 2 busy cores beside 20 agents can miss a
    # second of ticks, after which the runner (rightly) leaves the sets that went safe disarmed;
    # the supervisor-killed check below still needs 0 V within 1.5 s (liveliness, not this)
    text += "limits = { tension_min_n = 0.0, tension_max_n = 15.0, setpoint_timeout_s = 3.0 }\n"
    for i in range(N):
        text += f"[[set]]\nid = {i}\n"
    p = tmp / "fleet.toml"
    p.write_text(text)
    return p


def _rms(xs: list[float]) -> float:
    return math.sqrt(sum(x * x for x in xs) / len(xs)) if xs else float("nan")


@pytest.mark.slow
@pytest.mark.processes
def test_fleet_of_20_real_agents(procs, zenoh_router: str, tmp_path: Path) -> None:
    ep = zenoh_router
    figures: dict = {}
    fleet_file = _fleet_file(tmp_path, ep)
    fleet = load_fleet(fleet_file)
    sim = procs.start(
        "sma-sim",
        "fleet",
        "--fleet",
        FLEET,
        "--sets",
        str(N),
        "--connect",
        ep,
        "--listen",
        f"tcp/127.0.0.1:{_port()}",
        "--seed",
        "0",
        "--json",
        name="sim",
    )
    wait_for(lambda: "served" in procs.log(sim), 90, "sma-sim fleet up")
    # the observer: no supervisor token (the supervisor is the `run` process)
    with SupervisorClient(
        FLEET, range(N), fleet.zenoh.settings(), hold_token=False, announce_changes=False
    ) as obs:
        launcher = Launcher(fleet, tmp_path / "launch", connect=[ep])
        try:
            launcher.prewarm()
            t0 = time.monotonic()
            launcher.start(stagger_s=0.2)
            missing = obs.view.wait_live(range(N), 150.0)
            assert not missing, f"agents {missing} not live; logs in {tmp_path / 'launch'}"
            figures["agents_live_s"] = round(time.monotonic() - t0, 2)

            # ---- 1. a short plan, one agent killed mid-plan: reported, restarted, re-armed
            plan = tmp_path / "plan.toml"
            plan.write_text(PLAN.format(d1=25.0, d2=10.0))
            run = procs.start(
                "sma-supervisor",
                "run",
                str(plan),
                "--fleet",
                str(fleet_file),
                "--no-live",
                "--json",
                name="run",
            )
            wait_for(
                lambda: all(_mode(obs, i) == "active" for i in range(N)),
                60,
                "every set armed by the supervisor",
            )
            # steady state of the first phase: sample tension - setpoint per set
            time.sleep(14.0)
            errs = _sample_errors(obs, 5.0)
            figures["rms_uniform4_n"] = {i: round(_rms(e), 4) for i, e in errs.items()}
            victim = 7
            t_kill = time.monotonic()
            launcher.kill(victim, signal.SIGKILL)
            wait_for(lambda: victim in obs.view.lost_sets(), 1.5, "the killed agent reported lost")
            figures["lost_reported_s"] = round(time.monotonic() - t_kill, 3)
            wait_for(lambda: launcher.procs[victim].restarts == 1, 10, "the agent restarted")
            wait_for(lambda: _mode(obs, victim) == "active", 90, "the restarted agent re-armed")
            figures["restart_to_active_s"] = round(time.monotonic() - t_kill, 2)
            rc = run.wait(timeout=120)
            out = procs.log(run)
            res = json.loads(out.strip().splitlines()[-1])
            assert rc == 0 and res["completed"], out[-2000:]
            assert res["held_s"] > 0.5  # the others held while set 7 was away
            figures["plan_wall_s"] = round(res["wall_s"], 2)

            # ---- 2. the supervisor killed: every agent at 0 V within 1.5 s
            plan.write_text(PLAN.format(d1=60.0, d2=5.0))
            run2 = procs.start(
                "sma-supervisor",
                "run",
                str(plan),
                "--fleet",
                str(fleet_file),
                "--no-live",
                name="run2",
            )
            wait_for(
                lambda: all(_mode(obs, i) == "active" for i in range(N)),
                60,
                "every set armed again",
            )
            # every set energised (active, >= u_min) right before the kill
            wait_for(
                lambda: all(_energised(obs, i) for i in range(N)),
                60,
                "every set active with a voltage",
            )
            zero_at: dict[int, float] = {}
            t_kill = math.inf

            def on_state(sample) -> None:
                st = wire.decode("state", sample.payload.to_bytes())
                t = time.monotonic() - t_kill
                if t >= 0 and st.voltage_v == 0.0 and st.set_id not in zero_at:
                    zero_at[st.set_id] = t

            sub = obs.session.declare_subscriber(f"sma/{FLEET}/set/*/state", on_state)
            try:
                t_kill = time.monotonic()
                procs.stop(run2, signal.SIGKILL)
                wait_for(lambda: len(zero_at) == N, 1.5, "every agent at 0 V")
            finally:
                sub.undeclare()
            figures["zero_v_after_supervisor_kill_s"] = {
                "max": round(max(zero_at.values()), 3),
                "median": round(sorted(zero_at.values())[N // 2], 3),
            }
        finally:
            launcher.stop()
            # the simulator's own record of each true wire: printed even when a check failed
            procs.stop(sim, signal.SIGINT)
            wires = _sim_wire_record(procs.log(sim))
            print("\nsimulated wires:", json.dumps(wires))
    hot = {
        i: (t, s)
        for i, (t, s) in enumerate(
            zip(wires["max_wire_temperature_c"], wires["over_temperature_s"], strict=True)
        )
        if not t < DAMAGE_C
    }
    assert not hot, f"true wire past the {DAMAGE_C} C damage limit (max C, s above): {hot}"
    (tmp_path / "figures.json").write_text(json.dumps(figures, indent=1))
    print("\nprocess-test figures:", json.dumps(figures, indent=1))
    bad = {i: r for i, r in figures["rms_uniform4_n"].items() if not r < 0.5}
    assert not bad, f"sets not tracking 4 N (steady-state RMS >= 0.5 N): {bad}"


def _sim_wire_record(log: str) -> dict:
    """The exit counters `sma-sim fleet --json` prints last (per-set wire temperature record)."""
    for line in reversed(log.strip().splitlines()):
        if line.startswith("{") and "max_wire_temperature_c" in line:
            return json.loads(line)
    raise AssertionError(f"sma-sim fleet printed no exit record: {log[-1500:]}")


def _port() -> int:
    from conftest import free_port

    return free_port()


def _mode(obs: SupervisorClient, i: int) -> str:
    st = obs.view.status(i)
    return st.state.mode if st.state is not None and st.link == "live" else "-"


def _energised(obs: SupervisorClient, i: int) -> bool:
    st = obs.view.status(i)
    s = st.state
    return s is not None and st.link == "live" and s.mode == "active" and s.voltage_v > 0.0


def _sample_errors(obs: SupervisorClient, duration_s: float) -> dict[int, list[float]]:
    errs: dict[int, list[float]] = {i: [] for i in range(N)}
    t_end = time.monotonic() + duration_s
    while time.monotonic() < t_end:
        for i in range(N):
            st = obs.view.status(i)
            if st.state is not None and st.state.mode == "active":
                errs[i].append(st.state.tension_n - st.state.setpoint_n)
        time.sleep(0.1)
    return errs
