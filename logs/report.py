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
from logs.tracking import RMS_DEFINITION, TrackingRms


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
    source: str = "event"  # "event", "inferred" (plan attachment + setpoint stream), "none"


def _events(loaded: Loaded, kind: str) -> list:
    return sorted(
        (m for tab in loaded.by_type("supervisor_event") for m in tab.messages if m.kind == kind),
        key=lambda m: m.t_ns,
    )


def _int(v: object) -> int | None:
    return v if isinstance(v, int) and not isinstance(v, bool) else None


def plan_of(loaded: Loaded) -> tuple[str, list[tuple[str, float, float]]] | None:
    """(attachment name, [(phase name, plan t0_s, duration_s)]) of the plan attached to the
    recording (a TOML attachment with ``[[phase]]`` tables), or None."""
    import tomllib

    for a in loaded.summary.attachments:
        if not a.name.endswith(".toml"):
            continue
        try:
            doc = tomllib.loads(bytes(a.data).decode())
        except (UnicodeDecodeError, tomllib.TOMLDecodeError):
            continue
        phs = doc.get("phase")
        if not isinstance(phs, list) or not phs:
            continue
        out, t = [], 0.0
        for k, ph in enumerate(phs):
            d = ph.get("duration_s") if isinstance(ph, dict) else None
            if not isinstance(d, (int, float)) or isinstance(d, bool) or d <= 0:
                break
            out.append((str(ph.get("name", f"phase {k}")), t, float(d)))
            t += float(d)
        else:
            return a.name, out
    return None


def _setpoint_clock(loaded: Loaded) -> tuple[np.ndarray, np.ndarray] | None:
    """(plan_t_ns, t_ns) of every setpoint sent, sorted by plan time: plan time -> clock."""
    pts, ts = [], []
    for tab in loaded.by_type("setpoint"):
        if "plan_t_ns" in tab.cols and len(tab):
            pts.append(tab.cols["plan_t_ns"])
            ts.append(tab.cols["t_ns"])
    if not pts:
        return None
    pt, t = np.concatenate(pts).astype(np.int64), np.concatenate(ts).astype(np.int64)
    o = np.lexsort((t, pt))
    return pt[o], t[o]


def phases_and_notes(loaded: Loaded, t_min: int, t_max: int) -> tuple[list[Phase], list[str]]:
    """Plan phases and notes on where their boundaries came from.

    Each phase starts at the t0_ns of the supervisor's phase event. A phase whose event is
    missing (a lagging recorder lost it) is inferred from the plan attachment (phase names and
    plan times, scaled to the plan_start event's duration) and the setpoint stream (the first
    setpoint whose plan time reaches the phase's start), and the notes say so. The plan ends at
    plan_end's ``t_end_ns`` (else its t_ns, else just after the last setpoint). Without phase
    events or a plan attachment the whole recording is one phase.
    """
    notes: list[str] = []
    marks: dict[int, tuple[int, str]] = {}
    for m in _events(loaded, "phase"):
        d = m.detail or {}
        t0 = _int(d.get("t0_ns", d.get("t0", m.t_ns)))
        idx = _int(d.get("index"))
        marks[idx if idx is not None else len(marks)] = (
            t0 if t0 is not None else m.t_ns,
            str(d.get("name", f"phase {idx}")),
        )
    clock = _setpoint_clock(loaded)
    ends = _events(loaded, "plan_end")
    if ends:
        d = ends[-1].detail or {}
        t_end = _int(d.get("t_end_ns")) or ends[-1].t_ns
    elif clock is not None:
        t_end = int(clock[1].max()) + 1
        notes.append("plan end inferred: no plan_end event (after the last setpoint)")
    else:
        t_end = t_max + 1
    plan = plan_of(loaded)
    out: list[Phase] = []
    if plan is not None:
        name, phs = plan
        total = phs[-1][1] + phs[-1][2]
        starts = _events(loaded, "plan_start")
        dur = (starts[-1].detail or {}).get("duration_s") if starts else None
        scale = float(dur) / total if isinstance(dur, (int, float)) and dur > 0 else 1.0
        for k, (pname, t0_s, _d) in enumerate(phs):
            if k in marks:
                out.append(Phase(k, marks[k][1], marks[k][0], 0))
                continue
            if clock is None:
                notes.append(f"phase {k} {pname!r}: no phase event and no setpoints: left out")
                continue
            j = int(np.searchsorted(clock[0], round(t0_s * scale * 1e9), "left"))
            if j >= clock[0].size:
                notes.append(f"phase {k} {pname!r}: not reached by the setpoint stream")
                continue
            out.append(Phase(k, pname, int(clock[1][j]), 0, "inferred"))
            notes.append(
                f"phase {k} {pname!r}: start inferred from the plan attachment {name} and the "
                f"setpoint stream (no phase event recorded)"
            )
    else:
        out = [Phase(k, nm, t0, 0) for k, (t0, nm) in sorted(marks.items())]
    out.sort(key=lambda p: p.t0_ns)
    if not out:
        return [Phase(0, "all", t_min, t_max + 1, "none")], notes
    res = []
    for i, ph in enumerate(out):
        t1 = out[i + 1].t0_ns if i + 1 < len(out) else max(t_end, ph.t0_ns)
        res.append(Phase(ph.index, ph.name, ph.t0_ns, t1, ph.source))
    if t_min < res[0].t0_ns:
        res.insert(0, Phase(-1, "before plan", t_min, res[0].t0_ns, "none"))
    if res[-1].t1_ns <= t_max:
        res.append(Phase(-2, "after plan", res[-1].t1_ns, t_max + 1, "none"))
    return res, notes


