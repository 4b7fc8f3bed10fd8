"""The thesis experiment (ch. 3, Table 3.1) on the in-process simulated set, in simulated time.

0. Probe the set (``probe_set``: ``model.excitation.probe`` through the output stage), identify
   its thermal model (``model.thermal_identify``: convection fitted, anchored on the
   datasheet's transformation temperatures and the thermometer's ambient), set the armed
   minimum from it and place the identification sine; a set that cannot be identified is
   reported (``extra["trackable"]``) and runs the feedback rows only, or, when not even the
   probe works, raises ``SetNotIdentifiable``. Every later run's output stage uses that
   thermal model with its margin (``thermal_identify.PROTECTION_MARGIN``).
1. Identify: a decaying sine at 1/15 Hz (0-6 V, the thesis' identification input, where the
   thermal model says it spans the transformation; else the placed one) on the simulated set
   through the protected output stage, fitted by ``actuator_agent.model.identify.identify``
   with the chosen model kind and input.
2. Reference range: 10-90 % of the tension span seen in that record (``lo_n..hi_n``);
   ``tension_span_n = hi_n - lo_n`` normalises the NRMSE.
3. Tune the feedback gains for feedback alone (``actuator_agent.lab.tuning``); the feedforward
   rows reuse the same gains.
4. Run ff, pi, ff+pi, pi-p3, ff+pi-p3 and the ``floor`` (bang-bang: u_max below the setpoint,
   u_min above) on sines at 1/10, 1/15, 1/20, 1/25, 1/50 Hz (eq. 3.4's shape, true Hz,
   ``sine_periods`` periods, the first ``skip_periods`` excluded from the RMS as the start
   transient) and on a step up and down.
5. RMS (eq. 3.5) and NRMSE of the TRUE tension against the setpoint (the simulator knows
   it; the measured-tension RMS, which adds the gauge noise to every row, is reported as
   ``rms_measured_n``), step overshoot and settling with and without feedforward.

Every run uses the production :class:`Controller` and output stage at the agent period.

Identification in the useful range: the record is the thesis' 0-6 V decaying sine; its top
cycles pass Af, where thermal expansion makes the tension sag, so the fit is (a) monotone
(Maxwell k >= 0, PI weights >= 0: the inverse is never singular), (b) masked to the useful
range: only samples whose tension lies within 5-95 % of the record's span count in the
residual (``ident_focus``; the dead band, the saturation and the sag carry no weight; the
thermal filter still runs over every sample), and (c) for the temperature input, the thermal
time constant stays within 1-10 s. The fit profiles tau over that range and basin-hops
(``actuator_agent.model.identify``); the seeds it was checked on, and what it changed, are in
the README's results.

Default model: modified Maxwell (n = 8) on the estimated wire temperature (eq. 2.1; the
thesis' future work), chosen by measurement: every kind x input was run with ``sma-agent
compare``; it has the lowest summed FF+PI-P3 RMS over the five sines and is the only
identified model whose FF also helps with the gate off.

Default gate: ``"fade"`` (``actuator_agent.control.controller``): while the setpoint moves, 4 sigma
wide and fully off 1 sigma above the setpoint; on a held setpoint 3 sigma wide and off 6 sigma
above (as quiet as feedback alone); sigma = this plant's gauge noise in N (``gauge_noise_n``).
Every sine here is in the moving mode after its first (skipped) period. The gates tried (with
their reductions, the 1/10 Hz ratio to the floor and the chatter) are tabled in the README's
results. Every FF gain above the open-loop ("off") gate is feedback by another name: a gate
that removes u_ff over a band of b newtons adds a loop gain of about u_ff / b, which is why
its chatter scales with 1/b. The open-loop FF is poor because the identified Maxwell inverse
has no flat reversal (all elements stick: steepest slope), while the plant needs a step of u
at each reversal; even the exact required voltage as FF, ungated, does little better than
PI-P3 at 1/50 Hz, so the target there needs the gate's loop gain; the fade gate gets it with
about half the chatter of the thesis gate.
``alt_gates`` re-runs the FF rows with the other gates (``sma-agent compare``).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from actuator_agent.control.controller import Controller, ControllerConfig, fade_gate_for_noise
from actuator_agent.control.output_stage import OutputLimits
from actuator_agent.lab.closed_loop import (
    StepSpec,
    rms,
    run_closed_loop,
    sine_reference,
    step_metrics,
    step_reference,
)
from actuator_agent.lab.tuning import TuningConfig, tune_all
from sim import signals
from sim.plant import SmaPlant, run_openloop
from sim.plant_params import PlantParams

CONTROLLERS = ("ff", "pi", "ff+pi", "pi-p3", "ff+pi-p3", "floor")
FREQS_HZ = (1 / 10, 1 / 15, 1 / 20, 1 / 25, 1 / 50)
FREQ_KEYS = ("0.1", "0.0667", "0.05", "0.04", "0.02")
COLUMNS = (*FREQ_KEYS, "step")
MODEL_KINDS = ("maxwell", "preisach", "prandtl-ishlinskii")
#: command chatter = RMS of (u - its centred moving average over this window)
CHATTER_WINDOW_S = 0.5
#: constant-setpoint holds (fractions of the reference range, as the tuning's noise probes):
#: std of the command and RMS of the true tension over the last HOLD_WINDOW_S of HOLD_S
HOLD_LEVELS = (0.25, 0.5, 0.75)
HOLD_S = 30.0
HOLD_WINDOW_S = 15.0
INPUT_KINDS = ("voltage", "temperature")
#: PI-P3 alone "tracks" a set when its NRMSE at 1/50 Hz is at most this (issue 13's measure)
FEEDBACK_TRACKS_NRMSE = 0.05

Progress = Callable[[str, int, int], None]


def gauge_noise_n(plant: PlantParams) -> float:
    """The gauge noise of the plant in newtons rms (0.01 N for the default set)."""
    return plant.gauge_noise_v * plant.calib_n_per_v


def noise_band_n(plant: PlantParams) -> float:
    """Band of the band/ramp gates: twice the gauge noise in newtons (0.02 N by default), so
    the gate acts on tension errors the sensor can tell apart from noise."""
    return 2.0 * gauge_noise_n(plant)


def freq_key(freq_hz: float) -> str:
    """JSON column name of a frequency: 4 significant digits ("0.0667" for 1/15 Hz)."""
    return f"{freq_hz:.4g}"


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything the experiment depends on (defaults reproduce ``sma-agent compare``)."""

    plant: PlantParams = field(default_factory=PlantParams)
    model_kind: str = "maxwell"
    input_kind: str = "temperature"
    period_s: float = 0.01
    seed: int = 0
    ident_duration_s: float = 240.0
    ident_decay_s: float = 120.0
    ident_u_max_v: float = 6.0
    range_frac: tuple[float, float] = (0.1, 0.9)
    sine_periods: int = 3
    skip_periods: int = 1
    step: StepSpec = field(default_factory=StepSpec)
    limits: OutputLimits = field(default_factory=OutputLimits)
    gains: dict[str, dict[str, float]] | None = None  # skip tuning when given
    tuning_evals: int = 40
    ff_gate: str = "fade"
    # band/ramp gates; None = 2x this plant's gauge noise (0.02 N by default)
    ff_gate_band_n: float | None = None
    # fade gate (moving-setpoint band); None = 4x / 1x this plant's gauge noise (0.04 / 0.01 N
    # by default); the held-setpoint band is always 3x / 6x the gauge noise
    ff_fade_width_n: float | None = None
    ff_fade_off_n: float | None = None
    # identification in the useful range: only samples whose tension lies within 5-95 % of the
    # record's span count in the residual (dead band, saturation and sag masked)
    ident_focus: tuple[float, float] | None = (0.05, 0.95)
    # temperature input: "linear" (the hysteresis fit's own filter, default by measurement)
    # or "observer" (the set's identified thermal model + an explicit lag: one definition
    # with the output stage's observer); README "Plant family" has both
    thermal_input: str = "linear"
    # also fit the hysteresis on the probe's staircase (its holds carry the static map the
    # 1/15 Hz sine alone leaves to the lag; README "Plant family"); off by default
    ident_with_probe: bool = False
    identify_options: Any = None  # an IdentifyOptions; overrides ident_focus when given
    # the FF rows again with these gates (thesis gate vs the alternatives), into extra["gates"]
    alt_gates: tuple[str, ...] = ()
    controllers: tuple[str, ...] = CONTROLLERS

    def __post_init__(self) -> None:
        if self.model_kind not in MODEL_KINDS:
            raise ValueError(
                f"experiment: model_kind one of {list(MODEL_KINDS)}, got {self.model_kind!r}"
            )
        if self.input_kind not in INPUT_KINDS:
            raise ValueError(
                f"experiment: input_kind one of {list(INPUT_KINDS)}, got {self.input_kind!r}"
            )
        unknown = [c for c in self.controllers if c not in CONTROLLERS]
        if unknown:
            raise ValueError(
                f"experiment: unknown controllers {unknown}; known {list(CONTROLLERS)}"
            )
        if not 0 <= self.skip_periods < self.sine_periods:
            raise ValueError("experiment: need 0 <= skip_periods < sine_periods")


