"""Faults with real processes on loopback: supervisor killed or hung, agent killed, router
restarted. Every figure is measured on arrival at an independent observer session.

Agents run ``sma-agent run`` on the in-process simulated DAQ; the router is
``sma-supervisor router``; the supervisor is ``sma-supervisor run PLAN --arm``.
"""

from __future__ import annotations

import json
import os
import signal
import time

import pytest
from conftest import free_port
from fleet_helpers import Observer, wait, write_fleet, write_model, write_plan

from contract import wire

pytestmark = [pytest.mark.slow, pytest.mark.processes]
FLEET = "flt"
IDS = [0, 1, 2]
WATCHDOG_S = 1.5  # DESIGN.md budget: supervisor lost -> every agent at 0 V within 1.5 s


def _start_router(procs, ep, name="router"):
    p = procs.start("sma-supervisor", "router", "--listen", ep, name=name)
    wait(lambda: "listening" in procs.log(p), 30, "router up")
    return p


def _start_fleet(procs, tmp_path, extra_set: str = ""):
    """Router + 3 agents + observer (``extra_set``: added to every set's fleet entry); yields a
    namespace with their handles (the body of the fleet fixtures)."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = _start_router(procs, ep)
    ff = write_fleet(tmp_path / "fleet.toml", FLEET, IDS, [ep], extra_set=extra_set)
    plan = write_plan(tmp_path / "plan.toml", len(IDS))
    agents = {
        i: procs.start("sma-agent", "run", "--config", str(ff), "--set-id", str(i), name=f"agent{i}")
        for i in IDS
    }  # fmt: skip
    obs = Observer(FLEET, [ep])
    try:
        wait(lambda: all(obs.last(i) for i in IDS), 90, "state from every agent")

        class F:
            pass

        f = F()
        f.ep, f.router, f.fleet_file, f.plan, f.agents, f.obs = ep, router, ff, plan, agents, obs
        yield f
    finally:
        obs.close()


@pytest.fixture
def fleet(procs, tmp_path):
    """Router + 3 agents + observer; yields a namespace with their handles."""
    yield from _start_fleet(procs, tmp_path)


def _supervisor(procs, f, *extra, name="sup"):
    return procs.start(
        "sma-supervisor", "run", str(f.plan), "--fleet", str(f.fleet_file), "--no-live",
        "--keep-armed", *extra, name=name,
    )  # fmt: skip


def _all_tracking(f) -> bool:
    return all(
        (s := f.obs.last(i)) is not None and s.mode == "active" and s.voltage_v > 0.5 for i in IDS
    )


def _stays_disarmed(f, t0: float, hold_s: float, last_seq: dict[int, int]) -> dict[int, int]:
    """No set energises after ``t0`` unless an ``arm`` was acknowledged first (the ack and
    the state travel separately, so order by the agent's own stamps), and then only
    on a setpoint newer than the last one before the loss. Returns re-arms per set."""
    time.sleep(hold_s)
    rearmed = {}
    for i in IDS:
        seen = f.obs.since(i, t0)
        assert len(seen) > 10, f"set {i}: no state while checking"
        acks = f.obs.arm_acks(i, t0)
        rearmed[i] = len(acks)
        for x in seen:
            if x.state.voltage_v != 0.0 or x.state.mode == "active":
                # the ack and the state are stamped by the same agent clock
                assert acks and min(acks) <= x.state.t_ns, (
                    f"set {i} energised without arm: {x.state}"
                )
                assert x.state.setpoint_seq > last_seq[i], f"set {i} on a stale setpoint"
    return rearmed


def _report(name: str, figures: dict) -> None:
    print(f"FAULT {name}: {json.dumps(figures)}")


@pytest.mark.parametrize("how", ["SIGKILL", "SIGSTOP"])
def test_supervisor_lost_every_agent_at_0v(procs, fleet, how):
    f = fleet
    sup = _supervisor(procs, f, "--arm")
    wait(lambda: _all_tracking(f), 60, f"every set tracking ({procs.log(sup)[-400:]})")
    t0 = time.monotonic()
    os.kill(sup.pid, getattr(signal, how))
    last_seq = {i: f.obs.last(i).setpoint_seq for i in IDS}
    wait(lambda: all(f.obs.first_zero_after(i, t0) is not None for i in IDS), 10, "0 V everywhere")
    det_s = {i: f.obs.first_zero_after(i, t0) for i in IDS}
    det = {i: round(v, 3) for i, v in det_s.items()}
    # the output stage itself: no state after detection shows a voltage (the unrounded time:
    # two States may arrive well under a millisecond apart)
    for i in IDS:
        late = [x for x in f.obs.since(i, t0 + det_s[i]) if x.state.voltage_v != 0.0]
        assert not late, f"set {i} energised again after going safe"
    _report(f"supervisor {how}", {"zero_v_s": det})
    assert max(det.values()) < WATCHDOG_S, det

    # a supervisor returns: the agents stay at 0 V until armed again
    if how == "SIGSTOP":
        t1 = time.monotonic()
        os.kill(sup.pid, signal.SIGCONT)  # the hung one wakes up and streams again
    else:
        t1 = time.monotonic()
        sup = _supervisor(procs, f, "--no-arm", name="sup2")
    wait(lambda: "Traceback" not in procs.log(sup), 1, "supervisor alive")
    rearmed = _stays_disarmed(f, t1, 3.0, last_seq)
    # SIGKILL: the new supervisor runs with --no-arm. SIGSTOP: the woken runner sees its own
    # stall and does not re-arm sets that went safe because it was lost. Nobody may energise.
    assert not any(rearmed.values()), rearmed
    _report(f"supervisor {how} return", {"rearmed_by_returning_supervisor": rearmed})
    # arming again brings them back (so the check above could have failed)
    arm = procs.start("sma-supervisor", "arm", "--all", "--fleet", str(f.fleet_file), "--no-token",
                      name="arm")  # fmt: skip
    assert arm.wait(60) == 0, procs.log(arm)
    wait(lambda: _all_tracking(f), 20, "tracking after re-arming")
    procs.stop(sup)


@pytest.fixture
def slow_watchdog_fleet(procs, tmp_path):
    """The fleet fixture with a 30 s setpoint timeout: only the supervisor's token can
    bring the agents to 0 V within the 1.5 s budget."""
    lim = (
        "limits = { u_min_v = 1.0, u_max_v = 7.0, tension_min_n = 0.0, tension_max_n = 15.0, "
        "setpoint_timeout_s = 30.0 }"
    )
    yield from _start_fleet(procs, tmp_path, extra_set=lim)


def test_supervisor_sigstop_while_others_hold_tokens_every_agent_at_0v(procs, slow_watchdog_fleet):
    """Issue 16: a second supervisor token (the plain key, as the launcher used to hold, and a
    forged one with an instance id) no longer hides the loss of the supervisor the agents
    follow: they watch the token of the session that armed them (the setpoint timeout here
    is 30 s, so nothing else could bring them to 0 V in time)."""
    f = slow_watchdog_fleet
    sup = _supervisor(procs, f, "--arm")
    wait(lambda: _all_tracking(f), 60, f"every set tracking ({procs.log(sup)[-400:]})")
    live = f.obs.session.liveliness()
    others = [
        live.declare_token(wire.supervisor_alive_key(FLEET)),
        live.declare_token(wire.supervisor_alive_key(FLEET, "0123456789abcdef")),
    ]
    try:
        time.sleep(1.0)
        assert _all_tracking(f)
        t0 = time.monotonic()
        os.kill(sup.pid, signal.SIGSTOP)
        wait(lambda: all(f.obs.first_zero_after(i, t0) is not None for i in IDS), 10, "0 V")
        det = {i: round(f.obs.first_zero_after(i, t0), 3) for i in IDS}
        _report("supervisor SIGSTOP, two other tokens held", {"zero_v_s": det})
        assert max(det.values()) < WATCHDOG_S, det
        for i in IDS:
            late = [x for x in f.obs.since(i, t0 + det[i] + 0.01) if x.state.voltage_v != 0.0]
            assert not late, f"set {i} energised again after going safe"
    finally:
        os.kill(sup.pid, signal.SIGCONT)
        for t in others:
            t.undeclare()
    procs.stop(sup)


def test_router_restart_agents_end_safe_and_rejoin(procs, fleet):
    f = fleet
    sup = _supervisor(procs, f, "--arm")
    wait(lambda: _all_tracking(f), 60, "every set tracking")
    t0 = time.monotonic()
    os.kill(f.router.pid, signal.SIGKILL)
    f.router.wait(5)
    # the observer lost its router too; the agents' own logs say what they did
    time.sleep(2.0)
    t_up = time.monotonic()
    router2 = _start_router(procs, f.ep, name="router2")
    # clients reconnect by themselves
    wait(lambda: all(f.obs.since(i, t_up) for i in IDS), 30, "states after the router restart")
    rejoin = {i: round(f.obs.since(i, t_up)[0].t - t_up, 3) for i in IDS}
    # the supervisor's token came back and the agents did not jump to their old setpoint
    time.sleep(1.0)
    for i in IDS:
        first = f.obs.since(i, t_up)[0].state
        assert first.voltage_v == 0.0 and first.mode != "active", (i, first)
    # no stale declarations: exactly one token per live agent and one supervisor token
    toks = [str(r.ok.key_expr) for r in f.obs.session.liveliness().get(
        f"{wire.fleet_prefix(FLEET)}/alive/**", timeout=2.0) if r.ok is not None]  # fmt: skip
    sup_toks = [t for t in toks if wire.supervisor_id_of(t) is not None]
    assert len(sup_toks) == 1 and wire.supervisor_id_of(sup_toks[0]), toks  # with its id
    assert sorted(set(toks) - set(sup_toks)) == sorted(
        wire.agent_alive_key(FLEET, i) for i in IDS
    ), toks
    for i in IDS:
        log = procs.log(f.agents[i])
        assert "Traceback" not in log, log[-1500:]
    _report("router SIGKILL + restart", {"down_s": round(t_up - t0, 2), "rejoin_s": rejoin})
    procs.stop(sup)
    procs.stop(router2)


def test_agent_killed_reported_restarted_and_rearmed(procs, tmp_path):
    """The launcher restarts a SIGKILLed agent; it reloads its model and, re-armed, returns
    to the plan's setpoint."""
    import threading

    from actuator_agent.model.set_model import SetModel
    from contract.session import ZenohSettings
    from supervisor.client import SupervisorClient

    ep = f"tcp/127.0.0.1:{free_port()}"
    router = _start_router(procs, ep)
    model = write_model(tmp_path / "model.json")
    ff = write_fleet(tmp_path / "fleet.toml", FLEET, IDS, [ep], model=model, controller="ff+pi")
    launcher = procs.start("sma-supervisor", "launch", str(ff), "--no-live", "--run-dir",
                           str(tmp_path / "run"), name="launcher")  # fmt: skip
    obs = Observer(FLEET, [ep])
    stop = threading.Event()
    try:
        wait(
            lambda: all(obs.last(i) for i in IDS), 120, f"agents up ({procs.log(launcher)[-500:]})"
        )
        cli = SupervisorClient(FLEET, IDS, ZenohSettings(mode="client", connect=[ep]))

        def stream():
            while not stop.wait(0.1):
                cli.send_setpoints(dict.fromkeys(IDS, 6.0))

        th = threading.Thread(target=stream, daemon=True)
        th.start()
        for i in IDS:
            cli.command(i, "arm")
        wait(lambda: all((s := obs.last(i)) and s.mode == "active" and s.voltage_v > 0.5
                         for i in IDS), 30, "armed and tracking")  # fmt: skip
        pid = _agent_pid(launcher.pid, 1)
        assert pid is not None
        n_log = len(procs.log(launcher))
        t0 = time.monotonic()
        os.kill(pid, signal.SIGKILL)
        t_rep = wait(lambda: "lost" in procs.log(launcher)[n_log:] and time.monotonic(), 10,
                     "the launcher reporting set 1 lost")  # fmt: skip
        token_gone = wait(lambda: obs.alive_change_after(1, t0, False), 10, "token gone")
        back = wait(lambda: obs.alive_change_after(1, t0, True), 60, "agent 1 restarted")
        # restarted agents come back disarmed (0 V) with their model reloaded
        wait(lambda: obs.since(1, t0 + back), 20, "state from the restarted agent")
        assert obs.since(1, t0 + back)[0].state.voltage_v == 0.0
        replies = [r for r in cli.session.get(wire.model_key(FLEET, 1), timeout=5.0) if r.ok]
        assert replies and str(replies[0].ok.key_expr) == wire.model_key(FLEET, 1)
        served = json.loads(replies[0].ok.payload.to_bytes())
        assert served == SetModel.load(model).to_dict()
        cli.command(1, "arm")
        wait(lambda: (s := obs.last(1)) and s.mode == "active" and s.setpoint_n == 6.0
             and s.voltage_v > 0.5, 30, "set 1 back at the plan's setpoint")  # fmt: skip
        # the others never noticed
        for i in (0, 2):
            assert all(x.state.mode == "active" for x in obs.since(i, t0)), i
        _report("agent SIGKILL", {
            "token_gone_s": round(token_gone, 3), "launcher_report_s": round(t_rep - t0, 3),
            "restarted_s": round(back, 2),
        })  # fmt: skip
        stop.set()
        th.join(2)
        cli.close()
    finally:
        stop.set()
        obs.close()
        procs.stop(launcher, timeout_s=20)
        procs.stop(router)


def _agent_pid(launcher_pid: int, set_id: int) -> int | None:
    import psutil

    for c in psutil.Process(launcher_pid).children(recursive=True):
        try:
            cmd = c.cmdline()
        except psutil.Error:
            continue
        if "run" in cmd and "--set-id" in cmd and cmd[cmd.index("--set-id") + 1] == str(set_id):
            return c.pid
        # host mode: a set without channels runs in a host of its own, named set<id>
        if "host" in cmd and "--name" in cmd and cmd[cmd.index("--name") + 1] == f"set{set_id}":
            return c.pid
    return None