def phases_of(loaded: Loaded, t_min: int, t_max: int) -> list[Phase]:
    """Plan phases (see :func:`phases_and_notes`)."""
    return phases_and_notes(loaded, t_min, t_max)[0]


def tracking_of(phases: list[Phase]) -> TrackingRms:
    """An empty :class:`TrackingRms` with the plan phases of ``phases`` (those with index >= 0
    or the one "all" phase) registered, ended where the last one ends."""
    tr = TrackingRms()
    real = [p for p in phases if p.index >= 0]
    for p in real:
        tr.start_phase(p.name, p.t0_ns)
    if real:
        tr.end(real[-1].t1_ns)
    return tr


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
    phases, phase_notes = phases_and_notes(loaded, tmin, tmax)
    tracking = tracking_of(phases)
    real_k = {id(p): k for k, p in enumerate(p for p in phases if p.index >= 0)}
    rejected_events: dict[int, int] = {}
    plant_refused = 0  # output commands the simulated plant refused (sim/event, counted there)
    for tab in loaded.by_type("event"):
        n = sum(1 for m in tab.messages if m.kind == "rejected")
        if tab.set_id is not None:
            rejected_events[tab.set_id] = n
        else:
            plant_refused += sum(
                _int_or(m.detail.get("refused") if isinstance(m.detail, dict) else None, 1)
                for m in tab.messages
                if m.kind == "rejected"
            )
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
        tracking.add(sid, t, y - sp, mode == active)
        per_phase = []
        ends = []
        md = c["missed_deadlines"][order]
        md_inc = lifetime_increments(md)
        for ph in phases:
            sel = (t >= ph.t0_ns) & (t < ph.t1_ns)
            if sel.any():
                ends.append(int(np.flatnonzero(sel)[0]))
            act = sel & (mode == active)
            e = y[act] - sp[act]
            k = real_k.get(id(ph))
            st = tracking.sets.get(sid)
            per_phase.append(
                {
                    "phase": ph.name,
                    "index": ph.index,
                    "source": ph.source,
                    "samples": int(sel.sum()),
                    "active_samples": int(act.sum()),
                    # outside the plan (before / after) no RMS is defined
                    "rms_error_n": None if k is None else tracking.rms_n(sid, k),
                    "counted_samples": 0 if k is None or st is None else st.n.get(k, 0),
                    "max_abs_error_n": float(np.abs(e).max()) if e.size else None,
                    # growth of the agent's counter over the samples in this phase
                    "missed_deadlines": int(md_inc[sel].sum()),
                }
            )
        moves = movements_of(t, sp, cfg, np.array(sorted(set(ends)), np.int64), mode == active)
        steps = _step_list(t, y, moves, cfg)
        for s in steps:
            s["t_s"] = (s["t_ns"] - tmin) / 1e9
        rj = c["rejected_inputs"][order]
        faults: set[str] = set()
        for txt in np.unique(c["faults"]).tolist():
            try:
                faults.update(str(x) for x in json.loads(txt))
            except ValueError:
                pass
        sets[str(sid)] = {
            "set_id": sid,
            "samples": int(t.size),
            "duration_s": float(t[-1] - t[0]) / 1e9,
            "rms_error_n": tracking.rms_n(sid),
            "phases": per_phase,
            "steps": steps,
            "movements": {k: sum(m.kind == k for m in moves) for k in MOVEMENT_KINDS},
            "time_safe_s": float(dt[mode == safe].sum()) / 1e9,
            "time_fault_s": float(dt[mode == fault].sum()) / 1e9,
            "missed_deadlines": lifetime_increase(md),
            "missed_deadlines_total": lifetime_total(md),
            "rejected_inputs": lifetime_increase(rj),
            "agent_restarts": counter_resets(md, rj),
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
                "source": ph.source,
                "t0_s": (ph.t0_ns - tmin) / 1e9,
                "duration_s": (min(ph.t1_ns, tmax + 1) - ph.t0_ns) / 1e9,
                "mean_rms_error_n": float(np.mean([v for v, _ in vals])) if vals else None,
                "worst_rms_error_n": max(vals)[0] if vals else None,
                "worst_set": max(vals)[1] if vals else None,
                "missed_deadlines": sum(s["phases"][i]["missed_deadlines"] for s in sets.values()),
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
            "plant_refused_outputs": plant_refused,
            "invalid_messages": loaded.invalid,
            "wrinkles": wr,
            "flatness_feedback": flatness_feedback_series(loaded, tmin),
        },
        "config": vars(cfg),
        "rms_definition": RMS_DEFINITION,
        "phase_notes": phase_notes,
        "events_lost": events_lost(loaded),
    }