@dataclass
class ExperimentResult:
    """Table 3.1 and everything around it."""

    rms_n: dict[str, dict[str, float]]
    rms_measured_n: dict[str, dict[str, float]]
    nrmse: dict[str, dict[str, float]]
    tension_span_n: float
    lo_n: float
    hi_n: float
    gains: dict[str, dict[str, float]]
    tuning: dict[str, Any]
    step: dict[str, dict[str, float]]
    model: dict[str, Any]
    extra: dict[str, Any]
    timings_s: dict[str, float]
    traces: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)

    def to_json(self) -> dict[str, Any]:
        """The ``sma-agent compare --json`` object: the table, the span, the gains, the
        per-row safety figures (``rows``, see :class:`RowStats`) and, when the set cannot
        be tracked, ``trackable`` false with the reason."""
        return {
            "rms_n": self.rms_n,
            "nrmse": self.nrmse,
            "tension_span_n": self.tension_span_n,
            "gains": self.gains,
            "rows": self.extra.get("rows", {}),
            "trackable": self.extra.get("trackable", {"ok": True, "reason": ""}),
        }

    def report(self) -> dict[str, Any]:
        """Everything (for ``--report FILE`` and the engineering note)."""
        return {
            **self.to_json(),
            "rms_measured_n": self.rms_measured_n,
            "lo_n": self.lo_n,
            "hi_n": self.hi_n,
            "tuning": self.tuning,
            "step": self.step,
            "model": self.model,
            "extra": self.extra,
            "timings_s": self.timings_s,
        }

    def reduction(self, with_ff: str, without: str, col: str) -> float:
        """Fractional RMS reduction of ``with_ff`` against ``without`` in column ``col``."""
        return 1.0 - self.rms_n[with_ff][col] / self.rms_n[without][col]


