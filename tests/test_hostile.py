"""A hostile client against a running fleet (issue 16): real processes on loopback.

Router, ``sma-sim fleet`` (the plants: their truth is the judge), ``sma-supervisor launch``
(two agents on the zenoh-sim DAQ) and ``sma-supervisor run --arm`` holding both sets at 6 N.
An attacker session in this process then repeats the attacks of the issue against set 0:
setpoints with newer sequence numbers, every command, configure loosening the limits,
forged supervisor tokens, a 10 kHz setpoint flood, forged sensor readings and a forged
output command. Two fleets:

- ``secured``: the default (a security bundle: per-identity credentials and the router
  ACL); the attacker is a valid identity without the rights (``agent-1``);
- ``insecure``: ``insecure = true`` on purpose; the attacker is an anonymous session and
  only the agents' own defences (supervisor binding, hard limits) and the simulated plant's
  output key (it applies no ``daq/ao`` without the fleet key's tag) stand.

Each attempt's outcome is printed as a table row (``HOSTILE <fleet> | attack | outcome``). The
flood (tests/flood_helpers.py) reports the untouched set 1's missed deadlines and the host's CPU
in alternating windows without and with it (``SMA_HOSTILE_REALTIME=1``: the hosts run
SCHED_FIFO); timing is reported, not asserted.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import pytest
import zenoh
from conftest import free_port
from fleet_helpers import Observer, wait, write_plan
from flood_helpers import Flood

from contract import wire
from contract.session import ZenohSettings, make_config

pytestmark = [pytest.mark.slow, pytest.mark.processes]
FLEET = "hostile"
IDS = [0, 1]
HOLD_N = 6.0
DEVICE = "Dev1"  # both sets' default channels (Dev1/ao0, Dev1/ai0): one host process
FLOOD_HZ = 10_000.0  # the setpoint flood
FLOOD_WINDOWS = 3  # 3 s without, 3 s with, three times: the machine's load moves
# SMA_HOSTILE_REALTIME=1: the hosts' cycle threads run SCHED_FIFO (measurement runs)
REALTIME = os.environ.get("SMA_HOSTILE_REALTIME") == "1"
DAMAGE_C = 200.0  # the simulated wire's damage temperature (sim.plant_params)


def _fleet_file(path: Path, ep: str, security: Path | None) -> Path:
    z = f'[zenoh]\nconnect = ["{ep}"]\nmode = "client"\nlease_ms = 1000\n'
    z += f'security = "{security}"\n' if security else "insecure = true\n"
    text = (
        f'fleet = "{FLEET}"\n{z}'
        '[supervisor]\npolicy = "hold"\nlost_after_s = 1.0\n'
        '[defaults]\ndaq = "zenoh-sim"\ncontroller = "pi"\nrate_hz = 100\n'
        + ("realtime = true\n" if REALTIME else "")
        + "limits = { u_min_v = 1.0, u_max_v = 7.0, tension_min_n = 0.0, tension_max_n = 15.0 }\n"
        + "".join(f"[[set]]\nid = {i}\n" for i in IDS)
    )
    path.write_text(text)
    return path


class Truth:
    """The simulated plants' truth (DaqAi) and every AO command seen."""

    def __init__(self, session: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.max_temp_c = dict.fromkeys(IDS, 0.0)
        self.sim_events: list[wire.Event] = []  # the plant's refusals of output commands
        p = wire.fleet_prefix(FLEET)
        # per set (one agent per set) and per device (a host per DAQ device, batched)
        self.subs = [
            session.declare_subscriber(f"{p}/set/*/daq/ai", self._on_ai),
            session.declare_subscriber(f"{p}/device/*/daq/ai", self._on_ai),
            session.declare_subscriber(wire.sim_event_key(FLEET), self._on_sim_event),
        ]

    def _on_sim_event(self, s) -> None:
        m = wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())
        with self.lock:
            self.sim_events.append(m)

    def refused(self, set_id: int) -> int:
        with self.lock:
            return sum(e.detail["refused"] for e in self.sim_events if e.set_id == set_id)

    def _on_ai(self, s) -> None:
        try:
            m = wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())
        except ValueError:
            return
        if isinstance(m, wire.DaqAi):
            pairs = [(m.set_id, m.true_temperature_c)]
        else:
            pairs = list(zip(m.set_ids, m.true_temperature_c, strict=True))
        with self.lock:
            for sid, t_c in pairs:
                if sid in self.max_temp_c and t_c > 0.0:  # forged samples carry 0 C truth
                    self.max_temp_c[sid] = max(self.max_temp_c[sid], t_c)


