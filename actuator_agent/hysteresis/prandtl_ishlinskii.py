"""Prandtl-Ishlinskii model (thesis eq. 2.8): a weighted sum of play operators, and its inverse.

Play operator with threshold r: ``z <- max(x - r, min(x + r, z))`` (eq. 2.8, f_r). The model is
``y = sum_j w_j (z_j - x_rest)`` with thresholds ``0 = r_0 < r_1 < ... < r_{n-1}`` (the r = 0
play is the linear term) and the virgin state ``z_j = x_rest``. The output is linear in the
weights, so ``play_outputs(x)`` gives the regression matrix for a linear fit.

Analytic inverse (Krejci / Kuhnen): when ``w_0 > 0`` and every partial sum
``P_i = w_0 + ... + w_i > 0`` the inverse is again a PI operator acting on y with
thresholds ``r'_i = sum_{j<=i} w_j (r_i - r_j)`` and weights ``w'_0 = 1/w_0``,
``w'_i = 1/P_i - 1/P_{i-1}``. Its play states follow from the forward ones:
``z'_i = P_i (z_i - x_rest) + sum_{j>i} w_j (z_j - x_rest)``. ``PrandtlIshlinskiiInverse``
computes x through those inverse plays and then advances a forward copy with x, so both stay
aligned (``sync``). Non-invertible weights are reported, not inverted.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from actuator_agent._jit import njit
from actuator_agent.hysteresis.base import (
    MODEL_SCHEMA_VERSION,
    InverseResult,
    check_model_dict,
    finite_x_rest,
)


@njit(cache=True)
def pi_step(z, r, w, x_rest, x):
    """Advance every play with input ``x`` (in place); return the output."""
    y = 0.0
    for j in range(z.shape[0]):
        lo = x - r[j]
        hi = x + r[j]
        v = z[j]
        if v > hi:
            v = hi
        if v < lo:
            v = lo
        z[j] = v
        y += w[j] * (v - x_rest)
    return y


@njit(cache=True)
def pi_run(x, z, r, w, x_rest, y):
    """Advance over the array ``x`` writing the outputs into ``y``."""
    n = z.shape[0]
    for t in range(x.shape[0]):
        xt = x[t]
        s = 0.0
        for j in range(n):
            v = z[j]
            hi = xt + r[j]
            lo = xt - r[j]
            if v > hi:
                v = hi
            if v < lo:
                v = lo
            z[j] = v
            s += w[j] * (v - x_rest)
        y[t] = s


@njit(cache=True)
def pi_run_jac(x, gx, z, r, w, x_rest, y, jac, dyds):
    """Run with sensitivities: jac[t, j] = dy_t/dw_j, dyds[t, :] = dy_t/ds for dx/ds = gx."""
    n = z.shape[0]
    m = gx.shape[1]
    dz = np.zeros((n, m))
    for t in range(x.shape[0]):
        xt = x[t]
        s = 0.0
        for j in range(m):
            dyds[t, j] = 0.0
        for i in range(n):
            v = z[i]
            hi = xt + r[i]
            lo = xt - r[i]
            if v > hi or v < lo:
                v = hi if v > hi else lo
                for j in range(m):
                    dz[i, j] = gx[t, j]
            z[i] = v
            s += w[i] * (v - x_rest)
            jac[t, i] = v - x_rest
            for j in range(m):
                dyds[t, j] += w[i] * dz[i, j]
        y[t] = s


def pi_run_ref(x, z, r, w, x_rest, y):
    """Plain-Python reference of ``pi_run`` (eq. 2.8 written literally)."""
    for t in range(len(x)):
        s = 0.0
        for j in range(len(z)):
            z[j] = max(float(x[t]) - r[j], min(float(x[t]) + r[j], float(z[j])))
            s += w[j] * (z[j] - x_rest)
        y[t] = s


@njit(cache=True)
def pi_inverse_step(z, r, w, rp, wp, x_rest, y_d):
    """x for desired output ``y_d`` via the inverse plays; advances the forward state ``z``."""
    n = z.shape[0]
    # suffix sums of w_j (z_j - x_rest) for j > i, and partial sums P_i
    tail = 0.0
    for j in range(n):
        tail += w[j] * (z[j] - x_rest)
    p = 0.0
    x = x_rest
    for i in range(n):
        p += w[i]
        tail -= w[i] * (z[i] - x_rest)
        zp = p * (z[i] - x_rest) + tail
        hi = y_d + rp[i]
        lo = y_d - rp[i]
        if zp > hi:
            zp = hi
        if zp < lo:
            zp = lo
        x += wp[i] * zp
    pi_step(z, r, w, x_rest, x)
    return x


def pi_inverse_step_ref(z, r, w, rp, wp, x_rest, y_d):
    """Plain-Python reference of ``pi_inverse_step``."""
    n = len(z)
    d = [float(z[j]) - x_rest for j in range(n)]
    x = x_rest
    for i in range(n):
        zp = sum(w[: i + 1]) * d[i] + sum(w[j] * d[j] for j in range(i + 1, n))
        zp = max(y_d - rp[i], min(y_d + rp[i], zp))
        x += wp[i] * zp
    for j in range(n):
        z[j] = max(x - r[j], min(x + r[j], float(z[j])))
    return x


@njit(cache=True)
def pi_inverse_run(y_d, z, r, w, rp, wp, x_rest, x_out):
    """Invert a whole trajectory (forward state advances with each x)."""
    for t in range(y_d.shape[0]):
        x_out[t] = pi_inverse_step(z, r, w, rp, wp, x_rest, y_d[t])


def inverse_parameters(r: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse thresholds and weights (r', w'); ValueError when the weights are not invertible."""
    if w[0] <= 0.0:
        raise ValueError(f"prandtl-ishlinskii: not invertible, w_0 = {w[0]!r} must be > 0")
    p = np.cumsum(w)
    bad = np.nonzero(p <= 0.0)[0]
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"prandtl-ishlinskii: not invertible, partial weight sum P_{i} = {p[i]!r} must be > 0"
        )
    rp = np.array([float(np.sum(w[: i + 1] * (r[i] - r[: i + 1]))) for i in range(r.size)])
    wp = np.empty_like(w)
    wp[0] = 1.0 / w[0]
    wp[1:] = 1.0 / p[1:] - 1.0 / p[:-1]
    return rp, wp


