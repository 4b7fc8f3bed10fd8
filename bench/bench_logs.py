"""Logs benchmarks: recorder throughput and loss through zenoh, MCAP -> rerun conversion.

- ``recorder_msgs_per_s``: two publisher processes send State messages as fast as they can
  (reliable, CongestionControl.BLOCK, one key each) through a router to an ``sma-logs record``
  process whose telemetry FIFO holds them back when the writer falls behind; messages
  written / time while all publishers were being received, 0 if any is missing.
- ``recorder_ring_paced_msgs_per_s``: the deployed recorder (telemetry ring), paced
  publishers up a ladder of rates; the rate written on the highest rung with 0 lost.
- ``recorder_loss_20x1khz``: 20 sets at 1 kHz (two publisher processes of 10 sets) for
  LOGS_BENCH_LOSS_S seconds (default 60), published minus recorded, end to end. The
  publishers send like agents send State (reliable, CongestionControl.DROP, see
  actuator_agent/runtime/node.py for why not BLOCK), so anything zenoh discards anywhere on the way
  counts as lost. A FIFO subscriber inside the
  router process counts what reached the router: ``recorder_loss_20x1khz_after_router`` is
  that minus recorded (the router->recorder link and the recorder itself).
- ``view_convert_s_20x1h``: ``sma-logs view --save`` of 20 sets x LOGS_BENCH_HOURS hours at
  100 Hz (default 1 h: 7.2 M State messages); the file is generated once into .bench/.

Why logs/json_kernels.py stays for the bulk State path (issue 14, measured 2026-12-18 on the
shared 2-core host, load average ~17, 20 sets x 180 s = 360k States, ``columns.load`` of the
view's fields, median of 3): msgspec decoding into row Structs derived from the wire types
(one call per payload) plus numpy gathering cost 1.53 s CPU (4.3 us/row), the numba kernel
0.97 s CPU (2.7 us/row), and the kernel runs GIL-free in 4 reader threads while msgspec
serialises on the GIL; scaled to 7.2 M rows msgspec alone would take most of the 15 s budget
before any rerun conversion. The recorder and every per-message decoder use msgspec.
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
from contract.net import loopback_endpoint

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parent.parent


def _router(ep: str):
    from contract.session import open_router

    return open_router([ep])


class _RouterCount:
    """Counts every sample the router receives on ``sma/demo/**`` (FIFO handler + a thread).

    Local delivery inside the router process is never subject to congestion control, so this
    is what reached the network, against which the recording is compared.
    """

    def __init__(self, router) -> None:
        import threading

        import zenoh

        from contract import wire

        self.count = 0
        self._stop = threading.Event()
        self._sub = router.declare_subscriber(
            wire.all_keys("demo"), zenoh.handlers.FifoChannel(1 << 20)
        )
        self._h = self._sub.handler
        self._t = threading.Thread(target=self._run, name="router-count", daemon=True)
        self._t.start()

    def _run(self) -> None:
        h = self._h
        while True:
            try:
                smp = h.try_recv()
            except Exception:  # undeclared and empty
                return
            if smp is None:
                if self._stop.is_set():
                    return
                time.sleep(0.002)
                continue
            self.count += 1

    def close(self) -> int:
        self._stop.set()
        self._t.join(30)
        self._sub.undeclare()
        return self.count


def _start_recorder(ep: str, out: Path, log: Path, *extra: str) -> subprocess.Popen:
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
            *extra,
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


def _throughput_step(
    n: int, rate: float, publishers: int, recorder_args: tuple[str, ...] = ()
) -> dict:
    """``publishers`` processes send ``n`` State messages in total (reliable,
    CongestionControl.BLOCK, one key each) to one recorder, at ``rate`` msg/s in total or,
    with 0, as fast as they can; what the recorder wrote."""
    import numpy as np

    from logs.reader import walk

    per_pub = n // publishers
    with tempfile.TemporaryDirectory() as d:
        ep = loopback_endpoint()
        out = Path(d) / "tp.mcap"
        with _router(ep):
            rec = _start_recorder(ep, out, Path(d) / "rec.log", *recorder_args)
            try:
                procs = [
                    _publish(
                        ep,
                        "--burst",
                        str(per_pub),
                        "--burst-rate",
                        str(rate / publishers),
                        "--sets",
                        "1",
                        "--set-offset",
                        str(i),
                    )
                    for i in range(publishers)
                ]
                sent = [_result(p) for p in procs]
                time.sleep(1.0)
            finally:
                _stop(rec)
        rec_log = (Path(d) / "rec.log").read_text(errors="replace").strip().splitlines()
        times: dict[int, list[np.ndarray]] = {}

        def on_batch(s, b) -> None:
            for cid in np.unique(b.channel_id).tolist():
                times.setdefault(cid, []).append(b.log_time[b.channel_id == cid])

        walk(out, on_batch)
    per_chan = [np.concatenate(v) for v in times.values()]
    count = sum(int(t.shape[0]) for t in per_chan)
    published = sum(x["published"] for x in sent)
    offered = sum(x["published"] / x["elapsed_s"] for x in sent)
    recorded_rate, span = 0.0, 0.0
    if len(per_chan) == publishers:
        lo = max(int(t.min()) for t in per_chan)
        hi = min(int(t.max()) for t in per_chan)
        span = (hi - lo) / 1e9
        inside = sum(int(((t >= lo) & (t <= hi)).sum()) for t in per_chan)
        if span > 0:
            recorded_rate = inside / span
    return {
        "asked": rate,
        "offered": offered,
        "recorded_rate": recorded_rate,
        "span_s": span,
        "published": published,
        "recorded": count,
        "lost": published - count,
        "recorder_said": rec_log[-1] if rec_log else "",
    }


def recorder_throughput(n: int = 1_000_000, publishers: int = 2) -> Result:
    """The writer's capacity with 0 lost: what the recorder writes when it sets the pace.

    ``publishers`` processes (one alone is slower than the recorder) send ``n`` States as
    fast as they can, CongestionControl.BLOCK, to a recorder whose telemetry subscriber is
    a FIFO (``--rx backpressure``): when the writer falls behind, zenoh's receive path
    waits and the publishers are held back, so the rate is the writer's and nothing may be
    missing. (The deployed recorder keeps telemetry in a ring instead, so a slow writer never
    stalls the router; :func:`recorder_ring_paced` measures that one.) The rate is counted
    over the window where all publishers were being received (from the latest first message
    to the earliest last one); any loss reports 0.
    """
    st = _throughput_step(n, 0.0, publishers, ("--rx", "backpressure"))
    rate = st["recorded_rate"] if st["lost"] == 0 else 0.0
    return Result(
        "recorder_msgs_per_s",
        rate,
        "msg/s",
        target=100_000,  # issue 14
        better="higher",
        note=f"{st['recorded']} of {st['published']} recorded from {publishers} publishers "
        f"(back-pressured); all active for {st['span_s']:.2f} s; lost {st['lost']}",
    )


def recorder_ring_paced(
    rates: tuple[float, ...] = (20_000, 40_000, 60_000, 80_000, 100_000),
    seconds: float = 3.0,
    publishers: int = 2,
) -> Result:
    """Highest paced State rate the deployed recorder (telemetry ring) writes with 0 lost.

    ``publishers`` processes send paced streams, rate by rate up the ladder until one loses
    anything; the figure is the rate written (as in :func:`recorder_throughput`) on the
    highest rung with 0 lost. On a 2-core host the paced publishers and the router use most
    of the machine themselves (their CPU is in the note of bench/NOTES.md), so this is a
    figure of the whole loopback fleet, not of the writer.
    """
    best: dict | None = None
    steps = []
    for rate in rates:
        st = _throughput_step(int(rate * seconds), rate, publishers)
        steps.append(st)
        print(
            f"[bench] ring recorder at {rate:.0f} msg/s: offered {st['offered']:.0f}, "
            f"recorded {st['recorded_rate']:.0f} msg/s, lost {st['lost']} of {st['published']}",
            flush=True,
        )
        if st["lost"] != 0:
            break
        best = st
    ladder = ", ".join(
        f"{s['asked'] / 1000:.0f}k: offered {s['offered'] / 1000:.1f}k lost {s['lost']}"
        for s in steps
    )
    return Result(
        "recorder_ring_paced_msgs_per_s",
        best["recorded_rate"] if best else 0.0,
        "msg/s",
        better="higher",
        note=f"highest paced rung with 0 lost, {publishers} publishers x {seconds:g} s; "
        f"ladder: {ladder}",
    )


def recorder_loss(duration_s: float) -> list[Result]:
    from logs.reader import summarize

    with tempfile.TemporaryDirectory() as d:
        ep = loopback_endpoint()
        out = Path(d) / "loss.mcap"
        with _router(ep) as router:
            counter = _RouterCount(router)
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
                reached = counter.close()
        s = summarize(out)
    published = sum(x["published"] for x in sent)
    offered = sum(x["published"] / x["elapsed_s"] for x in sent)
    note = (
        f"{published} published in {duration_s:g} s (offered {offered:.0f} msg/s, DROP as "
        f"agents send State), {reached} reached the router, {s.message_count} recorded"
    )
    return [
        Result(
            "recorder_loss_20x1khz",
            float(published - s.message_count),
            "msgs",
            target=0,
            better="lower",
            note=note,
        ),
        Result(
            "recorder_loss_20x1khz_after_router",
            float(reached - s.message_count),
            "msgs",
            better="lower",
            note="reached the router minus recorded",
        ),
    ]


def view_convert(hours: float, runs: int = 3) -> Result:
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
        times = []
        for _ in range(runs):
            out.unlink(missing_ok=True)
            t0 = time.perf_counter()
            r = subprocess.run(
                [str(BIN / "sma-logs"), "view", str(cache), "--save", str(out)],
                cwd=REPO,
                capture_output=True,
                text=True,
            )
            times.append(time.perf_counter() - t0)
            if r.returncode != 0:
                raise RuntimeError(r.stdout + r.stderr)
        size = out.stat().st_size
    dt = sorted(times)[len(times) // 2]
    return Result(
        "view_convert_s_20x1h",
        dt,
        "s",
        target=15.0 * hours,  # issue 14
        better="lower",
        note=f"median of {runs} ({', '.join(f'{x:.2f}' for x in times)} s); {hours:g} h, "
        f"{cache.stat().st_size / 1e6:.0f} MB MCAP -> {size / 1e6:.0f} MB rrd; "
        f"{r.stderr.strip().splitlines()[-1][:120]}",
    )


def run() -> list[Result]:
    loss_s = float(os.environ.get("LOGS_BENCH_LOSS_S", "60"))
    hours = float(os.environ.get("LOGS_BENCH_HOURS", "1"))
    return [
        recorder_throughput_median(),
        recorder_ring_paced(),
        *recorder_loss(loss_s),
        view_convert(hours),
    ]


def recorder_throughput_median(runs: int = 3) -> Result:
    """Median of ``runs`` throughput runs (a single 6 s run is at the mercy of whatever else
    the host does, e.g. writing back the previous run's files); any loss in any run reports
    0, as in :func:`recorder_throughput`."""
    rs = sorted((recorder_throughput() for _ in range(runs)), key=lambda r: r.value)
    mid = rs[len(rs) // 2]
    value = 0.0 if rs[0].value == 0.0 else mid.value
    runs_txt = ", ".join(f"{r.value / 1e3:.1f}k" for r in rs)
    note = f"median of {runs} runs ({runs_txt} msg/s); median run: {mid.note}"
    return Result(mid.name, value, mid.unit, mid.target, mid.better, note)