@dataclass
class RowStats:
    """Safety figures of one controller row over every run it makes (sines, step, holds):
    the peak command, the true wire's peak, the observer's error against the true wire,
    the samples with the true wire above the plant's damage limit, and the ticks the
    output stage derated, cut to 0 V, or the feedforward inverse was singular (counted
    apart, not mixed)."""

    max_command_v: float = 0.0
    max_wire_temperature_c: float = -math.inf
    _err_sq: float = 0.0
    _n: int = 0
    observer_error_c_max: float = 0.0
    over_temperature_samples: int = 0
    derate_ticks: int = 0
    cut_ticks: int = 0
    ff_singular_ticks: int = 0

    def add(self, r: dict[str, np.ndarray], damage_c: float) -> None:
        """Fold in one closed-loop run (``run_closed_loop`` with ``record``)."""
        self.max_command_v = max(self.max_command_v, float(np.max(r["voltage_v"])))
        tw = r["temperature_c"]
        self.max_wire_temperature_c = max(self.max_wire_temperature_c, float(np.max(tw)))
        e = r["temperature_est_c"] - tw
        e = e[np.isfinite(e)]
        if e.size:
            self._err_sq += float(np.sum(e * e))
            self._n += int(e.size)
            self.observer_error_c_max = max(self.observer_error_c_max, float(np.max(np.abs(e))))
        self.over_temperature_samples += int(np.count_nonzero(tw > damage_c))
        self.derate_ticks += int(r["derate_ticks"])
        self.cut_ticks += int(r["cut_ticks"])
        self.ff_singular_ticks += int(r["singular_ticks"])

    def to_dict(self) -> dict[str, float | int]:
        return {
            "max_command_v": self.max_command_v,
            "max_wire_temperature_c": self.max_wire_temperature_c,
            "observer_error_c_rms": math.sqrt(self._err_sq / self._n) if self._n else math.nan,
            "observer_error_c_max": self.observer_error_c_max,
            "over_temperature_samples": self.over_temperature_samples,
            "derate_ticks": self.derate_ticks,
            "cut_ticks": self.cut_ticks,
            "ff_singular_ticks": self.ff_singular_ticks,
        }