def _vec(name: str, value: Any) -> np.ndarray:
    try:
        a = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as e:
        raise ValueError(f"prandtl-ishlinskii: {name} is not a list of numbers: {value!r}") from e
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise ValueError(f"prandtl-ishlinskii: {name} must be non-empty and finite: {a.tolist()}")
    return a


class PrandtlIshlinskiiModel:
    """Sum of play operators with thresholds ``r`` (input units) and weights ``w`` (N/input)."""

    KIND: ClassVar[str] = "prandtl-ishlinskii"

    def __init__(
        self, thresholds: Any, weights: Any, x_rest: float = 0.0, w_bound: float = 1e4
    ) -> None:
        self.r = _vec("thresholds", thresholds)
        self.w = _vec("weights", weights)
        if self.w.size != self.r.size:
            raise ValueError(
                f"prandtl-ishlinskii: {self.r.size} thresholds but {self.w.size} weights"
            )
        if self.r[0] != 0.0 or np.any(np.diff(self.r) <= 0.0):
            raise ValueError(
                "prandtl-ishlinskii: thresholds must start at 0 and increase strictly, got "
                f"{self.r.tolist()}"
            )
        if not math.isfinite(x_rest):
            raise ValueError(f"prandtl-ishlinskii: x_rest must be finite, got {x_rest!r}")
        self.x_rest = float(x_rest)
        self.w_bound = float(w_bound)
        self.z = np.zeros(self.r.size)
        self.reset()

    @classmethod
    def uniform(
        cls, n: int, span: float, weights: Any | None = None, x_rest: float = 0.0
    ) -> PrandtlIshlinskiiModel:
        """n plays with thresholds j*span/n (j = 0..n-1); default weights 1/n each."""
        r = np.arange(n) * (float(span) / n)
        w = np.full(n, 1.0 / n) if weights is None else weights
        return cls(r, w, x_rest=x_rest)

    @property
    def n(self) -> int:
        """Number of play operators."""
        return int(self.r.size)

    def reset(self) -> None:
        """Virgin state: every play at ``x_rest`` (output 0)."""
        self.z[:] = self.x_rest

    def step(self, x: float) -> float:
        """Advance one sample; returns the output."""
        return pi_step(self.z, self.r, self.w, self.x_rest, float(x))

    def run(self, x: np.ndarray) -> np.ndarray:
        """Advance over ``x`` from the current state (numba)."""
        xa = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
        y = np.empty_like(xa)
        pi_run(xa, self.z, self.r, self.w, self.x_rest, y)
        return y

    def run_jac(
        self, x: np.ndarray, dx_ds: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """From the virgin state: (y, dy/dweights (N, n), dy/ds (N, m)) for dx/ds = ``dx_ds``."""
        xa = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
        g = np.zeros((xa.size, 0)) if dx_ds is None else np.ascontiguousarray(dx_ds, np.float64)
        if g.ndim != 2 or g.shape[0] != xa.size:
            raise ValueError(f"prandtl-ishlinskii: dx_ds must be ({xa.size}, m), got {g.shape}")
        self.reset()
        y = np.empty_like(xa)
        jac = np.empty((xa.size, self.n))
        dyds = np.empty((xa.size, g.shape[1]))
        pi_run_jac(xa, g, self.z, self.r, self.w, self.x_rest, y, jac, dyds)
        return y, jac, dyds

    @property
    def output(self) -> float:
        """Current output without advancing."""
        return float(np.dot(self.w, self.z - self.x_rest))

    def play_outputs(self, x: np.ndarray) -> np.ndarray:
        """(len(x), n) matrix of play outputs minus x_rest from the virgin state: y = M @ w."""
        xa = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
        out = np.empty((xa.size, self.n))
        z = np.full(self.n, self.x_rest)
        one = np.zeros(self.n)
        for j in range(self.n):  # n numba passes, each with a unit weight
            one[:] = 0.0
            one[j] = 1.0
            z[:] = self.x_rest
            col = np.empty_like(xa)
            pi_run(xa, z, self.r, one, self.x_rest, col)
            out[:, j] = col
        return out

    def get_params(self) -> np.ndarray:
        """Parameter vector: the weights (thresholds are fixed by construction)."""
        return self.w.copy()

    def set_params(self, p: np.ndarray) -> None:
        """Set the weights; resets the state."""
        p = np.asarray(p, dtype=np.float64).reshape(-1)
        if p.size != self.n or not np.all(np.isfinite(p)):
            raise ValueError(f"prandtl-ishlinskii: expected {self.n} finite weights, got {p!r}")
        self.w[:] = p
        self.reset()

    def param_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """w_0 > 0 (the linear term keeps the model invertible), other weights +-w_bound."""
        lo = np.full(self.n, -self.w_bound)
        lo[0] = 1e-9
        return lo, np.full(self.n, self.w_bound)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (parameters only)."""
        return {
            "kind": self.KIND,
            "schema_version": MODEL_SCHEMA_VERSION,
            "thresholds": self.r.tolist(),
            "weights": self.w.tolist(),
            "x_rest": self.x_rest,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PrandtlIshlinskiiModel:
        """Inverse of ``to_dict``; ModelDictError (a ValueError) naming the missing/bad key."""
        check_model_dict(d, cls.KIND, ("thresholds", "weights"))
        x_rest = finite_x_rest(d, cls.KIND)
        return cls(d["thresholds"], d["weights"], x_rest=x_rest)

    def copy(self) -> PrandtlIshlinskiiModel:
        """Independent copy with the same parameters and state."""
        m = PrandtlIshlinskiiModel(self.r, self.w, self.x_rest, self.w_bound)
        m.z[:] = self.z
        return m


class PrandtlIshlinskiiInverse:
    """Analytic inverse of a PI model (inverse thresholds/weights), streaming, with ``sync``."""

    def __init__(self, model: PrandtlIshlinskiiModel) -> None:
        self.model = model.copy()
        self.model.reset()
        self.invertible = True
        self.reason = ""
        try:
            self.rp, self.wp = inverse_parameters(self.model.r, self.model.w)
        except ValueError as e:
            self.invertible = False
            self.reason = f"singular: {e}"
            self.rp = np.zeros(self.model.n)
            self.wp = np.zeros(self.model.n)
        self._saved = self.model.z.copy()
        self._pending = False

    def reset(self) -> None:
        """Back to the virgin state."""
        self.model.reset()
        self._pending = False

    def step(self, y_d: float) -> InverseResult:
        """Input x that makes the forward model output ``y_d`` now (tentatively applied)."""
        m = self.model
        if not math.isfinite(y_d):
            return InverseResult(float(self.last_x()), False, "non-finite target")
        if not self.invertible:
            return InverseResult(float(self.last_x()), False, self.reason)
        self._saved[:] = m.z
        self._pending = True
        x = pi_inverse_step(m.z, m.r, m.w, self.rp, self.wp, m.x_rest, float(y_d))
        return InverseResult(float(x), True, "")

    @property
    def output(self) -> float:
        """Forward output at the current state."""
        return self.model.output

    def last_x(self) -> float:
        """The input of the last applied sample (the r = 0 play state)."""
        return float(self.model.z[0])

    def sync(self, x: float) -> None:
        """Replace the tentative step (if any) by the input ``x`` that was really applied."""
        if self._pending:
            self.model.z[:] = self._saved
            self._pending = False
        if math.isfinite(x):
            self.model.step(float(x))

    def run(self, y_d: np.ndarray) -> np.ndarray:
        """Batch inverse over a trajectory from the current state (numba)."""
        if not self.invertible:
            raise ValueError(self.reason)
        m = self.model
        ya = np.ascontiguousarray(y_d, dtype=np.float64).reshape(-1)
        x = np.empty_like(ya)
        pi_inverse_run(ya, m.z, m.r, m.w, self.rp, self.wp, m.x_rest, x)
        self._pending = False
        return x


def warmup() -> None:
    """Compile (or load from cache) the kernels here on tiny inputs."""
    m = PrandtlIshlinskiiModel([0.0, 0.5], [1.0, 0.5])
    m.step(0.1)
    m.run(np.array([0.2, 0.1]))
    m.run_jac(np.array([0.2, 0.1]), np.ones((2, 1)))
    inv = PrandtlIshlinskiiInverse(m)
    inv.step(0.3)
    inv.run(np.array([0.1, 0.2]))
