"""Soak run (``make soak``): 20 agents at 100 Hz, the recorder and a cycling plan for N minutes.

Measures the resident memory growth of every process (router, supervisor, recorder, agents)
between the end of warm-up and the end of the run (bound: :data:`RSS_BOUND_MB` per process),
the State messages missing from the recording (gaps in each agent's ``seq``; the agents'
own ``state_dropped`` counters say how many never left the agent, the rest were lost on the
way), and the agents' missed deadlines (their exit summaries). The agents publish State every
tick (100 Hz, ``SOAK_STATE_HZ``) and run their loops with ``realtime = true`` (SCHED_FIFO
where permitted; ``SOAK_REALTIME=0`` turns it off). Merges ``soak_rss_growth_mb`` (largest
growth of any one process), ``soak_missed_messages``, ``soak_missed_deadlines`` and
``soak_missed_deadline_pct`` into ``.bench/results.json``.

    python -m bench.soak                 # 10 minutes
    SOAK_MINUTES=1 python -m bench.soak  # or --minutes 1
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

from contract.net import loopback_endpoint

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
RESULTS = REPO / ".bench" / "results.json"
FLEET = "soak"
# stated bound on any one process's RSS growth from the end of warm-up to the end of the run
RSS_BOUND_MB = 25.0
STATE_HZ = float(os.environ.get("SOAK_STATE_HZ", "100"))
REALTIME = os.environ.get("SOAK_REALTIME", "1") != "0"


def _plan(path: Path, n_sets: int, minutes: float) -> None:
    """Phases of 60 s (uniform, step, sine, ramp, table) repeated to fill the run."""
    cycle = [
        'kind = "uniform"\nduration_s = 60\ntension_n = 6.0',
        'kind = "step"\nduration_s = 60\nat_s = 5\nto_n = 8.0',
        'kind = "sine"\nduration_s = 60\noffset_n = 6.0\namplitude_n = 1.5\nfreq_hz = 0.05\n'
        "phase_step_rad = 0.3",
        'kind = "ramp"\nduration_s = 60\nfrom_n = 8.0\nto_n = 4.0',
        'kind = "table"\nduration_s = 60\ntensions_n = ['
        + ", ".join(f"{5.0 + 0.1 * i:.1f}" for i in range(n_sets))
        + "]",
    ]
    n = max(1, round(minutes))
    phases = [cycle[k % len(cycle)] for k in range(n)]
    scale = minutes * 60.0 / (60.0 * n)
    text = (f'name = "soak"\nrate_hz = 10\nsets = {n_sets}\ninitial_tension_n = 4.0\n'
            "[limits]\ntension_min_n = 0.5\ntension_max_n = 12.0\nslew_n_per_s = 5.0\n")  # fmt: skip
    for ph in phases:
        ph = ph.replace("duration_s = 60", f"duration_s = {60 * scale:g}")
        text += f"[[phase]]\n{ph}\n"
    path.write_text(text)


def _fleet(path: Path, n_sets: int, ep: str) -> None:
    lines = [f'fleet = "{FLEET}"', "[zenoh]", f'connect = ["{ep}"]', 'mode = "client"', "insecure = true",
             "[defaults]", 'daq = "sim"', 'controller = "pi"', "rate_hz = 100",
             f"state_rate_hz = {STATE_HZ:g}", f"realtime = {'true' if REALTIME else 'false'}",
             "limits = { u_min_v = 1.0, u_max_v = 7.0, tension_min_n = 0.0, tension_max_n = 15.0 }"]  # fmt: skip
    for i in range(n_sets):
        lines += ["[[set]]", f"id = {i}"]
    path.write_text("\n".join(lines) + "\n")


def _start(argv: list[str], log: Path) -> subprocess.Popen:
    exe = BIN / argv[0]
    return subprocess.Popen(
        [str(exe) if exe.exists() else argv[0], *argv[1:]],
        stdout=open(log, "wb"),
        stderr=subprocess.STDOUT,
        cwd=REPO,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        start_new_session=True,
    )


def _rss_mb(p: subprocess.Popen) -> float | None:
    try:
        return psutil.Process(p.pid).memory_info().rss / 2**20
    except psutil.Error:
        return None


def _stop(p: subprocess.Popen, timeout_s: float = 20.0) -> None:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def missed_in_recording(path: Path) -> tuple[int, int]:
    """(State messages recorded, State messages missing by seq gaps), over every agent."""
    from logs.reader import iter_messages

    last: dict[str, int] = {}
    n = missed = 0
    for m in iter_messages(path, allow_truncated=True):
        if not m.topic.endswith("/state"):
            continue
        seq = json.loads(m.data)["seq"]
        n += 1
        if m.topic in last and seq > last[m.topic] + 1:
            missed += seq - last[m.topic] - 1
        last[m.topic] = max(seq, last.get(m.topic, -1))
    return n, missed


def soak(minutes: float, n_agents: int = 20, out_dir: Path | None = None) -> dict:
    from rich.progress import Progress

    tmp = Path(out_dir or tempfile.mkdtemp(prefix="sma-soak-"))
    tmp.mkdir(parents=True, exist_ok=True)
    ep = loopback_endpoint()
    _fleet(tmp / "fleet.toml", n_agents, ep)
    _plan(tmp / "plan.toml", n_agents, minutes)
    procs: dict[str, subprocess.Popen] = {}
    procs["router"] = _start(["sma-supervisor", "router", "--listen", ep], tmp / "router.log")
    time.sleep(1.0)
    for i in range(n_agents):
        procs[f"agent{i}"] = _start(
            ["sma-agent", "run", "--config", str(tmp / "fleet.toml"), "--set-id", str(i),
             "--json"], tmp / f"agent{i}.log",
        )  # fmt: skip
    rec_path = tmp / "soak.mcap"
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline:
            ready = sum("ready in" in (tmp / f"agent{i}.log").read_text(errors="replace")
                        for i in range(n_agents))  # fmt: skip
            if ready == n_agents:
                break
            time.sleep(0.5)
        else:
            raise RuntimeError(f"only {ready}/{n_agents} agents ready after 180 s (see {tmp})")
        procs["recorder"] = _start(
            ["sma-logs", "record", "-o", str(rec_path), "--fleet", FLEET, "--connect", ep,
             "--no-models"], tmp / "recorder.log",
        )  # fmt: skip
        time.sleep(2.0)
        procs["supervisor"] = _start(
            ["sma-supervisor", "run", str(tmp / "plan.toml"), "--fleet", str(tmp / "fleet.toml"),
             "--arm", "--no-live", "--json"], tmp / "supervisor.log",
        )  # fmt: skip
        warm_s = min(60.0, 0.1 * minutes * 60)
        total_s = minutes * 60.0
        rss0: dict[str, float] = {}
        peak: dict[str, float] = {}
        t0 = time.monotonic()
        with Progress(transient=True) as prog:
            task = prog.add_task(f"soak {minutes:g} min, {n_agents} agents", total=total_s)
            while (el := time.monotonic() - t0) < total_s and procs["supervisor"].poll() is None:
                if el >= warm_s and not rss0:
                    rss0 = {k: r for k, p in procs.items() if (r := _rss_mb(p)) is not None}
                for k, p in procs.items():
                    r = _rss_mb(p)
                    if r is not None:
                        peak[k] = max(peak.get(k, 0.0), r)
                prog.update(task, completed=el)
                time.sleep(1.0)
        rss1 = {k: r for k, p in procs.items() if (r := _rss_mb(p)) is not None}
        growth = {k: rss1[k] - rss0[k] for k in rss0 if k in rss1}
        crashed = [k for k, p in procs.items() if p.poll() not in (None, 0)]
    finally:
        for k in ("supervisor", "recorder"):
            if k in procs:
                _stop(procs[k])
        for k, p in procs.items():
            if k.startswith("agent"):
                _stop(p)
        _stop(procs["router"])
    missed_deadlines = 0
    ticks = 0
    published = dropped = 0
    realtime: dict[str, int] = {}
    for i in range(n_agents):
        for line in (tmp / f"agent{i}.log").read_text(errors="replace").splitlines():
            if line.startswith("{") and '"missed_deadlines"' in line:
                d = json.loads(line)
                missed_deadlines += d["missed_deadlines"]
                ticks += d["ticks"]
                published += d.get("state_published", 0)
                dropped += d.get("state_dropped", 0)
                rt = d.get("realtime", "?")
                realtime[rt] = realtime.get(rt, 0) + 1
    n_rec, missed = missed_in_recording(rec_path)
    worst = max(growth, key=growth.get) if growth else None
    return {
        "soak_minutes": minutes,
        "soak_agents": n_agents,
        "soak_rss_growth_mb": round(max(growth.values()), 2) if growth else None,
        "soak_rss_growth_worst": worst,
        "soak_rss_growth_by_process_mb": {k: round(v, 2) for k, v in sorted(growth.items())},
        "soak_rss_peak_mb": {k: round(v, 1) for k, v in sorted(peak.items())},
        "soak_state_messages_recorded": n_rec,
        "soak_rss_bound_mb": RSS_BOUND_MB,
        "soak_rss_within_bound": bool(growth) and max(growth.values()) <= RSS_BOUND_MB,
        "soak_state_published": published,
        "soak_state_dropped_in_agents": dropped,
        "soak_missed_messages": missed,
        "soak_missed_deadlines": missed_deadlines,
        "soak_ticks": ticks,
        "soak_missed_deadline_pct": round(100.0 * missed_deadlines / max(ticks, 1), 4),
        "soak_state_hz": STATE_HZ,
        "soak_agents_realtime": realtime,
        "soak_crashed": crashed,
        "soak_dir": str(tmp),
    }


def merge_results(figures: dict) -> None:
    """Merge the scalar soak figures into .bench/results.json (other keys untouched)."""
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    try:
        cur = json.loads(RESULTS.read_text())
    except (OSError, ValueError):
        cur = {}
    for k in ("soak_rss_growth_mb", "soak_missed_messages", "soak_missed_deadlines",
              "soak_missed_deadline_pct", "soak_minutes"):  # fmt: skip
        if figures.get(k) is not None:
            cur[k] = figures[k]
    tmp = RESULTS.with_suffix(".tmp")
    tmp.write_text(json.dumps(cur, indent=2, sort_keys=True) + "\n")
    tmp.replace(RESULTS)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=float(os.environ.get("SOAK_MINUTES", 10)))
    ap.add_argument("--agents", type=int, default=int(os.environ.get("SOAK_AGENTS", 20)))
    ap.add_argument("--keep", action="store_true", help="Keep the run directory (logs, MCAP).")
    a = ap.parse_args()
    if a.minutes <= 0 or a.agents < 1:
        sys.exit("soak: --minutes must be > 0 and --agents >= 1")
    fig = soak(a.minutes, a.agents)
    merge_results(fig)
    print(json.dumps({k: v for k, v in fig.items() if k != "soak_dir"}, indent=2))
    if not a.keep:
        shutil.rmtree(fig["soak_dir"], ignore_errors=True)
    else:
        print(f"run directory: {fig['soak_dir']}")


if __name__ == "__main__":
    main()
