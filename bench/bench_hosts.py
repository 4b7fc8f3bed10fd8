"""Host-process benchmarks (issue 12): every set of one DAQ device in one ``sma-agent host``.

All figures come from real processes on loopback zenoh (a router hosted in this process): the
hosts, ``sma-sim fleet`` where the backend is zenoh-sim, a recorder where stated, and this
process as the supervisor (a :class:`SupervisorClient` with the fleet's hosts, so each plan
tick is one SetpointBatch per host).

- ``setpoint_fanout_p50_ms``: 20 sets in 5 hosts (4 per device, the sim20 layout, sim
  backend), 50 Hz plan ticks; per batch, the sender's ``t_ns`` (stamped in ``send_batch``)
  to the moment every set of the batch has the value in its inbox (the host's batch trace,
  epoch clock shared on this machine); lost = batches sent - batches traced. The router
  lives in this process, as in the demo and ``sma-supervisor run --with-router``, and the
  batches leave from its session as they do there (``SMA_BENCH_FANOUT_VIA=client``: from
  the supervisor's client session instead, one loopback hop more, the layout of a router
  in its own process).
  ``setpoint_fanout_last_of_20_p99_ms``: tick start (before the first batch is built) to the
  last of that tick's 5 batches in place, p99.
- ``fleet_20x100hz_normal_missed_deadline_pct`` / ``fleet_20x100hz_missed_deadline_pct``: 5
  hosts x 4 sets (zenoh-sim) at 100 Hz against ``sma-sim fleet``, the router and ``sma-logs
  record`` on the same cores, armed at 3 N; missed deadlines from the sets' State counters in
  the window (normal scheduling / ``--realtime``). ``fleet_rss_mb``: summed peak RSS (VmHWM)
  of every process serving the sets in that run: the hosts, ``sma-sim fleet``'s plant process
  and every process it starts (its membrane worker); the note lists each one. The recorder is
  not counted (it serves no set). The plant loop is built ahead of time first
  (``sma-sim build-kernels``, outside the window), as the Makefile's bench target does.
- ``fleet_20x100hz_flatness_missed_deadline_pct``: the same 5 hosts x 4 sets (normal
  scheduling), ``sma-sim fleet`` with the membrane at 1 Hz, its sensor and a moving hot spot
  the supervisor is not told, router and recorder, driven by a real ``sma-supervisor run``
  process whose plan phase is ``flatness-feedback`` (the loop estimates and re-plans from the
  sensor frames); missed deadlines from the sets' State counters in the window, which opens
  once the loop has handled a frame; the note counts its frames and re-plans in the window
  (the bench raises when it handled none) and each process group's CPU.
  ``fleet_20x100hz_flatness_off_missed_deadline_pct``: the same run with a uniform phase
  instead of the loop (the reference: what the membrane worker and the rest cost alone).
- ``host_20x1khz_missed_deadline_pct``: one host, 20 sets, sim backend, 1 kHz, armed.
- ``fleet_100x100hz_missed_deadline_pct``: 100 sets in 5 hosts (20 each), sim backend (the
  plants in the hosts; the membrane is off: ``sma-sim fleet`` cannot fit 25 clamps per edge),
  100 Hz, armed.
- ``host_restart_rearmed_s``: ``sma-supervisor run --launch`` (launcher with hosts, plan
  runner re-arming) on a 20-set sim fleet; SIGKILL one host; time until every set of that host
  is active again in its State.

Knobs: ``SMA_BENCH_HOSTS_S`` window length (default 30 s; the fan-out figures use 10 s),
``SMA_BENCH_FANOUT_VIA`` (above), ``SMA_BENCH_HOSTS_ONLY`` a comma
list of figure prefixes to run, ``SMA_BENCH_MEMBRANE_NICE`` the membrane worker's niceness in
the flatness figures (default: the simulator's), ``SMA_BENCH_SIM_KERNELS`` the simulator's
``--kernels`` in the 20-set zenoh-sim figures (default auto).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench.common import Result
from contract.net import loopback_endpoint
from contract.session import open_router

BIN = Path(sys.executable).parent
WINDOW_S = float(os.environ.get("SMA_BENCH_HOSTS_S", "30"))
ONLY = [x for x in os.environ.get("SMA_BENCH_HOSTS_ONLY", "").split(",") if x]


def _state_tracker(last: dict, lock: threading.Lock):
    """A State callback keeping each set's latest (seq, missed deadlines, mode, faults)."""
    from contract import wire

    def on_state(smp) -> None:
        try:
            m = wire.decode_for_key(str(smp.key_expr), smp.payload.to_bytes())
        except wire.WireError:
            return
        with lock:
            last[m.set_id] = (m.seq, m.missed_deadlines, m.mode, tuple(m.faults))

    return on_state


