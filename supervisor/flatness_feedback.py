"""Flatness from what is measured: estimate the disturbance and the sets' authority, re-plan.

Each membrane sensor frame (:class:`contract.wire.MembraneSense`: elastic strains at a
few points, a coarse wrinkle map) and the sets' measured tensions feed a small linear
estimation problem. The film's stress is linear until it wrinkles (the membrane model's unit
fields), so the strains the rosettes read are

    y = sum_i a_i T_i h_i + sum_k c_k g_k + noise,

with ``T_i`` the tension set i's gauge reads, ``a_i`` its authority (the fraction the film
carries), ``h_i`` the strain per newton of set i at the rosettes, and ``g_k`` the strain per
kelvin of basis temperature field k (Gaussian bumps on a grid plus the quadratic profile).
Given the measured ``T`` this is linear in ``x = [a, c]``: a Kalman filter with a slow
mean-reverting drift model (``a`` slower, ``c`` faster, so a moving hot spot is followed) updates ``x`` and
its covariance every frame; a dropped frame is only a prediction. The unit and basis fields
are computed once per membrane configuration and cached on disk (``.cache/flatness_feedback``).

Re-planning uses the estimate in the flatness planner's objective (:class:`supervisor.flatness.
_Problem`, interior CV plus a taut penalty) in the film tensions ``F = a T`` (bounds
``a_i [lo, hi]``, net force and moment of ``F`` zero, optional mean gauge tension), from the
current target (warm start). Against noise: the re-plan runs only when the estimated field at
the current target moved, since the last plan, by more than ``replan_stress_frac`` of the mean
stress and more than ``replan_sigma`` times the estimate's own posterior spread (what the noise
alone moves it by), or wrinkles are predicted, or ``replan_every_s`` passed; a new plan replaces the target
only if it lowers the predicted CV by ``accept_gain_rel``; and the commanded setpoints move
toward the target by at most ``max_step_n`` per frame and the plan's slew limit. With no frame
for ``outage_s`` the loop holds its last setpoints until frames return. Every frame's estimate
and every decision are emitted as supervisor events.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import minimize

from contract.wire import MembraneSense
from sim.disturbance import ThermalField
from sim.membrane import Membrane
from sim.membrane_sensor import gauge_averaging, points_of, strains_of, wrinkles_of
from supervisor import flatness

CACHE_DIR = Path(__file__).resolve().parent.parent / ".cache" / "flatness_feedback"
FEEDBACK_BLOCK_M = 0.02  # planner resolution of the loop (the oracle uses flatness' 10 mm)

EventSink = Callable[[str, str, str, dict], None]  # (kind, message, level, detail)


def single_thread_blas():
    """Limit BLAS to one thread: on a loaded 2-core host multithreaded OpenBLAS made each
    small SLSQP call many times slower (figures: bench/NOTES.md, flatness feedback)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: without it the loop is only slower on a loaded host
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


# --------------------------------------------------------------------------- offline model


@dataclass(frozen=True)
class BasisConfig:
    """Temperature basis of the estimate: ``grid_n`` x ``grid_n`` Gaussian bumps of std
    ``radius_m`` centred over +-``span_m`` of the film, plus the quadratic profile."""

    grid_n: int = 6
    span_m: float = 0.21
    radius_m: float = 0.06
    quadratic: bool = True

    def fields(self) -> list[ThermalField]:
        c = np.linspace(-self.span_m, self.span_m, self.grid_n)
        out = [
            ThermalField(spots=((1.0, float(x), float(y), self.radius_m),), label="basis")
            for y in c
            for x in c
        ]
        if self.quadratic:
            out.append(ThermalField(quadratic_k=1.0, label="basis"))
        return out


