"""Setpoint plans: phases of boundary-tension setpoints for every set, validated and sampled.

A plan file (TOML) has ``name``, ``rate_hz`` (the setpoint stream rate), ``sets`` (set ids are
0..sets-1), optional ``initial_tension_n``, ``[limits]`` (``tension_min_n``, ``tension_max_n``,
optional ``slew_n_per_s``) and ``[[phase]]`` entries, each with ``kind``, ``duration_s``,
optional ``name`` and ``sets`` (``"all"`` or a list of ids; sets a phase does not address hold
their setpoint). Kinds and their keys:

- ``uniform``: ``tension_n``
- ``table``: ``tensions_n`` (one per addressed set)
- ``step``: ``to_n``, optional ``from_n`` (default: the held value) and ``at_s`` (default 0)
- ``ramp``: ``to_n``, optional ``from_n`` (default: the held value)
- ``sine``: ``offset_n``, ``amplitude_n``, ``freq_hz`` (true Hz, thesis eq. 3.4:
  ``offset + amplitude * sin(2 pi f t - pi/2 + phi)``, so it starts at its minimum), optional
  ``phase_offsets_rad`` (one per addressed set) or ``phase_step_rad`` (phi = k * step)
- ``decaying-sine``: as sine, the amplitude times ``exp(-t / decay_s)``
- ``csv``: ``file`` with columns ``t_s, set_<id>...`` (linear interpolation; ``duration_s``
  defaults to the last time)
- ``flatness``: ``disturbance`` (``none``, ``hot-spot``, ``quadratic`` or ``dead-set:N``),
  optional precomputed ``tensions_n`` (one per set), ``mean_tension_n`` and the range the
  planner may use, ``min_tension_n`` / ``max_tension_n`` (default: the plan's limits; give
  what the sets can really hold in the film, or the plan asks for tensions they never
  reach); without ``tensions_n`` they are computed by :mod:`supervisor.flatness` when the
  plan runs.
- ``flatness-feedback``: the disturbance is not told; the runner's flatness loop
  (:mod:`supervisor.flatness_feedback`) estimates it from the membrane sensor each frame and
  re-plans within ``min_tension_n`` / ``max_tension_n`` (default: the plan's limits), optional
  ``mean_tension_n`` and ``max_step_n`` (setpoint change per frame, default 0.5 N).

Validation rejects NaN/inf, out-of-limit tensions, unknown sets, non-positive durations and
unknown keys, with errors that name the file, line, phase and key.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from contract import wire
from supervisor.tomlfile import ConfigFileError, find_line, is_finite_number, is_number, load_toml

PHASE_KINDS = (
    "uniform",
    "table",
    "step",
    "ramp",
    "sine",
    "decaying-sine",
    "csv",
    "flatness",
    "flatness-feedback",
)
_COMMON_KEYS = {"name", "kind", "duration_s", "sets"}
_KIND_KEYS: dict[str, set[str]] = {
    "uniform": {"tension_n"},
    "table": {"tensions_n"},
    "step": {"from_n", "to_n", "at_s"},
    "ramp": {"from_n", "to_n"},
    "sine": {"offset_n", "amplitude_n", "freq_hz", "phase_offsets_rad", "phase_step_rad"},
    "decaying-sine": {
        "offset_n",
        "amplitude_n",
        "freq_hz",
        "phase_offsets_rad",
        "phase_step_rad",
        "decay_s",
    },
    "csv": {"file"},
    "flatness": {
        "disturbance",
        "tensions_n",
        "mean_tension_n",
        "min_tension_n",
        "max_tension_n",
        "dead_sets",
    },
    "flatness-feedback": {"mean_tension_n", "min_tension_n", "max_tension_n", "max_step_n"},
}
_REQUIRED: dict[str, tuple[str, ...]] = {
    "uniform": ("tension_n",),
    "table": ("tensions_n",),
    "step": ("to_n",),
    "ramp": ("to_n",),
    "sine": ("offset_n", "amplitude_n", "freq_hz"),
    "decaying-sine": ("offset_n", "amplitude_n", "freq_hz", "decay_s"),
    "csv": ("file",),
    "flatness": (),
    "flatness-feedback": (),
}
MAX_RATE_HZ = 1000.0
MAX_DURATION_S = 7 * 24 * 3600.0

# a flatness solver: (n_sets, disturbance, dead_sets, limits, mean_tension_n) -> tensions_n
FlatnessSolver = Callable[[int, str, Sequence[int], "Limits", float | None], np.ndarray]


@dataclass(frozen=True)
class Limits:
    """The plan's tension limits (N) and optional setpoint slew limit (N/s)."""

    tension_min_n: float = 0.0
    tension_max_n: float = wire.MAX_TENSION_N
    slew_n_per_s: float | None = None