def _fleet_file(
    tmp: Path,
    fleet: str,
    ep: str,
    n_sets: int,
    per_host: int,
    daq: str,
    rate_hz: float,
    state_rate_hz: float = 20.0,
    realtime: bool = False,
) -> Path:
    """A fleet file whose sets sit ``per_host`` to a device (Dev1, Dev2, ...)."""
    lines = [
        f'fleet = "{fleet}"',
        "[zenoh]",
        f'connect = ["{ep}"]',
        'mode = "client"',
        "lease_ms = 1000",
        "insecure = true",
        "[supervisor]",
        "max_restarts = 5",
        "restart_backoff_s = 0.2",
        "[defaults]",
        f'daq = "{daq}"',
        'controller = "pi-p3"',
        f"rate_hz = {rate_hz:g}",
        f"state_rate_hz = {state_rate_hz:g}",
        f"realtime = {'true' if realtime else 'false'}",
        "gains = { kp_v_per_n = 7.52, ki_v_per_ns = 6.62, kt_v_per_n3 = 1.61 }",
        "limits = { u_min_v = 1.0, u_max_v = 7.0, tension_min_n = 0.0, tension_max_n = 15.0 }",
    ]
    for i in range(n_sets):
        d, k = 1 + i // per_host, i % per_host
        lines += ["[[set]]", f"id = {i}", f'ao = "Dev{d}/ao{k}"', f'ai = "Dev{d}/ai{k}"']
    p = tmp / f"{fleet}.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def _vmhwm_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


def _children(pid: int) -> list[int]:
    """Direct children of ``pid`` (every thread's list)."""
    out: list[int] = []
    try:
        for t in Path(f"/proc/{pid}/task").iterdir():
            out += [int(c) for c in (t / "children").read_text().split()]
    except OSError:
        pass
    return out


def _cmd_kind(pid: int) -> str:
    """A short name for a child of ``sma-sim fleet`` (its membrane worker; multiprocessing's
    resource tracker, which the spawned worker of earlier versions started)."""
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return "child"
    if "resource_tracker" in cmd:
        return "mp resource tracker"
    if "spawn_main" in cmd or "membrane_worker" in cmd:
        return "membrane worker"
    return "child"


def _build_kernels() -> str:
    """``sma-sim build-kernels`` (no-op once built): the plant process then runs without
    numba. Returns its one-line report."""
    out = subprocess.run(
        [str(BIN / "sma-sim"), "build-kernels"], capture_output=True, text=True, timeout=900
    )
    if out.returncode != 0:
        raise RuntimeError(f"sma-sim build-kernels failed: {out.stderr.strip()[-500:]}")
    return out.stdout.strip()


def _sim_kernels(sim: subprocess.Popen) -> str:
    """The plant loop ``sma-sim fleet`` ran with (its exit counters' ``kernels``)."""
    try:
        so, _ = sim.communicate(timeout=20)
        return str(json.loads(so.decode().strip().splitlines()[-1]).get("kernels", "?"))
    except (subprocess.TimeoutExpired, ValueError, IndexError):
        return "?"


def _steal_ms() -> float | None:
    try:
        f = Path("/proc/stat").read_text().splitlines()[0].split()
        return int(f[8]) * 1000.0 / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


class Run:
    """Hosts of one fleet file plus the supervisor side in this process."""

    def __init__(self, ff: Path, extra_host_args: tuple[str, ...] = (), env=None) -> None:
        from supervisor.fleet_config import load_fleet

        self.ff = ff
        self.fleet = load_fleet(ff)
        self.procs: list[subprocess.Popen] = []
        self.hosts: dict[str, subprocess.Popen] = {}
        self.extra = extra_host_args
        self.env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}

    def start_hosts(self) -> None:
        for name, members in self.fleet.hosts().items():
            argv = [str(BIN / "sma-agent"), "host", "--name", name, "--config", str(self.ff)]
            for s in members:
                argv += ["--set-id", str(s.id)]
            p = subprocess.Popen(
                [*argv, "--json", *self.extra],
                stdout=subprocess.PIPE,
                stderr=subprocess.DEVNULL,
                env=self.env,
            )
            self.hosts[name] = p
            self.procs.append(p)

    def start(self, argv: list[str]) -> subprocess.Popen:
        p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=self.env)
        self.procs.append(p)
        return p

    def summaries(self, timeout_s: float = 60.0) -> dict[str, dict]:
        out = {}
        for p in self.hosts.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for name, p in self.hosts.items():
            try:
                so, _ = p.communicate(timeout=timeout_s)
                out[name] = json.loads(so.decode().strip().splitlines()[-1])
            except (subprocess.TimeoutExpired, ValueError, IndexError):
                out[name] = {}
        return out

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