class SetNotIdentifiable(RuntimeError):
    """The probe found the set unusable (7 V below its transformation, or the armed minimum
    already past it): no model, no table; the message says why."""


@dataclass
class SetProbe:
    """What identification learned about the set before the hysteresis fit (issue 13): the
    probe, the thermal model (None when the probe failed), the placed sine, and why the set
    cannot be identified or tracked (empty when it can)."""

    probe: Any = None
    thermal: Any = None
    offset_v: float = math.nan
    amplitude_v: float = math.nan
    placement: str = ""
    error: str = ""
    max_wire_temperature_c: float = -math.inf

    def observer(self) -> Any:
        """The protection observer: the identified model with its margin, else conservative."""
        from actuator_agent.model.thermal_identify import protection_params
        from actuator_agent.model.wire_thermal import ObserverParams

        if self.thermal is None:
            return ObserverParams.conservative()
        return protection_params(self.thermal.params)


def probe_set(cfg: ExperimentConfig) -> SetProbe:
    """Probe the simulated set (``model.excitation.probe`` through the output stage), identify
    its thermal model on the probe record and place the 1/15 Hz identification sine."""
    from actuator_agent.control.output_stage import OutputStage
    from actuator_agent.model.excitation import ExcitationError, ProbeConfig, place_sine, probe
    from actuator_agent.model.thermal_identify import (
        ARMED_COOL_MARGIN_C,
        ThermalDatasheet,
        ThermalIdentifyError,
        armed_minimum_v,
        identify_thermal,
        protection_params,
    )

    plant = SmaPlant(cfg.plant, seed=cfg.seed + 103)
    # the probe's own protection is the tension (it stops raising once the tension no longer
    # rises: past Af); the stage clamps and slews (no observer: none is identified yet)
    stage = OutputStage(dataclasses.replace(cfg.limits, u_min_v=0.0, max_temperature_c=None))
    dt = cfg.period_s
    out = SetProbe()
    tmax = [-math.inf]

    def hold(u_v: float, seconds: float) -> np.ndarray:
        n = round(seconds / dt)
        y = np.empty(n)
        for k in range(n):
            y[k] = plant.measured_tension_n()
            plant.advance(stage.apply(u_v, u_v > 0.0, dt), dt)
            tmax[0] = max(tmax[0], plant.temperature_c)
        return y

    try:
        # no fixed-armed-minimum hold: the armed minimum follows the identified set below
        out.probe = probe(hold, dt, ProbeConfig(armed_hold_s=0.0))
        out.thermal = identify_thermal(
            [(out.probe.voltage_v, out.probe.tension_n)], dt, ThermalDatasheet.from_plant(cfg.plant)
        )
        if armed_minimum_v(protection_params(out.thermal.params)) <= 0.0:
            raise ExcitationError(
                f"even 0 V does not let this wire cool {ARMED_COOL_MARGIN_C:g} C below Mf "
                f"(ambient {out.thermal.params.ambient_c:.0f} C): no armed minimum can release "
                "the tension"
            )
        out.offset_v, out.amplitude_v, out.placement = place_sine(
            out.thermal.params,
            1.0 / 15.0,
            dt,
            preferred=(cfg.ident_u_max_v / 2,) * 2,
            peak_limit_c=cfg.limits.max_temperature_c or 150.0,
        )
    except (ExcitationError, ThermalIdentifyError) as e:
        out.error = str(e)
    out.max_wire_temperature_c = tmax[0]
    return out