def _int_or(x: object, default: int) -> int:
    return x if type(x) is int and x >= 0 else default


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


def seq_gaps(seq: np.ndarray) -> int:
    """Messages missing from a stream by its sequence numbers, in receive order: gaps inside
    each run of increasing numbers (a number going back is a restarted sender)."""
    q = np.asarray(seq, np.int64)
    if q.size < 2:
        return 0
    d = np.diff(q)
    return int(np.sum(np.where(d > 1, d - 1, 0)))


def events_lost(loaded: Loaded) -> dict:
    """Sequence gaps per kind of stream: supervisor events, agent events (per set, summed),
    State (telemetry may decimate under load; events must never be lost)."""
    sup = [
        seq_gaps(np.array([m.seq for m in sorted(t.messages, key=lambda m: m.t_ns)]))
        for t in loaded.by_type("supervisor_event")
    ]
    agent = [
        seq_gaps(np.array([m.seq for m in sorted(t.messages, key=lambda m: m.t_ns)]))
        for t in loaded.by_type("event")
    ]
    state = [
        seq_gaps(t.cols["seq"][np.argsort(t.cols["t_ns"], kind="stable")])
        for t in loaded.by_type("state")
        if "seq" in t.cols
    ]
    return {"supervisor_events": sum(sup), "agent_events": sum(agent), "state": sum(state)}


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


GAP_S = 0.5  # a State stream pausing longer than this is drawn as a gap, not a line
U_AXIS_V = (-0.2, 7.5)  # the applied command lives in [0, 7] V (the output stage's limits)