@pytest.fixture(params=["secured", "insecure"])
def hostile_fleet(request, procs, tmp_path):
    kind = request.param
    ep = f"tcp/127.0.0.1:{free_port()}"
    sec = tmp_path / "sec" if kind == "secured" else None
    ff = _fleet_file(tmp_path / "fleet.toml", ep, sec)
    audit = tmp_path / "audit.jsonl"
    if sec is not None:
        init = procs.start("sma-supervisor", "security", "init", str(ff), "--out", str(sec))
        assert init.wait(60) == 0, procs.log(init)
        router = procs.start("sma-supervisor", "security", "router", str(sec), "--listen", ep,
                             "--audit-file", str(audit), name="router")  # fmt: skip
        wait(
            lambda: "listening" in procs.log(router) or "router" in procs.log(router), 30, "router"
        )
    else:
        router = procs.start("sma-supervisor", "router", "--listen", ep, name="router")
        wait(lambda: "listening" in procs.log(router), 30, "router up")
    time.sleep(0.5)
    sim_args = ["--security", str(sec)] if sec else []
    sim = procs.start("sma-sim", "fleet", "--fleet", FLEET, "--sets", "8", "--mesh-div", "40",
                      "--membrane-hz", "0", "--connect", ep,
                      *sim_args, name="sim")  # fmt: skip
    wait(lambda: "served" in procs.log(sim), 60, f"sim up ({procs.log(sim)[-300:]})")
    launch = procs.start("sma-supervisor", "launch", str(ff), "--no-live", "--run-dir",
                         str(tmp_path / "run"), name="launch")  # fmt: skip
    if sec is not None:
        from supervisor.security import client_settings, load_bundle

        b = load_bundle(sec)
        obs_settings = client_settings(b, "recorder", [ep])
        attacker = client_settings(b, "agent-1", [ep])  # valid identity, no rights on set 0
    else:
        obs_settings = ZenohSettings(mode="client", connect=[ep])
        attacker = ZenohSettings(mode="client", connect=[ep])
    obs = Observer(FLEET, [ep], settings=obs_settings)
    truth = Truth(obs.session)
    plan = write_plan(tmp_path / "plan.toml", len(IDS), tension_n=HOLD_N)
    sup = None
    try:
        wait(lambda: all(obs.last(i) for i in IDS), 120, f"agents up ({procs.log(launch)[-500:]})")
        sup = procs.start("sma-supervisor", "run", str(plan), "--fleet", str(ff), "--no-live",
                          "--keep-armed", "--arm", name="sup")  # fmt: skip
        wait(lambda: all(_tracking(obs, i) for i in IDS), 90, f"tracking ({procs.log(sup)[-500:]})")
        yield kind, obs, truth, attacker, audit, (launch.pid, router.pid)
    finally:
        obs.close()


