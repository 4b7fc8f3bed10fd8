"""Real processes: ``sma-sim fleet`` + ``sma-agent host`` on the zenoh-sim backend, driven over
loopback zenoh by this test as the supervisor.

- the host exchanges one AO message per device per cycle and gets one AI message per device
  back (not one per set);
- the host's sets follow batched setpoints, each with its own State and liveliness token;
- SIGKILL the host: the simulator's per-channel AO timeout puts every one of its channels to
  0 V (the simulated hardware watchdog), and every set's token is gone at once.
"""

from __future__ import annotations

import json
import signal
import threading
import time
from pathlib import Path

import pytest
from conftest import wait_for

from contract import batch, wire
from contract.session import open_session

pytestmark = [pytest.mark.processes, pytest.mark.slow]

FLEET = "hostproc"
IDS = (0, 1, 2, 3)


def _fleet_file(tmp: Path, ep: str) -> Path:
    sets = "\n".join(f'[[set]]\nid = {i}\nao = "Dev1/ao{i}"\nai = "Dev1/ai{i}"\n' for i in IDS)
    p = tmp / "fleet.toml"
    p.write_text(
        f'fleet = "{FLEET}"\n[zenoh]\nconnect = ["{ep}"]\nmode = "client"\nlease_ms = 1000\ninsecure = true\n'
        '[defaults]\ndaq = "zenoh-sim"\ncontroller = "pi"\nrate_hz = 100\nstate_rate_hz = 20\n'
        "gains = { kp_v_per_n = 0.8, ki_v_per_ns = 0.5 }\n"
        f"{sets}"
    )
    return p


def test_host_batches_per_device_and_a_killed_host_leaves_0v(procs, zenoh_router, tmp_path):
    ep = zenoh_router
    lock = threading.Lock()
    ao_batches: list[float] = []
    ai_batches: list[float] = []
    per_set_ao: list[int] = []
    states: dict[int, list[wire.State]] = {i: [] for i in IDS}
    alive: set[int] = set()
    events: list[wire.Event] = []

    def on_state(s):
        m = wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())
        with lock:
            states[m.set_id].append(m)

    def on_alive(s):
        sid = wire.parse_key(str(s.key_expr)).set_id
        with lock:
            if s.kind == s.kind.PUT:
                alive.add(sid)
            else:
                alive.discard(sid)

    with open_session([ep], mode="client") as s:
        s.declare_subscriber(f"sma/{FLEET}/set/*/state", on_state)
        s.declare_subscriber(
            f"sma/{FLEET}/set/*/event",
            lambda e: events.append(wire.decode_for_key(str(e.key_expr), e.payload.to_bytes())),
        )
        s.declare_subscriber(
            batch.device_ao_key(FLEET, "Dev1"), lambda _: ao_batches.append(time.monotonic())
        )
        s.declare_subscriber(
            batch.device_ai_key(FLEET, "Dev1"), lambda _: ai_batches.append(time.monotonic())
        )
        s.declare_subscriber(f"sma/{FLEET}/set/*/daq/ao", lambda _: per_set_ao.append(1))
        s.liveliness().declare_subscriber(f"sma/{FLEET}/alive/agent/*", on_alive, history=True)
        token = s.liveliness().declare_token(wire.supervisor_alive_key(FLEET))
        fleet = procs.start(
            "sma-sim", "fleet", "--fleet", FLEET, "--sets", "8", "--connect", ep,
            "--membrane-hz", "0", "--ao-timeout-s", "0.5", "--json", name="fleet",
        )  # fmt: skip
        ff = _fleet_file(tmp_path, ep)
        argv = ["sma-agent", "host", "--name", "Dev1", "--config", str(ff)]
        for i in IDS:
            argv += ["--set-id", str(i)]
        host = procs.start(*argv, name="host")
        wait_for(lambda: alive >= set(IDS), 90, "every set's token from the host")
        wait_for(
            lambda: all(states[i] and not states[i][-1].faults for i in IDS),
            90,
            "State with a good reading from every set (the simulator is up)",
        )
        # a zenoh-sim host at 100 Hz interprets its kernels: no LLVM, no scipy mapped in it
        maps = Path(f"/proc/{host.pid}/maps").read_text()
        for pkg in ("llvmlite", "numba", "scipy"):  # numpy's own libscipy_openblas is fine
            assert f"site-packages/{pkg}/" not in maps, pkg
        assert "python kernels" in procs.log(host)

        seq = [100]
        stop_sp = threading.Event()

        def setpoints():
            while not stop_sp.is_set() and not s.is_closed():
                seq[0] += 1
                msg = batch.make(
                    batch.SetpointBatch, fleet=FLEET, host="Dev1", seq=seq[0],
                    t_ns=time.time_ns(), set_ids=list(IDS), seqs=[seq[0]] * len(IDS),
                    tension_n=[4.0] * len(IDS),
                )  # fmt: skip
                s.put(batch.host_setpoints_key(FLEET, "Dev1"), batch.encode(msg))
                time.sleep(0.05)

        th = threading.Thread(target=setpoints, daemon=True)
        th.start()
        time.sleep(0.3)
        for k, i in enumerate(IDS):
            c = wire.Command(fleet=FLEET, set_id=i, seq=10 + k, t_ns=time.time_ns(), cmd="arm")
            s.put(wire.cmd_key(FLEET, i), wire.encode(c))

        def active_all():
            with lock:
                return all(
                    states[i] and states[i][-1].mode == "active" and states[i][-1].voltage_v >= 1.0
                    for i in IDS
                )

        try:
            wait_for(active_all, 30, "every set active and energised")
        except BaseException:
            print([(e.set_id, e.kind, e.message) for e in events][-20:])
            raise
        with lock:
            n_ao0, n_ai0, t0 = len(ao_batches), len(ai_batches), time.monotonic()
        time.sleep(2.0)
        with lock:
            n_ao, n_ai, dt = len(ao_batches) - n_ao0, len(ai_batches) - n_ai0, time.monotonic() - t0
        # at most one AO message per host cycle (100 Hz; per set would be 4x), none per set,
        # and AI batches coming back
        assert 10 <= n_ao <= 1.2 * 100 * dt, n_ao
        assert n_ai >= 10 and per_set_ao == []
        with lock:
            assert all(states[i][-1].setpoint_n == 4.0 for i in IDS)

        # SIGKILL the host: no 0 V from it; the simulator's channel timeouts must do it
        host.send_signal(signal.SIGKILL)
        host.wait(timeout=10)
        t_kill = time.monotonic()
        wait_for(lambda: not (alive & set(IDS)), 5, "every set's token gone")
        time.sleep(1.5)
        stop_sp.set()
        th.join(timeout=2)
        token.undeclare()
        assert time.monotonic() - t_kill >= 1.5
        procs.stop(fleet, signal.SIGTERM)
        out = procs.log(fleet)
        counters = json.loads(out.strip().splitlines()[-1])
        # every channel of the dead host timed out to 0 V, each once
        assert counters["ao_timeouts"] == len(IDS), counters
        assert counters["ao_batches"] >= n_ao


