"""Numbers an engineer asks of a run: per set and plan phase, and for the fleet.

- RMS error per phase (thesis eq. 3.5: sqrt(sum (y_i - y_d,i)^2 / n)) over the samples where
  the set was ``active`` (the controller engaged); samples in other modes are counted apart.
- Steps (setpoint jumps >= ``step_min_n`` between consecutive samples): overshoot in % of the
  step and settling time into a band of ``settle_pct`` % of the step (at least ``band_min_n``).
- Time in safe and fault, missed deadlines and rejected inputs during the recording (State
  counters' increase, plus rejected-input events).
- Fleet: per phase mean and worst RMS, the wrinkled-fraction history from MembraneState.

Phases come from SupervisorEvent messages with kind "phase" and detail {name, index, t0}
(t0 in ns; the message's t_ns if absent); without them the whole recording is one phase.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from actuator_agent import wire
from logs.columns import Loaded


@dataclass
class ReportConfig:
    step_min_n: float = 0.5
    settle_pct: float = 5.0
    band_min_n: float = 0.05


@dataclass(frozen=True)
class Phase:
    index: int
    name: str
    t0_ns: int
    t1_ns: int  # exclusive


def phases_of(loaded: Loaded, t_min: int, t_max: int) -> list[Phase]:
    """Plan phases from the supervisor's phase events (or one phase spanning everything)."""
    marks = []
    for tab in loaded.by_type("supervisor_event"):
        for m in tab.messages:
            if m.kind != "phase":
                continue
            d = m.detail or {}
            t0 = d.get("t0", m.t_ns)
            if not isinstance(t0, int) or isinstance(t0, bool):
                t0 = m.t_ns
            idx = d.get("index", len(marks))
            name = str(d.get("name", f"phase {idx}"))
            marks.append((t0, idx if isinstance(idx, int) else len(marks), name))
    if not marks:
        return [Phase(0, "all", t_min, t_max + 1)]
    marks.sort()
    out = []
    for i, (t0, idx, name) in enumerate(marks):
        t1 = marks[i + 1][0] if i + 1 < len(marks) else t_max + 1
        out.append(Phase(idx, name, t0, t1))
    if t_min < marks[0][0]:
        out.insert(0, Phase(-1, "before plan", t_min, marks[0][0]))
    return out


def _rms(e: np.ndarray) -> float | None:
    return float(np.sqrt(np.mean(e * e))) if e.size else None


def steps_of(
    t_ns: np.ndarray, sp: np.ndarray, y: np.ndarray, cfg: ReportConfig, ends: np.ndarray
) -> list[dict]:
    """Overshoot and settling time of every setpoint step; ``ends`` bound segments (phases)."""
    out = []
    jumps = np.flatnonzero(np.abs(np.diff(sp)) >= cfg.step_min_n) + 1
    if jumps.size == 0:
        return out
    bounds = np.union1d(jumps, ends)
    for k in jumps.tolist():
        nxt = bounds[bounds > k]
        stop = int(nxt[0]) if nxt.size else sp.shape[0]
        s0, s1 = float(sp[k - 1]), float(sp[k])
        step = s1 - s0
        seg_y = y[k:stop]
        seg_t = t_ns[k:stop]
        seg_sp = sp[k:stop]
        held = np.flatnonzero(np.abs(seg_sp - s1) > 1e-9)
        if held.size:  # the setpoint moved again (ramp/sine): only the held part counts
            seg_y, seg_t = seg_y[: held[0]], seg_t[: held[0]]
        if seg_y.size < 2:
            continue
        over = float(np.max((seg_y - s1) * math.copysign(1.0, step)))
        band = max(abs(step) * cfg.settle_pct / 100.0, cfg.band_min_n)
        outside = np.flatnonzero(np.abs(seg_y - s1) > band)
        if outside.size == 0:
            settle = 0.0
        elif outside[-1] == seg_y.size - 1:
            settle = None  # never settled within the segment
        else:
            settle = float(seg_t[outside[-1] + 1] - t_ns[k]) / 1e9
        out.append(
            {
                "t_s": None,
                "t_ns": int(t_ns[k]),
                "from_n": s0,
                "to_n": s1,
                "overshoot_pct": max(0.0, over) / abs(step) * 100.0,
                "settling_time_s": settle,
                "band_n": band,
                "segment_s": float(seg_t[-1] - t_ns[k]) / 1e9,
            }
        )
    return out