class FeedbackModel:
    """The loop's linear model: unit fields per set, basis thermal fields, planner blocks."""

    def __init__(
        self,
        membrane: Membrane,
        basis: BasisConfig | None = None,
        cache_dir: Path | None = CACHE_DIR,
        block_m: float = FEEDBACK_BLOCK_M,
    ) -> None:
        self.membrane = mem = membrane
        self.basis = basis or BasisConfig()
        self.n_sets = mem.n_sets
        self.unit_pa = mem.linear_fields(None).unit_pa  # (n, n_el, 3)
        self.basis_pa = self._basis_fields(cache_dir)  # (K, n_el, 3) per kelvin
        self.avg, self.w = flatness.interior_blocks(mem, block_m)
        self.unit_blk = flatness.block_average(self.avg, mem, self.unit_pa)
        self.basis_blk = flatness.block_average(self.avg, mem, self.basis_pa)
        self.compliance = np.linalg.inv(mem.d_pa)
        self._rows: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    @property
    def n_basis(self) -> int:
        return self.basis_pa.shape[0]

    def _key(self) -> str:
        cfg = {k: str(v) for k, v in dataclasses.asdict(self.membrane.config).items()}
        d = {"membrane": cfg, "basis": dataclasses.asdict(self.basis), "v": 1}
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:20]

    def _basis_fields(self, cache_dir: Path | None) -> np.ndarray:
        path = None if cache_dir is None else cache_dir / f"{self._key()}.npy"
        if path is not None and path.is_file():
            try:
                arr = np.load(path)
                if arr.shape[1:] == self.unit_pa.shape[1:]:
                    return arr
            except (OSError, ValueError):
                pass
        arr = np.stack([self.membrane.linear_fields(f).thermal_pa for f in self.basis.fields()])
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            gi = path.parent.parent / ".gitignore"
            if not gi.exists():
                gi.write_text("# generated: cached models and flatness plans\n*\n")
            tmp = path.with_suffix(".tmp.npy")
            np.save(tmp, arr)
            tmp.replace(path)
        return arr

    def rows(self, points_m: np.ndarray, gauge_radius_m: float = 0.01):
        """Rosette strain (microstrain) per newton of each set ``(n, 3P)`` and per kelvin of
        each basis field ``(K, 3P)`` at ``points_m`` (cached per layout)."""
        key = (tuple(np.round(points_m, 6).ravel()), gauge_radius_m)
        if key not in self._rows:
            avg = gauge_averaging(self.membrane, points_m, gauge_radius_m)
            c = self.compliance.T * 1e6

            def at(fields: np.ndarray) -> np.ndarray:
                return np.stack([((avg @ f) @ c).ravel() for f in fields])

            self._rows[key] = (at(self.unit_pa), at(self.basis_pa))
        return self._rows[key]

    def thermal_blocks(self, c: np.ndarray) -> np.ndarray:
        return np.tensordot(c, self.basis_blk, axes=1)

    def thermal_pa(self, c: np.ndarray) -> np.ndarray:
        return np.tensordot(c, self.basis_pa, axes=1)


# --------------------------------------------------------------------------- estimation


@dataclass
class EstimatorConfig:
    """Kalman filter settings (authority: fraction; temperature: K; strain: microstrain)."""

    authority_prior_std: float = 0.25
    basis_prior_std_k: float = 10.0
    # the state reverts to the prior with these time constants (Ornstein-Uhlenbeck): the
    # process noise keeps the stationary spread at the prior's, so directions the sensor cannot
    # see stay bounded instead of growing like a random walk and wandering with the noise
    authority_time_constant_s: float = 600.0
    basis_time_constant_s: float = 200.0
    strain_noise: float = 2.0  # expected sensor noise (microstrain)
    model_error: float = 8.0  # model mismatch allowance (microstrain)
    authority_range: tuple[float, float] = (0.05, 1.2)