def _supervise(
    run: Run,
    ep: str,
    window_s: float,
    rate_hz: float = 20.0,
    tension_n: float = 3.0,
    trace_ticks: bool = False,
    before_stop=None,
    at_start=None,
    router_session=None,
) -> dict:
    """Supervisor side: token, batched setpoints at ``rate_hz``, arm every set, watch State;
    returns per-set State snapshots at the window's start and end and the tick log."""
    from contract import wire
    from supervisor.client import SupervisorClient
    from supervisor.fleet_config import load_fleet

    fl = load_fleet(run.ff)
    hosts = {h: [s.id for s in m] for h, m in fl.hosts().items()}
    ids = fl.set_ids
    from contract.session import ZenohSettings

    last: dict[int, tuple[int, int, str]] = {}
    lock = threading.Lock()
    out: dict = {"ticks": []}
    with SupervisorClient(
        fl.fleet,
        ids,
        ZenohSettings(mode="client", connect=[ep]),
        hosts=hosts,
        router_session=router_session,
    ) as c:
        c.session.declare_subscriber(wire.all_state_keys(fl.fleet), _state_tracker(last, lock))
        run.start_hosts()
        t0 = time.monotonic()
        missing = c.view.wait_live(ids, 240.0)
        if missing:
            raise RuntimeError(f"sets {missing} did not come up")
        out["up_s"] = time.monotonic() - t0
        period = 1.0 / rate_hz
        nxt = time.monotonic()
        armed_at = nxt + 1.5
        t_on = armed_at + 3.0
        t_end = t_on + window_s
        next_arm = 0.0
        snap0 = None
        while time.monotonic() < t_end:
            now = time.monotonic()
            if snap0 is None and now >= t_on:
                with lock:
                    snap0 = dict(last)
                out["steal0"] = _steal_ms()
                if at_start is not None:
                    at_start()
            tick_ns = time.time_ns()
            b0 = c._batch_seq
            c.send_setpoints(dict.fromkeys(ids, tension_n))
            if trace_ticks and snap0 is not None:
                out["ticks"].append((tick_ns, list(range(b0 + 1, c._batch_seq + 1))))
            if now >= armed_at and now >= next_arm:
                with lock:
                    st = dict(last)
                for i in ids:
                    if st.get(i, (0, 0, "", ()))[2] != "active":
                        c.command(i, "arm")
                next_arm = now + 1.0
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))
        with lock:
            out["snap0"], out["snap1"] = snap0 or {}, dict(last)
        out["steal1"] = _steal_ms()
        if before_stop is not None:
            before_stop(out)
    return out


def _faults_note(out: dict) -> str:
    """The most common reading/controller faults in the sets' last State (why not active)."""
    from collections import Counter

    c = Counter(f for v in out["snap1"].values() for f in v[3])
    return f"; last-State faults {dict(c.most_common(3))}" if c else ""


def _missed_pct(out: dict, state_every: int) -> tuple[float, int, int, float]:
    s0, s1 = out["snap0"], out["snap1"]
    ids = sorted(set(s0) & set(s1))
    ticks = sum(s1[i][0] - s0[i][0] for i in ids) * state_every
    missed = sum(s1[i][1] - s0[i][1] for i in ids)
    active = sum(s1[i][2] == "active" for i in ids)
    return 100.0 * missed / max(ticks, 1), missed, ticks, active


def _steal(out: dict) -> str:
    a, b = out.get("steal0"), out.get("steal1")
    return f"; steal {b - a:.0f} ms" if a is not None and b is not None else ""


