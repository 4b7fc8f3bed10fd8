"""Flatness planning: the boundary tensions that keep the film's interior taut and uniform.

Stresses in the film are linear in the set tensions (and the thermal load) until wrinkles
form, so the planner superposes precomputed unit-tension stress fields of the membrane
model (:meth:`sim.membrane.Membrane.linear_fields`, one factorisation for all 20 sets) and
optimises with analytic gradients; the chosen setpoints are then confirmed by the full
wrinkle iteration (:meth:`sim.membrane.Membrane.solve`).

Optimisation (scipy SLSQP from the best uniform setpoint; variables: the live sets'
tensions within the limits): the metric itself, the area-weighted squared coefficient of
variation of the interior's major principal stress (a smoothed principal value so the
gradient exists at isotropic points), plus a penalty where the interior's minor principal
stress falls below ``taut_margin`` (10 %) of the mean boundary stress, subject to equilibrium
(net force and moment zero: the controllers hold their tensions only if the film can balance
them). A first stage pulling the stress tensor toward uniform isotropic tension was tried
and dropped: it never ended lower and cost 40-90 SLSQP iterations. Without ``mean_tension_n`` the level is free within the limits (higher tension makes a
thermal disturbance relatively smaller); with it, the live sets' mean is held there.
The reference is the best *uniform* setpoint: the one level, within the limits (or at
``mean_tension_n``), with the lowest interior CV in the linear model, confirmed the same way.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.optimize import minimize

from sim.membrane import Disturbance, Membrane, MembraneConfig, parse_disturbance

_DEFAULT: dict[tuple, Membrane] = {}
SCREEN_BLOCK_M = 0.01  # screening resolution (block averages of the interior stress)
OBJECTIVE_SCALE = 1e4  # CV^2 of a few 1e-4 -> O(1) for SLSQP's absolute ftol


def default_membrane(config: MembraneConfig | None = None) -> Membrane:
    """A cached membrane model (building and factorising it takes a fraction of a second)."""
    cfg = config or MembraneConfig()
    key = tuple(sorted((k, str(v)) for k, v in cfg.__dict__.items()))
    if key not in _DEFAULT:
        _DEFAULT.clear()
        _DEFAULT[key] = Membrane(cfg)
    return _DEFAULT[key]


@dataclass
class FlatnessResult:
    """The planned setpoints and the confirmed metrics (``MembraneResult.metrics()`` dicts)."""

    disturbance: str
    tensions_n: np.ndarray
    uniform_tension_n: float
    metrics_uniform: dict | None
    metrics_planned: dict
    seconds: float
    tension_min_n: float
    tension_max_n: float
    screening: dict = field(default_factory=dict)  # linear-model figures of the optimisation

    def summary(self) -> dict:
        """JSON-ready summary."""
        return {
            "disturbance": self.disturbance,
            "tensions_n": [round(float(x), 4) for x in self.tensions_n],
            "uniform_tension_n": self.uniform_tension_n,
            "metrics_uniform": self.metrics_uniform,
            "metrics_planned": self.metrics_planned,
            "seconds": self.seconds,
            "screening": self.screening,
        }


def interior_blocks(mem: Membrane, block_m: float = SCREEN_BLOCK_M):
    """Area-weighted block averaging of the interior elements: ``(avg, w)`` with ``avg``
    sparse (blocks, interior elements) and ``w`` the blocks' area fractions.

    Stress is linear in T, so averaging is exact for the averaged field; the 50-100 mm clamp
    ripple is resolved by 10 mm blocks.
    """
    inn = np.flatnonzero(mem.interior)
    side = mem.config.side_m
    nb = max(1, round(side / block_m))
    ij = np.clip(((mem.centroids_m[inn] + side / 2) / side * nb).astype(int), 0, nb - 1)
    _, blk = np.unique(ij[:, 1] * nb + ij[:, 0], return_inverse=True)
    a = mem.area_m2[inn]
    wb = np.bincount(blk, weights=a)
    avg = sp.csr_matrix((a / wb[blk], (blk, np.arange(len(inn)))), shape=(len(wb), len(inn)))
    return avg, wb / wb.sum()


def block_average(avg, mem: Membrane, fields_pa: np.ndarray) -> np.ndarray:
    """Block averages ``(k, blocks, 3)`` of element fields ``(k, n_el, 3)``."""
    inn = np.flatnonzero(mem.interior)
    return np.ascontiguousarray(np.stack([avg @ f[inn] for f in fields_pa]))


class _Problem:
    """Interior stress of the linear model as a function of the live sets' tensions."""

    def __init__(
        self,
        mem: Membrane,
        dist: Disturbance,
        live: np.ndarray,
        margin: float,
        block_m: float = SCREEN_BLOCK_M,
    ):
        fields = mem.linear_fields(dist)
        avg, self.w = interior_blocks(mem, block_m)
        self.unit = block_average(avg, mem, fields.unit_pa[live])  # (k, blocks, 3)
        self.thermal = block_average(avg, mem, fields.thermal_pa[None])[0]
        self._finish(mem, live, margin)

    @classmethod
    def from_blocks(
        cls,
        mem: Membrane,
        unit: np.ndarray,
        thermal: np.ndarray,
        w: np.ndarray,
        live: np.ndarray,
        margin: float,
    ) -> _Problem:
        """A problem on precomputed block fields (``unit`` (k, blocks, 3) per live set and
        ``thermal`` (blocks, 3), weights ``w``): for callers that estimate the fields."""
        self = cls.__new__(cls)
        self.unit, self.thermal, self.w = np.ascontiguousarray(unit), thermal, w
        self._finish(mem, live, margin)
        return self

    def _finish(self, mem: Membrane, live: np.ndarray, margin: float) -> None:
        self.live = live
        cfg = mem.config
        self.per_n = 1.0 / (4 * cfg.side_m * cfg.thickness_m)  # mean boundary stress per N
        self.margin = margin
        pts, nrm = mem.points[live], mem.normals[live]
        self.balance = np.column_stack([nrm, pts[:, 0] * nrm[:, 1] - pts[:, 1] * nrm[:, 0]]).T

    def stress(self, t: np.ndarray) -> np.ndarray:
        return np.tensordot(t, self.unit, axes=1) + self.thermal

    @staticmethod
    def _principal(sig: np.ndarray, eps: float):
        p = 0.5 * (sig[:, 0] - sig[:, 1])
        q = sig[:, 2]
        r = np.sqrt(p * p + q * q + eps * eps)
        m = 0.5 * (sig[:, 0] + sig[:, 1])
        return m, r, p, q

    def cv(self, t: np.ndarray) -> tuple[float, float]:
        """Linear-model interior CV of the major principal stress, and min minor / mean."""
        sig = self.stress(t)
        m, r, _, _ = self._principal(sig, 0.0)
        s1 = m + r
        mu = self.w @ s1
        return float(np.sqrt(self.w @ (s1 - mu) ** 2) / mu), float((m - r).min() / mu)

    def _taut_penalty(self, t, m, r, p, q, sbar):
        """Sum of w * relu(margin - s2 / sbar)^2 and its gradient."""
        s2n = (m - r) / sbar
        short = np.maximum(0.0, self.margin - s2n)
        act = short > 0
        val = float(self.w[act] @ short[act] ** 2)
        if not act.any():
            return val, np.zeros_like(t)
        # d s2 / d sigma = (1/2 - p/(2r), 1/2 + p/(2r), -q/r)
        ds2 = np.stack([0.5 - 0.5 * p / r, 0.5 + 0.5 * p / r, -q / r], axis=1)[act]
        d_s2 = np.einsum("kmj,mj->km", self.unit[:, act, :], ds2)  # (k, m_act)
        ds2n = d_s2 / sbar - np.outer(np.full(len(t), self.per_n), s2n[act]) / sbar * 1.0
        grad = -2.0 * (ds2n @ (self.w[act] * short[act]))
        return val, grad

    def cv2(self, t: np.ndarray, weight: float) -> tuple[float, np.ndarray]:
        """Stage 2: squared CV of the major principal stress + taut penalty, with gradient."""
        sig = self.stress(t)
        sbar = self.per_n * t.sum()
        m, r, p, q = self._principal(sig, 1e-4 * sbar)
        s1 = m + r
        mu = float(self.w @ s1)
        dev = s1 - mu
        var = float(self.w @ dev**2)
        ds1 = np.stack([0.5 + 0.5 * p / r, 0.5 - 0.5 * p / r, q / r], axis=1)  # d s1 / d sig
        d_s1 = np.einsum("kmj,mj->km", self.unit, ds1)  # (k, m)
        d_mu = d_s1 @ self.w
        d_var = 2.0 * (d_s1 @ (self.w * dev))  # the mean term cancels (sum w dev = 0)
        val = var / mu**2
        grad = d_var / mu**2 - 2.0 * var * d_mu / mu**3
        pv, pg = self._taut_penalty(t, m, r, p, q, sbar)
        k = OBJECTIVE_SCALE
        return k * (val + weight * pv), k * (grad + weight * pg)


