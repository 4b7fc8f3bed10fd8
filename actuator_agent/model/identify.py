"""Identification of a set model from open-loop records (thesis sec. 2.3).

Two stages, as in the thesis:

1. Initial parameters from the shape of the data, on the operator input x (the lagged
   voltage, or the estimated wire temperature) for a few candidate time constants:
   - Maxwell: piecewise-linear fit of the initial rising curve with n segments spaced
     uniformly along x; segment slopes s give the stiffnesses ``k = A^-1 s`` (A upper
     triangular ones, eq. 2.31-2.33), the segment ends x_j the breakaway forces ``f = K x``
     (eq. 2.34-2.35), the last one made large so it never saturates. A record that does not
     start at rest has no initial curve: an imaginary one is made from the largest loop's
     rising branch (Masing: half the branch, scaled by 1/2), as the thesis does.
   - Preisach (DAT weight): from the loop's characteristic points: the saturation output,
     the loop width at half height (h, "coercivity"), its centre, and the slope there
     (sigma1 = sigma2 from the slope, eq. 2.29; A = 1/(4 pi sigma1 sigma2), eq. 2.30, rescaled
     so the plane saturates at the measured output span); eta from a short list.
   - Prandtl-Ishlinskii: the output is linear in the play weights: bounded linear least
     squares.
   Linear initial fits (Maxwell stop LSQ, PI) weigh the samples as the refinement will
   (``focus``): fitted to every sample, their offset sat near the dead-band tension, a
   basin the masked refinement could not leave.
2. A profile over the time constant (``tau_profile``): at every grid tau (temperature: 7
   geometric steps over ``thermal_tau_bounds_s``, both bounds included) the operator and
   offset are fitted alone on that tau's fixed input (cheap: the filter runs once); the
   candidates are ranked by that error, not by their raw initial error.
3. Bounded nonlinear least squares (``scipy.optimize.least_squares``, the thesis' fmincon
   step; exact Jacobian for Maxwell and PI) of every operator parameter jointly with the
   offset and the time constant (for the temperature input: the thermal time constant; the
   steady-state gain only rescales the operator's input axis, so it stays at the physical
   value), on one or more records, from the best profiled candidates; then ``hops``
   basin-hopping restarts from the perturbed best point (seeded), keeping the best.

Why 2 and 3 (``sma-agent compare --seed 0..9``; the figures are in the README's results):
the masked fit of the Maxwell operator on the estimated temperature is not convex in tau nor
in the operator; started from the lowest initial error with tau free, the trust region kept
tau near its start and stalled in whichever valley was next (at some seeds with an offset
whose feedforward gave 0 V at the bottom of the 1/10 Hz sine). The profiled error falls with
tau over the whole ``thermal_tau_bounds_s`` range at every seed, with no interior minimum, so
the fit sits at the upper bound: the operator's concave branches are helped by a slower
input, not by the wire's physical time constant. Even from equally good starts the
piecewise-linear operator's refinement stalls at kinks, in a valley that changes with
rounding; the basin hops make the result the same at every seed. Parameters the data do not determine
(a zero column of the exact Jacobian: a play threshold the record never reaches, a Maxwell
bound never met) are held during a refinement and a hop (``_determined``).

Constraints that make the inverse usable (``IdentifyOptions``): ``monotone`` (default) bounds
the Maxwell stiffnesses k_inc, k_dec and the PI weights at 0, so the active-stiffness sum and
every partial weight sum stay positive: the inverse is never singular. Unconstrained, a record
whose top sags (the simulated set's tension peaks just above Af and falls with thermal
expansion beyond) drove k and w negative and the inverse was singular on every tick. ``thermal_tau_bounds_s`` keeps a temperature model's time constant physical, and
``focus`` down-weights samples outside the useful tension range (dead band, saturation, sag).

Speed: the filter runs over the whole record in numba; the operator runs on a decimated copy
of its input (the operators are rate independent, so this only drops what happens between
kept samples), so a residual costs well under a millisecond even for 60k samples.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares, lsq_linear

from actuator_agent.hysteresis.maxwell import MaxwellModel
from actuator_agent.hysteresis.prandtl_ishlinskii import PrandtlIshlinskiiModel
from actuator_agent.hysteresis.preisach import PreisachModel, dat_amplitude_thesis
from actuator_agent.hysteresis.thermal import ThermalParams
from actuator_agent.model.records import Record
from actuator_agent.model.set_model import SetModel
from actuator_agent.model.thermal_input import LAG_BOUNDS_S, PhysicalThermal
from contract.errors import SmaError

KINDS = ("maxwell", "preisach", "prandtl-ishlinskii")
INPUTS = ("voltage", "temperature")
VOLTAGE_PLANE_MAX_V = 7.0  # the output stage's u_max: the model must cover it
TAU_CANDIDATES_S = (0.7, 1.5, 3.0, 4.28, 6.0, 9.0)
TAU_GRID_POINTS = 7  # temperature input: geometric grid over the thermal tau bounds
DEFAULT_HOPS = 20  # basin hops for Maxwell and PI (IdentifyOptions.hops)
ETA_CANDIDATES = (0.7, 1.0, 1.5, 2.5)
FIT_SAMPLES = 2000  # operator samples per fit (all records together) after decimation


class IdentifyError(SmaError, ValueError):
    """Identification cannot proceed (bad option, record unusable for this model)."""


@dataclass
class IdentifyOptions:
    """Knobs of :func:`identify` (defaults are what the CLI uses)."""

    n_elements: int = 8  # Maxwell elements
    levels: int = 100  # Preisach plane levels
    n_plays: int = 12  # Prandtl-Ishlinskii play operators
    max_nfev: int = 100  # least-squares iterations (function evaluations without Jacobian)
    fit_samples: int = FIT_SAMPLES
    time_limit_s: float = 60.0  # stop refining after this and keep the best parameters
    polish: bool = True  # one more refinement from the best result (when there are no hops)
    n_starts: int = 3  # refine this many of the best initial candidates, keep the best
    # Profile over the filter time constant: at every grid tau the operator (and offset) is
    # fitted alone on that tau's fixed input, and the starts of the joint refinement are the
    # candidates with the lowest profiled error, not the lowest initial error (see
    # ``_profile``). False: the starts are ranked by their initial error (the old behaviour).
    tau_profile: bool = True
    # the grid: None = TAU_CANDIDATES_S for the voltage lag; for the temperature input
    # ``TAU_GRID_POINTS`` geometric steps over ``thermal_tau_bounds_s`` (both bounds included)
    tau_grid_s: tuple[float, ...] | None = None
    profile_nfev: int = 25  # least-squares iterations of each inner (fixed-tau) operator fit
    # basin-hopping restarts from the perturbed best point (0: none). None: DEFAULT_HOPS for
    # the piecewise-linear operators with an exact Jacobian (Maxwell, PI), whose refinement
    # stalls at kinks; 0 for the DAT Preisach (6 smooth shape parameters, finite-difference
    # Jacobian: 16 hops made its 60k-sample fit 7x slower and no better). A hop subsumes the
    # polish (a hop is a polish from a perturbed point), so with hops there is none.
    hops: int | None = None
    hop_sigma: float = 0.3  # log-normal spread of the operator parameters per hop
    hop_seed: int = 0
    hop_nfev: int = 20  # least-squares iterations per hop (it starts next to the best point)
    # operator increasing in its input (Maxwell k_inc, k_dec >= 0; PI weights >= 0): the
    # active-stiffness sum / every partial weight sum then stays positive, so the inverse is
    # never singular (thesis sec. 3.2.2). False allows negative k / w (thesis sec. 2.2.3).
    monotone: bool = True
    # temperature input: the wire's thermal time constant is physics, not a free knob. A bare
    # 0.2 mm NiTi wire in still air has tau = rho c d / (4 h) = 3.4 s (6450 kg/m3, 837 J/kgK,
    # h 80 W/m2K); latent heat and radiation move it by tens of %, not by 10x. Unbounded, the
    # joint fit trades tau against the loop width (measured: tau 31 s, a useless inverse).
    thermal_tau_bounds_s: tuple[float, float] = (1.0, 10.0)
    # voltage input: the first-order lag stands for the same wire heating and cooling, so it
    # gets the same physical ceiling. Unbounded, the basin hops trade it against the loop
    # (measured: lag 41.8 s, 8.7 % fit error but 77 % at validation vs 6.4 s / 44 %).
    lag_tau_bounds_s: tuple[float, float] = (0.05, 10.0)
    # Focus the fit on the useful range: samples whose measured tension lies outside
    # [lo, hi] fractions of the records' span (the dead band at the bottom, the saturation and
    # the thermal-expansion sag above Af at the top) weigh ``outside_weight`` in the residual
    # (default 0: masked). The inverse is only ever asked for tensions inside the range; the
    # input filter still runs over every sample. None: uniform weights.
    focus: tuple[float, float] | None = None
    outside_weight: float = 0.0
    thermal: ThermalParams = field(default_factory=ThermalParams)
    # temperature input: the set's identified thermal model (``ObserverParams``, nominal, from
    # ``model.thermal_identify``). With ``thermal_input = "observer"`` the operator input is
    # that model's temperature with an explicit lag (``thermal_lag_bounds_s``) fitted jointly
    # with the hysteresis: one definition with the output stage's observer (sma.model/3).
    # "linear" (the default, by measurement: README "Plant family"): the linear ``thermal``
    # above with its time constant fitted, as before; ``observer`` is then unused.
    thermal_input: str = "linear"
    observer: Any = None
    thermal_lag_bounds_s: tuple[float, float] = LAG_BOUNDS_S
    quiet: bool = True


@dataclass
class IdentifyResult:
    """What an identification returns."""

    model: SetModel
    fit_nrmse: float
    record_nrmse: list[float]
    initial_nrmse: float
    seconds: float
    nfev: int
    message: str = ""


# ---------------------------------------------------------------------------------------------
# metrics


def nrmse(y: np.ndarray, y_hat: np.ndarray) -> float:
    """RMS error divided by the span of the measured output."""
    y = np.asarray(y, dtype=np.float64)
    span = float(np.ptp(y))
    if span <= 0:
        raise IdentifyError("nrmse: the measured output is constant")
    return float(np.sqrt(np.mean((np.asarray(y_hat) - y) ** 2)) / span)


def records_nrmse(model: SetModel, records: Sequence[Record]) -> tuple[float, list[float]]:
    """(pooled NRMSE over all records, per-record NRMSE) at the records' full rate."""
    errs, ys, per = [], [], []
    for r in records:
        y_hat = model.simulate(r.voltage_v, r.period_s)
        per.append(nrmse(r.tension_n, y_hat))
        errs.append(y_hat - r.tension_n)
        ys.append(r.tension_n)
    e = np.concatenate(errs)
    span = float(np.ptp(np.concatenate(ys)))
    return float(np.sqrt(np.mean(e * e)) / span), per


