"""Automatic feedback-gain tuning for FEEDBACK ALONE on the simulated set, under a noise bound.

Procedure (deterministic for a given seed; what ``sma-agent tune`` runs):

1. Plant: the simulated set (default ``PlantParams``) with its gauge noise and quantisation;
   the controller is the production :class:`Controller` with feedback only (``pi`` or
   ``pi-p3``) at the agent period (100 Hz).
2. Cost: ``J = RMS(step) + RMS(sine at 1/15 Hz)`` (thesis eq. 3.5 on the measured tension),
   the step going ``lo -> hi -> lo`` and the sine spanning ``lo..hi`` (eq. 3.4 shape, true Hz).
3. Constraint (command noise): the setpoint is held at 25, 50 and 75 % of the range; after
   ``probe_settle_s`` the standard deviation of the command over ``probe_window_s`` must stay
   at or below ``noise_bound_v`` (0.1 V) at every level. That std is what gauge noise,
   quantisation and hysteresis limit cycles make of the gains. Candidates are held to
   ``noise_bound_v * margin`` (margin 0.9) so that other noise realisations keep the bound;
   only candidates that meet it can be returned.
4. Search in log-gain space: a coarse grid, then Nelder-Mead from the best feasible grid
   point with a penalty outside the bound; the best FEASIBLE evaluation wins. ``pi-p3``
   starts from the tuned ``pi`` and adds the cubic gain.

Without the bound (``noise_bound_v=None``) the optimum runs to the gain ceiling: a relay that
turns gauge noise into volts of chatter (a prototype found Kp of about 31 V/N), which is why
the bound exists. The feedforward runs of the experiment reuse these gains unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import minimize

from actuator_agent.control.controller import Controller, ControllerConfig
from actuator_agent.control.output_stage import OutputLimits
from actuator_agent.lab.closed_loop import (
    StepSpec,
    rms,
    run_closed_loop,
    sine_reference,
    step_reference,
)
from actuator_agent.model.wire_thermal import StatedEnvironment
from sim.plant import SmaPlant
from sim.plant_params import PlantParams

FB_KINDS = ("pi", "pi-p3", "pid", "pid-p3")
KP_RANGE = (0.05, 100.0)
KI_RANGE = (0.01, 50.0)
KT_RANGE = (1e-4, 10.0)
KD_RANGE = (1e-3, 10.0)


@dataclass(frozen=True)
class TuningConfig:
    """What the tuning runs on and how hard it searches."""

    lo_n: float
    hi_n: float
    plant: PlantParams = field(default_factory=PlantParams)
    period_s: float = 0.01
    limits: OutputLimits = field(default_factory=OutputLimits)
    noise_bound_v: float | None = 0.1
    margin: float = 0.9
    sine_hz: float = 1.0 / 15.0
    sine_periods: float = 2.0
    step: StepSpec = field(default_factory=StepSpec)
    probe_levels: tuple[float, ...] = (0.25, 0.5, 0.75)
    probe_settle_s: float = 15.0
    probe_window_s: float = 15.0
    seed: int = 0
    max_evals: int = 40
    observer: Any = None  # the set's ObserverParams (protection); None: the controller's default

    def __post_init__(self) -> None:
        if not (math.isfinite(self.lo_n) and math.isfinite(self.hi_n) and self.lo_n < self.hi_n):
            raise ValueError(f"tuning: need lo_n < hi_n, got {self.lo_n!r}, {self.hi_n!r}")
        if self.noise_bound_v is not None and not self.noise_bound_v > 0:
            raise ValueError(f"tuning: noise_bound_v must be > 0 or None, got {self.noise_bound_v}")
        if not 0 < self.margin <= 1:
            raise ValueError(f"tuning: margin must be in (0, 1], got {self.margin!r}")


@dataclass
class Evaluation:
    """One candidate's figures."""

    gains: dict[str, float]
    rms_step_n: float
    rms_sine_n: float
    noise_std_v: float
    feasible: bool

    @property
    def cost(self) -> float:
        return self.rms_step_n + self.rms_sine_n

    def to_dict(self) -> dict[str, Any]:
        return {
            "gains": dict(self.gains),
            "rms_step_n": self.rms_step_n,
            "rms_sine_n": self.rms_sine_n,
            "cost_n": self.cost,
            "noise_std_v": self.noise_std_v,
            "feasible": self.feasible,
        }


