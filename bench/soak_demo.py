"""The demo on a busy machine (``make soak-demo``): ``sma-supervisor demo`` while one competing
CPU-bound process takes one core for the whole run (a lab PC with a notebook open).

Reports, as JSON and merged into ``.bench/results.json`` (``demo_load_*`` keys):

- ``demo_load_completed``: the demo printed "plan completed" and exited 0;
- ``demo_load_events_lost``: supervisor and agent events missing from the recording, by
  sequence gaps (logs.report.events_lost; the target is 0), and ``demo_load_state_lost``;
- ``demo_load_recorder_max_lag_s`` and ``demo_load_recorder_lag_over_1s_s``: the recorder's
  writer lag (its status file / the file's metadata; the target is <= 1 s throughout);
- ``demo_load_wall_s``, and the hog's share of the run (it must have really competed).

    python -m bench.soak_demo                   # the full demo (about 2.5 minutes)
    python -m bench.soak_demo --short           # the demo's --short plan, a quick check
    python -m bench.soak_demo --keep            # keep the output folder

The hog is stopped by its PID in every case; the demo stops its own children.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
RESULTS = REPO / ".bench" / "results.json"


def _hog(stop_at: float) -> None:
    """One core busy until ``stop_at`` (monotonic) or until killed."""
    x = 0
    while time.monotonic() < stop_at:
        for _ in range(100_000):
            x += 1


def run(short: bool, out: Path, timeout_s: float) -> dict:
    hog = mp.get_context("spawn").Process(target=_hog, args=(time.monotonic() + timeout_s,))
    hog.start()
    t0 = time.monotonic()
    cmd = [str(BIN / "sma-supervisor"), "demo", "--no-live", "--out", str(out)]
    if short:
        cmd.append("--short")
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, cwd=REPO)
        rc, text = p.returncode, p.stdout + p.stderr
    except subprocess.TimeoutExpired as e:
        rc, text = -1, f"timeout after {timeout_s:.0f} s\n{e.stdout or ''}{e.stderr or ''}"
    finally:
        wall = time.monotonic() - t0
        hog_cpu = _cpu_s(hog.pid)
        if hog.is_alive():
            os.kill(hog.pid, signal.SIGTERM)
        hog.join(5)
    (out / "demo_console.txt").write_text(text)
    fig: dict = {
        "demo_load_completed": rc == 0 and "plan completed" in text,
        "demo_load_exit_code": rc,
        "demo_load_wall_s": round(wall, 1),
        "demo_load_hog_core_share": None if hog_cpu is None else round(hog_cpu / wall, 2),
        "demo_load_short": short,
        "demo_load_dir": str(out),
    }
    if not fig["demo_load_completed"]:  # why: the plan line or the last error
        why = [ln for ln in text.splitlines() if "plan NOT" in ln or ln.startswith("error:")]
        fig["demo_load_failure"] = (why or text.strip().splitlines()[-1:] or ["?"])[-1][:300]
    mcap = out / "demo.mcap"
    if mcap.exists():
        from logs import columns
        from logs.reader import summarize
        from logs.report import events_lost

        lost = events_lost(
            columns.load(mcap, types=("event", "supervisor_event", "state"),
                         fields={"state": ("t_ns", "seq")})
        )  # fmt: skip
        fig["demo_load_events_lost"] = lost["supervisor_events"] + lost["agent_events"]
        fig["demo_load_supervisor_events_lost"] = lost["supervisor_events"]
        fig["demo_load_agent_events_lost"] = lost["agent_events"]
        fig["demo_load_state_lost"] = lost["state"]
        st = summarize(mcap).recorder_stats() or {}
        fig["demo_load_recorder_max_lag_s"] = st.get("max_lag_s")
        fig["demo_load_recorder_lag_over_1s_s"] = st.get("lag_over_warn_s")
        fig["demo_load_recorder_decimated"] = st.get("decimated")
    return fig


def _cpu_s(pid: int) -> float | None:
    """CPU seconds a process used so far (from /proc; None if gone)."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


def merge_results(fig: dict) -> None:
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    try:
        cur = json.loads(RESULTS.read_text())
    except (OSError, ValueError):
        cur = {}
    skip = ("demo_load_dir", "demo_load_failure")
    cur.update({k: v for k, v in fig.items() if k not in skip and v is not None})
    tmp = RESULTS.with_suffix(".tmp")
    tmp.write_text(json.dumps(cur, indent=2, sort_keys=True) + "\n")
    tmp.replace(RESULTS)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--short", action="store_true", help="The demo's --short plan.")
    ap.add_argument("--keep", action="store_true", help="Keep the output folder.")
    ap.add_argument("--timeout", type=float, default=1200.0, help="Give up after S seconds.")
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="soak_demo_"))
    fig = run(a.short, tmp, a.timeout)
    merge_results(fig)
    print(json.dumps(fig, indent=2))
    if not a.keep:
        import shutil

        shutil.rmtree(tmp, ignore_errors=True)
    ok = fig["demo_load_completed"] and fig.get("demo_load_events_lost") == 0
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