def bench_fanout(window_s: float = 10.0) -> list[Result]:
    ep = loopback_endpoint()
    via = os.environ.get("SMA_BENCH_FANOUT_VIA", "router")
    if via not in ("router", "client"):
        raise ValueError(f"SMA_BENCH_FANOUT_VIA must be router or client, not {via!r}")
    with tempfile.TemporaryDirectory() as td, open_router([ep]) as rs:
        ff = _fleet_file(Path(td), "benchhfan", ep, 20, 4, "sim", 100.0)
        run = Run(ff, env={"SMA_HOST_BATCH_TRACE": "1"})
        try:
            out = _supervise(
                run,
                ep,
                window_s,
                rate_hz=50.0,
                trace_ticks=True,
                router_session=rs if via == "router" else None,
            )
            sums = run.summaries()
        finally:
            run.close()
    rx: dict[int, tuple[int, int]] = {}
    for s in sums.values():
        for seq, t_ns, r_ns, *_ in s.get("batch_trace", []):
            rx[seq] = (t_ns, r_ns)
    per, last, lost, sent = [], [], 0, 0
    for tick_ns, seqs in out["ticks"]:
        got = [rx[q] for q in seqs if q in rx]
        sent += len(seqs)
        lost += len(seqs) - len(got)
        per += [(r - t) / 1e6 for t, r in got]
        if len(got) == len(seqs):
            last.append((max(r for _, r in got) - tick_ns) / 1e6)
    per_a, last_a = np.asarray(per), np.asarray(last)
    note = (
        f"20 sets in 5 hosts (sim backend), 50 Hz, {len(out['ticks'])} ticks, {sent} batches, "
        f"{lost} lost; publish -> every set of the batch in its inbox; batches from the "
        f"{'hosted router' if via == 'router' else 'supervisor client'} session"
    )
    return [
        Result(
            "setpoint_fanout_p50_ms",
            float(np.median(per_a)) if per_a.size else float("nan"),
            "ms",
            target=0.5,
            note=note + f"; p99 {np.percentile(per_a, 99):.3f} ms" if per_a.size else note,
        ),
        Result(
            "setpoint_fanout_last_of_20_p99_ms",
            float(np.percentile(last_a, 99)) if last_a.size else float("nan"),
            "ms",
            target=2.0,
            note=f"tick start -> last of the tick's 5 batches in place; p50 "
            f"{np.median(last_a):.3f} ms"
            if last_a.size
            else "no complete tick",
        ),
        Result("setpoint_fanout_lost", float(lost), "msgs", target=0.0, note=note),
    ]


def bench_fleet20(realtime: bool, window_s: float = WINDOW_S) -> list[Result]:
    ep = loopback_endpoint()
    name = (
        "fleet_20x100hz_missed_deadline_pct"
        if realtime
        else ("fleet_20x100hz_normal_missed_deadline_pct")
    )
    with tempfile.TemporaryDirectory() as td, open_router([ep]):
        fleet = "benchh20"
        ff = _fleet_file(Path(td), fleet, ep, 20, 4, "zenoh-sim", 100.0, realtime=realtime)
        run = Run(ff)
        rss: dict[str, float] = {}
        children: dict[str, float] = {}  # sma-sim fleet's own child processes
        _build_kernels()
        try:
            sim = run.start(
                [str(BIN / "sma-sim"), "fleet", "--fleet", fleet, "--sets", "20", "--connect",
                 ep, "--membrane-hz", "0.2", "--json", *_sim_kernel_args()]
            )  # fmt: skip
            rec = run.start(
                [str(BIN / "sma-logs"), "record", "-o", str(Path(td) / "rec.mcap"), "--fleet",
                 fleet, "--connect", ep, "--no-models"]
            )  # fmt: skip

            cpu: dict[str, float] = {}

            def cpu_start():
                cpu["t0"], cpu["s0"] = time.monotonic(), _own_cpu_s(sim.pid)

            def snap_rss(out):
                if "t0" in cpu:
                    cpu["pct"] = (
                        100.0 * (_own_cpu_s(sim.pid) - cpu["s0"]) / (time.monotonic() - cpu["t0"])
                    )
                for h, p in run.hosts.items():
                    rss[h] = _vmhwm_mb(p.pid)
                rss["sma-sim fleet"] = _vmhwm_mb(sim.pid)
                for c in _children(sim.pid):
                    children[f"{_cmd_kind(c)} (pid {c})"] = _vmhwm_mb(c)
                rss["recorder"] = _vmhwm_mb(rec.pid)

            out = _supervise(
                run, ep, window_s, rate_hz=20.0, before_stop=snap_rss, at_start=cpu_start
            )
            sums = run.summaries()
            sim.send_signal(signal.SIGTERM)
            kernels = _sim_kernels(sim)
        finally:
            run.close()
    pct, missed, ticks, active = _missed_pct(out, 5)
    fifo = sum(s.get("realtime") == "fifo" for s in sums.values())
    res = [
        Result(
            name,
            pct,
            "%",
            target=0.01 if not realtime else 0.1,
            note=f"{missed} of {ticks} ticks, {window_s:g} s window; 5 hosts x 4 sets "
            f"(zenoh-sim) + sma-sim fleet + router + recorder; {active}/20 active at the end; "
            + (f"{fifo}/5 hosts SCHED_FIFO" if realtime else "normal scheduling")
            + f"; plant process ({kernels} loop) {cpu.get('pct', float('nan')):.1f} % of a core"
            + _steal(out)
            + _faults_note(out),
        )
    ]
    if not realtime:
        serving = {k: v for k, v in rss.items() if k != "recorder"}
        serving.update(children)
        res.append(
            Result(
                "fleet_rss_mb",
                sum(serving.values()),
                "MB",
                target=500.0,
                note="peak RSS of every process serving the 20 sets: "
                + ", ".join(f"{k} {v:.0f}" for k, v in serving.items())
                + f"; plant loop {kernels}; recorder {rss.get('recorder', 0.0):.0f} (not counted)",
            )
        )
    return res