PLAN = """\
name = "hosts"
rate_hz = 10
sets = 8
initial_tension_n = 3.0
[limits]
tension_min_n = 0.5
tension_max_n = 12.0
slew_n_per_s = 5.0
[[phase]]
name = "uniform-3"
kind = "uniform"
duration_s = 40.0
tension_n = 3.0
"""


def test_launcher_hosts_a_killed_host_is_its_lost_sets_and_comes_back(
    procs, zenoh_router, tmp_path
):
    """Two hosts of 4 sets under the launcher, the plan runner (`sma-supervisor run`)
    streaming batched setpoints: SIGKILL one host -> exactly its 4 sets are reported lost
    (per-set liveliness tokens), the launcher restarts it and the runner re-arms all 4."""
    from fleet_helpers import write_fleet

    from supervisor.client import SupervisorClient
    from supervisor.fleet_config import load_fleet
    from supervisor.launcher import Launcher

    ep = zenoh_router
    ids = list(range(8))
    host_of = {i: "hA" if i < 4 else "hB" for i in ids}
    ff = write_fleet(tmp_path / "fleet.toml", "hostlaunch", ids, [ep], host_of=host_of)
    fleet = load_fleet(ff)
    plan = tmp_path / "plan.toml"
    plan.write_text(PLAN)

    def mode(obs, i):
        st = obs.view.status(i)
        return st.state.mode if st.state is not None and st.link == "live" else "-"

    with SupervisorClient(
        "hostlaunch", ids, fleet.zenoh.settings(), hold_token=False, announce_changes=False
    ) as obs:
        la = Launcher(fleet, tmp_path / "launch", connect=[ep], hosts=True)
        assert sorted(la.procs) == ["hA", "hB"]
        try:
            la.start()
            assert not obs.view.wait_live(ids, 120.0), "hosts not live"
            run = procs.start("sma-supervisor", "run", str(plan), "--fleet", str(ff),
                              "--no-live", "--json", name="run")  # fmt: skip
            wait_for(lambda: all(mode(obs, i) == "active" for i in ids), 60, "all armed")
            pid_b = la.proc_of(5).pid
            t_kill = time.monotonic()
            la.kill(5, signal.SIGKILL)
            wait_for(lambda: {4, 5, 6, 7} <= set(obs.view.lost_sets()), 1.5,
                     "the killed host's sets reported lost")  # fmt: skip
            lost_s = time.monotonic() - t_kill
            assert not set(obs.view.lost_sets()) & {0, 1, 2, 3}
            assert all(mode(obs, i) == "active" for i in range(4))
            wait_for(lambda: la.proc_of(5).pid not in (None, pid_b), 10, "the host restarted")
            assert la.proc_of(5).restarts == 1 and la.proc_of(1).restarts == 0
            wait_for(lambda: all(mode(obs, i) == "active" for i in (4, 5, 6, 7)), 60,
                     "the restarted host's sets re-armed by the runner")  # fmt: skip
            back_s = time.monotonic() - t_kill
            print(f"HOST KILL: lost reported in {lost_s:.3f} s, re-armed in {back_s:.2f} s")
            rc = run.wait(timeout=90)
            out = procs.log(run)
            res = json.loads(out.strip().splitlines()[-1])
            assert rc == 0 and res["completed"], out[-2000:]
        finally:
            la.stop()