# ---------------------------------------------------------------------------------------------
# shape analysis of one record (on the operator input x)


def piecewise_linear_fit(x: np.ndarray, y: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """Least-squares continuous piecewise-linear fit: the values at ``knots`` (hat basis)."""
    n = knots.size
    idx = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, n - 2)
    w = (x - knots[idx]) / (knots[idx + 1] - knots[idx])
    basis = np.zeros((x.size, n))
    rows = np.arange(x.size)
    basis[rows, idx] = 1.0 - w
    basis[rows, idx + 1] = w
    vals, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return vals


def initial_rising_curve(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """The initial rising curve ``(dx, dy)`` from rest, or an imaginary one (Masing).

    Returns displacement and force relative to the curve's start and whether it is imaginary.
    A record has an initial curve when it starts near its input minimum and first rises over
    most of its input range.
    """
    span = float(np.ptp(x))
    i_top = int(np.argmax(x))
    starts_low = x[0] - float(np.min(x)) <= 0.05 * span
    # first rise: up to the first sample where x falls back markedly
    run_max = np.maximum.accumulate(x)
    back = np.flatnonzero(run_max - x > 0.02 * span)
    i_end = int(back[0]) if back.size else x.size
    i_first_max = int(np.argmax(x[:i_end])) if i_end > 1 else 0
    if starts_low and x[i_first_max] - x[0] >= 0.8 * span:
        sl = slice(0, i_first_max + 1)
        return x[sl] - x[0], y[sl] - y[0], False
    # imaginary initial curve from the largest loop: rising branch into the global maximum
    i_min = int(np.argmin(x[: i_top + 1])) if i_top > 0 else 0
    seg_x, seg_y = x[i_min : i_top + 1], y[i_min : i_top + 1]
    if seg_x.size < 5:  # the record only falls: use the falling branch, mirrored
        i_low = i_top + int(np.argmin(x[i_top:]))
        seg_x = x[i_top] + x[i_low] - x[i_top : i_low + 1][::-1]
        seg_y = y[i_top] + y[i_low] - y[i_top : i_low + 1][::-1]
    return 0.5 * (seg_x - seg_x[0]), 0.5 * (seg_y - seg_y[0]), True


def maxwell_from_rising_curve(
    dx: np.ndarray, dy: np.ndarray, n: int, x_rest: float, nonneg: bool = False
) -> MaxwellModel:
    """Eq. 2.31-2.35: classical elements from a piecewise-linear fit of the rising curve.

    ``nonneg`` clips the stiffnesses at 0 (a falling segment of the curve, e.g. the
    thermal-expansion sag above Af, would otherwise give a negative k)."""
    top = float(np.max(dx))
    if not top > 0:
        raise IdentifyError("initial rising curve has no extent in the input")
    knots = np.linspace(0.0, top, n + 1)
    vals = piecewise_linear_fit(dx, dy, knots)
    s = np.diff(vals) / np.diff(knots)  # segment slopes s_j
    A = np.triu(np.ones((n, n)))  # s = A k (eq. 2.32)
    k = np.linalg.solve(A, s)  # k = A^-1 s (eq. 2.33)
    if nonneg:
        k = np.maximum(k, 0.0)
    x_sat = knots[1:]  # element j saturates at the end of segment j
    f = k * x_sat  # f = K x (eq. 2.35)
    span_y = float(np.ptp(dy)) + 1e-9
    f[-1] = 10.0 * (abs(k[-1]) * top + span_y)  # the last one never saturates
    f = np.maximum(np.abs(f), 1e-6 * span_y)
    return MaxwellModel(k, k.copy(), f, -f, x_rest=x_rest)


def _weighted_ridge_lsq(
    G: np.ndarray,
    y: np.ndarray,
    n: int,
    weights: np.ndarray | None,
    bounds: tuple[np.ndarray, np.ndarray] | None,
) -> np.ndarray:
    """``G @ sol ~ y`` in the least squares of the weighted residual (``weights`` per sample;
    zero-weight samples dropped), with a light ridge on the first ``n`` columns: nearly
    collinear elements must not cancel each other with huge coefficients (the last columns,
    e.g. the offset, are free). Bounded linear least squares when ``bounds`` is given."""
    if weights is not None:
        sw = np.sqrt(np.asarray(weights, dtype=np.float64))
        G, y = (G * sw[:, None])[sw > 0], (y * sw)[sw > 0]
    lam = math.sqrt(1e-6 * float(np.sum(G * G)) / G.shape[1])
    reg = np.zeros((n, G.shape[1]))
    reg[:, :n] = lam * np.eye(n)
    A = np.vstack([G, reg])
    b = np.concatenate([y, np.zeros(n)])
    if bounds is None:
        return np.linalg.lstsq(A, b, rcond=None)[0]
    return lsq_linear(A, b, bounds=bounds, lsmr_tol="auto").x


def maxwell_least_squares(
    x: np.ndarray,
    y: np.ndarray,
    n: int,
    x_rest: float,
    span: float,
    nonneg: bool = False,
    weights: np.ndarray | None = None,
) -> tuple[MaxwellModel, float]:
    """Classical elements with the thesis' uniform breakaway displacements, k by linear LSQ.

    A classical element is ``k`` times a stop operator of threshold ``r = f/k``, so with the
    displacements fixed (``r_j = j span / n``, the last element linear) the output is linear
    in the stiffnesses: the same structure as eq. 2.31-2.35, with k fitted to the whole
    record instead of read off the initial curve's slopes. ``nonneg``: k >= 0 (bounded linear
    least squares). ``weights`` (per sample, e.g. the focus mask): the least squares of the
    weighted residual, so the offset and k fit the samples the refinement will look at (the
    operator still runs over every sample). Returns the model and the offset.
    """
    r = span * np.arange(1, n + 1) / n
    r[-1] = 1e3 * span  # never saturates
    cols = []
    for rj in r:
        unit = MaxwellModel([1.0], [1.0], [rj], [-rj], x_rest=x_rest)
        cols.append(unit.run(x))
    G = np.column_stack([*cols, np.ones(x.size)])
    bounds = (np.append(np.zeros(n), -np.inf), np.full(n + 1, np.inf)) if nonneg else None
    sol = _weighted_ridge_lsq(G, y, n, weights, bounds)
    k = sol[:n]
    f = np.maximum(np.abs(k) * r, 1e-9)
    return MaxwellModel(k, k.copy(), f, -f, x_rest=x_rest), float(sol[n])


def loop_points(x: np.ndarray, y: np.ndarray) -> dict[str, float]:
    """Characteristic points of the largest loop (thesis Fig. 2.16).

    ``y_low``/``y_sat`` (outputs at the lowest input and at saturation), the inputs where the
    rising and falling branches cross half height, and the rising slope there.
    """
    i_top = int(np.argmax(x))
    i_lo = int(np.argmin(x[: i_top + 1])) if i_top > 0 else 0
    rise_x, rise_y = x[i_lo : i_top + 1], y[i_lo : i_top + 1]
    tail = x[i_top:]
    i_lo2 = i_top + (int(np.argmin(tail)) if tail.size > 1 else 0)
    fall_x, fall_y = x[i_top : i_lo2 + 1], y[i_top : i_lo2 + 1]
    y_low = float(np.min(y[i_lo : i_lo2 + 1]))
    y_sat = float(np.max(y[i_lo : i_lo2 + 1]))
    half = 0.5 * (y_low + y_sat)

    def crossing(bx: np.ndarray, by: np.ndarray, rising: bool) -> tuple[float, float]:
        if bx.size < 3:
            return float("nan"), float("nan")
        order = np.argsort(bx)
        bx, by = bx[order], np.maximum.accumulate(by[order])  # monotone branch
        k = int(np.searchsorted(by, half))
        k = min(max(k, 1), bx.size - 1)
        x_half = float(np.interp(half, by, bx))
        # slope over +-15 % of the span around the crossing
        lo_y, hi_y = half - 0.15 * (y_sat - y_low), half + 0.15 * (y_sat - y_low)
        x1, x2 = float(np.interp(lo_y, by, bx)), float(np.interp(hi_y, by, bx))
        slope = (hi_y - lo_y) / max(x2 - x1, 1e-9 * (float(np.ptp(bx)) + 1e-12))
        return x_half, slope

    x_r, s_r = crossing(rise_x, rise_y, True)
    x_f, _ = crossing(fall_x, fall_y, False)
    if not math.isfinite(x_f):
        x_f = x_r
    return {
        "y_low": y_low,
        "y_sat": y_sat,
        "x_rise_half": x_r,
        "x_fall_half": x_f,
        "slope": s_r,
    }


def preisach_from_loop(
    x: np.ndarray, y: np.ndarray, u_min: float, u_max: float, levels: int, eta: float = 1.0
) -> tuple[PreisachModel, float]:
    """Initial DAT parameters from the loop points; returns the model and the output offset."""
    pts = loop_points(x, y)
    ms = pts["y_sat"] - pts["y_low"]
    span = u_max - u_min
    h = float(np.clip(pts["x_rise_half"] - pts["x_fall_half"], 0.01 * span, 0.9 * span))
    uc = float(np.clip(0.5 * (pts["x_rise_half"] + pts["x_fall_half"]), u_min, u_max))
    slope = pts["slope"] if math.isfinite(pts["slope"]) and pts["slope"] > 0 else ms / span
    gamma = ms / (math.pi * slope)  # half-width of the switching-field spread (arctan branch)
    sigma = float(np.clip(1.0 / (math.sqrt(2.0) * gamma), 2e-3 / span, 50.0 / span))
    a_thesis = dat_amplitude_thesis(sigma, sigma)  # eq. 2.30
    m = PreisachModel(
        u_min, u_max, levels, a=a_thesis, h=h, sigma1=sigma, sigma2=sigma, eta=eta, u_center=uc
    )
    total = float(m.mu.sum())
    if total > 0:
        p = m.get_params()
        p[0] = a_thesis * ms / total  # scale so the plane saturates at the measured span
        m.set_params(p)
    return m, pts["y_low"]


def pi_initial(
    x: np.ndarray,
    y: np.ndarray,
    n: int,
    x_rest: float,
    span: float,
    nonneg: bool = False,
    weights: np.ndarray | None = None,
) -> tuple[PrandtlIshlinskiiModel, float]:
    """Play thresholds spread over the input span; weights and offset by bounded linear LSQ
    (``nonneg``: every weight >= 0, which keeps every partial sum positive: invertible);
    ``weights`` per sample as in ``maxwell_least_squares``."""
    m = PrandtlIshlinskiiModel.uniform(n, span, x_rest=x_rest)
    M = m.play_outputs(x)
    G = np.column_stack([M, np.ones(x.size)])
    lo, hi = m.param_bounds()
    if nonneg:
        lo = np.maximum(lo, 0.0)
        lo[0] = max(lo[0], 1e-9)
    sol = _weighted_ridge_lsq(G, y, n, weights, (np.append(lo, -1e3), np.append(hi, 1e3)))
    m.set_params(sol[:n])
    return m, float(sol[n])


# ---------------------------------------------------------------------------------------------
# the fit


def _single_thread_blas():
    """Limit BLAS to one thread during the fit.

    The Jacobians are small (thousands x tens); multithreaded OpenBLAS on a busy 2-core
    machine made each SVD far slower than one thread does (figures in bench/NOTES.md).
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: without it the fit is only slower on a loaded machine
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _solve_bounded(residual, x0, jac, lo, hi, max_nfev: int):
    """The least-squares setup every fit here shares: bounded trust-region reflective,
    scaled by the Jacobian, tight tolerances, single-threaded BLAS."""
    with _single_thread_blas():
        return least_squares(
            residual,
            x0,
            jac=jac,
            bounds=(lo, hi),
            x_scale="jac",
            method="trf",
            max_nfev=max_nfev,
            xtol=1e-8,
            ftol=1e-8,
        )


class _Stop(Exception):
    """Raised inside the residual when the time limit is reached."""


class _Problem:
    """Residuals of a SetModel over decimated records, with best-so-far bookkeeping."""

    def __init__(
        self,
        model: SetModel,
        records: Sequence[Record],
        fit_samples: int,
        focus: tuple[float, float] | None = None,
        outside_weight: float = 1.0,
    ) -> None:
        self.model = model
        self.records = records
        total = sum(r.n for r in records)
        self.q = max(1, math.ceil(total / max(fit_samples, 100)))
        self.y = [r.tension_n[:: self.q] for r in records]
        y_all = np.concatenate([r.tension_n for r in records])
        self.span = float(np.ptp(y_all))
        self.sw: np.ndarray | None = None
        if focus is not None:
            y0, y1 = float(np.percentile(y_all, 0.5)), float(np.percentile(y_all, 99.5))
            a, b = y0 + focus[0] * (y1 - y0), y0 + focus[1] * (y1 - y0)
            yd = np.concatenate(self.y)
            inside = (yd >= a) & (yd <= b)
            if inside.sum() < 10:
                raise IdentifyError(
                    f"focus {focus}: only {int(inside.sum())} samples inside {a:.3g}..{b:.3g}"
                )
            w = np.where(inside, 1.0, max(0.0, float(outside_weight)))
            self.sw = np.sqrt(w / w.mean())
            self.inside = inside
        # rows of zero weight (masked) are dropped from the residual and the Jacobian: the
        # same cost, a smaller SVD per iteration (the operator still runs over every sample)
        self.n_res = sum(y.size for y in self.y)
        self.keep: np.ndarray | None = None
        if self.sw is not None and not np.all(self.sw > 0):
            self.keep = np.flatnonzero(self.sw > 0)
        self.calls = 0
        self.best_cost = math.inf
        self.best_p: np.ndarray | None = None
        self.deadline = math.inf
        self.progress: Any = None

    def residual(self, p: np.ndarray) -> np.ndarray:
        if time.perf_counter() > self.deadline:
            raise _Stop
        self.calls += 1
        if self.progress is not None:
            self.progress(self.calls, math.sqrt(self.best_cost / self.n_res))
        m = self.model
        m.set_params(p)
        out = []
        for r, y in zip(self.records, self.y, strict=True):
            xin = m.operator_input(r.voltage_v, r.period_s)[:: self.q]
            m.operator.reset()
            out.append((m.operator.run(xin) + m.y_offset_n - y) / self.span)
        res = self.weigh(np.concatenate(out))
        cost = float(res @ res)
        if not math.isfinite(cost):
            res = np.nan_to_num(res, nan=1e3, posinf=1e3, neginf=-1e3)
        elif cost < self.best_cost:
            self.best_cost = cost
            self.best_p = np.array(p, dtype=np.float64)
        return res

    def weigh(self, res: np.ndarray) -> np.ndarray:
        """Apply the focus weights to residual rows (or Jacobian rows) and drop masked ones."""
        if self.sw is None:
            return res
        sw = self.sw
        if self.keep is not None:
            res, sw = res[self.keep], sw[self.keep]
        return res * (sw if res.ndim == 1 else sw[:, None])

    def jacobian(self, p: np.ndarray) -> np.ndarray:
        """Exact d residual / d p (operators with ``run_jac``: Maxwell, Prandtl-Ishlinskii)."""
        if time.perf_counter() > self.deadline:
            raise _Stop
        m = self.model
        m.set_params(p)
        jac = np.vstack(
            [m.simulate_jac(r.voltage_v, r.period_s, decimate=self.q)[1] for r in self.records]
        )
        jac /= self.span
        return self.weigh(jac)

    def nrmse_of(self, p: np.ndarray) -> float:
        """Weighted residual RMS over every decimated sample (masked ones count as 0)."""
        r = self.residual(p)
        return float(np.sqrt(float(r @ r) / self.n_res))


def _problem(model: SetModel, records: Sequence[Record], opts: IdentifyOptions) -> _Problem:
    return _Problem(model, records, opts.fit_samples, opts.focus, opts.outside_weight)


def _operator_inputs(
    model: SetModel, records: Sequence[Record], q: int
) -> tuple[np.ndarray, np.ndarray]:
    """Concatenated decimated (x, y) of the records for the shape analysis (first record first)."""
    xs = [model.operator_input(r.voltage_v, r.period_s)[::q] for r in records]
    ys = [r.tension_n[::q] for r in records]
    return xs, ys


THERMAL_INPUTS = ("linear", "observer")


def _physical(opts: IdentifyOptions) -> bool:
    """Whether a temperature input runs on the set's identified thermal model."""
    if opts.thermal_input not in THERMAL_INPUTS:
        raise IdentifyError(
            f"thermal_input must be one of {THERMAL_INPUTS}, got {opts.thermal_input!r}"
        )
    if opts.thermal_input == "observer" and opts.observer is None:
        raise IdentifyError(
            "thermal_input 'observer' needs the set's identified thermal model (options.observer)"
        )
    return opts.thermal_input == "observer"


def tau_grid(input_kind: str, opts: IdentifyOptions) -> tuple[float, ...]:
    """The filter time constants the initial candidates (and the profile) are built at.

    Voltage lag: ``TAU_CANDIDATES_S``. Temperature: ``TAU_GRID_POINTS`` geometric steps over
    ``thermal_tau_bounds_s``, both bounds included (the old list stopped at 9 s of a 10 s
    bound, so a fit that wants the bound had to walk there from a start that does not).
    ``opts.tau_grid_s`` overrides either (temperature values outside the bounds dropped).
    """
    if input_kind == "voltage":
        grid = TAU_CANDIDATES_S if opts.tau_grid_s is None else tuple(opts.tau_grid_s)
        return tuple(float(t) for t in grid if t > 0)
    tlo, thi = opts.thermal_lag_bounds_s if _physical(opts) else opts.thermal_tau_bounds_s
    if not 0 < tlo <= thi:
        raise IdentifyError(f"thermal tau/lag bounds must satisfy 0 < lo <= hi, got {(tlo, thi)}")
    if opts.tau_grid_s is not None:
        grid = tuple(float(t) for t in opts.tau_grid_s if tlo <= t <= thi)
    elif thi > tlo:
        grid = tuple(float(t) for t in np.geomspace(tlo, thi, TAU_GRID_POINTS))
    else:
        grid = (float(tlo),)
    if not grid:
        raise IdentifyError(f"tau_grid_s {opts.tau_grid_s} has no value inside {(tlo, thi)}")
    return grid


def _initial_models(
    kind: str, input_kind: str, records: Sequence[Record], opts: IdentifyOptions
) -> list[SetModel]:
    """Initial SetModels, one per candidate time constant (and eta for Preisach)."""
    th0 = opts.thermal
    u_top = max(VOLTAGE_PLANE_MAX_V, max(float(np.max(r.voltage_v)) for r in records))
    if input_kind == "voltage":
        x_lo, x_hi = 0.0, u_top
    elif _physical(opts):
        x_lo = opts.observer.ambient_c
        x_hi = max(x_lo + 1.0, opts.observer.steady_temperature_c(u_top))
    else:
        x_lo, x_hi = th0.ambient_c, th0.ambient_c + th0.gain_c_per_v2 * u_top * u_top
    total = sum(r.n for r in records)
    q = max(1, math.ceil(total / max(opts.fit_samples, 100)))
    out: list[SetModel] = []
    for tau in tau_grid(input_kind, opts):
        if input_kind == "voltage":
            probe = SetModel(PrandtlIshlinskiiModel([0.0], [1.0]), "voltage", tau, None, 0.0)
        elif _physical(opts):
            pt = PhysicalThermal(opts.observer, tau)
            probe = SetModel(PrandtlIshlinskiiModel([0.0], [1.0]), "temperature", None, pt, 0.0)
        else:
            th = ThermalParams(tau, th0.gain_c_per_v2, th0.ambient_c)
            probe = SetModel(PrandtlIshlinskiiModel([0.0], [1.0]), "temperature", None, th, 0.0)
        xs, ys = _operator_inputs(probe, records, q)
        x0, y0 = xs[0], ys[0]
        # the focus weights of the residual (None: uniform), for the linear initial fits
        sw = _problem(probe, records, opts).sw
        w_all = None if sw is None else sw * sw
        rest = probe.rest_input
        thermal = probe.thermal
        if kind == "maxwell":
            dx, dy, _imaginary = initial_rising_curve(x0, y0)
            op = maxwell_from_rising_curve(
                dx, dy, opts.n_elements, x_rest=rest, nonneg=opts.monotone
            )
            offset = float(y0[0]) if not _imaginary else float(np.min(y0))
            tag = "imaginary initial curve" if _imaginary else "initial rising curve"
            out.append(
                SetModel(op, input_kind, probe.lag_tau_s, thermal, offset, fit={"init": tag})
            )
            x_all, y_all = np.concatenate(xs), np.concatenate(ys)
            x_span = float(np.ptp(x_all)) or (x_hi - x_lo)
            op, offset = maxwell_least_squares(
                x_all, y_all, opts.n_elements, rest, x_span, nonneg=opts.monotone, weights=w_all
            )
            out.append(
                SetModel(op, input_kind, probe.lag_tau_s, thermal, offset, fit={"init": "stop LSQ"})
            )
        elif kind == "preisach":
            for eta in ETA_CANDIDATES:
                op, offset = preisach_from_loop(x0, y0, x_lo, x_hi, opts.levels, eta)
                out.append(SetModel(op, input_kind, probe.lag_tau_s, thermal, offset))
        elif kind == "prandtl-ishlinskii":
            x_all, y_all = np.concatenate(xs), np.concatenate(ys)
            x_span = float(np.ptp(x_all)) or (x_hi - x_lo)
            op, offset = pi_initial(
                x_all, y_all, opts.n_plays, rest, x_span, nonneg=opts.monotone, weights=w_all
            )
            out.append(SetModel(op, input_kind, probe.lag_tau_s, thermal, offset))
        else:
            raise IdentifyError(f"unknown model kind {kind!r} (known: {', '.join(KINDS)})")
    return out


def _fit_operator(
    model: SetModel, records: Sequence[Record], opts: IdentifyOptions, deadline: float
) -> float:
    """Fit the operator and the offset alone, the filter (tau) held: the inner solve of the
    profile. The operator input is computed once, so each evaluation only runs the operator
    on the decimated samples. Leaves the fitted parameters in ``model``; returns the weighted
    residual NRMSE (the measure ``_Problem`` ranks by)."""
    prob = _problem(model, records, opts)
    xs = [model.operator_input(r.voltage_v, r.period_s)[:: prob.q] for r in records]
    op = model.operator
    n_op = model._n_op()
    p_full = model.get_params()
    lo, hi = model.param_bounds()
    if opts.monotone:
        lo = monotone_lower_bounds(model, lo)
    lo, hi = lo[: n_op + 1], hi[: n_op + 1]
    p0 = np.clip(p_full[: n_op + 1], lo, hi)
    best: list[Any] = [math.inf, p0.copy()]
    free = np.ones(p0.size, dtype=bool)

    def full(pf: np.ndarray) -> np.ndarray:
        p = p0.copy()
        p[free] = pf
        return p

    def residual(pf: np.ndarray) -> np.ndarray:
        if time.perf_counter() > deadline:
            raise _Stop
        p = full(pf)
        op.set_params(p[:n_op])
        out = []
        for x, y in zip(xs, prob.y, strict=True):
            op.reset()
            out.append((op.run(x) + p[n_op] - y) / prob.span)
        res = prob.weigh(np.concatenate(out))
        cost = float(res @ res)
        if not math.isfinite(cost):
            return np.nan_to_num(res, nan=1e3, posinf=1e3, neginf=-1e3)
        if cost < best[0]:
            best[0], best[1] = cost, np.array(p, dtype=np.float64)
        return res

    def jacobian_full(p: np.ndarray) -> np.ndarray:
        op.set_params(p[:n_op])
        blocks = []
        for x in xs:
            _, j_op, _ = op.run_jac(x)
            blocks.append(np.column_stack([j_op, np.ones(x.size)]))
        return prob.weigh(np.vstack(blocks) / prob.span)

    jac: Any = "2-point"
    if hasattr(op, "run_jac"):
        free &= _determined(jacobian_full(p0))

        def jac(pf: np.ndarray) -> np.ndarray:
            return jacobian_full(full(pf))[:, free]

    try:
        _solve_bounded(residual, p0[free], jac, lo[free], hi[free], opts.profile_nfev)
    except _Stop:
        pass
    if not math.isfinite(best[0]):
        return math.inf
    p_full[: n_op + 1] = best[1]
    model.set_params(p_full)
    return math.sqrt(best[0] / prob.n_res)


def _determined(jac: np.ndarray) -> np.ndarray:
    """Columns of an exact Jacobian that are not identically zero: the parameters the data
    determine. A play whose threshold the record never reaches (or a Maxwell bound never
    met) has a zero column; left free, the trust region moved such a weight far away after a
    basin hop and the validation error exploded (PI on temperature). They stay where the
    (ridge-regularised) initial fit put them."""
    return np.any(jac != 0.0, axis=0)


def _profile(
    scored: list[tuple[float, SetModel]],
    records: Sequence[Record],
    opts: IdentifyOptions,
    deadline: float,
) -> list[tuple[float, SetModel]]:
    """Rank the candidates by the error of their operator fitted at their own tau.

    The joint fit is not convex in tau: with tau free from the start, a trust region moves
    tau little and settles in the basin next to its start (on the simulated set, a basin
    with about twice the masked-range error of the one found from a start nearer the upper
    tau bound; see the module doc). Ranking the initial candidates by their raw initial error picks the
    start by the quality of the eq. 2.31-2.35 shape guess, not of the basin. The profile
    solves the cheap inner problem (operator + offset on a fixed input) at every grid tau for
    the best candidate of each initialisation method and returns the candidates ranked by
    that error, so the joint refinement starts in the basin of the best tau on the grid.
    """
    groups: dict[tuple[float, str], tuple[float, SetModel]] = {}
    for e, c in scored:  # best initial candidate per (tau, initialisation method)
        key = (_tau_of(c), str(c.fit.get("init", "")))
        if key not in groups or e < groups[key][0]:
            groups[key] = (e, c)
    out = []
    for e0, c in groups.values():
        e = _fit_operator(c, records, opts, deadline)
        c.fit = {**c.fit, "initial_nrmse": e0, "profile_nrmse": e}
        out.append((e if math.isfinite(e) else math.inf, c))
    out.sort(key=lambda t: t[0])
    return out


def _tau_of(model: SetModel) -> float:
    """The filter time constant of a set model (lag or thermal)."""
    return float(model.lag_tau_s if model.input_kind == "voltage" else model.thermal.tau_s)


def _progress_bar(enabled: bool, total: int):
    """A rich progress bar context (or a no-op) with an ``update(calls, cost)`` callback."""
    if not enabled:
        return None, None
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    prog = Progress(
        TextColumn("[bold]fitting[/]"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total} evals"),
        TextColumn("nrmse {task.fields[nrmse]}"),
        TimeElapsedColumn(),
        transient=True,
    )
    task = prog.add_task("fit", total=total, nrmse="-")

    def update(calls: int, best_nrmse: float) -> None:
        shown = f"{best_nrmse:.4f}" if math.isfinite(best_nrmse) else "-"
        prog.update(task, completed=min(calls, total), nrmse=shown)

    return prog, update


def identify(
    records: Sequence[Record],
    kind: str,
    input_kind: str = "voltage",
    options: IdentifyOptions | None = None,
) -> IdentifyResult:
    """Fit a SetModel of ``kind`` with ``input_kind`` to the records (initial + refinement)."""
    opts = options or IdentifyOptions()
    if kind not in KINDS:
        raise IdentifyError(f"unknown model kind {kind!r} (known: {', '.join(KINDS)})")
    if input_kind not in INPUTS:
        raise IdentifyError(f"unknown input {input_kind!r} (known: {', '.join(INPUTS)})")
    if not records:
        raise IdentifyError("no records to fit")
    t0 = time.perf_counter()
    candidates = _initial_models(kind, input_kind, records, opts)
    scored = []
    for cand in candidates:
        e = _problem(cand, records, opts).nrmse_of(cand.get_params())
        scored.append((e if math.isfinite(e) else math.inf, cand))
    scored.sort(key=lambda c: c[0])
    best_init = scored[0][0]
    deadline = t0 + opts.time_limit_s
    ranked = _profile(scored, records, opts, deadline) if opts.tau_profile else scored
    profile = [
        {
            "tau_s": _tau_of(c),
            "init": str(c.fit.get("init", "")),
            "nrmse": float(c.fit["profile_nrmse"]),
        }
        for _, c in ranked
        if "profile_nrmse" in c.fit
    ]
    # diverse starts: the best candidate of each initialisation method first
    starts: list[SetModel] = []
    seen: set[str] = set()
    for _, c in ranked:
        tag = str(c.fit.get("init", ""))
        if tag not in seen:
            seen.add(tag)
            starts.append(c)
    starts += [c for _, c in ranked if all(c is not s_ for s_ in starts)]
    starts = starts[: max(1, opts.n_starts)]
    show = not opts.quiet and sys.stderr.isatty()
    best: tuple[float, SetModel, _Problem, str] | None = None
    for model in starts:
        model.fit["start_tau_s"] = _tau_of(model)
    for k, model in enumerate(starts):
        # each start gets an equal share of the remaining time
        share = (deadline - time.perf_counter()) / (len(starts) - k)
        prob, message = _refine(model, records, opts, time.perf_counter() + share, show)
        cost = prob.best_cost
        if best is None or cost < best[0]:
            best = (cost, model, prob, message)
    assert best is not None
    _, model, prob, message = best
    n_hops = opts.hops
    if n_hops is None:
        n_hops = DEFAULT_HOPS if model.supports_jacobian else 0
    if opts.polish and n_hops == 0 and time.perf_counter() < deadline:
        # a fresh trust region from the best point often leaves a stalled valley
        calls = prob.calls
        prob2, message2 = _refine(model, records, opts, deadline, show)
        if prob2.best_cost <= prob.best_cost:
            prob, message = prob2, message2
        prob.calls += calls
    hops = 0
    improved: list[int] = []
    if n_hops > 0:
        # basin hopping: the refinement of this piecewise-linear operator stalls at kinks, and
        # which valley it stalls in changes with rounding (measured over seeds 0-9 of the
        # simulated set: 6.2-9.0 % in the masked range from equally good starts). Perturb the
        # operator parameters of the best point (log-normal, seeded: reproducible), refine,
        # keep the best: each hop is another draw of that valley.
        rng = np.random.default_rng(opts.hop_seed)
        n_op = model._n_op()
        lo_b, hi_b = model.param_bounds()
        if opts.monotone:
            lo_b = monotone_lower_bounds(model, lo_b)
        for _ in range(n_hops):
            if time.perf_counter() >= deadline:
                break
            trial = model.copy()
            p = trial.get_params()
            step = np.exp(opts.hop_sigma * rng.standard_normal(n_op))
            if trial.supports_jacobian:  # parameters the data do not determine stay put
                det = _determined(_problem(trial, records, opts).jacobian(p))[:n_op]
                step = np.where(det, step, 1.0)
            p[:n_op] *= step
            trial.set_params(np.clip(p, lo_b, hi_b))
            hop_opts = dataclasses.replace(opts, max_nfev=min(opts.max_nfev, opts.hop_nfev))
            prob_h, message_h = _refine(trial, records, hop_opts, deadline, False)
            prob.calls += prob_h.calls
            hops += 1
            if prob_h.best_cost < prob.best_cost:
                improved.append(hops)
                calls = prob.calls
                model, prob, message = trial, prob_h, message_h
                prob.calls = calls
    fit_e, per = records_nrmse(model, records)
    focus_e = None
    if opts.focus is not None:
        pf = _problem(model, records, opts)
        pf.sw = None  # unweighted residual (decimated), over the samples inside the focus
        r = pf.residual(model.get_params())
        focus_e = float(np.sqrt(np.mean(r[pf.inside] ** 2)))
    seconds = time.perf_counter() - t0
    calls = prob.calls
    model.fit = {
        "fit_nrmse": fit_e,
        "record_nrmse": per,
        "initial_nrmse": best_init,
        "focus": None if opts.focus is None else list(opts.focus),
        "focus_nrmse": focus_e,
        "evaluations": calls,
        "starts": len(starts),
        "hops": hops,
        "hops_improved": improved,
        "init": model.fit.get("init", ""),
        "start_tau_s": model.fit.get("start_tau_s"),
        "profile": sorted(profile, key=lambda d: (d["tau_s"], d["init"])),
        "decimation": prob.q,
        "seconds": seconds,
        "optimizer": message,
    }
    return IdentifyResult(model, fit_e, per, best_init, seconds, calls, message)


def monotone_lower_bounds(model: SetModel, lo: np.ndarray) -> np.ndarray:
    """``lo`` with the operator's stiffnesses / weights bounded at 0 (monotone operator).

    Maxwell: k_inc, k_dec >= 0, so the sum of the active stiffnesses is >= 0 in either
    direction and the inverse never meets the singular case; PI: w >= 0 (w_0 > 0), so every
    partial sum is positive and the analytic inverse exists. Preisach (DAT, a >= 0) is
    monotone already.
    """
    lo = np.array(lo, dtype=np.float64)
    op = model.operator
    if model.kind == "maxwell":
        lo[: 2 * op.n] = np.maximum(lo[: 2 * op.n], 0.0)
    elif model.kind == "prandtl-ishlinskii":
        lo[: op.n] = np.maximum(lo[: op.n], 0.0)
        lo[0] = max(lo[0], 1e-9)
    return lo


def _refine(
    model: SetModel,
    records: Sequence[Record],
    opts: IdentifyOptions,
    deadline: float,
    show: bool,
) -> tuple[_Problem, str]:
    """Bounded least squares from ``model``'s parameters; leaves the best ones set."""
    prob = _problem(model, records, opts)
    p0 = model.get_params()
    lo, hi = model.param_bounds()
    if opts.monotone:
        lo = monotone_lower_bounds(model, lo)
    free = np.ones(p0.size, dtype=bool)
    if model.is_physical:
        lo[-1] = max(lo[-1], opts.thermal_lag_bounds_s[0])
        hi[-1] = min(hi[-1], opts.thermal_lag_bounds_s[1])
    elif model.input_kind == "temperature":
        lo[-2] = max(lo[-2], opts.thermal_tau_bounds_s[0])
        hi[-2] = min(hi[-2], opts.thermal_tau_bounds_s[1])
    else:
        lo[-1] = max(lo[-1], opts.lag_tau_bounds_s[0])
        hi[-1] = min(hi[-1], opts.lag_tau_bounds_s[1])
    if model.input_kind == "temperature" and not model.is_physical:
        free[-1] = False  # the thermal gain only rescales the operator input: keep it fixed
    p0 = np.clip(p0, lo, hi)
    if model.supports_jacobian:
        free &= _determined(prob.jacobian(p0))
    fixed = p0.copy()

    def full(pf: np.ndarray) -> np.ndarray:
        p = fixed.copy()
        p[free] = pf
        return p

    n_free = int(free.sum())
    prog, update = _progress_bar(show, opts.max_nfev * (n_free + 1) + 1)
    prob.progress = update
    prob.deadline = deadline
    message = ""
    try:
        if prog is not None:
            prog.start()
        jac: Any = "2-point"
        if model.supports_jacobian:

            def jac(pf: np.ndarray) -> np.ndarray:
                return prob.jacobian(full(pf))[:, free]

        sol = _solve_bounded(
            lambda pf: prob.residual(full(pf)), p0[free], jac, lo[free], hi[free], opts.max_nfev
        )
        message = str(sol.message)
    except _Stop:
        message = "time limit reached; kept the best parameters"
    finally:
        if prog is not None:
            prog.stop()
    if prob.best_p is not None:
        model.set_params(prob.best_p)
    return prob, message


def validate(model: SetModel, records: Sequence[Record]) -> list[float]:
    """NRMSE of the model on each record (from rest, full rate)."""
    return [nrmse(r.tension_n, model.simulate(r.voltage_v, r.period_s)) for r in records]


def us_per_sample(model: SetModel, n: int = 20000, repeats: int = 3) -> float:
    """Median microseconds per sample of the operator's batch evaluation (model.simulate)."""
    t = np.arange(n) * 0.01
    u = 3.0 * np.sin(2 * np.pi * t / 15.0 - np.pi / 2) * np.exp(-t / (0.5 * t[-1] + 1)) + 3.0
    model.simulate(u[:10], 0.01)  # compile / warm
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        model.simulate(u, 0.01)
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) / n * 1e6