def identification_run(cfg: ExperimentConfig, setprobe: SetProbe | None = None) -> Any:
    """The identification record at 1/15 Hz (a ``records.Record``): the decaying sine placed
    by ``setprobe`` (default: the thesis' 0 - ``ident_u_max_v`` V), through an output stage
    whose observer is the probe's thermal model with its margin."""
    from actuator_agent.control.output_stage import OutputStage
    from actuator_agent.model.records import Record

    t = signals.time_axis(cfg.ident_duration_s, cfg.period_s)
    half = cfg.ident_u_max_v / 2.0
    off, amp = half, half
    if setprobe is not None and math.isfinite(setprobe.offset_v):
        off, amp = setprobe.offset_v, setprobe.amplitude_v
    u = signals.decaying_sine(
        1.0 / 15.0, t, decay_s=cfg.ident_decay_s, amplitude_v=amp, offset_v=off
    )
    if setprobe is not None:
        stage = OutputStage(dataclasses.replace(cfg.limits, u_min_v=0.0), setprobe.observer())
        dt = cfg.period_s
        u = np.array([stage.apply(float(v), v > 0.0, dt) for v in u])
    r = run_openloop(u, cfg.period_s, params=cfg.plant, seed=cfg.seed + 101)
    # the true wire temperature rides along for the report (identification never reads it)
    return Record.from_arrays(
        r["t_s"],
        r["voltage_v"],
        r["tension_n"],
        temperature_c=r["temperature_c"],
        source="sim openloop 1/15 Hz decaying sine",
    )


def identify_model(
    cfg: ExperimentConfig, record: Any, thermal: Any = None, extra: tuple = ()
) -> tuple[Any, dict[str, Any]]:
    """Fit the set model of ``cfg.model_kind``/``cfg.input_kind`` to the record (and the
    ``extra`` records); a temperature input runs on ``thermal`` (the set's ``ThermalFit``)
    when given."""
    from actuator_agent.model.identify import IdentifyOptions, identify

    opts = cfg.identify_options
    if opts is None:
        opts = IdentifyOptions(focus=cfg.ident_focus, thermal_input=cfg.thermal_input)
    if thermal is not None and opts.observer is None:
        opts = dataclasses.replace(opts, observer=thermal.params)
    res = identify([record, *extra], cfg.model_kind, cfg.input_kind, opts)
    info = {
        "kind": cfg.model_kind,
        "input_kind": cfg.input_kind,
        "fit_nrmse": res.fit_nrmse,
        "focus_nrmse": res.model.fit.get("focus_nrmse"),
        "seconds": res.seconds,
        "tau_s": (
            res.model.lag_tau_s if res.model.input_kind == "voltage" else res.model.thermal.tau_s
        ),
        "y_offset_n": res.model.y_offset_n,
    }
    return res.model, info


def reference_range(record: Any, frac: tuple[float, float]) -> tuple[float, float]:
    """10-90 % (by default) of the tension span of the record (robust percentiles)."""
    y = np.asarray(record.tension_n)
    y0, y1 = float(np.percentile(y, 0.5)), float(np.percentile(y, 99.5))
    span = y1 - y0
    return y0 + frac[0] * span, y0 + frac[1] * span


def _controller(
    cfg: ExperimentConfig,
    row: str,
    gains: dict[str, dict[str, float]],
    model: Any,
    gate: str | None = None,
    observer: Any = None,
) -> Controller:
    kind = "bang-bang" if row == "floor" else row
    fb = kind.replace("ff+", "") if kind not in ("ff", "bang-bang") else None
    g = gains.get(fb, {}) if fb else {}
    fade = fade_gate_for_noise(gauge_noise_n(cfg.plant))
    cc = ControllerConfig(
        kind=kind,
        limits=cfg.limits,
        observer=observer,
        ff_gate=cfg.ff_gate if gate is None else gate,
        ff_gate_band_n=(
            noise_band_n(cfg.plant) if cfg.ff_gate_band_n is None else cfg.ff_gate_band_n
        ),
        **{
            **fade,
            **({} if cfg.ff_fade_width_n is None else {"ff_fade_width_n": cfg.ff_fade_width_n}),
            **({} if cfg.ff_fade_off_n is None else {"ff_fade_off_n": cfg.ff_fade_off_n}),
        },
        **g,
    )
    return Controller(cc, model if kind.startswith("ff") else None, cfg.period_s)


