"""Numbers an engineer asks of a run: per set and plan phase, and for the fleet.

- RMS error per phase (thesis eq. 3.5: sqrt(sum (y_i - y_d,i)^2 / n)) over the samples where
  the set was ``active`` (the controller engaged); samples in other modes are counted apart.
- Steps: the supervisor slews setpoints and streams them slower than State, so setpoint
  changes held less than ``merge_gap_s`` apart are merged into one movement; a monotonic
  movement of >= ``step_min_n`` in total lasting <= ``step_max_rise_s``, begun while the set was
  active, is a step from the value before it to the value after it: overshoot in % of that
  step, settling time from the movement's start into a band of ``settle_pct`` % of the step
  (at least ``band_min_n``). Ramps, sines and reversals are counted per set, not as steps.
- Time in safe and fault, missed deadlines and rejected inputs during the recording (State
  counters' increase, plus rejected-input events).
- Fleet: per phase mean and worst RMS, the wrinkled-fraction history from MembraneState.

Phases come from SupervisorEvent messages with kind "phase" and detail {name, index, t0_ns}
(``t0`` is accepted too; the message's t_ns if absent); without them the whole recording is
one phase.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from contract import wire
from logs.columns import Loaded


@dataclass
class ReportConfig:
    """Thresholds of the step analysis (see :func:`movements_of` and :func:`steps_of`)."""

    step_min_n: float = 0.5  # a movement of at least this many N in total can be a step
    settle_pct: float = 5.0  # settling band in % of the step ...
    band_min_n: float = 0.05  # ... but at least this wide
    merge_gap_s: float = 0.3  # setpoint changes closer than this (held < gap) are one movement
    step_max_rise_s: float = 3.0  # a monotonic movement longer than this is a ramp, not a step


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
            t0 = d.get("t0_ns", d.get("t0", m.t_ns))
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


_SAME_N = 1e-9  # setpoint differences below this are no change
MOVEMENT_KINDS = ("step", "ramp", "wave", "small", "inactive")


@dataclass(frozen=True)
class Movement:
    """One setpoint movement: the changes at samples ``first``..``last`` (indices of the first
    sample showing each new value), merged because the setpoint was held less than
    ``merge_gap_s`` between them. ``stop`` (exclusive) ends its segment: the next movement or
    the next bound (phase start, change of active-ness). ``kind`` is "step", "ramp" (monotonic,
    longer than ``step_max_rise_s``), "wave" (not monotonic: sines, reversals), "small" (less
    than ``step_min_n`` in total) or "inactive" (the set was not active when it began).
    """

    first: int
    last: int
    stop: int
    from_n: float
    to_n: float
    changes: int
    rise_s: float
    kind: str


def movements_of(
    t_ns: np.ndarray,
    sp: np.ndarray,
    cfg: ReportConfig,
    ends: np.ndarray,
    active: np.ndarray | None = None,
) -> list[Movement]:
    """Group the setpoint changes of one set into movements and classify them.

    The supervisor streams setpoints at its plan rate after a slew limiter, so one commanded
    step reaches State (sampled faster) as several jumps a plan period apart. Two changes are
    one movement when the State samples between them show the setpoint held for less than
    ``merge_gap_s`` (measured in t_ns, so a stall in the State stream does not split a movement)
    and no bound in ``ends`` (sample indices where segments start: phases) or change of
    ``active`` (bool per sample; None = always active) lies between them.
    """
    n = sp.shape[0]
    ch = np.flatnonzero(np.abs(np.diff(sp)) > _SAME_N) + 1
    if ch.size == 0:
        return []
    bounds = np.asarray(ends, np.int64)
    if active is not None:
        bounds = np.union1d(bounds, np.flatnonzero(np.diff(active.astype(np.int8))) + 1)
    bounds = np.unique(bounds[(bounds > 0) & (bounds < n)])
    gap_ns = cfg.merge_gap_s * 1e9
    # a new movement starts at a change when the value before it was held >= gap, or a bound
    # lies in (previous change, this change]
    held_ns = t_ns[ch[1:] - 1] - t_ns[ch[:-1]]
    crossed = np.searchsorted(bounds, ch[1:], "right") > np.searchsorted(bounds, ch[:-1], "right")
    new = np.concatenate(([True], (held_ns >= gap_ns) | crossed))
    starts = np.flatnonzero(new)
    out = []
    for j, s in enumerate(starts.tolist()):
        e = int(starts[j + 1]) if j + 1 < starts.size else ch.size
        idx = ch[s:e]
        first, last = int(idx[0]), int(idx[-1])
        nxt_b = bounds[bounds > first]
        stop = int(ch[e]) if e < ch.size else n
        if nxt_b.size:
            stop = min(stop, int(nxt_b[0]))
        s0, s1 = float(sp[first - 1]), float(sp[last])
        d = sp[idx] - sp[idx - 1]
        rise_s = float(t_ns[last] - t_ns[first]) / 1e9
        if active is not None and not active[first]:
            kind = "inactive"
        elif not (np.all(d > 0) or np.all(d < 0)):
            kind = "wave"
        elif abs(s1 - s0) < cfg.step_min_n:
            kind = "small"
        elif rise_s > cfg.step_max_rise_s:
            kind = "ramp"
        else:
            kind = "step"
        out.append(Movement(first, last, stop, s0, s1, int(idx.size), rise_s, kind))
    return out


def step_figures(t_ns: np.ndarray, y: np.ndarray, m: Movement, cfg: ReportConfig) -> dict | None:
    """Overshoot (% of the whole step) and settling time (from the movement's start into the
    band around the final value, staying there to the segment's end; None = never) of one
    step; None when its segment holds fewer than two samples.
    """
    seg_y = y[m.first : m.stop]
    seg_t = t_ns[m.first : m.stop]
    if seg_y.size < 2:
        return None
    step = m.to_n - m.from_n
    over = float(np.max((seg_y - m.to_n) * math.copysign(1.0, step)))
    band = max(abs(step) * cfg.settle_pct / 100.0, cfg.band_min_n)
    outside = np.flatnonzero(np.abs(seg_y - m.to_n) > band)
    t0 = int(t_ns[m.first])
    if outside.size == 0:
        settle = 0.0
    elif outside[-1] == seg_y.size - 1:
        settle = None  # never settled within the segment
    else:
        settle = float(seg_t[outside[-1] + 1] - t0) / 1e9
    return {
        "t_s": None,
        "t_ns": t0,
        "from_n": m.from_n,
        "to_n": m.to_n,
        "overshoot_pct": max(0.0, over) / abs(step) * 100.0,
        "settling_time_s": settle,
        "band_n": band,
        "segment_s": float(seg_t[-1] - t0) / 1e9,
        "rise_s": m.rise_s,
        "changes": m.changes,
    }


def steps_of(
    t_ns: np.ndarray,
    sp: np.ndarray,
    y: np.ndarray,
    cfg: ReportConfig,
    ends: np.ndarray,
    active: np.ndarray | None = None,
) -> list[dict]:
    """Overshoot and settling time of every step (see :func:`movements_of`); ramps, waves,
    small and inactive movements are not steps. ``ends`` bound segments (phase starts).
    """
    return _step_list(t_ns, y, movements_of(t_ns, sp, cfg, ends, active), cfg)


def _step_list(t_ns: np.ndarray, y: np.ndarray, moves: list[Movement], cfg: ReportConfig):
    """The figures of the movements that are steps (the others are not reported as steps)."""
    return [
        f for m in moves if m.kind == "step" and (f := step_figures(t_ns, y, m, cfg)) is not None
    ]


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
        moves = movements_of(t, sp, cfg, np.array(sorted(set(ends)), np.int64), mode == active)
        steps = _step_list(t, y, moves, cfg)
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
            "movements": {k: sum(m.kind == k for m in moves) for k in MOVEMENT_KINDS},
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
            "flatness_feedback": flatness_feedback_series(loaded, tmin),
        },
        "config": vars(cfg),
    }


def flatness_feedback_series(loaded: Loaded, tmin: int) -> dict | None:
    """The flatness loop's interior CV against the oracle's (``flatness_oracle`` supervisor
    events: the demo's samples of the truth and of the planner told the true disturbance), and
    how often the loop re-planned (``flatness_decision`` events). None if the loop never ran."""
    ev = [m for tab in loaded.by_type("supervisor_event") for m in tab.messages]
    dec = [e for e in ev if e.kind == "flatness_decision"]
    orc = [e for e in ev if e.kind == "flatness_oracle"]
    if not dec and not orc:
        return None
    rows = []
    for e in orc:
        d = e.detail
        for t, cv, ocv in zip(d.get("t_ns", []), d.get("cv", []), d.get("oracle_cv", []),
                              strict=False):  # fmt: skip
            rows.append([(int(t) - tmin) / 1e9, float(cv), float(ocv), float(cv) / float(ocv)])
    actions: dict[str, int] = {}
    for e in dec:
        a = str(e.detail.get("action", "?"))
        actions[a] = actions.get(a, 0) + 1
    return {
        "series": rows,
        "worst_ratio": max((r[3] for r in rows), default=None),
        "decisions": actions,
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