@dataclass
class TuningResult:
    kind: str
    best: Evaluation
    evaluations: int
    history: list[Evaluation]

    @property
    def gains(self) -> dict[str, float]:
        return dict(self.best.gains)


def _gain_names(kind: str) -> list[str]:
    names = ["kp_v_per_n", "ki_v_per_ns"]
    if kind.startswith("pid"):
        names.append("kd_v_s_per_n")
    if kind.endswith("-p3"):
        names.append("kt_v_per_n3")
    return names


_RANGES = {
    "kp_v_per_n": KP_RANGE,
    "ki_v_per_ns": KI_RANGE,
    "kd_v_s_per_n": KD_RANGE,
    "kt_v_per_n3": KT_RANGE,
}


class _Evaluator:
    """Runs candidates on one plant with fixed references (arrays built once)."""

    def __init__(self, kind: str, cfg: TuningConfig) -> None:
        self.kind = kind
        self.cfg = cfg
        dt = cfg.period_s
        t_step = np.arange(round(cfg.step.duration_s / dt)) * dt
        self.step_ref = step_reference(t_step, cfg.lo_n, cfg.hi_n, cfg.step)
        t_sine = np.arange(round(cfg.sine_periods / cfg.sine_hz / dt)) * dt
        self.sine_ref = sine_reference(cfg.sine_hz, t_sine, cfg.lo_n, cfg.hi_n)
        n_settle = round(cfg.probe_settle_s / dt)
        n_win = round(cfg.probe_window_s / dt)
        self.probe_refs = [
            np.full(n_settle + n_win, cfg.lo_n + lv * (cfg.hi_n - cfg.lo_n))
            for lv in cfg.probe_levels
        ]
        self.n_settle = n_settle
        self.plant = SmaPlant(cfg.plant, seed=cfg.seed)
        self.history: list[Evaluation] = []
        self.cache: dict[tuple, Evaluation] = {}

    def controller(self, gains: dict[str, float]) -> Controller:
        # without the set's observer: the tuning plant's stated environment (what an agent of
        # a simulated set states), not the unstated vacuum model that would derate the trials
        env = (
            StatedEnvironment.of_simulated_plant(self.cfg.plant, "the tuning plant")
            if self.cfg.observer is None
            else None
        )
        cc = ControllerConfig(
            kind=self.kind,
            limits=self.cfg.limits,
            observer=self.cfg.observer,
            environment=env,
            **gains,
        )
        return Controller(cc, None, self.cfg.period_s)

    def noise_std(self, ctl: Controller) -> float:
        worst = 0.0
        for ref in self.probe_refs:
            r = run_closed_loop(ctl, self.plant, ref, record=False)
            worst = max(worst, float(np.std(r["voltage_v"][self.n_settle :])))
        return worst

    def __call__(self, gains: dict[str, float]) -> Evaluation:
        key = tuple(round(math.log(gains[k]), 6) for k in sorted(gains))
        if key in self.cache:
            return self.cache[key]
        ctl = self.controller(gains)
        bound = self.cfg.noise_bound_v
        std = self.noise_std(ctl)
        rs = run_closed_loop(ctl, self.plant, self.step_ref, record=False)
        rn = run_closed_loop(ctl, self.plant, self.sine_ref, record=False)
        ev = Evaluation(
            gains=dict(gains),
            rms_step_n=rms(rs["tension_n"] - rs["setpoint_n"]),
            rms_sine_n=rms(rn["tension_n"] - rn["setpoint_n"]),
            noise_std_v=std,
            feasible=bound is None or std <= bound * self.cfg.margin,
        )
        self.cache[key] = ev
        self.history.append(ev)
        return ev


def _penalised(ev: Evaluation, cfg: TuningConfig) -> float:
    if ev.feasible or cfg.noise_bound_v is None:
        return ev.cost
    excess = ev.noise_std_v / (cfg.noise_bound_v * cfg.margin) - 1.0
    return ev.cost * (1.0 + 10.0 * excess) + 1.0