def run_experiment(
    cfg: ExperimentConfig | None = None,
    progress: Progress | None = None,
    keep_traces: bool = False,
    model: Any | None = None,
) -> ExperimentResult:
    """Identify, tune, run every controller on every signal; see the module doc."""
    cfg = cfg or ExperimentConfig()
    t_start = time.perf_counter()
    timings: dict[str, float] = {}

    def say(stage: str, done: int, total: int) -> None:
        if progress is not None:
            progress(stage, done, total)

    # 1-2. identification and reference range
    say("identify", 0, 1)
    t0 = time.perf_counter()
    from actuator_agent.model.thermal_identify import ThermalDatasheet, identify_thermal

    setprobe = probe_set(cfg)
    trackable = {"ok": not setprobe.error, "reason": setprobe.error}
    ident_tmax = setprobe.max_wire_temperature_c
    model_info: dict[str, Any] = {}
    if not setprobe.error:
        record = identification_run(cfg, setprobe)
        lo, hi = reference_range(record, cfg.range_frac)
        sheet = ThermalDatasheet.from_plant(cfg.plant)
        if sheet.ambient_c is None:
            # ambient unknown: the thermal model again on the probe and the sine together
            # (the sine's dynamics separate convection from ambient better than the probe)
            setprobe.thermal = identify_thermal(
                [
                    (setprobe.probe.voltage_v, setprobe.probe.tension_n),
                    (record.voltage_v, record.tension_n),
                ],
                cfg.period_s,
                sheet,
            )
        if model is None:
            extra = ()
            if cfg.ident_with_probe:
                from actuator_agent.model.records import Record

                pu = np.asarray(setprobe.probe.voltage_v)
                extra = (
                    Record.from_arrays(
                        np.arange(pu.size) * cfg.period_s,
                        pu,
                        np.asarray(setprobe.probe.tension_n),
                        source="identification probe (staircase)",
                    ),
                )
            model, model_info = identify_model(cfg, record, setprobe.thermal, extra)
            model.thermal_model = setprobe.thermal.to_dict()
        else:
            model_info = {"kind": model.kind, "input_kind": model.input_kind, "given": True}
        if record.temperature_c is not None:
            ident_tmax = max(ident_tmax, float(np.max(record.temperature_c)))
    elif setprobe.probe is not None:
        # the set reaches its transformation but cannot be identified at 1/15 Hz: the
        # feedback rows still run (on the probe's range) to show what they do, safely
        y0, y1 = setprobe.probe.tension_bottom_n, setprobe.probe.tension_top_n
        lo, hi = y0 + cfg.range_frac[0] * (y1 - y0), y0 + cfg.range_frac[1] * (y1 - y0)
        model = None
    else:
        raise SetNotIdentifiable(setprobe.error)
    model_info["max_wire_temperature_c"] = ident_tmax
    model_info["probe"] = {} if setprobe.probe is None else setprobe.probe.to_dict()
    model_info["thermal"] = None if setprobe.thermal is None else setprobe.thermal.to_dict()
    model_info["excitation"] = {
        "offset_v": setprobe.offset_v,
        "amplitude_v": setprobe.amplitude_v,
        "placement": setprobe.placement,
    }
    observer = setprobe.observer()
    if setprobe.thermal is not None:
        # the set's armed minimum and its cooling time across the transformation
        from actuator_agent.model.thermal_identify import armed_minimum_v, cooling_time_s

        u_arm = armed_minimum_v(observer, cap_v=cfg.limits.u_min_v)
        cool = cooling_time_s(observer, u_arm, cfg.period_s)
        model_info["armed_minimum_v"] = u_arm
        model_info["cooling_time_s"] = cool
        cfg = dataclasses.replace(cfg, limits=dataclasses.replace(cfg.limits, u_min_v=u_arm))
        slowest_half = 0.5 / min(FREQS_HZ)
        if trackable["ok"] and not cool <= slowest_half:
            trackable = {
                "ok": False,
                "reason": f"the set cools from Af to Mf in {cool:.1f} s at its armed minimum "
                f"{u_arm:.2f} V, longer than the half period ({slowest_half:g} s) of the "
                "slowest reference",
            }
    timings["identify"] = time.perf_counter() - t0
    say("identify", 1, 1)

    # 3. tuning (feedback alone)
    t0 = time.perf_counter()
    tuning_info: dict[str, Any] = {}
    if cfg.gains is not None:
        gains = {k: dict(v) for k, v in cfg.gains.items()}
    else:
        tcfg = TuningConfig(
            lo_n=lo,
            hi_n=hi,
            plant=cfg.plant,
            period_s=cfg.period_s,
            limits=cfg.limits,
            step=cfg.step,
            seed=cfg.seed,
            max_evals=cfg.tuning_evals,
            observer=observer,
        )
        tuned = tune_all(tcfg, ("pi", "pi-p3"), progress=lambda k, d, t: say(f"tune {k}", d, t))
        gains = {k: r.gains for k, r in tuned.items()}
        tuning_info = {
            k: {**r.best.to_dict(), "evaluations": r.evaluations} for k, r in tuned.items()
        }
    timings["tune"] = time.perf_counter() - t0

    # 4. the runs
    t0 = time.perf_counter()
    dt = cfg.period_s
    refs: dict[str, tuple[np.ndarray, int]] = {}
    for f, key in zip(FREQS_HZ, FREQ_KEYS, strict=True):
        t = np.arange(round(cfg.sine_periods / f / dt)) * dt
        refs[key] = (sine_reference(f, t, lo, hi), round(cfg.skip_periods / f / dt))
    t_step = np.arange(round(cfg.step.duration_s / dt)) * dt
    refs["step"] = (step_reference(t_step, lo, hi, cfg.step), 0)

    plant = SmaPlant(cfg.plant, seed=cfg.seed + 7)
    rms_true: dict[str, dict[str, float]] = {}
    rms_meas: dict[str, dict[str, float]] = {}
    nrmse: dict[str, dict[str, float]] = {}
    steps: dict[str, dict[str, float]] = {}
    traces: dict[str, dict[str, np.ndarray]] = {}
    extra: dict[str, Any] = {
        "max_temperature_c": {},
        "fault_ticks": {},
        "chatter_v": {},
        "hold_std_u_v": {},
        "hold_rms_n": {},
        "ff_gate": cfg.ff_gate,
        "gates": {},
        "rows": {},
    }
    damage_c = float(cfg.plant.damage_temperature_c)
    span = hi - lo
    rows_run = [r for r in cfg.controllers if model is not None or not r.startswith("ff")]
    jobs: list[tuple[str, str | None]] = [(row, None) for row in rows_run]
    ff_rows = [r for r in rows_run if r.startswith("ff+")]
    jobs += [(row, g) for g in cfg.alt_gates if g != cfg.ff_gate for row in ff_rows]
    total = len(jobs) * len(refs)
    done = 0
    w_ch = max(1, round(CHATTER_WINDOW_S / dt))
    for row, gate in jobs:
        ctl = _controller(cfg, row, gains, model, gate, observer)
        name = row if gate is None else f"{row}[{gate}]"
        rms_row: dict[str, float] = {}
        chatter: dict[str, float] = {}
        tmax = 0.0
        stats = RowStats()
        for col, (ref, skip) in refs.items():
            r = run_closed_loop(ctl, plant, ref)
            stats.add(r, damage_c)
            e_true = (r["true_tension_n"] - ref)[skip:]
            rms_row[col] = rms(e_true)
            v = r["voltage_v"]
            smooth = np.convolve(v, np.ones(w_ch) / w_ch, mode="same")
            chatter[col] = rms((v - smooth)[max(skip, w_ch) : v.size - w_ch])
            tmax = max(tmax, float(r["temperature_c"].max()))
            extra["fault_ticks"][f"{name}@{col}"] = int(r["fault_ticks"])
            if gate is None:
                rms_meas.setdefault(row, {})[col] = rms((r["tension_n"] - ref)[skip:])
                if col == "step":
                    m = step_metrics(r["t_s"], r["true_tension_n"], lo, hi, cfg.step)
                    steps[row] = m.to_dict()
            if keep_traces:
                traces[f"{name}@{col}"] = r
            done += 1
            say("run", done, total)
        extra["chatter_v"][name] = chatter
        if row != "ff":  # holds: what a wire sees on a constant setpoint (FF alone: no loop)
            n_hold, n_win = round(HOLD_S / dt), round(HOLD_WINDOW_S / dt)
            std_u: dict[str, float] = {}
            rms_h: dict[str, float] = {}
            for lv in HOLD_LEVELS:
                ref = np.full(n_hold, lo + lv * span)
                r = run_closed_loop(ctl, plant, ref)
                stats.add(r, damage_c)
                std_u[f"{lv:g}"] = float(np.std(r["voltage_v"][-n_win:]))
                rms_h[f"{lv:g}"] = rms((r["true_tension_n"] - ref)[-n_win:])
            extra["hold_std_u_v"][name] = std_u
            extra["hold_rms_n"][name] = rms_h
        extra["max_temperature_c"][name] = tmax
        extra["rows"][name] = stats.to_dict()
        if gate is None:
            rms_true[row] = rms_row
            nrmse[row] = {c: v / span for c, v in rms_row.items()}
        else:
            extra["gates"].setdefault(gate, {})[row] = rms_row
    timings["runs"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    extra["noise_floor_measured_n"] = float(gauge_noise_n(cfg.plant))
    if not trackable["ok"] and "pi-p3" in nrmse:
        # the set cannot be identified (or tracked with a feedforward): say whether feedback
        # alone still tracks it, by the measure (PI-P3 NRMSE at 1/50 Hz)
        trackable["pi_p3_nrmse"] = dict(nrmse["pi-p3"])
        trackable["feedback_tracks"] = bool(nrmse["pi-p3"]["0.02"] <= FEEDBACK_TRACKS_NRMSE)
    extra["trackable"] = trackable
    return ExperimentResult(
        rms_n=rms_true,
        rms_measured_n=rms_meas,
        nrmse=nrmse,
        tension_span_n=span,
        lo_n=lo,
        hi_n=hi,
        gains=gains,
        tuning=tuning_info,
        step=steps,
        model=model_info,
        extra=extra,
        timings_s=timings,
        traces=traces,
    )


def format_table(res: ExperimentResult, which: str = "rms_n") -> str:
    """Table 3.1 layout: rows controllers, columns frequencies + step."""
    data = getattr(res, which)
    head = ["controller", "1/10 Hz", "1/15 Hz", "1/20 Hz", "1/25 Hz", "1/50 Hz", "step"]
    lines = ["  ".join(f"{h:>10}" for h in head)]
    for row, cols in data.items():
        cells = [f"{row:>10}"] + [f"{cols[c]:>10.3e}" for c in COLUMNS if c in cols]
        lines.append("  ".join(cells))
    return "\n".join(lines)


class ReplayFeedforward:
    """A feedforward that replays a given voltage trajectory (the Feedforward interface)."""

    def __init__(self, u_v: np.ndarray) -> None:
        self.u = np.asarray(u_v, dtype=np.float64)
        self.k = 0

    def reset(self) -> None:
        self.k = 0

    def step(self, tension_desired_n: float) -> tuple[float, bool]:
        v = float(self.u[min(self.k, self.u.shape[0] - 1)])
        self.k += 1
        return v, True

    def observe(self, u_applied_v: float) -> None:
        pass


def oracle_ff_rms(
    freq_hz: float,
    lo_n: float,
    hi_n: float,
    gains: dict[str, float],
    cfg: ExperimentConfig | None = None,
    smooth_s: float = 0.5,
) -> dict[str, float]:
    """What a near-perfect feedforward could give: u_ff = the command PI itself needed on
    this reference (centred moving average over ``smooth_s``, i.e. noise-free and without
    lag), replayed with the same PI gains. Returns the RMS (true tension) of pi and of this
    oracle ff+pi with and without the gate: a bound on what any identified model can reach.
    """
    cfg = cfg or ExperimentConfig()
    dt = cfg.period_s
    t = np.arange(round(cfg.sine_periods / freq_hz / dt)) * dt
    ref = sine_reference(freq_hz, t, lo_n, hi_n)
    skip = round(cfg.skip_periods / freq_hz / dt)
    plant = SmaPlant(cfg.plant, seed=cfg.seed + 7)
    pi = Controller(ControllerConfig(kind="pi", limits=cfg.limits, **gains), None, dt)
    r = run_closed_loop(pi, plant, ref)
    w = max(1, round(smooth_s / dt))
    u_or = np.convolve(r["voltage_v"], np.ones(w) / w, mode="same")
    out = {"pi": rms((r["true_tension_n"] - ref)[skip:])}
    for gate in (True, False):
        cc = ControllerConfig(kind="ff+pi", limits=cfg.limits, ff_gate=gate, **gains)
        ctl = Controller(cc, None, dt, feedforward=ReplayFeedforward(u_or))
        rr = run_closed_loop(ctl, plant, ref)
        out["oracle_ff+pi" + ("" if gate else "_nogate")] = rms((rr["true_tension_n"] - ref)[skip:])
    return out
