"""Logs benchmarks: recorder throughput and loss through zenoh, MCAP -> rerun conversion.

- ``recorder_msgs_per_s``: one publisher process sends State messages as fast as it can
  (reliable, CongestionControl.BLOCK) through a router to an ``sma-logs record`` process;
  messages written / time from first to last receive. Zero loss is checked (the figure is
  reported as 0 if any message is missing).
- ``recorder_loss_20x1khz``: 20 sets at 1 kHz (two publisher processes of 10 sets, default
  congestion control DROP as agents use for state) for LOGS_BENCH_LOSS_S seconds (default 60);
  published minus recorded.
- ``view_convert_s_20x1h``: ``sma-logs view --save`` of 20 sets x LOGS_BENCH_HOURS hours at
  100 Hz (default 1 h: 7.2 M State messages); the file is generated once into .bench/.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import Result

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parent.parent


def _port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _router(ep: str):
    import zenoh

    from actuator_agent.zsession import ZenohSettings, make_config

    return zenoh.open(make_config(ZenohSettings(mode="router", connect=[], listen=[ep])))


def _start_recorder(ep: str, out: Path, log: Path) -> subprocess.Popen:
    f = open(log, "wb")  # noqa: SIM115 - lives as long as the process
    p = subprocess.Popen(
        [
            str(BIN / "sma-logs"),
            "record",
            "-o",
            str(out),
            "--fleet",
            "demo",
            "--connect",
            ep,
            "--no-models",
        ],
        stdout=f,
        stderr=subprocess.STDOUT,
        cwd=REPO,
        start_new_session=True,
    )
    deadline = time.monotonic() + 60
    while "recording" not in log.read_text(errors="replace"):
        if p.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"recorder did not start: {log.read_text(errors='replace')}")
        time.sleep(0.05)
    return p


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        os.kill(p.pid, signal.SIGINT)
        try:
            p.wait(timeout=120)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def _publish(ep: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "logs.synth", "publish", "--connect", ep, *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        cwd=REPO,
        start_new_session=True,
    )


def _result(p: subprocess.Popen) -> dict:
    out, _ = p.communicate(timeout=600)
    lines = [ln for ln in out.decode(errors="replace").splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        raise RuntimeError(f"publisher failed: {out[-2000:]!r}")
    return json.loads(lines[-1])


def recorder_throughput(n: int = 300_000) -> Result:
    from logs.reader import walk

    with tempfile.TemporaryDirectory() as d:
        ep = f"tcp/127.0.0.1:{_port()}"
        out = Path(d) / "tp.mcap"
        with _router(ep):
            rec = _start_recorder(ep, out, Path(d) / "rec.log")
            try:
                sent = _result(_publish(ep, "--burst", str(n), "--sets", "1"))
                time.sleep(1.0)
            finally:
                _stop(rec)
        lt_min, lt_max, count = [None], [None], [0]

        def on_batch(s, b) -> None:
            count[0] += len(b)
            lo, hi = int(b.log_time.min()), int(b.log_time.max())
            lt_min[0] = lo if lt_min[0] is None else min(lt_min[0], lo)
            lt_max[0] = hi if lt_max[0] is None else max(lt_max[0], hi)

        walk(out, on_batch)
    span = (lt_max[0] - lt_min[0]) / 1e9
    lost = sent["published"] - count[0]
    rate = count[0] / span if span > 0 and lost == 0 else 0.0
    return Result(
        "recorder_msgs_per_s",
        rate,
        "msg/s",
        target=50_000,
        better="higher",
        note=f"{count[0]} of {sent['published']} recorded in {span:.2f} s; "
        f"publisher {sent['published'] / sent['elapsed_s']:.0f} msg/s; lost {lost}",
    )


def recorder_loss(duration_s: float) -> Result:
    from logs.reader import summarize

    with tempfile.TemporaryDirectory() as d:
        ep = f"tcp/127.0.0.1:{_port()}"
        out = Path(d) / "loss.mcap"
        with _router(ep):
            rec = _start_recorder(ep, out, Path(d) / "rec.log")
            try:
                pubs = [
                    _publish(
                        ep,
                        "--sets",
                        "10",
                        "--set-offset",
                        str(o),
                        "--rate-hz",
                        "1000",
                        "--duration",
                        str(duration_s),
                        "--congestion",
                        "drop",
                    )
                    for o in (0, 10)
                ]
                sent = [_result(p) for p in pubs]
                time.sleep(1.0)
            finally:
                _stop(rec)
        s = summarize(out)
    published = sum(x["published"] for x in sent)
    lost = published - s.message_count
    return Result(
        "recorder_loss_20x1khz",
        float(lost),
        "msgs",
        target=0,
        better="lower",
        note=f"{published} published in {duration_s:g} s, {s.message_count} recorded",
    )


def view_convert(hours: float) -> Result:
    from logs import synth

    cache = REPO / ".bench" / f"logs_20x{hours:g}h.mcap"
    if not cache.exists():
        cache.parent.mkdir(exist_ok=True)
        tmp = cache.with_suffix(".part")
        synth.write_mcap(
            tmp, synth.SynthConfig(sets=20, duration_s=hours * 3600.0, membrane_hz=1.0)
        )
        tmp.replace(cache)
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "v.rrd"
        # warm the numba cache first (compilation is not conversion time)
        subprocess.run(
            [sys.executable, "-c", "from logs import json_kernels as j; j.warm()"],
            cwd=REPO,
            check=True,
        )
        t0 = time.perf_counter()
        r = subprocess.run(
            [str(BIN / "sma-logs"), "view", str(cache), "--save", str(out)],
            cwd=REPO,
            capture_output=True,
            text=True,
        )
        dt = time.perf_counter() - t0
        if r.returncode != 0:
            raise RuntimeError(r.stdout + r.stderr)
        size = out.stat().st_size
    return Result(
        "view_convert_s_20x1h",
        dt,
        "s",
        target=20.0 * hours,
        better="lower",
        note=f"{hours:g} h, {cache.stat().st_size / 1e6:.0f} MB MCAP -> "
        f"{size / 1e6:.0f} MB rrd; {r.stderr.strip().splitlines()[-1][:120]}",
    )


def run() -> list[Result]:
    loss_s = float(os.environ.get("LOGS_BENCH_LOSS_S", "60"))
    hours = float(os.environ.get("LOGS_BENCH_HOURS", "1"))
    return [recorder_throughput(), recorder_loss(loss_s), view_convert(hours)]