def build(loaded: Loaded, cfg: ReportConfig | None = None) -> dict:
    """The whole report as plain data (what --json prints)."""
    cfg = cfg or ReportConfig()
    states = loaded.set_tables("state")
    if not states:
        raise ValueError(f"{loaded.summary.path}: no State messages: nothing to report")
    tmin = min(int(t.cols["t_ns"].min()) for t in states.values())
    tmax = max(int(t.cols["t_ns"].max()) for t in states.values())
    phases = phases_of(loaded, tmin, tmax)
    rejected_events: dict[int, int] = {}
    for tab in loaded.by_type("event"):
        n = sum(1 for m in tab.messages if m.kind == "rejected")
        if tab.set_id is not None:
            rejected_events[tab.set_id] = n
    active = wire.MODES.index("active")
    safe = wire.MODES.index("safe")
    fault = wire.MODES.index("fault")
    sets = {}
    for sid, tab in states.items():
        c = tab.cols
        order = np.argsort(c["t_ns"], kind="stable")
        t = c["t_ns"][order]
        sp = c["setpoint_n"][order]
        y = c["tension_n"][order]
        mode = c["mode"][order]
        dt = np.diff(t, append=t[-1] + (int(np.median(np.diff(t))) if t.size > 1 else 0))
        per_phase = []
        ends = []
        for ph in phases:
            sel = (t >= ph.t0_ns) & (t < ph.t1_ns)
            if sel.any():
                ends.append(int(np.flatnonzero(sel)[0]))
            act = sel & (mode == active)
            e = y[act] - sp[act]
            per_phase.append(
                {
                    "phase": ph.name,
                    "index": ph.index,
                    "samples": int(sel.sum()),
                    "active_samples": int(act.sum()),
                    "rms_error_n": _rms(e),
                    "max_abs_error_n": float(np.abs(e).max()) if e.size else None,
                }
            )
        steps = steps_of(t, sp, y, cfg, np.array(sorted(set(ends)), np.int64))
        for s in steps:
            s["t_s"] = (s["t_ns"] - tmin) / 1e9
        md = c["missed_deadlines"][order]
        rj = c["rejected_inputs"][order]
        faults: set[str] = set()
        for txt in np.unique(c["faults"]).tolist():
            try:
                faults.update(str(x) for x in json.loads(txt))
            except ValueError:
                pass
        act_all = mode == active
        sets[str(sid)] = {
            "set_id": sid,
            "samples": int(t.size),
            "duration_s": float(t[-1] - t[0]) / 1e9,
            "rms_error_n": _rms(y[act_all] - sp[act_all]),
            "phases": per_phase,
            "steps": steps,
            "time_safe_s": float(dt[mode == safe].sum()) / 1e9,
            "time_fault_s": float(dt[mode == fault].sum()) / 1e9,
            "missed_deadlines": int(md[-1] - md[0]),
            "missed_deadlines_total": int(md[-1]),
            "rejected_inputs": int(rj[-1] - rj[0]),
            "rejected_events": rejected_events.get(sid, 0),
            "faults": sorted(faults),
            "invalid_messages": tab.invalid,
        }
    fleet_phases = []
    for i, ph in enumerate(phases):
        vals = [
            (s["phases"][i]["rms_error_n"], int(k))
            for k, s in sets.items()
            if s["phases"][i]["rms_error_n"] is not None
        ]
        fleet_phases.append(
            {
                "phase": ph.name,
                "index": ph.index,
                "t0_s": (ph.t0_ns - tmin) / 1e9,
                "duration_s": (min(ph.t1_ns, tmax + 1) - ph.t0_ns) / 1e9,
                "mean_rms_error_n": float(np.mean([v for v, _ in vals])) if vals else None,
                "worst_rms_error_n": max(vals)[0] if vals else None,
                "worst_set": max(vals)[1] if vals else None,
            }
        )
    wr = _wrinkles(loaded, phases, tmin)
    all_steps = [s for v in sets.values() for s in v["steps"]]
    return {
        "file": str(loaded.summary.path),
        "sets": sets,
        "fleet": {
            "n_sets": len(sets),
            "duration_s": (tmax - tmin) / 1e9,
            "phases": fleet_phases,
            "mean_rms_error_n": float(
                np.mean(
                    [s["rms_error_n"] for s in sets.values() if s["rms_error_n"] is not None]
                    or [np.nan]
                )
            ),
            "max_overshoot_pct": max((s["overshoot_pct"] for s in all_steps), default=None),
            "time_safe_s": sum(s["time_safe_s"] for s in sets.values()),
            "time_fault_s": sum(s["time_fault_s"] for s in sets.values()),
            "missed_deadlines": sum(s["missed_deadlines"] for s in sets.values()),
            "rejected_inputs": sum(s["rejected_inputs"] for s in sets.values()),
            "rejected_events": sum(s["rejected_events"] for s in sets.values()),
            "invalid_messages": loaded.invalid,
            "wrinkles": wr,
        },
        "config": vars(cfg),
    }


