"""What the operator reads on the console: event bursts folded, the recorder's lag, the
demo's closing summary.

The runner reports every lost/found transition and every hold/resume as one line; on a busy
host a stall trips many sets at once and that made ~150 lines. :class:`BurstFolder` keeps
those lines while they come less than ``window_s`` apart and prints one line per burst.
"""

from __future__ import annotations

import json
import re
import threading
from collections.abc import Callable
from pathlib import Path

_DOWN = re.compile(r"^sets \[([\d, ]*)\] down: (.*)$")
_BACK = re.compile(r"^sets \[([\d, ]*)\] back in the plan")
_HOLD = re.compile(r"^holding every setpoint at plan time ([\d.]+) s")
_RESUME = re.compile(r"^resuming at plan time [\d.]+ s after holding ([\d.]+) s")


def _ids(s: str) -> list[int]:
    return [int(x) for x in s.replace(" ", "").split(",") if x]


def _why(detail: str) -> list[str]:
    """'0: mode safe (daq_stale); 1: no state for 1.04 s' -> ['daq_stale', 'no state']."""
    out = []
    for part in detail.split("; "):
        _, _, w = part.partition(": ")
        m = re.search(r"\(([^)]+)\)", w)
        out.append(m.group(1) if m else re.sub(r" for [\d.]+ s$", "", w).strip() or "?")
    return out


class BurstFolder:
    """Wraps a line printer: down/back/hold/resume lines less than ``window_s`` apart become
    one line ("sets down ... back ... held ...") printed when the burst ends."""

    def __init__(self, say: Callable[[str], None], window_s: float = 1.0) -> None:
        self.say = say
        self.window_s = window_s
        self._lock = threading.Lock()
        self._timer: threading.Timer | None = None
        self._reset()

    def _reset(self) -> None:
        self.down: dict[int, str] = {}
        self.back: set[int] = set()
        self.held_s = 0.0
        self.hold_at: str | None = None
        self.lines = 0

    def __call__(self, msg: str) -> None:
        m_down, m_back = _DOWN.match(msg), _BACK.match(msg)
        m_hold, m_res = _HOLD.match(msg), _RESUME.match(msg)
        if not (m_down or m_back or m_hold or m_res):
            self.flush()
            self.say(msg)
            return
        with self._lock:
            self.lines += 1
            if m_down:
                for sid, why in zip(_ids(m_down.group(1)), _why(m_down.group(2)), strict=False):
                    self.down[sid] = why
            elif m_back:
                self.back.update(_ids(m_back.group(1)))
            elif m_hold:
                self.hold_at = self.hold_at or m_hold.group(1)
            elif m_res:
                self.held_s += float(m_res.group(1))
            if self._timer is not None:
                self._timer.cancel()
            self._timer = threading.Timer(self.window_s, self.flush)
            self._timer.daemon = True
            self._timer.start()

    def text(self) -> str | None:
        """The folded line of the burst so far (None when empty)."""
        if not self.lines:
            return None
        parts = []
        if self.down:
            why: dict[str, int] = {}
            for w in self.down.values():
                why[w] = why.get(w, 0) + 1
            reasons = ", ".join(f"{k} x{v}" for k, v in sorted(why.items(), key=lambda x: -x[1]))
            parts.append(f"{len(self.down)} sets down {_span(sorted(self.down))} ({reasons})")
        if self.back:
            parts.append(f"{len(self.back)} back {_span(sorted(self.back))}")
        if self.hold_at is not None:
            parts.append(
                f"setpoints held at plan time {self.hold_at} s"
                + (f" for {self.held_s:.1f} s" if self.held_s else "")
            )
        elif self.held_s:
            parts.append(f"resumed after holding {self.held_s:.1f} s")
        return "; ".join(parts) + f"  [{self.lines} events]"

    def flush(self) -> None:
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
            line = self.text()
            self._reset()
        if line:
            self.say(line)


def _span(ids: list[int]) -> str:
    """[0, 1, 2, 5, 7, 8] -> '0-2,5,7-8'."""
    out, i = [], 0
    while i < len(ids):
        j = i
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        out.append(str(ids[i]) if i == j else f"{ids[i]}-{ids[j]}")
        i = j + 1
    return ",".join(out)


def recorder_status(path: Path | None) -> dict | None:
    """The recorder's status file (``sma-logs record --status-file``), None if absent."""
    if path is None:
        return None
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def lag_text(st: dict | None) -> str:
    """One line on the recorder for the live table (a warning while it lags > 1 s)."""
    if not st:
        return "recorder: no status yet"
    lag, warn = float(st.get("lag_s", 0.0)), float(st.get("warn_lag_s", 1.0))
    gaps = st.get("seq_gaps") or {}
    ev = sum(v for k, v in gaps.items() if k in ("event", "supervisor_event"))
    line = (
        f"recorder lag {lag:.2f} s (max {float(st.get('max_lag_s', 0)):.2f} s), "
        f"{st.get('written', 0)} written, events missing {ev}"
    )
    return f"WARNING {line}: lagging more than {warn:g} s" if lag > warn else line


def summary_lines(
    result, restarts: dict[int, int], mcap: Path, rrd: Path, out: Path, status: dict | None
) -> list[str]:
    """The demo's closing summary: completed?, per-phase RMS, trips and restarts, the files
    and how to look at them."""
    from logs.tracking import RMS_DEFINITION

    lines = ["", "=" * 72, "DEMO SUMMARY"]
    if result is None:
        lines.append("plan: did not run")
    else:
        lines.append(
            f"plan {'COMPLETED' if result.completed else 'NOT completed'}: {result.reason} "
            f"(exit {result.exit_code}; plan time {result.plan_t_s:.1f} s, wall "
            f"{result.wall_s:.1f} s, held {result.held_s:.1f} s)"
        )
        tr = result.tracking
        if tr is not None and tr.names:
            lines.append(f"tracking error per phase, N ({RMS_DEFINITION}):")
            lines.append(f"  {'phase':<22} {'mean RMS':>9} {'worst':>7}  worst set")
            for k, name in enumerate(tr.names):
                vals = [(v, s) for s in sorted(tr.sets) if (v := tr.rms_n(s, k)) is not None]
                if not vals:
                    lines.append(f"  {name:<22} {'-':>9} {'-':>7}")
                    continue
                mean = sum(v for v, _ in vals) / len(vals)
                w, ws = max(vals)
                lines.append(f"  {name:<22} {mean:>9.3f} {w:>7.3f}  {ws}")
        downs = sum(1 for e in result.events if _DOWN.match(e))
        lines.append(
            f"trips: {downs} times sets went down; restarts: "
            + (", ".join(f"set {s} x{n}" for s, n in sorted(restarts.items()) if n) or "none")
        )
    if status:
        lines.append(lag_text(status).replace("WARNING ", "") + f", lag over 1 s for "
                     f"{float(status.get('lag_over_warn_s', 0)):.1f} s")  # fmt: skip
    lines.append(f"files: {out}")
    lines.append(f"  recording  {mcap}" + ("" if mcap.exists() else " (none)"))
    lines.append(f"  rerun      {rrd}" + ("" if rrd.exists() else " (none)"))
    lines.append("look at them:")
    lines.append(f"  sma-logs view --web {mcap}      (browser: the URL it prints)")
    lines.append(f"  rerun {rrd}                      (desktop viewer)")
    lines.append(f"  sma-logs report {mcap} --png {out / 'report'}")
    lines.append("=" * 72)
    return lines