def bench_host_1khz(window_s: float = WINDOW_S) -> Result:
    ep = loopback_endpoint()
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as td, open_router([ep]):
        ff = _fleet_file(Path(td), "benchh1k", ep, 20, 20, "sim", 1000.0)
        run = Run(ff)
        try:
            out = _supervise(run, ep, window_s, rate_hz=20.0)
            sums = run.summaries()
        finally:
            run.close()
    pct, missed, ticks, active = _missed_pct(out, 50)
    (s,) = sums.values()
    j = s.get("jitter_us", {})
    c = s.get("cycle_us", {})
    return Result(
        "host_20x1khz_missed_deadline_pct",
        pct,
        "%",
        target=0.1,
        note=f"{missed} of {ticks} set ticks in {window_s:g} s; one host, 20 sets, sim backend, "
        f"1 kHz, State 20 Hz, {active}/20 active; host cycle jitter p99 "
        f"{j.get('p99', float('nan')):.0f} us; whole run {s.get('missed_deadlines')} of "
        f"{s.get('cycles')} cycles; cycle wall time p50 {c.get('p50', float('nan')):.0f} us, "
        f"p99 {c.get('p99', float('nan')):.0f} us, {c.get('over_period_pct', float('nan')):.2f} "
        f"% over 1 ms; load {load0:.1f} -> {os.getloadavg()[0]:.1f}" + _steal(out),
    )


def bench_fleet100(window_s: float = WINDOW_S) -> Result:
    ep = loopback_endpoint()
    with tempfile.TemporaryDirectory() as td, open_router([ep]):
        fleet = "benchh100"
        # the sim backend: sma-sim fleet couples its sets through the membrane, which has no
        # room for 25 clamps per edge (MembraneConfig refuses), so each host simulates its
        # own plants in process (membrane off)
        ff = _fleet_file(Path(td), fleet, ep, 100, 20, "sim", 100.0, state_rate_hz=10.0)
        run = Run(ff)
        try:
            out = _supervise(run, ep, window_s, rate_hz=10.0)
            run.summaries()
        finally:
            run.close()
    pct, missed, ticks, active = _missed_pct(out, 10)
    return Result(
        "fleet_100x100hz_missed_deadline_pct",
        pct,
        "%",
        target=0.1,
        note=f"{missed} of {ticks} ticks, {window_s:g} s; 100 sets in 5 hosts (sim backend, "
        f"plants in the hosts, membrane off) + router, State 10 Hz, {active}/100 active at end"
        + _steal(out)
        + _faults_note(out),
    )