class Estimator:
    """Kalman filter on ``x = [a (n), c (K)]`` (module doc)."""

    def __init__(self, model: FeedbackModel, cfg: EstimatorConfig | None = None) -> None:
        self.model = model
        self.cfg = cfg = cfg or EstimatorConfig()
        n, k = model.n_sets, model.n_basis
        self.n, self.k = n, k
        self.x = np.concatenate([np.ones(n), np.zeros(k)])
        self.p = np.diag(
            np.concatenate(
                [np.full(n, cfg.authority_prior_std**2), np.full(k, cfg.basis_prior_std_k**2)]
            )
        )
        self._prior_x = self.x.copy()
        self._prior_var = np.diag(self.p).copy()
        self._tau = np.concatenate(
            [np.full(n, cfg.authority_time_constant_s), np.full(k, cfg.basis_time_constant_s)]
        )
        self.updates = 0
        self.last_residual_rms = math.nan

    @property
    def authority(self) -> np.ndarray:
        return self.x[: self.n].copy()

    @property
    def basis_k(self) -> np.ndarray:
        return self.x[self.n :].copy()

    def authority_std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.p)[: self.n])

    def predict(self, dt_s: float) -> None:
        """Advance the Ornstein-Uhlenbeck model by ``dt_s`` (reversion to the prior)."""
        if dt_s <= 0:
            return
        phi = np.exp(-dt_s / self._tau)
        self.x = self._prior_x + phi * (self.x - self._prior_x)
        self.p = self.p * np.outer(phi, phi)
        self.p[np.diag_indices_from(self.p)] += self._prior_var * (1.0 - phi * phi)

    def update(self, frame: MembraneSense, tensions_n: np.ndarray, gauge_radius_m=0.01) -> None:
        hu, hb = self.model.rows(points_of(frame), gauge_radius_m)
        y = strains_of(frame).ravel()
        h = np.hstack([(hu * np.asarray(tensions_n)[:, None]).T, hb.T])  # (3P, n + K)
        r = self.cfg.strain_noise**2 + self.cfg.model_error**2
        ph = self.p @ h.T
        s = h @ ph + r * np.eye(len(y))
        gain = np.linalg.solve(s, ph.T).T
        innov = y - h @ self.x
        self.x = self.x + gain @ innov
        self.p = self.p - gain @ ph.T
        self.p = 0.5 * (self.p + self.p.T)
        lo, hi = self.cfg.authority_range
        self.x[: self.n] = np.clip(self.x[: self.n], lo, hi)
        self.last_residual_rms = float(np.sqrt(np.mean((y - h @ self.x) ** 2)))
        self.updates += 1


# --------------------------------------------------------------------------- planning


def plan_film(
    mem: Membrane,
    unit_blk: np.ndarray,
    thermal_blk: np.ndarray,
    w: np.ndarray,
    authority: np.ndarray,
    lo: float,
    hi: float,
    mean_tension_n: float | None,
    x0_n: np.ndarray,
    *,
    maxiter: int = 100,
    margin: float = 0.1,
    move_weight: float = 0.0,
) -> tuple[np.ndarray, float, float]:
    """Gauge setpoints minimising the interior CV for the given fields and authority.

    Variables are the film tensions ``F = a T`` (bounds ``a [lo, hi]``; net force and moment of
    ``F`` zero; mean gauge tension held if given). ``move_weight`` adds ``|F - F0|^2`` (N^2) to
    the scaled objective, so among near-equal plans the one closest to the start wins (the
    loop's guard against chasing a flat optimum). Returns ``(T, linear CV, min minor/mean)``.
    """
    a = np.clip(np.asarray(authority, dtype=float), 1e-3, None)
    n = len(a)
    if n != mem.n_sets or unit_blk.shape[0] != n:
        raise ValueError(f"plan_film: {n} authorities for a film of {mem.n_sets} sets")
    live = np.arange(n)
    prob = flatness._Problem.from_blocks(mem, unit_blk, thermal_blk, w, live, margin)
    cons = [{"type": "eq", "fun": lambda f: prob.balance @ f, "jac": lambda f: prob.balance}]
    if mean_tension_n is not None:
        cons.append(
            {
                "type": "eq",
                "fun": lambda f: np.array([np.mean(f / a) - mean_tension_n]),
                "jac": lambda f: (1.0 / (n * a))[None, :],
            }
        )
    f0 = np.clip(np.asarray(x0_n, dtype=float), lo, hi) * a

    def fun(f: np.ndarray, weight: float) -> tuple[float, np.ndarray]:
        val, grad = prob.cv2(f, weight)
        if move_weight:
            d = f - f0
            val, grad = val + move_weight * float(d @ d), grad + 2.0 * move_weight * d
        return val, grad

    res = minimize(
        fun,
        f0,
        args=(100.0,),
        jac=True,
        method="SLSQP",
        bounds=[(lo * ai, hi * ai) for ai in a],
        constraints=cons,
        options={"maxiter": maxiter, "ftol": 1e-7},
    )
    f = res.x if np.all(np.isfinite(res.x)) else f0
    t = np.clip(f / a, lo, hi)
    cv, s2 = prob.cv(t * a)
    return t, cv, s2