def _scan_uniform(prob: _Problem, lo: float, hi: float, fixed: float | None) -> float:
    """The uniform level with the lowest linear-model interior CV (taut preferred).

    Without a temperature field the CV does not depend on the level (the model is linear):
    then the middle of the limits.
    """
    if fixed is not None:
        return fixed
    if not np.any(prob.thermal):
        return 0.5 * (lo + hi)
    levels = np.linspace(lo, hi, 24)
    best, best_key = levels[-1], (1, math.inf)
    for c in levels:
        cv, s2 = prob.cv(np.full(len(prob.live), c))
        key = (0 if s2 > 0 else 1, cv)
        if key < best_key:
            best, best_key = float(c), key
    return best


def compute_flatness_setpoints(
    disturbance: str | Disturbance | None = None,
    tension_min_n: float = 0.5,
    tension_max_n: float = 12.0,
    mean_tension_n: float | None = None,
    dead_sets: tuple[int, ...] | list[int] = (),
    membrane: Membrane | None = None,
    *,
    compare_uniform: bool = True,
    taut_margin: float = 0.1,
) -> FlatnessResult:
    """The setpoints (one per set; 0 for dead sets) for ``disturbance`` within the limits.

    ``compare_uniform=False`` skips confirming the best uniform setpoint (for a fast
    recompute when a set is lost at run time).
    """
    t0 = time.perf_counter()
    mem = membrane if membrane is not None else default_membrane()
    n = mem.n_sets
    for name, v in (("tension_min_n", tension_min_n), ("tension_max_n", tension_max_n)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            raise ValueError(f"flatness: {name} = {v!r} must be a finite number >= 0")
    if not tension_min_n < tension_max_n:
        raise ValueError(
            f"flatness: tension_min_n ({tension_min_n}) must be below tension_max_n "
            f"({tension_max_n})"
        )
    if mean_tension_n is not None and not (
        isinstance(mean_tension_n, (int, float))
        and math.isfinite(mean_tension_n)
        and tension_min_n <= mean_tension_n <= tension_max_n
    ):
        raise ValueError(
            f"flatness: mean_tension_n = {mean_tension_n!r} must lie within "
            f"[{tension_min_n}, {tension_max_n}]"
        )
    base = parse_disturbance(disturbance, n)
    dead = tuple(sorted(set(base.dead_sets) | {int(i) for i in dead_sets}))
    dist = parse_disturbance(dataclasses.replace(base, dead_sets=dead), n)
    live = np.array([i for i in range(n) if i not in dead])
    prob = _Problem(mem, dist, live, taut_margin)

    c_uni = _scan_uniform(prob, tension_min_n, tension_max_n, mean_tension_n)
    k = len(live)
    bounds = [(tension_min_n, tension_max_n)] * k
    cons = [{"type": "eq", "fun": lambda t: prob.balance @ t, "jac": lambda t: prob.balance}]
    hold_mean = mean_tension_n if mean_tension_n is not None else None
    if hold_mean is None and not np.any(prob.thermal):
        hold_mean = c_uni  # level-free problem: keep the level where the uniform one is
    if hold_mean is not None:
        cons.append(
            {
                "type": "eq",
                "fun": lambda t: np.array([t.mean() - hold_mean]),
                "jac": lambda t: np.full((1, k), 1.0 / k),
            }
        )
    x0 = np.full(k, c_uni)
    screening = {"uniform_linear_cv": prob.cv(x0)[0]}
    candidates = [x0]
    x = x0
    for stage, fun in (("cv", prob.cv2),):
        res = minimize(
            fun,
            x,
            args=(100.0,),
            jac=True,
            method="SLSQP",
            bounds=bounds,
            constraints=cons,
            options={"maxiter": 200, "ftol": 1e-7},
        )
        x = np.clip(res.x, tension_min_n, tension_max_n)
        screening[f"{stage}_linear_cv"] = prob.cv(x)[0]
        screening[f"{stage}_iterations"] = int(res.nit)
        candidates.append(x)
    # the candidate with the lowest linear CV among those that stay taut with margin
    scored = [(0 if prob.cv(c)[1] > 0 else 1, prob.cv(c)[0], i) for i, c in enumerate(candidates)]
    best = candidates[min(scored)[2]]
    tens = np.zeros(n)
    tens[live] = best
    planned = mem.solve(tens, dist)
    uni = None
    if compare_uniform:
        tu = np.zeros(n)
        tu[live] = c_uni
        uni = mem.solve(tu, dist).metrics()
    return FlatnessResult(
        disturbance=dist.name,
        tensions_n=tens,
        uniform_tension_n=c_uni,
        metrics_uniform=uni,
        metrics_planned=planned.metrics(),
        seconds=time.perf_counter() - t0,
        tension_min_n=float(tension_min_n),
        tension_max_n=float(tension_max_n),
        screening=screening,
    )


def flatness_plan_toml(
    result: FlatnessResult,
    duration_s: float = 30.0,
    name: str | None = None,
    rate_hz: float = 10.0,
    slew_n_per_s: float | None = None,
) -> str:
    """A plan file (TOML) holding ``result``'s setpoints for ``duration_s`` (a table phase)."""
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"flatness plan: duration_s = {duration_s!r} must be > 0")
    t_all = [float(x) for x in result.tensions_n]
    live = [i for i, x in enumerate(t_all) if x > 0.0]  # dead sets get no setpoint
    t = [t_all[i] for i in live]
    name = name or f"flatness-{result.disturbance}"
    mp, mu = result.metrics_planned, result.metrics_uniform
    lines = [
        f'name = "{name}"',
        f"rate_hz = {rate_hz:g}",
        f"sets = {len(t_all)}",
        "",
        "[limits]",
        f"tension_min_n = {result.tension_min_n:g}",
        f"tension_max_n = {result.tension_max_n:g}",
    ]
    if slew_n_per_s is not None:
        lines.append(f"slew_n_per_s = {slew_n_per_s:g}")
    lines += [
        "",
        f"# flatness setpoints for disturbance {result.disturbance!r} (supervisor.flatness):",
        f"# planned: interior CV {100 * mp['interior_tension_cv']:.2f} %, interior wrinkled "
        f"{100 * mp['interior_wrinkled_fraction']:.2f} %, converged {mp['converged']}",
    ]
    if mu is not None:
        lines.append(
            f"# best uniform ({result.uniform_tension_n:.2f} N): interior CV "
            f"{100 * mu['interior_tension_cv']:.2f} %, interior wrinkled "
            f"{100 * mu['interior_wrinkled_fraction']:.2f} %"
        )
    lines += [
        "[[phase]]",
        f'name = "{name}"',
        'kind = "table"',
        f"duration_s = {duration_s:g}",
        "sets = " + ('"all"' if len(live) == len(t_all) else "[" + ", ".join(map(str, live)) + "]"),
        "tensions_n = [" + ", ".join(f"{x:.4f}" for x in t) + "]",
        "",
    ]
    return "\n".join(lines)