def bench_restart(repeats: int = 3) -> Result:
    """SIGKILL a host under ``sma-supervisor run --launch``; time to all its sets re-armed."""
    from contract import wire
    from contract.session import open_session

    figures = []
    with tempfile.TemporaryDirectory() as td:
        ep = loopback_endpoint()
        fleet = "benchhrs"
        ff = _fleet_file(Path(td), fleet, ep, 20, 4, "sim", 100.0)
        plan = Path(td) / "plan.toml"
        plan.write_text(
            f'name = "restart"\nrate_hz = 10\nsets = 20\n[[phase]]\nname = "hold"\n'
            f'kind = "uniform"\ntension_n = 3.0\nduration_s = {90 + 15 * repeats}\n'
        )
        with open_router([ep]), open_session([ep], mode="client") as s:
            last: dict[int, tuple[float, str]] = {}
            s.declare_subscriber(
                wire.all_state_keys(fleet),
                lambda m: last.__setitem__(
                    int(str(m.key_expr).split("/")[3]),
                    (time.monotonic(), json.loads(m.payload.to_bytes())["mode"]),
                ),
            )
            sup = subprocess.Popen(
                [str(BIN / "sma-supervisor"), "run", str(plan), "--fleet", str(ff), "--launch",
                 "--no-live", "--json"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=td,
            )  # fmt: skip
            try:
                t0 = time.monotonic()
                while time.monotonic() - t0 < 240:
                    if len(last) == 20 and all(m == "active" for _, m in last.values()):
                        break
                    time.sleep(0.1)
                else:
                    raise RuntimeError("the fleet never became active")
                for k in range(repeats):
                    victim = f"Dev{2 + k % 4}"
                    pid = _find_host_pid(victim)
                    if pid is None:
                        raise RuntimeError(f"host {victim} not found")
                    sets = [i for i in range(20) if 1 + i // 4 == 2 + k % 4]
                    os.kill(pid, signal.SIGKILL)
                    t_kill = time.monotonic()
                    time.sleep(0.3)
                    while time.monotonic() - t_kill < 60:
                        if all(
                            last[i][0] > t_kill + 0.3 and last[i][1] == "active" for i in sets
                        ) and _find_host_pid(victim) not in (None, pid):
                            break
                        time.sleep(0.02)
                    figures.append(time.monotonic() - t_kill)
                    time.sleep(3.0)
            finally:
                sup.send_signal(signal.SIGINT)
                try:
                    sup.wait(30)
                except subprocess.TimeoutExpired:
                    sup.kill()
    return Result(
        "host_restart_rearmed_s",
        float(np.median(figures)),
        "s",
        target=3.0,
        note=f"SIGKILL one host of 5 (4 sets, sim backend) under `sma-supervisor run --launch`, "
        f"until all 4 sets are active again in State; runs {[round(x, 2) for x in figures]}",
    )


# ------------------------------------------------------------------ the flatness loop running

# the moving hot spot of the flatness bench: the demo's spot, moving one film width (0.5 m)
# per 10 minutes (the sun-angle rate); untold to the supervisor
FLAT_DISTURBANCE = (
    "moving-hot-spot,delta_t_k=25,center_m=0.08:0.05,radius_m=0.07,velocity_m_per_s=-0.000833:0"
)


def _own_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) of ``pid`` alone, without its children."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def _cpu_s(pid: int) -> float:
    """CPU seconds (user + system) of ``pid`` and its live descendants, from /proc."""
    tck = os.sysconf("SC_CLK_TCK")
    total, todo, seen = 0.0, [pid], set()
    while todo:
        p = todo.pop()
        if p in seen:
            continue
        seen.add(p)
        try:
            f = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
            total += (int(f[11]) + int(f[12])) / tck
            for t in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (t / "children").read_text().split()]
        except (OSError, IndexError, ValueError):
            continue
    return total


def _membrane_nice_args() -> list[str]:
    """``SMA_BENCH_MEMBRANE_NICE``: the membrane worker's niceness (default: the simulator's)."""
    v = os.environ.get("SMA_BENCH_MEMBRANE_NICE")
    return ["--membrane-nice", v] if v else []


def _sim_kernel_args() -> list[str]:
    """``SMA_BENCH_SIM_KERNELS``: ``sma-sim fleet --kernels`` (default auto: the ahead-of-time
    plant loop once built; ``numba`` for the A/B against the just-in-time one)."""
    v = os.environ.get("SMA_BENCH_SIM_KERNELS")
    return ["--kernels", v] if v else []


def _modes(snap: dict) -> str:
    from collections import Counter

    return ", ".join(f"{k} {v}" for k, v in Counter(v[2] for v in snap.values()).most_common())


def _flat_plan(tmp: Path, loop: bool, hold_s: float) -> Path:
    """A uniform start, then a ``flatness-feedback`` phase (or, for the reference run, a
    uniform phase at the same mean) far longer than the window: the bench stops the run."""
    second = (
        'kind = "flatness-feedback"\nmean_tension_n = 5.0\nmin_tension_n = 1.0\n'
        "max_tension_n = 6.0\n"
        if loop
        else 'kind = "uniform"\ntension_n = 5.0\n'
    )
    p = tmp / "plan.toml"
    p.write_text(
        'name = "flatbench"\nrate_hz = 20\nsets = 20\ninitial_tension_n = 3.0\n'
        "[limits]\ntension_min_n = 0.5\ntension_max_n = 8.0\nslew_n_per_s = 5.0\n"
        '[[phase]]\nname = "uniform-5"\nkind = "uniform"\nduration_s = 8.0\ntension_n = 5.0\n'
        f'[[phase]]\nname = "flat"\nduration_s = {hold_s:g}\n{second}'
    )
    return p


