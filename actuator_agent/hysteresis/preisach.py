"""Classical Preisach operator with the DAT weight (thesis eq. 2.17-2.23, 2.28-2.30).

The plane ``u_min <= beta <= alpha <= u_max`` is cut into ``L`` levels (``K = L(L+1)/2``
cells, eq. 2.19-2.20). Each cell carries the mass of the Derivative-Arc-Tangent density at its
centre times its area,

    mu(alpha, beta) = A / (1 + {[(alpha + beta - 2 u_c) sigma1]^2 + [(alpha - beta - h) sigma2]^2}^eta)

(the thesis' eq. 2.23 is the case ``u_c = 0`` of symmetric magnetic loops; a voltage or
temperature loop sits around its own centre ``u_c``). Inside a cell the mass is spread
uniformly, so the output is continuous in the input and equals the relay sum of eq. 2.21 at
grid inputs. Evaluation uses the memory staircase (stack of dominant extrema with wiping-out)
and cumulative Everett tables: one O(1) table lookup per sample plus amortised pops
(``run``); ``run_naive`` is the eq. 2.21 reference that visits all K relays every sample.

Relays switch 0/1, the virgin state is "all off" at ``u_min`` (the plant starts cold at
0 V), and inputs outside ``[u_min, u_max]`` are clamped (saturation).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from actuator_agent.hysteresis import preisach_kernels as pk
from actuator_agent.hysteresis.base import (
    MODEL_SCHEMA_VERSION,
    InverseResult,
    ModelDictError,
    check_model_dict,
)

PARAM_NAMES = ("a", "h", "sigma1", "sigma2", "eta", "u_center")


def dat_cell_masses(
    u_min: float,
    u_max: float,
    levels: int,
    a: float,
    h: float,
    sigma1: float,
    sigma2: float,
    eta: float,
    u_center: float,
) -> np.ndarray:
    """Lower-triangular ``(L, L)`` array of cell masses: DAT density at the centroid x area."""
    L = int(levels)
    d = (u_max - u_min) / L
    i = np.arange(L, dtype=np.float64)[:, None]
    j = np.arange(L, dtype=np.float64)[None, :]
    diag = i == j
    # centroids: squares at (i+1/2, j+1/2); diagonal triangles at (i+2/3, i+1/3)
    alpha = u_min + d * np.where(diag, i + 2.0 / 3.0, i + 0.5)
    beta = u_min + d * np.where(diag, j + 1.0 / 3.0, j + 0.5)
    x1 = (alpha + beta - 2.0 * u_center) * sigma1
    x2 = (alpha - beta - h) * sigma2
    r2 = x1 * x1 + x2 * x2
    dens = a / (1.0 + np.power(r2, eta))
    area = np.where(diag, 0.5 * d * d, d * d)
    return np.tril(dens * area)


def dat_amplitude_thesis(sigma1: float, sigma2: float) -> float:
    """Eq. 2.30: the normalisation ``A = 1 / (4 pi sigma1 sigma2)`` of a unit-saturation loop."""
    return 1.0 / (4.0 * math.pi * sigma1 * sigma2)


class PreisachModel:
    """Discretised classical Preisach operator with DAT weight, staircase evaluation."""

    KIND: ClassVar[str] = "preisach"

    def __init__(
        self,
        u_min: float = 0.0,
        u_max: float = 7.0,
        levels: int = 100,
        a: float = 1.0,
        h: float = 1.0,
        sigma1: float = 1.0,
        sigma2: float = 1.0,
        eta: float = 1.0,
        u_center: float | None = None,
    ) -> None:
        if not (math.isfinite(u_min) and math.isfinite(u_max) and u_max > u_min):
            raise ValueError(f"PreisachModel: need finite u_min < u_max, got {u_min}, {u_max}")
        if int(levels) < 1 or int(levels) != levels:
            raise ValueError(f"PreisachModel: levels must be a positive integer, got {levels!r}")
        self.u_min = float(u_min)
        self.u_max = float(u_max)
        self.levels = int(levels)
        self.d = (self.u_max - self.u_min) / self.levels
        self.inv_d = 1.0 / self.d
        center = 0.5 * (self.u_min + self.u_max) if u_center is None else u_center
        self._p = np.array([a, h, sigma1, sigma2, eta, center], dtype=np.float64)
        self._vals = np.zeros(64)
        self._cum = np.zeros(64)
        self._istate = np.zeros(2, dtype=np.int64)
        self._fstate = np.zeros(1)
        self._one_in = np.zeros(1)
        self._one_out = np.zeros(1)
        self._x_rest = self.u_min
        self._rebuild()
        self.reset()

    # -- parameters -----------------------------------------------------------------------
    @property
    def cells(self) -> int:
        """K = L(L+1)/2 (eq. 2.19)."""
        return self.levels * (self.levels + 1) // 2

    @property
    def params(self) -> dict[str, float]:
        return {k: float(v) for k, v in zip(PARAM_NAMES, self._p, strict=True)}

    def _rebuild(self) -> None:
        a, h, s1, s2, eta, uc = (float(v) for v in self._p)
        for name, v in zip(PARAM_NAMES, self._p, strict=True):
            if not math.isfinite(float(v)):
                raise ValueError(f"PreisachModel: parameter {name} must be finite, got {v}")
        if eta <= 0:
            raise ValueError(f"PreisachModel: eta must be > 0, got {eta}")
        self.mu = dat_cell_masses(self.u_min, self.u_max, self.levels, a, h, s1, s2, eta, uc)
        self.S, self.RC, self.CC = pk.everett_tables(self.mu)

    def get_params(self) -> np.ndarray:
        """``[a, h, sigma1, sigma2, eta, u_center]`` (a in output/input^2 units)."""
        return self._p.copy()

    def set_params(self, p: np.ndarray) -> None:
        p = np.asarray(p, dtype=np.float64)
        if p.shape != (len(PARAM_NAMES),):
            raise ValueError(f"PreisachModel.set_params: expected {len(PARAM_NAMES)} values")
        self._p = p.copy()
        self._rebuild()

    def param_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        span = self.u_max - self.u_min
        lo = np.array([0.0, 0.0, 1e-3 / span, 1e-3 / span, 0.2, self.u_min])
        hi = np.array([np.inf, span, 100.0 / span, 100.0 / span, 5.0, self.u_max])
        return lo, hi

    # -- evaluation -----------------------------------------------------------------------
    def reset(self) -> None:
        """Rest state: every relay off at ``u_min`` (then a rise to ``x_rest`` if above)."""
        self._vals[0] = 0.0
        self._cum[0] = 0.0
        self._istate[0] = 1
        self._istate[1] = 1
        self._fstate[0] = 0.0
        if self._x_rest > self.u_min:
            self.step(self._x_rest)

    def _ensure_capacity(self, extra: int) -> None:
        need = int(self._istate[0]) + extra + 2
        if need > self._vals.shape[0]:
            cap = max(need, 2 * self._vals.shape[0])
            vals = np.zeros(cap)
            cum = np.zeros(cap)
            vals[: self._vals.shape[0]] = self._vals
            cum[: self._cum.shape[0]] = self._cum
            self._vals, self._cum = vals, cum

    def _advance(self, u: np.ndarray, out: np.ndarray) -> None:
        """Advance the staircase over ``u`` (capacity already ensured), outputs into ``out``."""
        pk.staircase_run(
            u, self.u_min, self.inv_d, self._vals, self._cum, self._istate, self._fstate,
            self.S, self.RC, self.CC, self.mu, out,
        )  # fmt: skip

    def run(self, u: np.ndarray) -> np.ndarray:
        """Outputs for the input array ``u`` from the current state (state advances)."""
        u = np.ascontiguousarray(u, dtype=np.float64)
        self._ensure_capacity(u.shape[0])
        out = np.empty(u.shape[0])
        self._advance(u, out)
        return out

    def step(self, x: float) -> float:
        """One sample."""
        self._ensure_capacity(1)
        self._one_in[0] = x
        self._advance(self._one_in, self._one_out)
        return float(self._one_out[0])

    @property
    def output(self) -> float:
        """Current output without advancing."""
        x = float(self._fstate[0])
        return float(
            pk.staircase_peek(
                x, self._vals, self._cum, self._istate, self._fstate, self.S, self.RC, self.CC,
                self.mu,
            )
        )  # fmt: skip

    @property
    def input(self) -> float:
        """The last input (clamped to the plane), in input units."""
        return self.u_min + float(self._fstate[0]) * self.d

    @property
    def stack_depth(self) -> int:
        """Number of entries on the memory staircase (1 = virgin or saturated)."""
        return int(self._istate[0])

    def to_cells(self, u: np.ndarray) -> np.ndarray:
        """Input units -> clamped cell units."""
        x = (np.asarray(u, dtype=np.float64) - self.u_min) * self.inv_d
        return np.clip(x, 0.0, float(self.levels))

    def run_naive(self, u: np.ndarray, refine: int = 1) -> np.ndarray:
        """Reference: eq. 2.21, every relay visited every sample, from the virgin state.

        ``refine`` splits every cell into ``refine^2`` relays (masses by area); at inputs on
        that finer grid the result equals :meth:`run` exactly. Does not touch the state.
        """
        alpha, beta, mass = pk.relay_grid(self.mu, refine)
        state = np.zeros_like(mass)
        out = np.empty(len(u))
        pk.relay_run(self.to_cells(u), alpha, beta, mass, state, out)
        return out

    # -- state snapshot (used by the inverse) ----------------------------------------------
    def _snapshot(self) -> tuple[int, int, float]:
        return int(self._istate[0]), int(self._istate[1]), float(self._fstate[0])

    def _restore(self, snap: tuple[int, int, float]) -> None:
        # A step pushes at most one entry above the old top, so (n, dir, cur) restores it.
        self._istate[0], self._istate[1], self._fstate[0] = snap

    # -- serialisation ------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.KIND,
            "schema_version": MODEL_SCHEMA_VERSION,
            "u_min": self.u_min,
            "u_max": self.u_max,
            "levels": self.levels,
            **self.params,
            "x_rest": self._x_rest,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PreisachModel:
        """Inverse of ``to_dict``; ModelDictError (a ValueError) naming the missing/bad key."""
        check_model_dict(d, cls.KIND, ("u_min", "u_max", "levels", *PARAM_NAMES))
        try:
            kw = {k: float(d[k]) for k in PARAM_NAMES}
            m = cls(u_min=float(d["u_min"]), u_max=float(d["u_max"]), levels=int(d["levels"]), **kw)
            if "x_rest" in d:
                m.x_rest = float(d["x_rest"])
        except (TypeError, ValueError) as e:
            raise ModelDictError(f"{cls.KIND}: {e}") from None
        return m

    def copy(self) -> PreisachModel:
        """Independent copy with the same parameters and memory state."""
        m = PreisachModel.from_dict(self.to_dict())
        m._vals = self._vals.copy()
        m._cum = self._cum.copy()
        m._istate[:] = self._istate
        m._fstate[:] = self._fstate
        return m

    @property
    def x_rest(self) -> float:
        """Input of the rest state (default ``u_min``: every relay off)."""
        return self._x_rest

    @x_rest.setter
    def x_rest(self, value: float) -> None:
        # Above u_min the rest state is the virgin state followed by a rise to x_rest.
        if not math.isfinite(value):
            raise ValueError(f"PreisachModel: x_rest must be finite, got {value!r}")
        self._x_rest = float(value)
        self.reset()

    def __repr__(self) -> str:
        ps = ", ".join(f"{k}={v:.4g}" for k, v in self.params.items())
        return f"PreisachModel(u=[{self.u_min:g}, {self.u_max:g}], L={self.levels}, {ps})"


class PreisachInverse:
    """Numerical inverse: bisection on the Everett-table output over the next input.

    From the current memory state the output after one more input x is monotone in x, so
    bisection over ``[u_min, u_max]`` finds the x whose output is ``y_d``. Targets outside the
    reachable range give ``ok=True, reason="saturated: ..."`` with the nearest admissible input
    (as MaxwellInverse does); a degenerate, zero weight gives ``ok=False`` (singular). ``step`` commits x to the inverse's own model copy; ``sync(x)``
    replaces that commit with the input really applied (clamped, fed back-only, ...).
    """

    def __init__(self, model: PreisachModel, tol_cells: float = 1e-13) -> None:
        self.model = model.copy()
        self.model.reset()
        self.tol = float(tol_cells) * model.levels
        self._pending: tuple[int, int, float] | None = None

    def reset(self) -> None:
        self.model.reset()
        self._pending = None

    def step(self, y_d: float) -> InverseResult:
        m = self.model
        if not math.isfinite(y_d):
            return InverseResult(m.input, ok=False, reason="non-finite target")
        x_cell, code = pk.staircase_invert(
            float(y_d), m._vals, m._cum, m._istate, m._fstate, m.S, m.RC, m.CC, m.mu, self.tol
        )
        x = m.u_min + x_cell * m.d
        self._pending = m._snapshot()
        m.step(x)
        if code == 0:
            return InverseResult(x, ok=True)
        if code in (1, 2):
            # like MaxwellInverse: beyond the range, the nearest input is the right command
            side = "above" if code == 1 else "below"
            return InverseResult(x, ok=True, reason=f"saturated: target {side} reachable output")
        return InverseResult(x, ok=False, reason="singular: output does not depend on the input")

    def sync(self, x: float) -> None:
        """Align with the forward model after ``x`` was really applied (replaces the last step)."""
        if self._pending is not None:
            self.model._restore(self._pending)
            self._pending = None
        if math.isfinite(x):
            self.model.step(x)

    def run(self, y_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Batch inverse of a trajectory from the current state: ``(x, ok)`` arrays."""
        ya = np.asarray(y_d, dtype=np.float64).reshape(-1)
        x = np.empty_like(ya)
        ok = np.empty(ya.size, dtype=bool)
        for k, y in enumerate(ya):
            r = self.step(float(y))
            x[k], ok[k] = r.x, r.ok
        self._pending = None
        return x, ok


def warmup() -> None:
    """Compile (or load from cache) the Preisach kernels on a tiny model."""
    m = PreisachModel(0.0, 1.0, 3)
    m.run(np.array([0.5, 0.2, 0.7]))
    m.step(0.3)
    _ = m.output
    PreisachInverse(m).step(0.1)
    m.run_naive(np.array([0.5, 0.1]))