def predicted_cv(model: FeedbackModel, authority, basis_k, tensions_n) -> tuple[float, float]:
    """Linear-model interior CV (and min minor / mean) the estimate predicts for ``tensions_n``."""
    prob = flatness._Problem.from_blocks(
        model.membrane, model.unit_blk, model.thermal_blocks(basis_k), model.w,
        np.arange(model.n_sets), 0.1,
    )  # fmt: skip
    return prob.cv(np.asarray(authority) * np.asarray(tensions_n))


def oracle_setpoints(
    mem: Membrane,
    field_: ThermalField,
    authority: np.ndarray,
    lo: float,
    hi: float,
    mean_tension_n: float | None,
    unit_pa: np.ndarray | None = None,
    thermal_pa: np.ndarray | None = None,
) -> np.ndarray:
    """The planner told the truth (field and authority), at the flatness planner's 10 mm
    screening resolution, from the best uniform level: the reference the loop is scored on."""
    avg, w = flatness.interior_blocks(mem, flatness.SCREEN_BLOCK_M)
    if unit_pa is None:
        unit_pa = mem.linear_fields(None).unit_pa
    if thermal_pa is None:
        thermal_pa = mem.linear_fields(dataclasses.replace(field_, dead_sets=())).thermal_pa
    ub = flatness.block_average(avg, mem, unit_pa)
    tb = flatness.block_average(avg, mem, thermal_pa[None])[0]
    start = np.full(mem.n_sets, mean_tension_n if mean_tension_n is not None else 0.5 * (lo + hi))
    with single_thread_blas():
        t, _, _ = plan_film(mem, ub, tb, w, authority, lo, hi, mean_tension_n, start, maxiter=200)
    return t


# --------------------------------------------------------------------------- the loop


@dataclass
class FeedbackConfig:
    """The loop's range, bounds against noise and outage handling (N, s)."""

    tension_min_n: float = 1.0
    tension_max_n: float = 6.0
    mean_tension_n: float | None = None
    slew_n_per_s: float | None = None
    max_step_n: float = 0.5  # per frame, per set
    replan_stress_frac: float = 0.01  # RMS change of the estimated field / mean stress
    replan_sigma: float = 1.0  # ... and by more than this many posterior stds of the field
    replan_every_s: float = 10.0  # otherwise a re-plan is tried this often (accepted on gain)
    accept_gain_rel: float = 0.03  # a new plan must lower the predicted CV by this fraction
    accept_gain_abs: float = 0.001  # ... and by this much (CV as a fraction)
    outage_s: float = 3.0
    # older frames are rejected; the measured tensions are paired by the frame's sample time,
    # so a frame that took a few seconds to arrive (a slow simulated sensor) is still valid
    max_frame_age_s: float = 10.0
    gauge_radius_m: float = 0.01
    plan_maxiter: int = 60
    move_weight: float = 0.02  # plan_film's pull toward the current target (per N^2)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)

    def validate(self, n_sets: int) -> None:
        lo, hi = self.tension_min_n, self.tension_max_n
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
            raise ValueError(f"flatness-feedback: tension range [{lo}, {hi}] is not valid")
        m = self.mean_tension_n
        if m is not None and not (math.isfinite(m) and lo <= m <= hi):
            raise ValueError(f"flatness-feedback: mean_tension_n = {m!r} outside [{lo}, {hi}]")
        if not (self.max_step_n > 0 and self.outage_s > 0):
            raise ValueError("flatness-feedback: max_step_n and outage_s must be > 0")