def bench_fleet20_flatness(loop: bool = True, window_s: float = WINDOW_S) -> Result:
    """The fleet of ``bench_fleet20`` (normal scheduling) with the membrane sensor at 1 Hz and
    a moving hot spot in ``sma-sim fleet``, driven by the real ``sma-supervisor run`` process
    whose plan phase is ``flatness-feedback``: the loop estimates and re-plans from the sensor
    frames in the supervisor while the window counts the sets' missed deadlines. ``loop=False``
    runs the same processes with a uniform phase instead (the reference). The window opens
    once the loop has handled its first frame; raises if it handled none in the window."""
    from collections import Counter

    from contract import wire
    from contract.session import open_session

    name = (
        "fleet_20x100hz_flatness_missed_deadline_pct"
        if loop
        else "fleet_20x100hz_flatness_off_missed_deadline_pct"
    )
    ep = loopback_endpoint()
    fleet = "benchhflat"
    lock = threading.Lock()
    last: dict[int, tuple] = {}
    events: list[tuple[float, str, dict]] = []

    on_state = _state_tracker(last, lock)

    def on_event(smp) -> None:
        try:
            m = wire.decode("supervisor_event", smp.payload.to_bytes())
        except wire.WireError:
            return
        with lock:
            events.append((time.monotonic(), m.kind, dict(m.detail)))

    def count(kind: str, t0: float, t1: float, action: str | None = None) -> int:
        with lock:
            return sum(
                1
                for t, k, d in events
                if k == kind and t0 <= t <= t1 and (action is None or d.get("action") == action)
            )

    with tempfile.TemporaryDirectory() as td, open_router([ep]), open_session([ep]) as ses:
        tdp = Path(td)
        ff = _fleet_file(tdp, fleet, ep, 20, 4, "zenoh-sim", 100.0)
        plan = _flat_plan(tdp, loop, hold_s=window_s + 600.0)
        ses.declare_subscriber(wire.all_state_keys(fleet), on_state)
        ses.declare_subscriber(wire.supervisor_event_key(fleet), on_event)
        to_safe: list[tuple[float, str]] = []

        def on_agent_event(smp) -> None:
            try:
                m = wire.decode_for_key(str(smp.key_expr), smp.payload.to_bytes())
            except wire.WireError:
                return
            if m.kind == "lifecycle" and m.detail.get("to") == "safe":
                with lock:
                    to_safe.append((time.monotonic(), str(m.detail.get("trigger", "?"))))

        ses.declare_subscriber(wire.all_event_keys(fleet), on_agent_event)
        run = Run(ff)
        _build_kernels()  # the plant process as fleet_rss_mb measures it (no numba)
        try:
            sim = run.start(
                [str(BIN / "sma-sim"), "fleet", "--fleet", fleet, "--sets", "20", "--connect",
                 ep, "--membrane-hz", "1.0", "--disturbance-schedule", FLAT_DISTURBANCE,
                 "--json", *_membrane_nice_args(), *_sim_kernel_args()]
            )  # fmt: skip
            rec = run.start(
                [str(BIN / "sma-logs"), "record", "-o", str(tdp / "rec.mcap"), "--fleet",
                 fleet, "--connect", ep, "--no-models"]
            )  # fmt: skip
            run.start_hosts()
            t_up = time.monotonic()
            while len(last) < 20:
                if time.monotonic() - t_up > 240:
                    raise RuntimeError(f"only sets {sorted(last)} came up")
                time.sleep(0.2)
            sup = subprocess.Popen(
                [str(BIN / "sma-supervisor"), "run", str(plan), "--fleet", str(ff),
                 "--no-live", "--json"],
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=td, env=run.env,
            )  # fmt: skip
            run.procs.append(sup)
            # the window opens 3 s into the second phase and, with the loop, after its first
            # frame (the loop's model loads from the disk cache or is built first)
            t_wait = time.monotonic()
            while True:
                if sup.poll() is not None:
                    raise RuntimeError(f"sma-supervisor run exited early: {sup.returncode}")
                with lock:
                    ph = [t for t, k, d in events if k == "phase" and d.get("index") == 1]
                    est = [t for t, k, _ in events if k == "flatness_estimate"]
                    failed = [d for _, k, d in events if k == "flatness_failed"]
                if failed:
                    raise RuntimeError(f"the flatness loop failed: {failed[0]}")
                if ph and time.monotonic() >= ph[0] + 3.0 and (est or not loop):
                    break
                if time.monotonic() - t_wait > 300:
                    raise RuntimeError(
                        "the flatness loop handled no sensor frame within 300 s"
                        if ph
                        else "the plan never reached its second phase"
                    )
                time.sleep(0.1)
            procs = {
                "hosts": [p.pid for p in run.hosts.values()],
                "sma-sim fleet (+ membrane worker)": [sim.pid],
                "recorder": [rec.pid],
                "sma-supervisor run": [sup.pid],
            }
            cpu0 = {k: sum(map(_cpu_s, v)) for k, v in procs.items()}
            steal0, t0 = _steal_ms(), time.monotonic()
            with lock:
                snap0 = dict(last)
            time.sleep(window_s)
            t1 = time.monotonic()
            with lock:
                snap1 = dict(last)
            cpu = {k: (sum(map(_cpu_s, v)) - cpu0[k]) / (t1 - t0) for k, v in procs.items()}
            steal1 = _steal_ms()
            sup.send_signal(signal.SIGINT)
            try:
                so, _ = sup.communicate(timeout=60)
                sup_out = json.loads(so.decode().strip().splitlines()[-1])
            except (subprocess.TimeoutExpired, ValueError, IndexError):
                sup_out = {}
            run.summaries()
        finally:
            run.close()
    out = {"snap0": snap0, "snap1": snap1, "steal0": steal0, "steal1": steal1}
    pct, missed, ticks, active = _missed_pct(out, 5)
    frames = count("flatness_estimate", t0, t1)
    decisions = count("flatness_decision", t0, t1)
    replans = count("flatness_decision", t0, t1, "replan")
    stalls = count("supervisor_stalled", t0, t1)
    with lock:
        why = Counter(k for t, k in to_safe if t0 <= t <= t1)
    n_safe = sum(why.values())
    per_host = {
        h: sum(snap1[s.id][1] - snap0[s.id][1] for s in m if s.id in snap0 and s.id in snap1)
        for h, m in run.fleet.hosts().items()
    }
    if loop and frames == 0:
        raise RuntimeError(
            f"the flatness loop handled no sensor frame in the {window_s:g} s window"
        )
    loop_note = (
        f"the loop in `sma-supervisor run` handled {frames} sensor frames, {decisions} "
        f"decisions, {replans} re-plans in the window"
        if loop
        else f"reference: uniform 5 N phase, no flatness loop ({frames} loop frames)"
    )
    return Result(
        name,
        pct,
        "%",
        target=0.01 if loop else None,
        note=f"{missed} of {ticks} ticks, {window_s:g} s window; 5 hosts x 4 sets (zenoh-sim) + "
        "sma-sim fleet (membrane 1 Hz, sensor, moving hot spot) + router + recorder + "
        f"`sma-supervisor run` (20 Hz); {loop_note}; {active}/20 active at the end "
        f"({_modes(snap1)}; {n_safe} set transitions to safe {dict(why)}, {stalls} supervisor "
        f"stalls in the window); missed per host {per_host}; "
        "CPU % of one core in the window: "
        + ", ".join(f"{k} {100 * v:.0f}" for k, v in cpu.items())
        + f"; supervisor late ticks {sup_out.get('late_ticks')}"
        + (f"; membrane worker nice +{nice[1]}" if (nice := _membrane_nice_args()) else "")
        + _steal(out)
        + _faults_note(out),
    )


def _find_host_pid(name: str) -> int | None:
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"host" in cmd and b"--name" in cmd:
            i = cmd.index(b"--name")
            if i + 1 < len(cmd) and cmd[i + 1] == name.encode():
                return int(d.name)
    return None


def run() -> list[Result]:
    def want(prefix: str) -> bool:
        return not ONLY or any(prefix.startswith(o) or o in prefix for o in ONLY)

    out: list[Result] = []
    if want("setpoint_fanout"):
        out += bench_fanout()
    if want("fleet_20x100hz_normal"):
        out += bench_fleet20(realtime=False)
    if want("fleet_20x100hz_rt"):
        out += bench_fleet20(realtime=True)
    if want("fleet_20x100hz_flatness_missed"):
        out.append(bench_fleet20_flatness(loop=True))
    if want("fleet_20x100hz_flatness_off"):
        out.append(bench_fleet20_flatness(loop=False))
    if want("host_20x1khz"):
        out.append(bench_host_1khz())
    if want("fleet_100x100hz"):
        out.append(bench_fleet100())
    if want("host_restart"):
        out.append(bench_restart())
    return out
