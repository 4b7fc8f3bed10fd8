"""The demo's moving, untold disturbance: the schedule file the simulator follows, the phase
trigger that sets the hot spot moving, and the CV series of the loop against the oracle.

The simulator reads ``disturbance.toml`` (a :mod:`sim.disturbance` schedule) and reloads it when
it changes. It starts as the told flatness phase's static hot spot; when the runner enters the
``flatness-feedback`` phase, :func:`start_mover` rewrites it with the hot spot moving from the
same place, from that moment (``t0_epoch_s``). The truth (``membrane/state``, the simulator's
full wrinkle solve of the tensions the sets really hold) is scored against the oracle: the
flatness planner told the true field at each sample, its setpoints confirmed by the same solve.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from sim.membrane import THERMAL_DEFAULTS

SPOT = THERMAL_DEFAULTS["hot-spot"]
VELOCITY_M_PER_S = (-0.005, 0.0)  # 0.2 m during the demo's 40 s phase


def _spot_event(moving: bool) -> str:
    cx, cy = SPOT["center_m"]
    lines = [
        "[[event]]",
        f'kind = "{"moving-hot-spot" if moving else "hot-spot"}"',
        f"delta_t_k = {SPOT['delta_t_k']}",
        f"center_m = [{cx}, {cy}]",
        f"radius_m = {SPOT['radius_m']}",
    ]
    if moving:
        lines.append(f"velocity_m_per_s = [{VELOCITY_M_PER_S[0]}, {VELOCITY_M_PER_S[1]}]")
    return "\n".join(lines) + "\n"


def prebuild_model(log: Path) -> Any:
    """Start a niced process that builds the flatness loop's model into the disk cache."""
    import subprocess
    import sys

    log.parent.mkdir(parents=True, exist_ok=True)
    code = (
        "import os; os.nice(5); from sim.background import single_blas_thread; "
        "single_blas_thread(); from supervisor.flatness_live import default_model; "
        "m = default_model(); print('flatness feedback model:', m.n_basis, 'basis fields')"
    )
    with log.open("w") as f:
        return subprocess.Popen([sys.executable, "-c", code], stdout=f, stderr=subprocess.STDOUT)


def write_static(path: Path) -> Path:
    """The schedule before the moving phase: the told phase's hot spot, still."""
    path.write_text('name = "demo-static"\n' + _spot_event(False))
    return path


def write_moving(path: Path, t0_epoch_s: float) -> Path:
    """The hot spot starts moving at ``t0_epoch_s`` (written atomically: the sim reloads it)."""
    tmp = path.with_suffix(".tmp")
    tmp.write_text(f'name = "demo-moving"\nt0_epoch_s = {t0_epoch_s:.6f}\n' + _spot_event(True))
    tmp.replace(path)
    return path


class TruthLog:
    """MembraneState samples (truth, for scoring) received during the moving phase."""

    def __init__(self, session: Any, fleet: str) -> None:
        from contract import wire

        self.rows: list[tuple[int, float, list[float]]] = []
        self.active = False

        def on(sample: Any) -> None:
            if not self.active:
                return
            try:
                m = wire.decode("membrane_state", sample.payload.to_bytes())
            except wire.WireError:
                return
            self.rows.append((int(m.t_ns), float(m.interior_tension_cv), list(m.tensions_n)))

        self._sub = session.declare_subscriber(wire.membrane_state_key(fleet), on)

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass


def start_mover(
    plan: Any,
    runner_ref: dict,
    path: Path,
    stop: threading.Event,
    say: Callable[[str], None],
    truth: TruthLog | None = None,
) -> dict:
    """A thread that sets the hot spot moving when the flatness-feedback phase starts.
    Returns a dict that gets ``t0_epoch_s`` and ``t1_epoch_s`` (the phase's wall window)."""
    info: dict = {}
    idx = next((i for i, ph in enumerate(plan.phases) if ph.kind == "flatness-feedback"), None)
    if idx is None:
        return info

    def mover() -> None:
        while not stop.is_set():
            r = runner_ref.get("r")
            if r is not None and r.phase_index == idx and "t0_epoch_s" not in info:
                info["t0_epoch_s"] = time.time()
                write_moving(path, info["t0_epoch_s"])
                if truth is not None:
                    truth.active = True
                say(f"flatness-moving: the hot spot moves now ({VELOCITY_M_PER_S[0]} m/s, untold)")
            if r is not None and "t0_epoch_s" in info and r.phase_index != idx:
                info["t1_epoch_s"] = time.time()
                if truth is not None:
                    truth.active = False
                return
            time.sleep(0.05)

    threading.Thread(target=mover, daemon=True, name="demo-mover").start()
    return info


def oracle_series(
    truth: TruthLog, t0_epoch_s: float, lo: float, hi: float, mean: float | None, every_s=10.0
) -> list[dict]:
    """Every ``every_s``: the truth CV (nearest MembraneState) and the oracle's (the planner told
    the hot spot's true place then; its setpoints confirmed by the full wrinkle solve)."""
    from sim.disturbance import load_schedule
    from supervisor.flatness import default_membrane
    from supervisor.flatness_feedback import oracle_setpoints

    if not truth.rows:
        return []
    mem = default_membrane()
    tmp = Path(__file__).resolve().parent.parent / ".cache" / "demo_oracle.toml"
    tmp.parent.mkdir(parents=True, exist_ok=True)
    write_moving(tmp, t0_epoch_s)
    sch = load_schedule(tmp, mem.n_sets)
    ts = np.array([r[0] for r in truth.rows]) * 1e-9
    out = []
    t = ts[0]
    seen: set[int] = set()
    while t <= ts[-1] + 1e-9:
        k = int(np.argmin(np.abs(ts - t)))
        t += every_s
        if k in seen:  # truth sparser than every_s (a slow membrane worker): one row per state
            continue
        seen.add(k)
        t_ns, cv, _tens = truth.rows[k]
        field, auth = sch.at(sch.time_of(t_ns, 0.0))
        t_or = oracle_setpoints(mem, field, auth, lo, hi, mean)
        res = mem.solve(t_or, field)
        out.append(
            {
                "t_s": round(t_ns * 1e-9 - t0_epoch_s, 2),
                "t_ns": int(t_ns),
                "cv": cv,
                "oracle_cv": float(res.interior_tension_cv),
                "ratio": cv / float(res.interior_tension_cv),
            }
        )
    return out