@dataclass
class Phase:
    """One phase of a plan; ``eval`` gives the raw targets of its addressed sets."""

    index: int
    name: str
    kind: str
    duration_s: float
    sets: tuple[int, ...]
    params: dict[str, Any] = field(default_factory=dict)
    t0_s: float = 0.0
    # per addressed set: value held when the phase starts (filled in by the plan)
    hold_n: np.ndarray = field(default_factory=lambda: np.zeros(0))
    csv_t_s: np.ndarray | None = None
    csv_n: np.ndarray | None = None  # (len(csv_t_s), len(sets))

    @property
    def t1_s(self) -> float:
        return self.t0_s + self.duration_s

    @property
    def disturbance(self) -> str:
        return str(self.params.get("disturbance", "none"))

    def dead_sets(self) -> tuple[int, ...]:
        """Sets a flatness phase treats as dead (from ``dead-set:N`` or ``dead_sets``)."""
        dead = set(self.params.get("dead_sets", ()))
        d = self.disturbance
        if d.startswith("dead-set:"):
            dead.add(int(d.split(":", 1)[1]))
        return tuple(sorted(dead))

    def _phi(self) -> np.ndarray:
        n = len(self.sets)
        if "phase_offsets_rad" in self.params:
            return np.asarray(self.params["phase_offsets_rad"], dtype=float)
        return np.arange(n, dtype=float) * float(self.params.get("phase_step_rad", 0.0))

    def eval(self, t_rel_s: np.ndarray) -> np.ndarray:
        """Targets (N), shape (len(t_rel_s), len(sets)), for times relative to the phase start."""
        t = np.asarray(t_rel_s, dtype=float)[:, None]
        n = len(self.sets)
        p = self.params
        k = self.kind
        if k == "uniform":
            return np.full((t.shape[0], n), float(p["tension_n"]))
        if k == "flatness-feedback":  # the runner's live loop sets the targets; hold here
            return np.broadcast_to(self.hold_n, (t.shape[0], n)).copy()
        if k in ("table", "flatness"):
            vals = p.get("tensions_n")
            if vals is None:  # not resolved yet: hold
                return np.broadcast_to(self.hold_n, (t.shape[0], n)).copy()
            v = np.asarray(vals, dtype=float)
            return np.broadcast_to(v, (t.shape[0], n)).copy()
        if k == "step":
            lo = np.asarray(p.get("from_n", self.hold_n), dtype=float) * np.ones(n)
            hi = float(p["to_n"]) * np.ones(n)
            return np.where(t < float(p.get("at_s", 0.0)), lo, hi)
        if k == "ramp":
            lo = np.asarray(p.get("from_n", self.hold_n), dtype=float) * np.ones(n)
            hi = float(p["to_n"])
            frac = np.clip(t / self.duration_s, 0.0, 1.0)
            return lo + (hi - lo) * frac
        if k in ("sine", "decaying-sine"):
            amp = float(p["amplitude_n"])
            env = np.exp(-t / float(p["decay_s"])) if k == "decaying-sine" else 1.0
            w = 2.0 * math.pi * float(p["freq_hz"])
            return float(p["offset_n"]) + amp * env * np.sin(w * t - math.pi / 2 + self._phi())
        if k == "csv":
            assert self.csv_t_s is not None and self.csv_n is not None
            out = np.empty((t.shape[0], n))
            for j in range(n):
                out[:, j] = np.interp(t[:, 0], self.csv_t_s, self.csv_n[:, j])
            return out
        raise AssertionError(k)

    def bounds_n(self) -> tuple[float, float]:
        """Smallest and largest target the phase can produce (for limit checks)."""
        p = self.params
        k = self.kind
        if k == "uniform":
            return float(p["tension_n"]), float(p["tension_n"])
        if k == "flatness-feedback":
            return float(np.min(self.hold_n)), float(np.max(self.hold_n))
        if k in ("table", "flatness"):
            if p.get("tensions_n") is None:
                return float(np.min(self.hold_n)), float(np.max(self.hold_n))
            v = np.asarray(p["tensions_n"], dtype=float)
            return float(v.min()), float(v.max())
        if k in ("step", "ramp"):
            lo = np.asarray(p.get("from_n", self.hold_n), dtype=float)
            vals = [float(np.min(lo)), float(np.max(lo)), float(p["to_n"])]
            return min(vals), max(vals)
        if k in ("sine", "decaying-sine"):
            a = abs(float(p["amplitude_n"]))
            return float(p["offset_n"]) - a, float(p["offset_n"]) + a
        if k == "csv":
            assert self.csv_n is not None
            return float(self.csv_n.min()), float(self.csv_n.max())
        raise AssertionError(k)