def with_gaps(t_s: np.ndarray, *ys: np.ndarray, gap_s: float = GAP_S) -> list[np.ndarray]:
    """Insert a NaN row after every pause longer than ``gap_s`` so lines break there."""
    cut = np.flatnonzero(np.diff(t_s) > gap_s) + 1
    if cut.size == 0:
        return [t_s, *ys]
    return [np.insert(np.asarray(a, float), cut, np.nan) for a in (t_s, *ys)]


def parts_range_v(u_ff: np.ndarray, u_fb: np.ndarray, lim_v: float = 10.0) -> tuple[float, float]:
    """Y range for the FF/FB parts: their 1-99 % spread, within +-``lim_v`` (the cubic term's
    spikes before the clamp must not set the scale)."""
    v = np.concatenate([u_ff[np.isfinite(u_ff)], u_fb[np.isfinite(u_fb)]])
    if v.size == 0:
        return (-1.0, 1.0)
    lo, hi = np.percentile(v, [1, 99])
    lo, hi = max(float(lo), -lim_v), min(float(hi), lim_v)
    pad = max(0.1 * (hi - lo), 0.2)
    return (lo - pad, hi + pad)


def _phase_lines(ax, rep: dict) -> None:
    for p in rep["fleet"]["phases"]:
        if p["index"] < 0:
            continue
        ls = "--" if p.get("source") == "inferred" else ":"
        ax.axvline(p["t0_s"], color="0.35", lw=0.8, ls=ls)
        ax.text(
            p["t0_s"],
            1.0,
            f" {p['phase']}",
            transform=ax.get_xaxis_transform(),
            fontsize=7,
            va="top",
            ha="left",
            color="0.25",
            rotation=0,
        )