@dataclass
class Decision:
    """What one frame (or tick) did: ``action`` in replan / keep / hold / reject / outage."""

    t_s: float
    action: str
    reason: str
    predicted_cv: float
    setpoints_n: np.ndarray
    target_n: np.ndarray
    seconds: float


class FlatnessFeedback:
    """The supervisor's flatness loop (module doc): ``on_frame`` per sensor frame,
    ``tick`` between frames (outage detection); ``setpoints_n`` is what to send."""

    def __init__(
        self,
        model: FeedbackModel,
        cfg: FeedbackConfig,
        initial_n: np.ndarray,
        emit: EventSink | None = None,
    ) -> None:
        cfg.validate(model.n_sets)
        self.model, self.cfg = model, cfg
        self.est = Estimator(model, cfg.estimator)
        lo, hi = cfg.tension_min_n, cfg.tension_max_n
        self.setpoints_n = np.clip(np.asarray(initial_n, dtype=float), lo, hi)
        self.target_n = self.setpoints_n.copy()
        self.emit = emit or (lambda kind, msg, level, detail: None)
        self._last_frame_s: float | None = None  # sample time of the last accepted frame
        # when it arrived: an outage is frames not arriving, not frames arriving late (a slow
        # sensor's frames come ~1-2 s after their sample time, a few seconds apart)
        self._last_rx_s: float | None = None
        self._last_seq = -1
        self._ref_field: np.ndarray | None = None  # estimated block stress at plan time
        self._ref_cv = math.inf
        self._last_plan_s = -math.inf
        self.in_outage = False
        self.decisions: list[Decision] = []
        self.frames = 0

    # ----------------------------------------------------------------- helpers

    def _field_blocks(self, t_n: np.ndarray) -> np.ndarray:
        a = self.est.authority
        return np.tensordot(a * t_n, self.model.unit_blk, axes=1) + self.model.thermal_blocks(
            self.est.basis_k
        )

    def _field_std(self) -> float:
        """RMS (area-weighted, over the interior blocks) posterior std of the estimated field
        at the current target: the size of a change the noise alone can make."""
        m = self.model
        n = m.n_sets
        jac = np.concatenate(
            [
                (m.unit_blk * self.target_n[:, None, None]).reshape(n, -1),
                m.basis_blk.reshape(m.n_basis, -1),
            ]
        )  # (n + K, 3B)
        var = np.einsum("ib,ij,jb->b", jac, self.est.p, jac).reshape(-1, 3).sum(axis=1)
        return float(np.sqrt(max(m.w @ var, 0.0)))

    def _step_limit(self, dt_s: float) -> float:
        s = self.cfg.max_step_n
        if self.cfg.slew_n_per_s is not None:
            s = min(s, self.cfg.slew_n_per_s * max(dt_s, 0.0))
        return s

    def _decide(self, t_s: float, action: str, reason: str, cv: float, t0: float) -> Decision:
        d = Decision(
            t_s, action, reason, cv, self.setpoints_n.copy(), self.target_n.copy(),
            time.perf_counter() - t0,
        )  # fmt: skip
        self.decisions.append(d)
        level = "warning" if action in ("outage", "reject") else "info"
        self.emit(
            "flatness_decision",
            f"flatness feedback: {action} ({reason})",
            level,
            {
                "action": action,
                "reason": reason,
                "predicted_cv": round(cv, 6) if math.isfinite(cv) else None,
                "setpoints_n": [round(float(x), 4) for x in self.setpoints_n],
                "target_n": [round(float(x), 4) for x in self.target_n],
                "seconds": round(d.seconds, 4),
            },
        )
        return d

    # ----------------------------------------------------------------- entry points

    def tick(self, t_s: float) -> Decision | None:
        """Between frames: enter the outage hold when no frame came for ``outage_s``."""
        if self._last_rx_s is None or self.in_outage:
            return None
        if t_s - self._last_rx_s > self.cfg.outage_s:
            self.in_outage = True
            self.target_n = self.setpoints_n.copy()  # hold where we are
            return self._decide(t_s, "outage", "no sensor frame", math.nan, time.perf_counter())
        return None

    def on_frame(self, frame: MembraneSense, tensions_n: np.ndarray, t_s: float) -> Decision:
        """One sensor frame (sampled at ``frame.t_ns``), the sets' measured tensions at its
        sample time, and the supervisor's time ``t_s`` (same clock as the frame's)."""
        t0 = time.perf_counter()
        with single_thread_blas():
            return self._on_frame(frame, tensions_n, t_s, t0)

    def _on_frame(self, frame, tensions_n, t_s: float, t0: float) -> Decision:
        cfg = self.cfg
        sample_s = frame.t_ns * 1e-9
        tens = np.asarray(tensions_n, dtype=float)
        if (
            frame.seq <= self._last_seq
            or t_s - sample_s > cfg.max_frame_age_s
            or tens.shape != (self.model.n_sets,)
            or not np.all(np.isfinite(tens))
        ):
            return self._decide(t_s, "reject", "stale, repeated or bad frame", math.nan, t0)
        dt = 1.0 if self._last_frame_s is None else sample_s - self._last_frame_s
        self._last_seq = frame.seq
        self._last_frame_s = sample_s
        self._last_rx_s = t_s
        resumed = self.in_outage
        self.in_outage = False
        self.est.predict(dt)
        self.est.update(frame, np.maximum(tens, 0.0), cfg.gauge_radius_m)
        self.frames += 1
        a, c = self.est.authority, self.est.basis_k
        cv_now, s2_now = predicted_cv(self.model, a, c, self.target_n)
        self.emit(
            "flatness_estimate",
            f"flatness estimate: predicted CV {100 * cv_now:.2f} %",
            "info",
            {
                "authority": [round(float(x), 4) for x in a],
                "authority_std": [round(float(x), 4) for x in self.est.authority_std()],
                "basis_k": [round(float(x), 3) for x in c],
                "residual_microstrain": round(self.est.last_residual_rms, 3),
                "predicted_cv": round(cv_now, 6),
                "sample_t_ns": int(frame.t_ns),
            },
        )
        field_now = self._field_blocks(self.target_n)
        mean_stress = float(np.abs(self.model.w @ field_now[:, :2].mean(axis=1))) or 1.0
        if self._ref_field is None:
            why = "first frame"
        else:
            moved = float(np.sqrt(self.model.w @ ((field_now - self._ref_field) ** 2).sum(axis=1)))
            why = ""
            floor = max(cfg.replan_stress_frac * mean_stress, cfg.replan_sigma * self._field_std())
            if moved > floor:
                why = f"estimate moved {100 * moved / mean_stress:.2f} % of mean stress"
            elif s2_now <= 0 or (float(wrinkles_of(frame).max()) > 0.5 and s2_now < 0.1):
                why = "wrinkling predicted or seen"
            elif resumed:
                why = "frames resumed"
            elif sample_s - self._last_plan_s >= cfg.replan_every_s:
                why = "periodic check"
        action, reason, cv_out = "keep", "estimate steady", cv_now
        if why:
            t_new, cv_new, s2_new = plan_film(
                self.model.membrane, self.model.unit_blk, self.model.thermal_blocks(c),
                self.model.w, a, cfg.tension_min_n, cfg.tension_max_n, cfg.mean_tension_n,
                self.target_n, maxiter=cfg.plan_maxiter, move_weight=cfg.move_weight,
            )  # fmt: skip
            self._last_plan_s = sample_s
            gain = cv_now - cv_new
            better = (gain > cfg.accept_gain_rel * cv_now and gain > cfg.accept_gain_abs) or (
                s2_now <= 0 < s2_new
            )
            if better:
                self.target_n = t_new
                action, reason, cv_out = "replan", why, cv_new
                self._ref_field = self._field_blocks(self.target_n)
            else:
                action, reason = "keep", f"{why}; re-plan gained too little"
                self._ref_field = field_now
            self._ref_cv = min(cv_new, cv_now) if better else cv_now
        step = self._step_limit(dt)
        lo, hi = cfg.tension_min_n, cfg.tension_max_n
        self.setpoints_n = np.clip(
            self.setpoints_n + np.clip(self.target_n - self.setpoints_n, -step, step), lo, hi
        )
        return self._decide(t_s, action, reason, cv_out, t0)


