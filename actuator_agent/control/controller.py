"""One set's control law: feedforward (inverse model) + feedback (PI/PI-P3/PID) + output stage.

    u = u_ff * g + u_fb,     g = the feedforward gate (thesis 3.2: the wire cannot be cooled
                             actively, so the FF must not push heat while the tension is above
                             the setpoint)

The gate ``g`` (``ControllerConfig.ff_gate``):

* ``"fade"`` (DEFAULT), in two modes blended by how fast the setpoint moves (its |slope|,
  low-passed over ``ff_motion_tau_s`` against ``ff_motion_n_per_s``):
  - moving: g = clip((setpoint + off - y) / width, 0, 1), ``ff_fade_width_n`` = 4 sigma,
    ``ff_fade_off_n`` = 1 sigma of the gauge noise (:func:`fade_gate_for_noise`): full FF
    while the tension is clearly below the setpoint (y <= setpoint - 3 sigma), none once it
    is above it by more than the noise (y >= setpoint + 1 sigma), linear in between, where
    the gauge cannot tell above from below. Chosen by measurement (``sma-agent compare``):
    the only gate tried that meets every Table 3.1 target at once, with less chatter than
    the thesis gate (the figures and the gates tried are in the README's results). Any gate
    that removes u_ff over a few sigma adds a loop gain of about u_ff / width on the noisy
    gauge: that gain is what beats PI at the reversals, and it is also the chatter.
  - held: g = clip((setpoint + hold_off - y) / hold_width, 0, 1) with 3 sigma / 6 sigma:
    full FF up to 3 sigma above the setpoint, none from 6 sigma: gauge noise alone almost
    never reaches it, so on a constant setpoint the command is as quiet as feedback alone,
    while a real overshoot still withholds the FF.
  Every sine of the experiment stays in the moving mode (m = 1 throughout);
  ``ff_motion_n_per_s = 0`` keeps it there always.
* ``"hard"``: the thesis' rule, g = 1 while y < setpoint, else 0. On a noisy gauge it toggles
  at the sample rate while the loop tracks (y = setpoint +- noise), which turns the FF into a
  relay of amplitude u_ff.
* ``"band"``: hysteresis band ``ff_gate_band_n``: off once y > setpoint + band, on again once
  y <= setpoint. ``"ramp"``: g = clip((setpoint + band - y) / band, 0, 1) (full FF at or below
  the setpoint, off a band above). ``"off"``: g = 1 always (the open-loop inverse).

Every gate only ever removes FF effort (0 <= g <= 1): whatever extra loop gain it adds acts by
withholding heat, never by adding more than the inverse model asks for.

``u_ff`` comes from :class:`actuator_agent.control.feedforward.Feedforward` (the identified model's
inverse through the inverse thermal lag); when the inverse reports a singularity the tick
falls back to feedback alone and reports ``"ff_singular"``. ``u_fb`` is
:class:`actuator_agent.control.pid.Pid`. The sum goes through
:class:`actuator_agent.control.output_stage.OutputStage` (clamp, slew, thermal derating, 0 V when not
armed), and the feedback integral is unwound by what the stage refused (anti-windup on the
real clamp). Kind ``"bang-bang"`` is the practical floor of the thesis experiment: u_max
below the setpoint, u_min above.

:meth:`Controller.update` never raises: a NaN/inf/absurd tension gives 0 V and
``"bad_sensor"``, a NaN/inf setpoint 0 V and ``"bad_setpoint"``. The hot path uses plain
floats and pre-built fault tuples; it allocates only the returned :class:`ControlOutput`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from actuator_agent.control.output_stage import OutputLimits, OutputStage
from actuator_agent.control.pid import ANTIWINDUP_MODES, Pid, PidGains
from actuator_agent.model.wire_thermal import ObserverParams, StatedEnvironment

KINDS = (
    "ff",
    "pi",
    "pi-p3",
    "pid",
    "pid-p3",
    "ff+pi",
    "ff+pi-p3",
    "ff+pid",
    "ff+pid-p3",
    "bang-bang",
)

#: Feedback gains used where an agent's config gives none (the runtime's ``default_gains``);
#: how they were chosen and what they do on the default plant is in the README's results.
DEFAULT_GAINS: dict[str, float] = {"kp_v_per_n": 0.8, "ki_v_per_ns": 0.5}

#: What the feedforward's internal filter state follows: ``"own"`` = its own (clamped)
#: output, so u_ff is the open-loop inverse of the reference, independent of the feedback
#: (thesis Fig. 3.4); ``"applied"`` = the voltage really applied (FF + FB after the stage),
#: which makes the FF cancel the feedback's effect on its estimate (measured: FF+PI then
#: degenerates to PI).
FF_SYNC_MODES = ("own", "applied")

#: Feedforward gate rules (module doc); ``True``/``False`` are accepted as "hard"/"off".
FF_GATE_MODES = ("hard", "band", "ramp", "off", "fade")

#: The fade gate's widths and off points in units of the gauge noise (sigma, N rms):
#: moving setpoint 4 sigma wide, off 1 sigma above; held setpoint 3 sigma wide, off 6 sigma.
FADE_WIDTH_SIGMA = 4.0
FADE_OFF_SIGMA = 1.0
HOLD_WIDTH_SIGMA = 3.0
HOLD_OFF_SIGMA = 6.0


def fade_gate_for_noise(gauge_noise_n: float) -> dict[str, float]:
    """The fade gate's four band fields for a set whose gauge noise is ``gauge_noise_n``
    (N rms); the defaults of :class:`ControllerConfig` are this for 0.01 N."""
    s = float(gauge_noise_n)
    if not (0.0 < s < math.inf):
        raise ValueError(f"fade_gate_for_noise: gauge_noise_n must be > 0 (N), got {s!r}")
    return {
        "ff_fade_width_n": FADE_WIDTH_SIGMA * s,
        "ff_fade_off_n": FADE_OFF_SIGMA * s,
        "ff_hold_width_n": HOLD_WIDTH_SIGMA * s,
        "ff_hold_off_n": HOLD_OFF_SIGMA * s,
    }


FAULT_BAD_SENSOR = "bad_sensor"
FAULT_BAD_SETPOINT = "bad_setpoint"
FAULT_FF_SINGULAR = "ff_singular"

_NO_FAULTS: tuple[str, ...] = ()
_F_SENSOR = (FAULT_BAD_SENSOR,)
_F_SETPOINT = (FAULT_BAD_SETPOINT,)
_F_SINGULAR = (FAULT_FF_SINGULAR,)


def kind_uses_ff(kind: str) -> bool:
    return kind == "ff" or kind.startswith("ff+")


def kind_feedback(kind: str) -> str | None:
    """The feedback part of a kind (``"pi"``, ``"pi-p3"``, ...), None for ff / bang-bang."""
    if kind in ("ff", "bang-bang"):
        return None
    return kind[3:] if kind.startswith("ff+") else kind


@dataclass(frozen=True)
class ControllerConfig:
    """Which law, its gains and the channel limits. Terms not in ``kind`` are ignored
    (e.g. ``kt_v_per_n3`` for ``"pi"``), so one config can be switched between kinds."""

    kind: str = "ff+pi-p3"
    kp_v_per_n: float = 0.0
    ki_v_per_ns: float = 0.0
    kd_v_s_per_n: float = 0.0
    kt_v_per_n3: float = 0.0
    derivative_tau_s: float = 0.05
    antiwindup: str = "conditional"
    limits: OutputLimits = field(default_factory=OutputLimits)
    observer: ObserverParams | None = None
    # where the lab says the set runs (the set's local config ``[environment]``): the
    # observer of a set without an identified thermal model is derived from it
    environment: StatedEnvironment | None = None
    ff_gate: str = "fade"
    ff_gate_band_n: float = 0.02  # band/ramp gates: 2x the default set's gauge noise (0.01 N)
    # fade gate (default), sigma = the default set's gauge noise 0.01 N: moving setpoint 4 sigma
    # wide, fully off 1 sigma above; held setpoint 3 sigma wide, off 6 sigma above; the blend
    # follows the setpoint's |slope| low-passed over ff_motion_tau_s against ff_motion_n_per_s
    ff_fade_width_n: float = FADE_WIDTH_SIGMA * 0.01
    ff_fade_off_n: float = FADE_OFF_SIGMA * 0.01
    ff_hold_width_n: float = HOLD_WIDTH_SIGMA * 0.01
    ff_hold_off_n: float = HOLD_OFF_SIGMA * 0.01
    ff_motion_n_per_s: float = 0.05
    ff_motion_tau_s: float = 5.0
    ff_sync: str = "own"
    # online adaptation of the FF's thermal model with a residual fade (control/adapt.py);
    # off by default (the Table 3.1 figures are taken without it)
    ff_adapt: bool = False
    ff_adapt_bound_n: float = 0.1
    ff_adapt_rate_c_per_ns: float = 2.0
    ff_adapt_range_c: float = 30.0
    tension_min_n: float = -10.0
    tension_max_n: float = 100.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"ControllerConfig.kind={self.kind!r}: one of {list(KINDS)}")
        if self.antiwindup not in ANTIWINDUP_MODES:
            raise ValueError(
                f"ControllerConfig.antiwindup={self.antiwindup!r}: one of {list(ANTIWINDUP_MODES)}"
            )
        if isinstance(self.ff_gate, bool | np.bool_):  # legacy on/off form
            object.__setattr__(self, "ff_gate", "hard" if self.ff_gate else "off")
        if self.ff_gate not in FF_GATE_MODES:
            raise ValueError(
                f"ControllerConfig.ff_gate={self.ff_gate!r}: one of {list(FF_GATE_MODES)}"
            )
        b = self.ff_gate_band_n
        if isinstance(b, bool) or not isinstance(b, int | float) or not (0 < b < math.inf):
            raise ValueError(f"ControllerConfig.ff_gate_band_n={b!r}: a number > 0 (N)")
        w, o = self.ff_fade_width_n, self.ff_fade_off_n
        if isinstance(w, bool) or not isinstance(w, int | float) or not (0 < w < math.inf):
            raise ValueError(f"ControllerConfig.ff_fade_width_n={w!r}: a number > 0 (N)")
        if isinstance(o, bool) or not isinstance(o, int | float) or not (0 <= o <= w):
            raise ValueError(
                f"ControllerConfig.ff_fade_off_n={o!r}: a number in [0, ff_fade_width_n={w!r}] "
                "(N; the FF must be fully on somewhere at or below the setpoint and fully off "
                "somewhere at or above it)"
            )
        for name, lo_ok in (
            ("ff_hold_width_n", False),
            ("ff_hold_off_n", True),
            ("ff_motion_n_per_s", True),
            ("ff_motion_tau_s", False),
        ):
            v = getattr(self, name)
            bad = isinstance(v, bool) or not isinstance(v, int | float) or not v < math.inf
            if bad or not (v >= 0 if lo_ok else v > 0):
                raise ValueError(
                    f"ControllerConfig.{name}={v!r}: a finite number {'>=' if lo_ok else '>'} 0"
                )
        if self.ff_sync not in FF_SYNC_MODES:
            raise ValueError(
                f"ControllerConfig.ff_sync={self.ff_sync!r}: one of {list(FF_SYNC_MODES)}"
            )
        if not isinstance(self.ff_adapt, bool):
            raise ValueError(f"ControllerConfig.ff_adapt={self.ff_adapt!r}: true or false")
        self.adapt_config()  # validates the adaptation figures
        if not isinstance(self.limits, OutputLimits):
            raise ValueError(f"ControllerConfig.limits: an OutputLimits, got {self.limits!r}")
        if not (self.tension_min_n < self.tension_max_n):
            raise ValueError(
                f"ControllerConfig: tension_min_n={self.tension_min_n!r} must be below "
                f"tension_max_n={self.tension_max_n!r}"
            )
        self.pid_gains()  # validates the gains with their names

    def pid_gains(self) -> PidGains:
        """The gains of the feedback part of ``kind`` (zero for terms the kind lacks)."""
        fb = kind_feedback(self.kind) or ""
        return PidGains(
            kp_v_per_n=self.kp_v_per_n,
            ki_v_per_ns=self.ki_v_per_ns,
            kd_v_s_per_n=self.kd_v_s_per_n if fb.startswith("pid") else 0.0,
            kt_v_per_n3=self.kt_v_per_n3 if fb.endswith("-p3") else 0.0,
            derivative_tau_s=self.derivative_tau_s,
            antiwindup=self.antiwindup,
        )

    def adapt_config(self) -> Any:
        """The online adaptation's bounds and rates (:class:`control.adapt.AdaptConfig`)."""
        from actuator_agent.control.adapt import AdaptConfig

        try:
            return AdaptConfig(
                rate_c_per_ns=self.ff_adapt_rate_c_per_ns,
                range_c=self.ff_adapt_range_c,
                bound_n=self.ff_adapt_bound_n,
            )
        except ValueError as exc:
            raise ValueError(f"ControllerConfig.ff_adapt_*: {exc}") from None

    def with_kind(self, kind: str) -> ControllerConfig:
        return replace(self, kind=kind)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self)}
        d["limits"] = self.limits.to_dict()
        d["observer"] = None if self.observer is None else self.observer.to_dict()
        env = self.environment
        d["environment"] = None if env is None else env.to_dict()
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ControllerConfig:
        """Build from a config/command dict; errors name the key and the value."""
        if not isinstance(d, dict):
            raise ValueError(f"ControllerConfig: expected a mapping, got {type(d).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"ControllerConfig: unknown key(s) {unknown}; known: {sorted(known)}")
        kw = dict(d)
        if isinstance(kw.get("limits"), dict):
            kw["limits"] = OutputLimits.from_dict(kw["limits"])
        if isinstance(kw.get("observer"), dict):
            kw["observer"] = ObserverParams.from_dict(kw["observer"])
        if isinstance(kw.get("environment"), dict):
            kw["environment"] = StatedEnvironment.from_dict(kw["environment"])
        for name in ("kp_v_per_n", "ki_v_per_ns", "kd_v_s_per_n", "kt_v_per_n3"):
            if name in kw and (
                isinstance(kw[name], bool) or not isinstance(kw[name], (int, float))
            ):
                raise ValueError(f"ControllerConfig.{name}: a number, got {kw[name]!r}")
        return cls(**kw)


@dataclass(slots=True)
class ControlOutput:
    """What one tick produced, read directly by the loop (the voltage is what the DAQ must
    write; ``faults`` are the law's and the output stage's fault names for this tick)."""

    voltage_v: float
    u_ff_v: float
    u_fb_v: float
    temperature_c: float
    faults: tuple[str, ...]

    def __repr__(self) -> str:
        return (
            f"ControlOutput(voltage_v={self.voltage_v:.4g}, u_ff_v={self.u_ff_v:.4g}, "
            f"u_fb_v={self.u_fb_v:.4g}, temperature_c={self.temperature_c:.4g}, "
            f"faults={self.faults})"
        )


def _num(x: Any) -> float:
    """A float from a number-like reading; NaN for anything else (str, bool, None, ...)."""
    if x is None or isinstance(x, (str, bytes, bool)):
        return math.nan
    try:
        return float(x)
    except (TypeError, ValueError, OverflowError):
        return math.nan


#: said (as an agent event) when a set runs without an identified thermal model and its
#: config states its environment
THERMAL_FALLBACK_NOTE = (
    "no identified thermal model for this set ({why}): the over-temperature observer runs "
    "the conservative model of the {env}; identify the set to run its own"
)
#: ... and when nothing is stated: the vacuum model, which derates a set in air hard
THERMAL_UNSTATED_NOTE = (
    "no identified thermal model for this set ({why}) and no stated environment: the "
    "over-temperature observer runs the vacuum conservative model (radiation only, "
    "emissivity {eps:g}, ambient {amb:g} C), which derates a set in air hard; state the "
    'set\'s environment in its config ([environment] convection = "vacuum" | '
    '"still-air" | "forced-air" (or convection_w_m2_k = [low, high]) and '
    "ambient_c = [low, high]) or identify the set"
)


def _observer_params(config: ControllerConfig, set_model: Any) -> tuple[ObserverParams, str]:
    """The observer the output stage runs, and a note when it is not the set's own.

    Order: the configuration's ``observer``; the model file's identified thermal model
    (``SetModel.thermal_model``, sma.model/2) with the stated protection margin
    (``thermal_identify.PROTECTION_MARGIN``; the feedforward of a temperature-input model
    runs the same params without it); otherwise the conservative model of the configured
    ``environment`` (lowest stated loss, highest stated ambient), else the vacuum one
    (``ObserverParams.conservative``), each with a note the agent turns into an event. An old
    temperature-input model's linear ``ThermalParams`` are never used: their tau is an
    effective time constant of the hysteresis fit, not the wire's."""
    if config.observer is not None:
        return config.observer, ""
    get = getattr(set_model, "observer_params", None)
    if get is not None:
        try:
            ident = get()
        except (ValueError, TypeError):
            ident = None
        if ident is not None:
            from actuator_agent.model.thermal_identify import protection_params

            return protection_params(ident), ""
        why = getattr(set_model, "migrated_from", None)
        why = f"model file {why}, migrated" if why else "the model has none"
    else:
        why = "no model loaded"
    env = config.environment
    if env is not None:
        return env.conservative(), THERMAL_FALLBACK_NOTE.format(why=why, env=env.describe())
    cons = ObserverParams.conservative()
    return cons, THERMAL_UNSTATED_NOTE.format(why=why, eps=cons.emissivity, amb=cons.ambient_c)


def _armed_minimum_for(config: ControllerConfig, set_model: Any, obs: Any, ctl: Any) -> Any:
    """The set's own armed minimum (``thermal_identify.armed_minimum_v``: the wire cools below
    Mf with a margin, capped at the configured u_min) when its thermal model is identified,
    and a note (an agent event) with its cooling time when it cannot follow a reference that
    falls across the transformation within ``COOLING_NOTE_S``."""
    ctl.cooling_note = ""
    ctl.cooling_time_s = math.nan
    get = getattr(set_model, "observer_params", None)
    if get is None or config.limits.max_temperature_c is None:
        return config
    try:
        ident = get()
    except (ValueError, TypeError):
        return config
    if ident is None:
        return config
    from actuator_agent.model.thermal_identify import armed_minimum_v, cooling_time_s

    u_arm = armed_minimum_v(obs, cap_v=config.limits.u_min_v)
    cool = cooling_time_s(obs, u_arm)
    ctl.cooling_time_s = cool
    if not cool <= COOLING_NOTE_S:
        ctl.cooling_note = (
            f"this set cools from Af to Mf in {cool:.1f} s at its armed minimum {u_arm:.2f} V "
            f"(more than {COOLING_NOTE_S:g} s): references that fall faster cannot be tracked"
        )
    if u_arm < config.limits.u_min_v:
        return dataclasses.replace(config, limits=dataclasses.replace(config.limits, u_min_v=u_arm))
    return config


#: a set that needs longer than this to cool across its transformation gets a note (half
#: the period of the slowest Table 3.1 sine, 1/50 Hz)
COOLING_NOTE_S = 25.0


class Controller:
    """One set's FF + FB controller on a fixed period (see module doc)."""

    __slots__ = (
        "_armed_prev",
        "_band",
        "_bang",
        "_dt",
        "_ff",
        "_gate",
        "_gate_on",
        "_has_fb",
        "_hold_off",
        "_hold_width",
        "_motion",
        "_motion_a",
        "_motion_ref",
        "_off",
        "_sp_prev",
        "_sync_applied",
        "_t_hi",
        "_t_lo",
        "_u_max",
        "_u_min",
        "_width",
        "adapt",
        "config",
        "cooling_note",
        "cooling_time_s",
        "ff",
        "pid",
        "set_model",
        "stage",
        "thermal_note",
    )

    def __init__(
        self,
        config: ControllerConfig,
        set_model: Any | None,
        period_s: float,
        feedforward: Any | None = None,
    ) -> None:
        """``feedforward`` injects a ready object with the Feedforward interface (tests, or
        an agent that shares one); by default it is built from ``set_model``."""
        if not math.isfinite(period_s) or period_s <= 0:
            raise ValueError(f"Controller period_s={period_s!r} must be > 0")
        self.config = config
        self.set_model = set_model
        self._dt = float(period_s)
        obs, self.thermal_note = _observer_params(config, set_model)
        config = _armed_minimum_for(config, set_model, obs, self)
        self.config = config
        self.stage = OutputStage(config.limits, obs)
        self.pid = Pid(config.pid_gains(), self._dt)
        self._has_fb = kind_feedback(config.kind) is not None
        self._bang = config.kind == "bang-bang"
        self._gate = FF_GATE_MODES.index(config.ff_gate)  # 0 hard 1 band 2 ramp 3 off 4 fade
        self._band = float(config.ff_gate_band_n)
        self._width = float(config.ff_fade_width_n)
        self._off = float(config.ff_fade_off_n)
        self._hold_width = float(config.ff_hold_width_n)
        self._hold_off = float(config.ff_hold_off_n)
        self._motion_ref = float(config.ff_motion_n_per_s)
        self._motion_a = min(1.0, self._dt / float(config.ff_motion_tau_s))
        self._motion = 0.0
        self._sp_prev = math.nan
        self._gate_on = True
        self._sync_applied = config.ff_sync == "applied"
        self._t_lo = config.tension_min_n
        self._t_hi = config.tension_max_n
        self._u_min = config.limits.u_min_v
        self._u_max = config.limits.u_max_v
        self.ff = None
        if kind_uses_ff(config.kind) and feedforward is not None:
            self.ff = feedforward
        elif kind_uses_ff(config.kind):
            if set_model is None:
                raise ValueError(f"controller kind {config.kind!r} needs an identified model")
            from actuator_agent.control.feedforward import Feedforward

            self.ff = Feedforward(set_model, self._dt)
        self._ff = self.ff is not None
        self._armed_prev = False
        self.adapt = None
        if self._ff and config.ff_adapt and set_model is not None:
            from actuator_agent.control.adapt import FfAdapter

            self.adapt = FfAdapter(config.adapt_config(), set_model, self.ff, self._dt)

    @property
    def period_s(self) -> float:
        return self._dt

    def reset(self) -> None:
        """Bumpless restart of the law (integral, derivative, FF state). The thermal estimate
        is kept: it follows the physical wire, which does not reset."""
        self.pid.reset()
        self._gate_on = True
        self._motion = 0.0
        self._sp_prev = math.nan
        if self.ff is not None:
            self.ff.reset()
        if self.adapt is not None:
            self.adapt.reset()

    def _idle(self, faults: tuple[str, ...]) -> ControlOutput:
        v = self.stage.apply(0.0, False, self._dt)
        if self._ff:
            self.ff.observe(v)
        if self._armed_prev:
            self._armed_prev = False
        return ControlOutput(v, 0.0, 0.0, self.stage.temperature_c, faults)

    def held_for(self, actual_s: float, written_v: float | None = None) -> None:
        """The last output was held ``actual_s`` (see :meth:`OutputStage.held_for`)."""
        self.stage.held_for(actual_s, written_v)

    def carry_thermal_state(self, other: Controller) -> None:
        """Start from ``other``'s wire temperature estimate and trip latch (a controller
        rebuilt by ``configure`` or after identification drives the same, maybe hot, wire)."""
        self.stage.carry_thermal(other.stage.thermal_state())

    def update(self, setpoint_n: float, tension_n: float, armed: bool) -> ControlOutput:
        """One tick: the voltage for the next period. Never raises."""
        try:
            return self._update(setpoint_n, tension_n, armed)
        except Exception:  # a bug must still end in 0 V, never in an exception on the loop
            self.stage.apply(0.0, False, self._dt)
            return ControlOutput(0.0, 0.0, 0.0, self.stage.temperature_c, ("internal_error",))

    def _update(self, setpoint_n: float, tension_n: float, armed: bool) -> ControlOutput:
        if not (armed is True or (isinstance(armed, np.bool_) and bool(armed))):
            return self._idle(_NO_FAULTS)
        y = tension_n if type(tension_n) is float else _num(tension_n)
        if not (self._t_lo <= y <= self._t_hi):
            return self._idle(_F_SENSOR)  # NaN fails both comparisons
        sp = setpoint_n if type(setpoint_n) is float else _num(setpoint_n)
        if not (-1e6 < sp < 1e6):
            return self._idle(_F_SETPOINT)
        if not self._armed_prev:  # bumpless start on arming
            self._armed_prev = True
            self.pid.reset()
            self._motion = 0.0
            self._sp_prev = math.nan
        stage = self.stage
        if self._bang:
            u = self._u_max if y < sp else self._u_min
            v = stage.apply(u, True, self._dt)
            return ControlOutput(v, 0.0, 0.0, stage.temperature_c, stage.faults)
        e = sp - y
        u_ff = 0.0
        extra = _NO_FAULTS
        if self._ff:
            u_ff, ok = self.ff.step(sp)
            finite = u_ff == u_ff and u_ff not in (math.inf, -math.inf)
            u_ff_own = u_ff if finite else 0.0
            if not ok or not finite:
                u_ff = 0.0
                extra = _F_SINGULAR
            gate = self._gate
            if gate == 4:  # fade (default), module doc
                sp_prev = self._sp_prev
                if sp_prev == sp_prev:  # not NaN: the setpoint's low-passed |slope| (N/s)
                    d = sp - sp_prev if sp >= sp_prev else sp_prev - sp
                    self._motion += (d / self._dt - self._motion) * self._motion_a
                self._sp_prev = sp
                g = (sp + self._off - y) / self._width  # moving: 1 at sp+off-width, 0 at sp+off
                g = 1.0 if g > 1.0 else (g if g > 0.0 else 0.0)
                ref = self._motion_ref
                if ref > 0.0 and self._motion < ref:  # blend toward the held-setpoint gate
                    m = self._motion / ref
                    g0 = (sp + self._hold_off - y) / self._hold_width
                    g0 = 1.0 if g0 > 1.0 else (g0 if g0 > 0.0 else 0.0)
                    g = m * g + (1.0 - m) * g0
                if g < 1.0:
                    u_ff *= g
            elif gate == 0:  # thesis: off while the tension is at or above the setpoint
                if y >= sp:
                    u_ff = 0.0
            elif gate == 1:  # hysteresis band
                if self._gate_on:
                    if y > sp + self._band:
                        self._gate_on = False
                elif y <= sp:
                    self._gate_on = True
                if not self._gate_on:
                    u_ff = 0.0
            elif gate == 2:  # smooth ramp over the band above the setpoint
                g = (sp + self._band - y) / self._band
                if g < 1.0:
                    u_ff = u_ff * g if g > 0.0 else 0.0
            ad = self.adapt
            if ad is not None and ad.ff_scale < 1.0:
                u_ff *= ad.ff_scale
        u_fb = self.pid.update(e, y) if self._has_fb else 0.0
        u = u_ff + u_fb
        v = stage.apply(u, True, self._dt)
        if self._has_fb:
            self.pid.unwind(u - v)
        if self._ff:
            self.ff.observe(v if self._sync_applied else u_ff_own)
            if self.adapt is not None:
                self.adapt.update(y, v, u_ff)
        faults = stage.faults
        if extra:
            faults = extra + faults if faults else extra
        return ControlOutput(v, u_ff, u_fb, stage.temperature_c, faults)