class SlewLimiter:
    """Moves each setpoint toward its target by at most ``slew_n_per_s * dt`` per step."""

    def __init__(self, slew_n_per_s: float | None, initial_n: np.ndarray) -> None:
        self.slew_n_per_s = slew_n_per_s
        self.value_n = np.array(initial_n, dtype=float)

    def step(self, target_n: np.ndarray, dt_s: float) -> np.ndarray:
        target_n = np.asarray(target_n, dtype=float)
        if self.slew_n_per_s is None:
            self.value_n = target_n.copy()
        else:
            dmax = self.slew_n_per_s * max(dt_s, 0.0)
            self.value_n = self.value_n + np.clip(target_n - self.value_n, -dmax, dmax)
        return self.value_n.copy()


@dataclass
class Plan:
    """A validated plan. Time ``t_s`` runs from 0 to ``duration_s``."""

    name: str
    rate_hz: float
    n_sets: int
    limits: Limits
    phases: list[Phase]
    initial_tension_n: float
    path: Path | None = None
    _sampled: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)

    @property
    def duration_s(self) -> float:
        return self.phases[-1].t1_s if self.phases else 0.0

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def phase_index_at(self, t_s: float) -> int:
        """Index of the phase running at ``t_s`` (the last one after the end)."""
        for ph in self.phases:
            if t_s < ph.t1_s:
                return ph.index
        return len(self.phases) - 1

    def _relink(self) -> None:
        """Recompute phase start times and the values each phase holds at its start."""
        t = 0.0
        cur = np.full(self.n_sets, self.initial_tension_n)
        for ph in self.phases:
            ph.t0_s = t
            ph.hold_n = cur[list(ph.sets)].copy()
            end = ph.eval(np.array([ph.duration_s]))[0]
            cur = cur.copy()
            cur[list(ph.sets)] = end
            t += ph.duration_s
        self._sampled = None

    def held_at_start(self, index: int) -> np.ndarray:
        """Every set's raw target when phase ``index`` starts."""
        ph = self.phases[index]
        if ph.t0_s == 0.0:
            return np.full(self.n_sets, self.initial_tension_n)
        return self.targets(np.array([ph.t0_s - 1e-9]))[0]

    def targets(self, t_s: np.ndarray) -> np.ndarray:
        """Raw targets (no slew limit), shape (len(t_s), n_sets)."""
        t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
        out = np.full((len(t_s), self.n_sets), self.initial_tension_n)
        cur = np.full(self.n_sets, self.initial_tension_n)
        for ph in self.phases:
            idx = list(ph.sets)
            inside = (t_s >= ph.t0_s) & (t_s < ph.t1_s)
            after = t_s >= ph.t1_s
            end = ph.eval(np.array([ph.duration_s]))[0]
            if inside.any():
                rows = np.nonzero(inside)[0]
                block = np.broadcast_to(cur, (len(rows), self.n_sets)).copy()
                block[:, idx] = ph.eval(t_s[rows] - ph.t0_s)
                out[rows] = block
            cur = cur.copy()
            cur[idx] = end
            if after.any() and ph is self.phases[-1]:
                out[after] = cur
        return out

    def target_at(self, t_s: float) -> np.ndarray:
        """Raw targets of every set at plan time ``t_s`` (N)."""
        return self.targets(np.array([t_s]))[0]

    def sample(self, rate_hz: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Slew-limited setpoints at ``rate_hz`` (default: the plan rate): (t_s, (n_t, n_sets))."""
        rate = float(rate_hz or self.rate_hz)
        if rate_hz is None and self._sampled is not None:
            return self._sampled
        n = max(1, math.ceil(self.duration_s * rate - 1e-9))
        t = np.arange(n) / rate
        raw = self.targets(t)
        if self.limits.slew_n_per_s is not None:
            lim = SlewLimiter(
                self.limits.slew_n_per_s, np.full(self.n_sets, self.initial_tension_n)
            )
            raw = np.vstack([lim.step(r, 1.0 / rate) for r in raw])
        if rate_hz is None:
            self._sampled = (t, raw)
        return t, raw

    def setpoints_at(self, t_s: float) -> np.ndarray:
        """Setpoints (slew-limited) of every set at ``t_s``, as the runner streams them."""
        if self.limits.slew_n_per_s is None:
            return self.target_at(t_s)
        t, sp = self.sample()
        k = int(np.clip(math.floor(t_s * self.rate_hz + 1e-9), 0, len(t) - 1))
        return sp[k].copy()

    def unresolved_flatness(self) -> list[Phase]:
        return [
            p for p in self.phases if p.kind == "flatness" and p.params.get("tensions_n") is None
        ]

    def flatness_limits(self, ph: Phase) -> Limits:
        """The tension range flatness phase ``ph`` may use: its own min/max_tension_n within
        the plan's limits (what the solver gets)."""
        lim = self.limits
        lo = max(lim.tension_min_n, float(ph.params.get("min_tension_n", lim.tension_min_n)))
        hi = min(lim.tension_max_n, float(ph.params.get("max_tension_n", lim.tension_max_n)))
        return Limits(tension_min_n=lo, tension_max_n=hi, slew_n_per_s=lim.slew_n_per_s)

    def resolve_flatness(self, solver: FlatnessSolver) -> None:
        """Fill in ``tensions_n`` of flatness phases that have none (calls the membrane model)."""
        for ph in self.unresolved_flatness():
            t = np.asarray(
                solver(
                    self.n_sets,
                    ph.disturbance,
                    ph.dead_sets(),
                    self.flatness_limits(ph),
                    ph.params.get("mean_tension_n"),
                ),
                dtype=float,
            )
            if t.shape != (self.n_sets,) or not np.all(np.isfinite(t)):
                raise ValueError(f"flatness solver returned {t!r} for phase {ph.name!r}")
            ph.params["tensions_n"] = [float(x) for x in t[list(ph.sets)]]
        self._relink()
        check_limits(self)


def check_limits(plan: Plan) -> None:
    """Every phase's targets within the plan's tension limits (ValueError naming the phase)."""
    lim = plan.limits
    for ph in plan.phases:
        lo, hi = ph.bounds_n()
        if lo < lim.tension_min_n - 1e-9 or hi > lim.tension_max_n + 1e-9:
            raise ValueError(
                f"phase[{ph.index}] {ph.name!r}: targets span {lo:.3g}..{hi:.3g} N, outside the "
                f"limits {lim.tension_min_n:g}..{lim.tension_max_n:g} N"
            )


class _PlanChecker:
    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.text = text

    def fail(
        self,
        key: str,
        why: str,
        index: int | None = None,
        name: str | None = None,
        leaf: str | None = None,
    ):
        if index is None:
            table = "limits" if key.startswith("limits.") else None
            line = find_line(self.text, table, None, leaf or key.split(".")[-1])
            raise ConfigFileError(self.path, why, key=key, line=line)
        line = find_line(self.text, "phase", index, leaf)
        label = f"phase[{index}]" + (f" {name!r}" if name else "")
        raise ConfigFileError(self.path, why, key=f"{label}.{leaf}" if leaf else label, line=line)


def _num(
    c: _PlanChecker,
    v: Any,
    key: str,
    *,
    positive: bool = False,
    nonneg: bool = False,
    index: int | None = None,
    name: str | None = None,
    leaf: str | None = None,
) -> float:
    if not is_number(v):
        c.fail(key, f"must be a number, got {v!r}", index, name, leaf)
    if not math.isfinite(v):
        c.fail(key, f"must be finite, got {v}", index, name, leaf)
    if positive and v <= 0:
        c.fail(key, f"must be > 0, got {v}", index, name, leaf)
    if nonneg and v < 0:
        c.fail(key, f"must be >= 0, got {v}", index, name, leaf)
    return float(v)


def _check_flatness_range(c: _PlanChecker, i: int, ph: Phase, lim: Limits) -> None:
    """A flatness phase's min/max_tension_n must lie within the plan's limits (the planner
    gets that range), with its mean_tension_n inside it."""
    for k in ("min_tension_n", "max_tension_n"):
        v = ph.params.get(k)
        if v is not None and not lim.tension_min_n <= v <= lim.tension_max_n:
            c.fail(k, f"{v:g} N is outside the plan's limits {lim.tension_min_n:g}.."
                   f"{lim.tension_max_n:g} N", i, ph.name, k)  # fmt: skip
    mean = ph.params.get("mean_tension_n")
    lo = ph.params.get("min_tension_n", lim.tension_min_n)
    hi = ph.params.get("max_tension_n", lim.tension_max_n)
    if mean is not None and not lo <= mean <= hi:
        c.fail("mean_tension_n", f"{mean:g} N is outside the phase's range {lo:g}..{hi:g} N",
               i, ph.name, "mean_tension_n")  # fmt: skip


def load_plan(path: str | Path, *, n_sets: int | None = None) -> Plan:
    """Parse and validate a plan file (ConfigFileError naming file, line, phase and key).

    ``n_sets`` (e.g. the fleet's size) must match the plan's ``sets`` when given.
    """
    p = Path(path)
    data, text = load_toml(p)
    return parse_plan(data, text, p, n_sets=n_sets)


def parse_plan(data: dict[str, Any], text: str, p: Path, *, n_sets: int | None = None) -> Plan:
    """Validate an already parsed plan table (see :func:`load_plan`)."""
    c = _PlanChecker(p, text)
    for k in data:
        if k not in ("name", "rate_hz", "sets", "limits", "phase", "initial_tension_n"):
            c.fail(
                k,
                "unknown top-level key (expected name, rate_hz, sets, initial_tension_n, "
                "limits, phase)",
            )
    name = data.get("name", p.stem)
    if not isinstance(name, str) or not name:
        c.fail("name", f"must be a non-empty string, got {name!r}")
    rate = _num(c, data.get("rate_hz", 10.0), "rate_hz", positive=True)
    if rate > MAX_RATE_HZ:
        c.fail("rate_hz", f"{rate:g} Hz is above the maximum {MAX_RATE_HZ:g} Hz")
    ns = data.get("sets", n_sets if n_sets is not None else 20)
    if isinstance(ns, bool) or not isinstance(ns, int) or not 1 <= ns <= wire.MAX_SET_ID + 1:
        c.fail(
            "sets", f"must be the number of sets, an integer 1..{wire.MAX_SET_ID + 1}, got {ns!r}"
        )
    if n_sets is not None and ns != n_sets:
        c.fail("sets", f"the plan is for {ns} sets but the fleet has {n_sets}")

    lim_raw = data.get("limits", {})
    if not isinstance(lim_raw, dict):
        c.fail("limits", "must be a table")
    for k in lim_raw:
        if k not in ("tension_min_n", "tension_max_n", "slew_n_per_s"):
            c.fail(
                f"limits.{k}", "unknown key (expected tension_min_n, tension_max_n, slew_n_per_s)"
            )
    tmin = _num(c, lim_raw.get("tension_min_n", 0.0), "limits.tension_min_n", nonneg=True)
    tmax = _num(
        c, lim_raw.get("tension_max_n", wire.MAX_TENSION_N), "limits.tension_max_n", positive=True
    )
    if tmin >= tmax:
        c.fail("limits.tension_max_n", f"must be above tension_min_n ({tmax:g} <= {tmin:g})")
    if tmax > wire.MAX_TENSION_N:
        c.fail(
            "limits.tension_max_n", f"{tmax:g} N exceeds the wire limit {wire.MAX_TENSION_N:g} N"
        )
    slew = lim_raw.get("slew_n_per_s")
    if slew is not None:
        slew = _num(c, slew, "limits.slew_n_per_s", positive=True)
    limits = Limits(tmin, tmax, slew)
    init = _num(c, data.get("initial_tension_n", tmin), "initial_tension_n")
    if not tmin <= init <= tmax:
        c.fail("initial_tension_n", f"{init:g} N is outside the limits {tmin:g}..{tmax:g} N")

    raw_phases = data.get("phase")
    if not raw_phases:
        c.fail("phase", "a plan needs at least one [[phase]]")
    if not isinstance(raw_phases, list) or not all(isinstance(x, dict) for x in raw_phases):
        c.fail("phase", "must be an array of tables ([[phase]])")
    phases: list[Phase] = []
    names: dict[str, int] = {}
    for i, raw in enumerate(raw_phases):
        ph = _parse_phase(c, i, raw, ns, p.parent)
        if ph.kind in ("flatness", "flatness-feedback"):
            _check_flatness_range(c, i, ph, limits)
        if ph.name in names:
            c.fail(
                "name", f"duplicate phase name (also phase[{names[ph.name]}])", i, ph.name, "name"
            )
        names[ph.name] = i
        phases.append(ph)
    plan = Plan(
        name=name,
        rate_hz=rate,
        n_sets=ns,
        limits=limits,
        phases=phases,
        initial_tension_n=init,
        path=p.resolve(),
    )
    plan._relink()
    for ph in plan.phases:
        lo, hi = ph.bounds_n()
        if lo < tmin - 1e-9 or hi > tmax + 1e-9:
            which = _bound_key(ph, lo < tmin - 1e-9)
            c.fail(
                which,
                f"targets span {lo:.4g}..{hi:.4g} N, outside the plan limits {tmin:g}..{tmax:g} N",
                ph.index,
                ph.name,
                which,
            )
    if plan.duration_s > MAX_DURATION_S:
        c.fail("phase", f"total duration {plan.duration_s:g} s exceeds {MAX_DURATION_S:g} s")
    return plan


def _bound_key(ph: Phase, low: bool) -> str:
    """The key most likely responsible for an out-of-limit phase (for the error's line)."""
    return {
        "uniform": "tension_n",
        "table": "tensions_n",
        "flatness": "tensions_n",
        "flatness-feedback": "min_tension_n",
        "step": "to_n" if "from_n" not in ph.params else "from_n",
        "ramp": "to_n" if "from_n" not in ph.params else "from_n",
        "sine": "amplitude_n",
        "decaying-sine": "amplitude_n",
        "csv": "file",
    }[ph.kind]


class _PhaseReader:
    """Reads and checks the values of one raw ``[[phase]]`` table (errors name phase and key)."""

    def __init__(self, c: _PlanChecker, i: int, raw: dict[str, Any], name: str) -> None:
        self.c = c
        self.i = i
        self.raw = raw
        self.name = name

    def fail(self, key: str, why: str, leaf: str | None = None) -> None:
        self.c.fail(key, why, self.i, self.name, leaf)

    def num(self, k: str, **kw: Any) -> float:
        return _num(self.c, self.raw[k], k, index=self.i, name=self.name, leaf=k, **kw)

    def num_list(self, k: str, n: int) -> list[float]:
        v = self.raw[k]
        if not isinstance(v, list) or len(v) != n:
            self.fail(
                k,
                f"must be a list of {n} numbers (one per addressed set), got "
                f"{len(v) if isinstance(v, list) else type(v).__name__}",
                k,
            )
        for j, x in enumerate(v):
            if not is_finite_number(x):
                self.fail(k, f"item {j} must be a finite number, got {x!r}", k)
        return [float(x) for x in v]


def _parse_phase(c: _PlanChecker, i: int, raw: dict[str, Any], ns: int, base: Path) -> Phase:
    kind, name = _phase_kind_and_name(c, i, raw)
    r = _PhaseReader(c, i, raw, name)
    sets = _phase_sets(r, ns)
    params: dict[str, Any] = {}
    ph = Phase(index=i, name=name, kind=kind, duration_s=0.0, sets=sets, params=params)
    if kind == "uniform":
        params["tension_n"] = r.num("tension_n")
    elif kind == "table":
        params["tensions_n"] = r.num_list("tensions_n", len(sets))
    elif kind in ("step", "ramp"):
        params["to_n"] = r.num("to_n")
        if "from_n" in raw:
            params["from_n"] = r.num("from_n")
        if "at_s" in raw:
            params["at_s"] = r.num("at_s", nonneg=True)
    elif kind in ("sine", "decaying-sine"):
        _sine_params(r, kind, len(sets), params)
    elif kind == "csv":
        f = raw["file"]
        if not isinstance(f, str) or not f:
            r.fail("file", f"must be a CSV path, got {f!r}", "file")
        fp = Path(f) if Path(f).is_absolute() else base / f
        params["file"] = str(fp)
        ph.csv_t_s, ph.csv_n = _load_csv(c, fp, sets, i, name)
    elif kind == "flatness":
        _flatness_params(r, ns, len(sets), params)
    elif kind == "flatness-feedback":
        _flatness_range_params(r, params)
        if "max_step_n" in raw:
            params["max_step_n"] = r.num("max_step_n", positive=True)
    ph.duration_s = _phase_duration(r, ph)
    return ph


def _phase_kind_and_name(c: _PlanChecker, i: int, raw: dict[str, Any]) -> tuple[str, str]:
    """The phase's kind and name; every key known for that kind, every required key given."""
    kind = raw.get("kind")
    rname = raw.get("name")
    label = rname if isinstance(rname, str) else None
    if kind is None:
        c.fail("kind", f"missing kind (one of {', '.join(PHASE_KINDS)})", i, label, None)
    if kind not in PHASE_KINDS:
        c.fail("kind", f"must be one of {', '.join(PHASE_KINDS)}, got {kind!r}", i, label, "kind")
    name = rname if rname is not None else f"{kind}-{i}"
    if not isinstance(name, str) or not name or len(name) > 64:
        c.fail("name", f"must be a string of 1-64 characters, got {name!r}", i, None, "name")
    allowed = _COMMON_KEYS | _KIND_KEYS[kind]
    for k in raw:
        if k not in allowed:
            c.fail(
                k,
                f"unknown key for a {kind} phase (expected {', '.join(sorted(allowed))})",
                i,
                name,
                k,
            )
    for k in _REQUIRED[kind]:
        if k not in raw:
            c.fail(k, f"a {kind} phase needs {k}", i, name, None)
    return kind, name


def _phase_sets(r: _PhaseReader, ns: int) -> tuple[int, ...]:
    """The sets a phase addresses: ``"all"`` or a list of distinct set ids."""
    sets_raw = r.raw.get("sets", "all")
    if sets_raw == "all":
        return tuple(range(ns))
    if not isinstance(sets_raw, list) or not sets_raw:
        r.fail("sets", f'must be "all" or a non-empty list of set ids, got {sets_raw!r}', "sets")
    for s in sets_raw:
        if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < ns:
            r.fail("sets", f"unknown set {s!r}: the plan has sets 0..{ns - 1}", "sets")
    if len(set(sets_raw)) != len(sets_raw):
        r.fail("sets", "lists a set more than once", "sets")
    return tuple(sets_raw)


def _sine_params(r: _PhaseReader, kind: str, n: int, params: dict[str, Any]) -> None:
    """Parameters of a sine or decaying-sine phase over ``n`` sets."""
    raw = r.raw
    params["offset_n"] = r.num("offset_n")
    params["amplitude_n"] = r.num("amplitude_n", nonneg=True)
    params["freq_hz"] = r.num("freq_hz", positive=True)
    if "phase_offsets_rad" in raw and "phase_step_rad" in raw:
        r.fail(
            "phase_step_rad", "give phase_offsets_rad or phase_step_rad, not both", "phase_step_rad"
        )
    if "phase_offsets_rad" in raw:
        params["phase_offsets_rad"] = r.num_list("phase_offsets_rad", n)
    if "phase_step_rad" in raw:
        params["phase_step_rad"] = r.num("phase_step_rad")
    if kind == "decaying-sine":
        params["decay_s"] = r.num("decay_s", positive=True)


def _flatness_params(r: _PhaseReader, ns: int, n: int, params: dict[str, Any]) -> None:
    """Parameters of a flatness phase over ``n`` of the plan's ``ns`` sets."""
    raw = r.raw
    d = raw.get("disturbance", "none")
    if not isinstance(d, str) or not (
        d in ("none", "hot-spot", "quadratic") or d.startswith("dead-set:")
    ):
        r.fail(
            "disturbance",
            f"must be none, hot-spot, quadratic or dead-set:N, got {d!r}",
            "disturbance",
        )
    if d.startswith("dead-set:"):
        tail = d.split(":", 1)[1]
        if not tail.isdigit() or not 0 <= int(tail) < ns:
            r.fail(
                "disturbance", f"dead-set:N needs a set id 0..{ns - 1}, got {d!r}", "disturbance"
            )
    params["disturbance"] = d
    if "dead_sets" in raw:
        v = raw["dead_sets"]
        if not isinstance(v, list) or not all(
            isinstance(x, int) and not isinstance(x, bool) and 0 <= x < ns for x in v
        ):
            r.fail("dead_sets", f"must be a list of set ids 0..{ns - 1}", "dead_sets")
        params["dead_sets"] = list(v)
    if "tensions_n" in raw:
        params["tensions_n"] = r.num_list("tensions_n", n)
    _flatness_range_params(r, params)


def _flatness_range_params(r: _PhaseReader, params: dict[str, Any]) -> None:
    """``mean_tension_n`` and ``min/max_tension_n`` of a flatness or flatness-feedback phase."""
    raw = r.raw
    if "mean_tension_n" in raw:
        params["mean_tension_n"] = r.num("mean_tension_n", positive=True)
    for k in ("min_tension_n", "max_tension_n"):
        if k in raw:
            params[k] = r.num(k, nonneg=True)
    lo, hi = params.get("min_tension_n"), params.get("max_tension_n")
    if lo is not None and hi is not None and not lo < hi:
        r.fail("max_tension_n", f"must be above min_tension_n ({hi:g} <= {lo:g})", "max_tension_n")
    mean = params.get("mean_tension_n")
    if mean is not None and not ((lo is None or mean >= lo) and (hi is None or mean <= hi)):
        r.fail("mean_tension_n", f"{mean:g} N is outside min/max_tension_n", "mean_tension_n")


def _phase_duration(r: _PhaseReader, ph: Phase) -> float:
    """``duration_s`` (a csv phase defaults to its last time); a step must fall inside it."""
    if "duration_s" in r.raw:
        dur = r.num("duration_s")
        if dur <= 0:
            r.fail("duration_s", f"must be > 0 s, got {dur:g}", "duration_s")
    elif ph.kind == "csv" and ph.csv_t_s is not None:
        dur = float(ph.csv_t_s[-1])
        if dur <= 0:
            r.fail("file", "the CSV spans no time; give duration_s", "file")
    else:
        r.fail("duration_s", "missing duration_s", None)
    if ph.kind == "step" and ph.params.get("at_s", 0.0) > dur:
        r.fail(
            "at_s",
            f"the step at {ph.params['at_s']:g} s is after the phase end ({dur:g} s)",
            "at_s",
        )
    return dur


def _load_csv(
    c: _PlanChecker, fp: Path, sets: tuple[int, ...], i: int, name: str
) -> tuple[np.ndarray, np.ndarray]:
    try:
        with fp.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except OSError as e:
        c.fail("file", f"cannot read {fp}: {e}", i, name, "file")
    if len(rows) < 2:
        c.fail("file", f"{fp} needs a header (t_s,set_0,...) and at least one row", i, name, "file")
    header = [h.strip() for h in rows[0]]
    if "t_s" not in header:
        c.fail("file", f"{fp} has no t_s column (header: {', '.join(header)})", i, name, "file")
    cols = {h: j for j, h in enumerate(header)}
    missing = [f"set_{s}" for s in sets if f"set_{s}" not in cols]
    if missing:
        c.fail("file", f"{fp} lacks columns {', '.join(missing)}", i, name, "file")
    t = []
    vals = []
    for r, row in enumerate(rows[1:], start=2):
        if not row or all(not x.strip() for x in row):
            continue
        try:
            tv = float(row[cols["t_s"]])
            vv = [float(row[cols[f"set_{s}"]]) for s in sets]
        except (ValueError, IndexError):
            c.fail("file", f"{fp}:{r}: not a row of numbers: {row!r}", i, name, "file")
        if not math.isfinite(tv) or not all(math.isfinite(x) for x in vv):
            c.fail("file", f"{fp}:{r}: NaN or infinite value", i, name, "file")
        if t and tv <= t[-1]:
            c.fail(
                "file",
                f"{fp}:{r}: t_s must increase strictly ({tv:g} after {t[-1]:g})",
                i,
                name,
                "file",
            )
        if tv < 0:
            c.fail("file", f"{fp}:{r}: negative t_s {tv:g}", i, name, "file")
        t.append(tv)
        vals.append(vv)
    return np.asarray(t), np.asarray(vals).reshape(len(t), len(sets))


def plan_summary(plan: Plan) -> list[dict[str, Any]]:
    """One row per phase (for ``plan show`` and reports)."""
    rows = []
    for ph in plan.phases:
        lo, hi = ph.bounds_n()
        rows.append(
            {
                "index": ph.index,
                "name": ph.name,
                "kind": ph.kind,
                "t0_s": ph.t0_s,
                "duration_s": ph.duration_s,
                "sets": "all" if len(ph.sets) == plan.n_sets else list(ph.sets),
                "min_n": lo,
                "max_n": hi,
                "resolved": not (ph.kind == "flatness" and ph.params.get("tensions_n") is None),
            }
        )
    return rows


def scaled(plan: Plan, factor: float) -> Plan:
    """A copy of ``plan`` with every duration (and step time, CSV time) times ``factor``.

    Frequencies and decay constants stay: a shorter demo shows fewer periods, not faster
    ones (the plant cannot follow faster references anyway).
    """
    import copy

    if not (math.isfinite(factor) and factor > 0):
        raise ValueError(f"scale factor must be > 0, got {factor!r}")
    q = copy.deepcopy(plan)
    for ph in q.phases:
        ph.duration_s *= factor
        if "at_s" in ph.params:
            ph.params["at_s"] *= factor
        if ph.csv_t_s is not None:
            ph.csv_t_s = ph.csv_t_s * factor
    q._relink()
    return q