def test_batches_are_recorded_with_their_schema_and_never_replayed(procs, zenoh_router, tmp_path):
    """The recorder stores SetpointBatch / DaqAoBatch / DaqAiBatch with their JSON Schemas;
    replay treats them as command keys (not republished without --allow-commands)."""
    import jsonschema

    from logs.reader import iter_messages, summarize
    from logs.replay import ReplayConfig, is_command_key, select

    out = tmp_path / "b.mcap"
    rec = procs.start("sma-logs", "record", "-o", str(out), "--fleet", "demo", "--connect",
                      zenoh_router, "--no-models", name="rec")  # fmt: skip
    wait_for(lambda: "recording" in procs.log(rec), 30, "recorder up")
    msgs = {
        wire.host_setpoints_key("demo", "Dev1"): wire.SetpointBatch(
            fleet="demo", host="Dev1", seq=1, t_ns=1, set_ids=[0, 1], seqs=[5, 5],
            tension_n=[3.0, 4.0],
        ),
        wire.device_ao_key("demo", "Dev1"): wire.DaqAoBatch(
            fleet="demo", device="Dev1", seq=1, t_ns=1, set_ids=[0, 1], voltage_v=[1.0, 2.0]
        ),
        wire.device_ai_key("demo", "Dev1"): wire.DaqAiBatch(
            fleet="demo", device="Dev1", seq=1, t_ns=1, set_ids=[0], gauge_v=[1.0],
            true_tension_n=[2.0], true_temperature_c=[25.0], faults=[["x"]],
        ),
    }  # fmt: skip
    with open_session([zenoh_router], mode="client") as s:
        time.sleep(0.5)
        for _ in range(5):
            for k, m in msgs.items():
                s.put(k, wire.encode(m))
            time.sleep(0.05)
    time.sleep(0.5)
    assert procs.stop(rec, signal.SIGINT, timeout_s=20) == 0, procs.log(rec)
    summ = summarize(out)
    topics = (
        {c.topic: c for c in summ.channels.values()}
        if isinstance(summ.channels, dict)
        else {c.topic: c for c in summ.channels}
    )
    assert set(msgs) <= set(topics), topics
    got = list(iter_messages(out))
    by_topic = {m.topic: m for m in got}
    for k, m in msgs.items():
        assert by_topic[k].msg_type == m.TYPE
        decoded = wire.decode_for_key(k, by_topic[k].data)
        assert decoded == m
        jsonschema.validate(json.loads(by_topic[k].data), wire.json_schema(m.TYPE))
        assert is_command_key(k)
    kept, dropped = select(got, ReplayConfig())
    assert not any(m.topic in msgs for m in kept) and dropped >= 15
