"""Modified Maxwell slip model (thesis eq. 2.25-2.26): n elasto-slide elements in parallel.

Each element i has its own stiffness for rising input ``k_inc[i]`` and for falling input
``k_dec[i]`` (either may be negative, thesis sec. 2.2.3) and asymmetric breakaway bounds
``f_min[i] <= 0 <= f_max[i]``. Per sample, with ``dx = x - x_prev``:
``F_i <- clip(F_i + (k_inc if dx > 0 else k_dec)[i] * dx, f_min[i], f_max[i])``, y = sum F_i.

The two element groups of the thesis ("one group is activated only when the input rises, the
other when it falls") are the elements whose stiffness for that direction is non-zero and that
are not already on the bound they move toward: ``active_groups()`` reports them. A model built
with ``MaxwellModel.two_group(...)`` has disjoint groups by construction (rising elements have
``k_dec = 0``, falling ones ``k_inc = 0``), which is the thesis' literal layout; the general
per-element form contains it. The classical symmetric model (Goldfarb-Celanovic eq. 2.12) is
``k_inc = k_dec = k > 0``, ``f_max = -f_min = f``: ``MaxwellModel.classical(k, f)``.

The state (element forces and the previous input) lives in small numpy arrays so the streaming
``step`` and the batched ``run`` share it through the numba kernels in ``maxwell_kernels``.
The virgin state (``reset``) is all forces 0 at input ``x_rest`` (thesis: x0 = 0, F0 = 0; a
temperature-input model rests at ambient temperature, set by SetModel).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from actuator_agent.hysteresis import maxwell_kernels as mk
from actuator_agent.hysteresis.base import MODEL_SCHEMA_VERSION, check_model_dict, finite_x_rest

_FIELDS = ("k_inc", "k_dec", "f_max", "f_min")


def _vec(name: str, value: Any, n: int | None = None) -> np.ndarray:
    """A finite 1-d float64 array (copied), or ValueError naming the field."""
    try:
        a = np.array(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as e:
        raise ValueError(f"maxwell: {name} is not a list of numbers: {value!r}") from e
    if a.size == 0:
        raise ValueError(f"maxwell: {name} is empty")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"maxwell: {name} contains NaN or inf: {a.tolist()}")
    if n is not None and a.size != n:
        raise ValueError(f"maxwell: {name} has {a.size} elements, expected {n}")
    return a


class MaxwellModel:
    """Modified Maxwell slip operator with per-element k_inc, k_dec, f_max, f_min (N, N/input)."""

    KIND: ClassVar[str] = "maxwell"

    def __init__(
        self,
        k_inc: Any,
        k_dec: Any,
        f_max: Any,
        f_min: Any,
        x_rest: float = 0.0,
        k_bound: float = 1e4,
        f_bound: float = 1e4,
    ) -> None:
        self.k_inc = _vec("k_inc", k_inc)
        n = self.k_inc.size
        self.k_dec = _vec("k_dec", k_dec, n)
        self.f_max = _vec("f_max", f_max, n)
        self.f_min = _vec("f_min", f_min, n)
        self._check_bounds()
        if not math.isfinite(x_rest):
            raise ValueError(f"maxwell: x_rest must be finite, got {x_rest!r}")
        self.x_rest = float(x_rest)
        self.k_bound = float(k_bound)
        self.f_bound = float(f_bound)
        self.force = np.zeros(n)
        self.xlast = np.zeros(1)
        self.reset()

    # --- construction helpers -------------------------------------------------------------
    @classmethod
    def classical(cls, k: Any, f: Any, x_rest: float = 0.0) -> MaxwellModel:
        """The classical symmetric Maxwell slip model: k_inc = k_dec = k, bounds +-f."""
        k = _vec("k", k)
        f = np.abs(_vec("f", f, k.size))
        return cls(k, k.copy(), f, -f, x_rest=x_rest)

    @classmethod
    def two_group(
        cls,
        k_rise: Any,
        f_rise_max: Any,
        f_rise_min: Any,
        k_fall: Any,
        f_fall_max: Any,
        f_fall_min: Any,
        x_rest: float = 0.0,
    ) -> MaxwellModel:
        """The thesis' literal two-group layout: rising elements (k_dec = 0) then falling ones."""
        kr = _vec("k_rise", k_rise)
        kf = _vec("k_fall", k_fall)
        nr, nf = kr.size, kf.size
        return cls(
            np.concatenate([kr, np.zeros(nf)]),
            np.concatenate([np.zeros(nr), kf]),
            np.concatenate(
                [_vec("f_rise_max", f_rise_max, nr), _vec("f_fall_max", f_fall_max, nf)]
            ),
            np.concatenate(
                [_vec("f_rise_min", f_rise_min, nr), _vec("f_fall_min", f_fall_min, nf)]
            ),
            x_rest=x_rest,
        )

    def _check_bounds(self) -> None:
        bad = np.nonzero((self.f_max < 0.0) | (self.f_min > 0.0))[0]
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"maxwell: element {i} needs f_min <= 0 <= f_max, got f_min={self.f_min[i]!r}, "
                f"f_max={self.f_max[i]!r}"
            )

    @property
    def n(self) -> int:
        """Number of elements."""
        return int(self.k_inc.size)

    # --- streaming / batch ------------------------------------------------------------------
    def reset(self) -> None:
        """Virgin state: every element force 0 at input ``x_rest``."""
        self.force[:] = 0.0
        self.xlast[0] = self.x_rest

    def step(self, x: float) -> float:
        """Advance one sample; returns the output force (sum of the element forces)."""
        return mk.maxwell_step(
            self.force, self.xlast, self.k_inc, self.k_dec, self.f_max, self.f_min, float(x)
        )

    def run(self, x: np.ndarray) -> np.ndarray:
        """Advance over the array ``x`` from the current state; returns the outputs."""
        xa = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
        y = np.empty_like(xa)
        mk.maxwell_run(
            xa, self.force, self.xlast, self.k_inc, self.k_dec, self.f_max, self.f_min, y
        )
        return y

    def run_jac(
        self, x: np.ndarray, dx_ds: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """From the virgin state: (y, dy/dparams (N, 4n) in ``get_params`` order, dy/ds (N, m)).

        ``dx_ds`` (N, m) carries the input's derivatives w.r.t. m external parameters (the
        lag's tau, ...); exact almost everywhere (the model is piecewise linear). Resets first
        and leaves the state advanced, like ``reset(); run(x)``.
        """
        xa = np.ascontiguousarray(x, dtype=np.float64).reshape(-1)
        g = np.zeros((xa.size, 0)) if dx_ds is None else np.ascontiguousarray(dx_ds, np.float64)
        if g.ndim != 2 or g.shape[0] != xa.size:
            raise ValueError(f"maxwell: dx_ds must have shape ({xa.size}, m), got {g.shape}")
        self.reset()
        y = np.empty_like(xa)
        jac = np.empty((xa.size, 4 * self.n))
        dyds = np.empty((xa.size, g.shape[1]))
        mk.maxwell_run_jac(
            xa, g, self.force, self.xlast, self.k_inc, self.k_dec, self.f_max, self.f_min,
            y, jac, dyds,
        )  # fmt: skip
        return y, jac, dyds

    @property
    def output(self) -> float:
        """Current output (sum of element forces) without advancing."""
        return float(self.force.sum())

    def get_state(self) -> tuple[np.ndarray, float]:
        """Copy of (element forces, previous input)."""
        return self.force.copy(), float(self.xlast[0])

    def set_state(self, force: np.ndarray, x_prev: float) -> None:
        """Overwrite the state; forces are clipped into the element bounds."""
        f = np.asarray(force, dtype=np.float64).reshape(-1)
        if f.size != self.n:
            raise ValueError(f"maxwell: state has {f.size} forces, model has {self.n} elements")
        self.force[:] = np.clip(f, self.f_min, self.f_max)
        self.xlast[0] = float(x_prev)

    def active_groups(self) -> tuple[np.ndarray, np.ndarray]:
        """Indices of the elements that would move for rising / for falling input right now."""
        up = np.where(self.k_inc > 0, self.force < self.f_max, self.force > self.f_min) & (
            self.k_inc != 0
        )
        dn = np.where(self.k_dec > 0, self.force > self.f_min, self.force < self.f_max) & (
            self.k_dec != 0
        )
        return np.nonzero(up)[0], np.nonzero(dn)[0]

    # --- parameters for fitting -------------------------------------------------------------
    def get_params(self) -> np.ndarray:
        """Parameter vector [k_inc(n), k_dec(n), f_max(n), f_min(n)]."""
        return np.concatenate([self.k_inc, self.k_dec, self.f_max, self.f_min])

    def set_params(self, p: np.ndarray) -> None:
        """Set from a vector laid out as ``get_params``; resets the state."""
        p = np.asarray(p, dtype=np.float64).reshape(-1)
        n = self.n
        if p.size != 4 * n:
            raise ValueError(f"maxwell: expected {4 * n} parameters, got {p.size}")
        if not np.all(np.isfinite(p)):
            raise ValueError("maxwell: parameters contain NaN or inf")
        self.k_inc[:] = p[:n]
        self.k_dec[:] = p[n : 2 * n]
        self.f_max[:] = p[2 * n : 3 * n]
        self.f_min[:] = p[3 * n :]
        self._check_bounds()
        self.reset()

    def param_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds: |k| <= k_bound (negative allowed), 0 <= f_max <= f_bound, -f_bound <= f_min <= 0."""
        n = self.n
        kb, fb = self.k_bound, self.f_bound
        lo = np.concatenate([np.full(2 * n, -kb), np.zeros(n), np.full(n, -fb)])
        hi = np.concatenate([np.full(2 * n, kb), np.full(n, fb), np.zeros(n)])
        return lo, hi

    # --- (de)serialisation -------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: kind, schema_version and the parameters (state is not saved)."""
        return {
            "kind": self.KIND,
            "schema_version": MODEL_SCHEMA_VERSION,
            "n": self.n,
            "k_inc": self.k_inc.tolist(),
            "k_dec": self.k_dec.tolist(),
            "f_max": self.f_max.tolist(),
            "f_min": self.f_min.tolist(),
            "x_rest": self.x_rest,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MaxwellModel:
        """Inverse of ``to_dict``; ModelDictError (a ValueError) naming the missing/bad key."""
        check_model_dict(d, cls.KIND, _FIELDS)
        x_rest = finite_x_rest(d, cls.KIND)
        return cls(d["k_inc"], d["k_dec"], d["f_max"], d["f_min"], x_rest=x_rest)

    def copy(self) -> MaxwellModel:
        """Independent copy with the same parameters and state."""
        m = MaxwellModel(self.k_inc, self.k_dec, self.f_max, self.f_min, self.x_rest)
        m.k_bound, m.f_bound = self.k_bound, self.f_bound
        m.force[:] = self.force
        m.xlast[:] = self.xlast
        return m

    def __repr__(self) -> str:
        return f"MaxwellModel(n={self.n}, x_rest={self.x_rest})"