# --------------------------------------------------------------------------- in process


@dataclass
class LoopRun:
    """The time series of an in-process closed-loop run (simulated seconds)."""

    t_s: list[float] = field(default_factory=list)
    cv: list[float] = field(default_factory=list)  # truth (linear model) at each frame
    wrinkled: list[float] = field(default_factory=list)
    setpoints_n: list[np.ndarray] = field(default_factory=list)
    decisions: list[Decision] = field(default_factory=list)
    step_s: list[float] = field(default_factory=list)  # loop compute per frame
    events: list[tuple[str, str, str, dict]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        return {
            "frames": len(self.step_s),
            "final_cv": self.cv[-1] if self.cv else None,
            "replans": sum(d.action == "replan" for d in self.decisions),
            "step_s_median": float(np.median(self.step_s)) if self.step_s else None,
        }


def run_in_process(
    sim: Any,
    loop: FlatnessFeedback,
    duration_s: float,
    dt_s: float = 0.1,
    record_every_s: float = 1.0,
    on_sample: Callable[[float, Any], None] | None = None,
) -> LoopRun:
    """Close the loop on a :class:`sim.disturbance_film.FilmSim` for ``duration_s``.

    The loop gets only the sensor frames and the measured tensions at each frame's sample
    time (a short history is kept, as the supervisor keeps the agents' State).
    """
    out = LoopRun()
    hist: list[tuple[float, np.ndarray]] = [(sim.t_s, sim.measured_tensions_n())]
    n_steps = round(duration_s / dt_s)
    next_rec = sim.t_s
    prev_cb = loop.emit
    loop.emit = lambda *ev: (out.events.append(ev), prev_cb(*ev))
    for _ in range(n_steps):
        frames = sim.step(loop.setpoints_n, dt_s)
        hist.append((sim.t_s, sim.measured_tensions_n()))
        hist = hist[-200:]
        for fr in frames:
            ts = fr.t_ns * 1e-9
            meas = min(hist, key=lambda h: abs(h[0] - ts))[1]
            t0 = time.perf_counter()
            d = loop.on_frame(fr, meas, sim.t_s)
            out.step_s.append(time.perf_counter() - t0)
            out.decisions.append(d)
        d = loop.tick(sim.t_s)
        if d is not None:
            out.decisions.append(d)
        if sim.t_s + 1e-9 >= next_rec:
            next_rec += record_every_s
            m = sim.evaluate()
            out.t_s.append(sim.t_s)
            out.cv.append(m["interior_tension_cv"])
            out.wrinkled.append(m["interior_wrinkled_fraction"])
            out.setpoints_n.append(loop.setpoints_n.copy())
            if on_sample is not None:
                on_sample(sim.t_s, m)
    loop.emit = prev_cb
    return out
