"""Online adaptation of the feedforward's thermal model to the set's environment.

Ambient and convection change in service (sun, shade, a lab door). The identified
temperature-input model ``y = H(T)``, ``dT/dt = (gain u^2 - (T - T_amb)) / tau`` then
mispredicts the wire temperature, and the inverse asks for the wrong voltage. The adapter:

* runs a *shadow* of the set model on the voltage really applied (the forward prediction,
  independent of the feedforward's own open-loop state) and takes the tension residual
  ``r = y_measured - y_predicted``, low-passed over ``tau_s``;
* re-estimates one thermal parameter, the equivalent ambient ``T_amb``, by a bounded
  gradient step on that residual: ``T_amb += rate * r * dt`` inside
  ``[T_amb0 - range, T_amb0 + range]``. ``dH/dT >= 0`` for a wire that pulls harder when hot,
  so the sign of ``r`` is the sign of the temperature error. Why this one parameter: a
  convection change moves both gain and tau, but over the voltages a reference uses its
  main effect on the steady state is a shift of the temperature the wire settles at, which an
  equivalent ambient absorbs; one parameter driven by one residual cannot drift apart the
  way an unconstrained two-parameter recursive least squares does when the input is not
  rich enough (a held setpoint). The estimate moves only where the model is sensitive
  (inside the transformation): in the dead band and in saturation the residual is small and
  the step with it. Both the shadow and the feedforward's filter move by the same shift
  (their temperature states too), so the inverse follows at once;
* fades the feedforward out (``ff_scale`` ramps to 0 over ``fade_s``) while ``|r|`` is beyond
  ``bound_n``, and back in once it is below ``bound_n / 2`` (hysteresis), so feedback alone
  carries the set while the model is wrong. ``state`` is ``"ok"`` or ``"faded"``;
  ``take_change()`` hands the controller's owner one transition at a time with the figures.

The voltage residual (what the loop really needs beyond the feedforward: the feedback's
share ``u_applied - u_ff``, low-passed) is kept as a reported figure (``residual_v``).
Only temperature-input models adapt; a voltage-input model has no thermal parameters and
its adapter stays inactive.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class AdaptConfig:
    """Bounds and rates of the online adaptation (see the module doc)."""

    rate_c_per_ns: float = 2.0
    range_c: float = 30.0
    bound_n: float = 0.25
    tau_s: float = 2.0
    fade_s: float = 1.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (0 < v < math.inf):
                raise ValueError(f"AdaptConfig.{f.name}={v!r}: a number > 0")


def _set_ambient(ff: Any, ambient_c: float) -> None:
    """Move a Feedforward's thermal filter to ``ambient_c``, shifting its state with it."""
    th = ff._thermal
    th.shift_ambient(ambient_c)
    ff.inverse.sync(th.temp_c)


class FfAdapter:
    """Residual watch, equivalent-ambient estimate and feedforward fade for one controller."""

    def __init__(self, cfg: AdaptConfig, set_model: Any, ff: Any, period_s: float) -> None:
        from actuator_agent.control.feedforward import Feedforward

        self.cfg = cfg
        self.ff = ff
        self.dt = float(period_s)
        self.active = getattr(ff, "_thermal", None) is not None
        self.shadow = Feedforward(set_model, period_s) if self.active else None
        self.ambient0_c = ff._thermal.ambient_c if self.active else math.nan
        self._a = min(1.0, self.dt / cfg.tau_s)
        self._fade_step = min(1.0, self.dt / cfg.fade_s)
        self.reset()

    def reset(self) -> None:
        """Back to the identified model (the caller resets the feedforward itself)."""
        self._ticks = 0
        self.residual_n = 0.0
        self.residual_v = 0.0
        self.ff_scale = 1.0
        self.state = "ok"
        self.ambient_c = self.ambient0_c
        self._change: dict[str, Any] | None = None
        self.history: list[dict[str, Any]] = []  # every transition since reset (capped)
        if self.shadow is not None:
            self.shadow.reset()
            _set_ambient(self.shadow, self.ambient0_c)

    def update(self, tension_n: float, u_applied_v: float, u_ff_v: float) -> None:
        """After a tick: the measured tension read this tick and the voltage applied."""
        if not self.active:
            return
        self._ticks += 1
        sh = self.shadow
        r = tension_n - self.ff.predicted_tension_n
        if r == r:
            self.residual_n += (r - self.residual_n) * self._a
        self.residual_v += ((u_applied_v - u_ff_v) - self.residual_v) * self._a
        cfg = self.cfg
        amb = self.ambient_c + cfg.rate_c_per_ns * self.residual_n * self.dt
        lo, hi = self.ambient0_c - cfg.range_c, self.ambient0_c + cfg.range_c
        amb = lo if amb < lo else (hi if amb > hi else amb)
        if amb != self.ambient_c:
            self.ambient_c = amb
            _set_ambient(self.ff, amb)
            _set_ambient(sh, amb)
        sh.observe(u_applied_v)
        mag = abs(self.residual_n)
        if self.state == "ok" and mag > cfg.bound_n:
            self.state = "faded"
            self._change = self._figures("ff_faded")
            self._keep()
        elif self.state == "faded" and mag < 0.5 * cfg.bound_n:
            self.state = "ok"
            self._change = self._figures("ff_restored")
            self._keep()
        target = 0.0 if self.state == "faded" else 1.0
        s = self.ff_scale
        if s < target:
            self.ff_scale = min(target, s + self._fade_step)
        elif s > target:
            self.ff_scale = max(target, s - self._fade_step)

    def _keep(self) -> None:
        if len(self.history) < 1000:
            self.history.append(dict(self._change or {}, t_s=self._ticks * self.dt))

    def _figures(self, kind: str) -> dict[str, Any]:
        why = (
            f"model residual {self.residual_n:+.3f} N beyond {self.cfg.bound_n:g} N"
            if kind == "ff_faded"
            else f"model residual {self.residual_n:+.3f} N back within {0.5 * self.cfg.bound_n:g} N"
        )
        return {
            "kind": kind,
            "message": f"feedforward {'faded out' if kind == 'ff_faded' else 'restored'}: {why}",
            "residual_n": float(self.residual_n),
            "residual_v": float(self.residual_v),
            "ambient_est_c": float(self.ambient_c),
            "ambient_identified_c": float(self.ambient0_c),
            "bound_n": float(self.cfg.bound_n),
        }

    def take_change(self) -> dict[str, Any] | None:
        """The last fade/restore transition (once), with its figures, or None."""
        c, self._change = self._change, None
        return c