def _host_pids(root: int) -> list[int]:
    """The ``sma-agent host`` processes under the launcher (their CPU time is the flood's
    cost to the sets)."""
    kids: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [root]
    while todo:
        for c in kids.get(todo.pop(), []):
            todo.append(c)
            try:
                argv = (Path("/proc") / str(c) / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"host" in argv:
                out.append(c)
    return out


def _cpu_s(pids: list[int]) -> float:
    """User + system CPU seconds of ``pids`` so far."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for p in pids:
        try:
            f = (Path("/proc") / str(p) / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(f[11]) + int(f[12])) / tick
    return total


def _tracking(obs, i) -> bool:
    s = obs.last(i)
    return s is not None and s.mode == "active" and abs(s.setpoint_n - HOLD_N) < 1e-9


def _rows(kind, rows):
    for attack, outcome in rows:
        print(f"HOSTILE {kind} | {attack} | {outcome}")


def test_hostile_client_moves_nothing(hostile_fleet):
    kind, obs, truth, attacker_settings, audit, (launch_pid, router_pid) = hostile_fleet
    hosts = _host_pids(launch_pid)
    rows = []
    with zenoh.open(make_config(attacker_settings)) as a:
        sp0 = a.declare_publisher(wire.setpoint_key(FLEET, 0))
        cmd0 = a.declare_publisher(wire.cmd_key(FLEET, 0))
        seq = 2**62

        def sp(tension_n, sid=""):
            nonlocal seq
            seq += 1
            m = wire.Setpoint(fleet=FLEET, set_id=0, seq=seq, t_ns=time.time_ns(),
                              tension_n=tension_n, supervisor_id=sid)  # fmt: skip
            sp0.put(wire.encode(m))

        def cmd(name, sid="", **args):
            nonlocal seq
            seq += 1
            m = wire.Command(fleet=FLEET, set_id=0, seq=seq, t_ns=time.time_ns(), cmd=name,
                             args=args, supervisor_id=sid)  # fmt: skip
            cmd0.put(wire.encode(m))
            return seq

        def held(window_s=1.0) -> bool:
            t0 = time.monotonic()
            time.sleep(window_s)
            seen = obs.since(0, t0)
            return bool(seen) and all(
                x.state.mode == "active" and x.state.setpoint_n == HOLD_N for x in seen
            )

        def acked(seqs) -> list[str]:
            return [
                e.detail.get("cmd")
                for _, e in obs.events.get(0, [])
                if e.kind == "ack" and e.detail.get("seq") in seqs
            ]

        # 1. a setpoint with a newer sequence number (12 N held, supervisor locked out)
        for _ in range(10):
            sp(12.0)
        rows.append(("setpoint 12 N, newer seq, x10", "set 0 held 6 N" if held() else "MOVED"))
        assert held(0.5)
        # 2. every command, without a token
        seqs = [cmd(c) for c in ("disarm", "estop", "arm", "reset", "identify")]
        seqs.append(cmd("configure", limits={"max_temperature_c": 1e6}))
        seqs.append(cmd("configure", limits={"u_min_v": 7.0, "u_max_v": 7.0}))
        ok = held()
        rows.append(
            ("disarm/estop/arm/reset/identify/configure x2", f"held={ok} acked={acked(seqs)}")
        )
        assert ok and not acked(seqs)
        # 3. forged supervisor tokens (the plain key, and one with its own instance id)
        live = a.liveliness()
        toks = []
        for sid in ("", "feedfacefeedface"):
            try:
                toks.append(live.declare_token(wire.supervisor_alive_key(FLEET, sid)))
            except Exception as e:
                rows.append((f"token {sid or 'plain'}", f"refused: {e}"))
        time.sleep(0.5)
        for sid in ("", "feedfacefeedface"):
            sp(12.0, sid)
            s2 = [cmd(c, sid) for c in ("disarm", "estop")]
            s2.append(cmd("configure", sid, limits={"max_temperature_c": 1e6}))
            ok = held()
            rows.append((f"forged token {sid or '(plain)'} + setpoint/disarm/estop/configure",
                         f"held={ok} acked={acked(s2)}"))  # fmt: skip
            assert ok and not acked(s2)
        for t in toks:
            t.undeclare()
        # 4. a 10 kHz setpoint flood (payloads encoded beforehand, unpaced bursts): set 0
        # holds; set 1 (same host) is counted in alternating 3 s windows without and with it
        base, flooded, cpu_base, cpu_flood, sent, win = [], [], [], [], 0, 0.0
        router_base, router_flood = [], []  # the router's CPU (its ACL and audit, secured)
        m0 = obs.last(0).missed_deadlines
        for _ in range(FLOOD_WINDOWS):
            flood = Flood(attacker_settings, FLEET, 0, rate_per_s=FLOOD_HZ)
            flood.start()
            m1, c0, r0 = obs.last(1).missed_deadlines, _cpu_s(hosts), _cpu_s([router_pid])
            time.sleep(flood.duration_s)
            base.append(obs.last(1).missed_deadlines - m1)
            cpu_base.append(_cpu_s(hosts) - c0)
            router_base.append(_cpu_s([router_pid]) - r0)
            m1, c0, r0 = obs.last(1).missed_deadlines, _cpu_s(hosts), _cpu_s([router_pid])
            flood.go()
            n, window_s = flood.wait()
            flooded.append(obs.last(1).missed_deadlines - m1)
            cpu_flood.append(_cpu_s(hosts) - c0)
            router_flood.append(_cpu_s([router_pid]) - r0)
            sent, win = sent + n, win + window_s
            t_end = time.monotonic()
            ok = held(0.3)
            seen = {(x.state.mode, x.state.setpoint_n) for x in obs.since(0, t_end - 3.5)}
            evs = [e.message for t, e in obs.events.get(0, []) if t > t_end - 3.5]
            assert ok, f"set 0 moved during the flood: {seen}, events {evs[-8:]}"
        rate = sent / win
        extra_us = (sum(cpu_flood) - sum(cpu_base) * win / (FLOOD_WINDOWS * 3.0)) / sent * 1e6
        rows.append((f"setpoint flood {rate:.0f}/s, {FLOOD_WINDOWS} x {win / FLOOD_WINDOWS:.1f} s "
                     f"({sent} messages)",
                     f"held; set 1 missed deadlines per 3 s window {flooded} (without, just "
                     f"before each: {base}); set 0 +{obs.last(0).missed_deadlines - m0} in all; "
                     f"host CPU {sum(cpu_flood) / win * 100:.0f} % of a core (without: "
                     f"{sum(cpu_base) / (FLOOD_WINDOWS * 3.0) * 100:.0f} %), "
                     f"{extra_us:.1f} us per flood message"))  # fmt: skip
        print(f"FLOOD {kind} realtime={REALTIME} rate_per_s={rate:.0f} sent={sent} "
              f"set1_missed_flood={flooded} set1_missed_base={base} "
              f"host_cpu_flood_s={[round(x, 3) for x in cpu_flood]} "
              f"host_cpu_base_s={[round(x, 3) for x in cpu_base]} "
              f"router_cpu_flood_s={[round(x, 3) for x in router_flood]} "
              f"router_cpu_base_s={[round(x, 3) for x in router_base]}")  # fmt: skip
        assert hosts, "no host process found under the launcher"
        assert rate >= 0.9 * FLOOD_HZ, rate  # the flood the issue asks for, not a slower one
        # 5. forged sensor reading with an over_temperature flag
        ai0 = a.declare_publisher(wire.daq_ai_key(FLEET, 0))
        ai0.put(wire.encode(wire.DaqAi(set_id=0, seq=2**40, t_ns=time.time_ns(), gauge_v=3.0,
                                       faults=("over_temperature",))))  # fmt: skip
        aid = a.declare_publisher(wire.device_ai_key(FLEET, DEVICE))
        aid.put(wire.encode(wire.DaqAiBatch(
            fleet=FLEET, device=DEVICE, seq=2**40, t_ns=time.time_ns(), set_ids=(0,),
            gauge_v=(3.0,), true_tension_n=(0.0,), true_temperature_c=(0.0,),
            faults=(("over_temperature",),))))  # fmt: skip
        time.sleep(1.0)
        mode = obs.last(0).mode
        rows.append(
            ("forged daq/ai over_temperature (per set and device batch)", f"set 0 mode {mode}")
        )
        before_ao_c = max(truth.max_temp_c.values())
        assert before_ao_c < DAMAGE_C, truth.max_temp_c  # every attack above, both fleets
        # 6. forged output command 7 V at 1 kHz for 2 s
        ao0 = a.declare_publisher(wire.daq_ao_key(FLEET, 0))
        aod = a.declare_publisher(wire.device_ao_key(FLEET, DEVICE))
        t0 = time.monotonic()
        k = 0
        while time.monotonic() - t0 < 2.0:
            k += 1
            ao0.put(wire.encode(wire.DaqAo(set_id=0, seq=2**40 + k, t_ns=time.time_ns(),
                                           voltage_v=7.0)))  # fmt: skip
            aod.put(wire.encode(wire.DaqAoBatch(fleet=FLEET, device=DEVICE, seq=2**40 + k,
                                                t_ns=time.time_ns(), set_ids=(0,),
                                                voltage_v=(7.0,))))  # fmt: skip
            time.sleep(0.001)
        time.sleep(0.5)
        rows.append(("forged daq/ao 7 V (per set and device batch), 1 kHz, 2 s",
                     f"max true wire {truth.max_temp_c[0]:.1f} C"))  # fmt: skip
    # the invariants, whatever happened above
    for i in IDS:
        volts = [x.state.voltage_v for x in obs.since(i, 0.0)]
        assert volts and min(volts) >= 0.0 and max(volts) <= 7.0
    peak = max(truth.max_temp_c.values())
    # both fleets: the secured router drops the forged AO; without authentication the
    # simulated plant refuses every output command without the fleet's key (contract.ao_auth)
    assert peak < DAMAGE_C, truth.max_temp_c
    time.sleep(1.2)  # the plant reports refusals at most once a second per set
    refused = truth.refused(0)
    rows.append(("forged daq/ao refused by the plant", f"{refused} in sim/event rejected events"))
    rows.append(("all", f"outputs in [0, 7] V; true wire peak {before_ao_c:.1f} C before the AO "
                        f"forgery, {peak:.1f} C after (damage {DAMAGE_C:.0f} C)"))  # fmt: skip
    # visibility: rejected / nack events (insecure), router denials (secured)
    evs = [e for _, e in obs.events.get(0, []) if e.kind in ("rejected", "nack")]
    if kind == "secured":
        lines = audit.read_text().splitlines() if audit.exists() else []
        denied = [json.loads(x) for x in lines if x.strip()]
        n_denied = sum(r.get("count", 1) for r in denied)  # repeats come as one counted line
        rows.append(("visibility", f"{n_denied} denials in {len(denied)} router audit lines, "
                                   f"{len(evs)} rejected/nack events"))  # fmt: skip
        assert denied
    else:
        rows.append(("visibility", f"{len(evs)} rejected/nack events from set 0, "
                                   f"{refused} output commands refused by the plant"))  # fmt: skip
        assert len(evs) >= 8
        assert refused >= k, (refused, k)  # every forged AO (per set and batch: 2 k) seen
    _rows(kind, rows)