def _best_feasible(history: list[Evaluation]) -> Evaluation | None:
    ok = [e for e in history if e.feasible]
    return min(ok, key=lambda e: e.cost) if ok else None


def tune_feedback(
    kind: str,
    cfg: TuningConfig,
    start: dict[str, float] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> TuningResult:
    """Tune ``kind`` (pi, pi-p3, pid, pid-p3) for feedback alone; see the module doc."""
    if kind not in FB_KINDS:
        raise ValueError(f"tuning: kind must be one of {list(FB_KINDS)}, got {kind!r}")
    ev = _Evaluator(kind, cfg)
    names = _gain_names(kind)
    total = cfg.max_evals
    lo = np.log([_RANGES[n][0] for n in names])
    hi = np.log([_RANGES[n][1] for n in names])

    def tick() -> None:
        if progress is not None:
            progress(min(len(ev.history), total), total)

    # 1. coarse grid (only over the gains not given by ``start``)
    grid: list[dict[str, float]] = []
    base = dict(start or {})
    if "kp_v_per_n" not in base or "ki_v_per_ns" not in base:
        for kp in (1.0, 3.0, 10.0, 30.0):
            for ki in (0.1, 0.5, 2.5):
                grid.append({**base, "kp_v_per_n": kp, "ki_v_per_ns": ki})
    else:
        grid.append(dict(base))
    extra = [n for n in names if n not in ("kp_v_per_n", "ki_v_per_ns")]
    for name in extra:
        vals = (0.01, 0.1, 1.0)
        grid = [{**g, name: v} for g in grid for v in vals]
    for g in grid:
        for n in names:
            g.setdefault(n, math.sqrt(_RANGES[n][0] * _RANGES[n][1]))
        ev({n: g[n] for n in names})
        tick()
    seed = _best_feasible(ev.history) or min(ev.history, key=lambda e: _penalised(e, cfg))

    # 2. Nelder-Mead in log space from the best grid point
    budget = max(0, cfg.max_evals - len(ev.history))

    def f(z: np.ndarray) -> float:
        z = np.clip(z, lo, hi)
        e = ev({n: float(math.exp(v)) for n, v in zip(names, z, strict=True)})
        tick()
        return _penalised(e, cfg)

    if budget > 0:
        z0 = np.log([seed.gains[n] for n in names])
        simplex = [z0] + [z0 + np.eye(len(names))[i] * 0.5 for i in range(len(names))]
        minimize(
            f,
            z0,
            method="Nelder-Mead",
            options={
                "maxfev": budget,
                "initial_simplex": np.array(simplex),
                "xatol": 0.02,
                "fatol": 1e-4,
            },
        )
    best = _best_feasible(ev.history)
    if best is None:
        raise RuntimeError(
            f"tuning {kind}: no candidate met the noise bound {cfg.noise_bound_v} V "
            f"(lowest std {min(e.noise_std_v for e in ev.history):.3g} V)"
        )
    return TuningResult(kind, best, len(ev.history), list(ev.history))


def tune_all(
    cfg: TuningConfig,
    kinds: tuple[str, ...] = ("pi", "pi-p3"),
    progress: Callable[[str, int, int], None] | None = None,
) -> dict[str, TuningResult]:
    """Tune each kind; a ``-p3`` kind starts from its tuned base kind's Kp, Ki."""
    out: dict[str, TuningResult] = {}
    for kind in kinds:
        base_kind = kind[:-3] if kind.endswith("-p3") else None
        start = None
        if base_kind in out:
            start = {k: v for k, v in out[base_kind].gains.items()}
        cb = (lambda d, t, k=kind: progress(k, d, t)) if progress is not None else None
        out[kind] = tune_feedback(kind, cfg, start=start, progress=cb)
    return out


def check_noise(kind: str, gains: dict[str, float], cfg: TuningConfig, seed: int) -> float:
    """The worst steady-state command std (V) of ``gains`` with another noise seed."""
    ev = _Evaluator(kind, replace(cfg, seed=seed))
    return ev.noise_std(ev.controller(gains))