def write_pngs(loaded: Loaded, rep: dict, out_dir: Path) -> list[Path]:
    """One PNG per set (setpoint vs tension; the applied command on its own 0-7 V axis; the FF
    and FB parts on a second panel, scaled to their 1-99 % spread) and fleet PNGs (RMS per
    set, wrinkled fraction), each titled. The setpoint is drawn only while the set is active
    (a gap while it is tripped) and every outage of the State stream is a gap.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from logs.palette import set_color_mpl

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    states = loaded.set_tables("state")
    tmin = min(int(t.cols["t_ns"].min()) for t in states.values())
    active = wire.MODES.index("active")
    for sid, tab in states.items():
        c = tab.cols
        o = np.argsort(c["t_ns"], kind="stable")
        step = max(1, o.size // 20000)
        o = o[::step]
        ts = (c["t_ns"][o] - tmin) / 1e9
        sp = np.where(c["mode"][o] == active, c["setpoint_n"][o], np.nan)
        ts_g, sp_g, y_g, u_g, ff_g, fb_g = with_gaps(
            ts, sp, c["tension_n"][o], c["voltage_v"][o], c["u_ff_v"][o], c["u_fb_v"][o]
        )
        col = set_color_mpl(sid)
        fig, (a1, a2, a3) = plt.subplots(
            3, 1, figsize=(9, 6.5), sharex=True, gridspec_kw={"height_ratios": [3, 2, 2]}
        )
        a1.plot(ts_g, sp_g, label="setpoint (while active)", color="0.45", lw=1.0)
        a1.plot(ts_g, y_g, label="tension", lw=0.8, color=col)
        a1.set_ylabel("tension (N)")
        a1.legend(loc="upper right", fontsize=8)
        r = rep["sets"][str(sid)]["rms_error_n"]
        a1.set_title(f"Set {sid}: RMS error {'-' if r is None else f'{r:.3f}'} N (active, in plan)")
        _phase_lines(a1, rep)
        a2.plot(ts_g, u_g, label="u applied", lw=0.8, color=col)
        a2.set_ylim(*U_AXIS_V)
        a2.set_ylabel("command (V)")
        a2.legend(loc="upper right", fontsize=8)
        a3.plot(ts_g, ff_g, label="u_ff", lw=0.8, color="0.15")
        a3.plot(ts_g, fb_g, label="u_fb (before the clamp)", lw=0.8, color="0.6")
        a3.set_ylim(*parts_range_v(c["u_ff_v"][o], c["u_fb_v"][o]))
        a3.set_ylabel("parts (V)")
        a3.set_xlabel("time since the first sample (s)")
        a3.legend(loc="upper right", fontsize=8)
        p = out_dir / f"set_{sid:02d}.png"
        fig.tight_layout()
        fig.savefig(p, dpi=80)
        plt.close(fig)
        paths.append(p)
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ids = sorted(int(k) for k in rep["sets"])
    ax.bar(
        ids,
        [rep["sets"][str(i)]["rms_error_n"] or 0 for i in ids],
        color=[set_color_mpl(i) for i in ids],
    )
    ax.set_xticks(ids, [str(i) for i in ids])  # every set, integers only
    ax.set_xlim(min(ids) - 0.6, max(ids) + 0.6)
    ax.set_xlabel("set")
    ax.set_ylabel("RMS error (N)")
    ax.set_title("Tracking RMS error per set over the whole plan (active samples)")
    fig.tight_layout()
    p = out_dir / "fleet_rms.png"
    fig.savefig(p, dpi=80)
    plt.close(fig)
    paths.append(p)
    wr = rep["fleet"]["wrinkles"]
    if wr:
        h = np.array(wr["history"])
        fig, ax = plt.subplots(figsize=(9, 3))
        # each membrane state holds until the next one: a step line with its samples marked
        ax.step(h[:, 0], 100 * h[:, 1], where="post", color="tab:red", lw=1.0)
        ax.plot(h[:, 0], 100 * h[:, 1], "o", ms=3, color="tab:red", label="membrane state")
        _phase_lines(ax, rep)
        ax.set_ylim(bottom=0)
        ax.set_xlabel("time since the first sample (s)")
        ax.set_ylabel("wrinkled area (%)")
        ax.set_title(f"Wrinkled fraction of the film ({wr['samples']} membrane states)")
        ax.legend(loc="upper right", fontsize=8)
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


def _resets(c: np.ndarray) -> np.ndarray:
    """Indices where a cumulative counter fell: a new agent process started from 0."""
    c = np.asarray(c, dtype=np.int64)
    return np.nonzero(np.diff(c) < 0)[0] + 1 if c.size > 1 else np.zeros(0, np.int64)


def lifetime_increments(c: np.ndarray) -> np.ndarray:
    """Per sample, how much a per-process cumulative counter grew since the sample before
    (0 for the first; after a restart, the new process's value in full): their sum over any
    span of samples is that span's share of :func:`lifetime_increase`."""
    c = np.asarray(c, dtype=np.int64)
    if c.size == 0:
        return np.zeros(0, np.int64)
    d = np.diff(c)
    return np.concatenate(([0], np.where(d >= 0, d, c[1:])))


def lifetime_increase(c: np.ndarray) -> int:
    """How much a per-process cumulative counter (State.missed_deadlines, rejected_inputs)
    grew over the recording, summed per process lifetime: after a restart the counter starts
    again from 0, and its new values count in full (a plain last - first would lose them or
    go negative)."""
    c = np.asarray(c, dtype=np.int64)
    if c.size == 0:
        return 0
    d = np.diff(c)
    # a fall is a new process: it counted c[k] since its own start
    return int(np.where(d >= 0, d, c[1:]).sum())


def lifetime_total(c: np.ndarray) -> int:
    """The counter's total over every process seen: each lifetime's last value, summed."""
    c = np.asarray(c, dtype=np.int64)
    if c.size == 0:
        return 0
    ends = np.append(_resets(c) - 1, c.size - 1)
    return int(c[ends].sum())


def counter_resets(*counters: np.ndarray) -> int:
    """Agent restarts seen in the recording (any cumulative counter falling back)."""
    idx: set[int] = set()
    for c in counters:
        idx.update(_resets(c).tolist())
    return len(idx)