def _wrinkles(loaded: Loaded, phases: list[Phase], tmin: int) -> dict | None:
    msgs = [m for tab in loaded.by_type("membrane_state") for m in tab.messages]
    if not msgs:
        return None
    msgs.sort(key=lambda m: m.t_ns)
    t = np.array([m.t_ns for m in msgs], np.int64)
    w = np.array([m.wrinkled_fraction for m in msgs])
    per = []
    for ph in phases:
        sel = (t >= ph.t0_ns) & (t < ph.t1_ns)
        per.append(
            {
                "phase": ph.name,
                "mean": float(w[sel].mean()) if sel.any() else None,
                "final": float(w[sel][-1]) if sel.any() else None,
            }
        )
    step = max(1, len(msgs) // 200)
    return {
        "samples": len(msgs),
        "mean": float(w.mean()),
        "max": float(w.max()),
        "final": float(w[-1]),
        "phases": per,
        "history": [
            [(int(a) - tmin) / 1e9, float(b)] for a, b in zip(t[::step], w[::step], strict=True)
        ],
    }


def write_pngs(loaded: Loaded, rep: dict, out_dir: Path) -> list[Path]:
    """One PNG per set (setpoint vs tension, voltage) and fleet PNGs (RMS, wrinkles)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    states = loaded.set_tables("state")
    tmin = min(int(t.cols["t_ns"].min()) for t in states.values())
    for sid, tab in states.items():
        c = tab.cols
        o = np.argsort(c["t_ns"], kind="stable")
        step = max(1, o.size // 20000)
        o = o[::step]
        ts = (c["t_ns"][o] - tmin) / 1e9
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
        a1.plot(ts, c["setpoint_n"][o], label="setpoint", color="0.5")
        a1.plot(ts, c["tension_n"][o], label="tension", lw=0.8)
        a1.set_ylabel("N")
        a1.legend(loc="upper right")
        a1.set_title(f"set {sid}: RMS error {rep['sets'][str(sid)]['rms_error_n'] or 0:.3f} N")
        a2.plot(ts, c["voltage_v"][o], label="u", lw=0.8)
        a2.plot(ts, c["u_ff_v"][o], label="u_ff", lw=0.8)
        a2.plot(ts, c["u_fb_v"][o], label="u_fb", lw=0.8)
        a2.set_ylabel("V")
        a2.set_xlabel("s")
        a2.legend(loc="upper right")
        p = out_dir / f"set_{sid:02d}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=80)
        plt.close(fig)
        paths.append(p)
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ids = [int(k) for k in rep["sets"]]
    ax.bar(ids, [rep["sets"][str(i)]["rms_error_n"] or 0 for i in ids])
    ax.set_xlabel("set")
    ax.set_ylabel("RMS error (N)")
    fig.tight_layout()
    p = out_dir / "fleet_rms.png"
    fig.savefig(p, dpi=80)
    plt.close(fig)
    paths.append(p)
    wr = rep["fleet"]["wrinkles"]
    if wr:
        h = np.array(wr["history"])
        fig, ax = plt.subplots(figsize=(9, 3))
        ax.plot(h[:, 0], h[:, 1])
        ax.set_xlabel("s")
        ax.set_ylabel("wrinkled fraction")
        fig.tight_layout()
        p = out_dir / "wrinkled_fraction.png"
        fig.savefig(p, dpi=80)
        plt.close(fig)
        paths.append(p)
    return paths


CSV_COLUMNS = (
    "t_s",
    "t_ns",
    "log_time_ns",
    "setpoint_n",
    "tension_n",
    "error_n",
    "voltage_v",
    "u_ff_v",
    "u_fb_v",
    "temperature_c",
    "mode",
    "missed_deadlines",
    "rejected_inputs",
)


def export_csv(loaded: Loaded, out_dir: Path) -> list[Path]:
    """One CSV per set with the State columns (mode by name), sorted by t_ns."""
    out_dir.mkdir(parents=True, exist_ok=True)
    states = loaded.set_tables("state")
    if not states:
        raise ValueError(f"{loaded.summary.path}: no State messages to export")
    tmin = min(int(t.cols["t_ns"].min()) for t in states.values())
    modes = np.array(wire.MODES)
    paths = []
    for sid, tab in states.items():
        c = tab.cols
        o = np.argsort(c["t_ns"], kind="stable")
        cols = [
            [f"{x:.9f}" for x in ((c["t_ns"][o] - tmin) / 1e9).tolist()],
            [str(x) for x in c["t_ns"][o].tolist()],
            [str(x) for x in tab.log_time[o].tolist()],
        ]
        for name in (
            "setpoint_n",
            "tension_n",
            None,
            "voltage_v",
            "u_ff_v",
            "u_fb_v",
            "temperature_c",
        ):
            v = (c["setpoint_n"] - c["tension_n"])[o] if name is None else c[name][o]
            cols.append([repr(x) for x in v.tolist()])
        cols.append(modes[c["mode"][o]].tolist())
        cols.append([str(x) for x in c["missed_deadlines"][o].tolist()])
        cols.append([str(x) for x in c["rejected_inputs"][o].tolist()])
        p = out_dir / f"set_{sid:02d}.csv"
        with open(p, "w") as f:
            f.write(",".join(CSV_COLUMNS) + "\n")
            f.writelines(",".join(row) + "\n" for row in zip(*cols, strict=True))
        paths.append(p)
    return paths
