"""Inverse of the modified Maxwell slip model (thesis sec. 3.2.2, Fig. 3.6, eq. 3.3).

Given the desired output y_d, the force change dF = y_d - y is distributed over the elements
that can still move in that direction (rising force: IncSS = k_inc, falling: DecSS = k_dec),
in proportion to their stiffness (all sticking elements share one input displacement). When
some reach their breakaway bound first, they saturate and the remainder is redistributed over
the others; this repeats until dF is used up. The walk is exact (piecewise linear), so
``forward(inverse(y)) == y`` to rounding.

Singular case (thesis: "the sum of the parameters must not change its direction"): when the
sum of the active stiffnesses is ~0 or negative (it changed sign as positive elements
saturated, or negative k dominate from the start) the output cannot move toward y_d by moving
the input that way; ``step`` returns ``InverseResult(ok=False, reason="singular: ...")`` with x
at the turning point, and the caller falls back to feedback only. A target beyond the model's
range gives ``ok=True, reason="saturated"`` with x where the output stopped changing.

The inverse keeps its own forward state. ``step`` applies its x tentatively; ``sync(x)``
replaces that tentative step by the x really applied (after clamping etc.), so the state
stays equal to the forward model driven by the true input.
"""

from __future__ import annotations

import math

import numpy as np

from actuator_agent.hysteresis import maxwell_kernels as mk
from actuator_agent.hysteresis.base import InverseResult
from actuator_agent.hysteresis.maxwell import MaxwellModel

_REASONS = {
    mk.INV_OK: "",
    mk.INV_SATURATED: "saturated: target beyond the model's output range",
    mk.INV_SINGULAR: "singular: sum of active stiffnesses is ~0 or changed sign",
    mk.INV_NONFINITE: "non-finite target",
}


class MaxwellInverse:
    """Streaming inverse of a MaxwellModel (own copy of parameters and state)."""

    def __init__(self, model: MaxwellModel) -> None:
        self.model = model.copy()
        self.model.reset()
        self._saved = np.zeros(self.model.n + 1)
        self._out = np.zeros(1)
        self._pending = False
        self.last_status = mk.INV_OK

    def reset(self) -> None:
        """Back to the model's virgin state."""
        self.model.reset()
        self._pending = False

    @property
    def x(self) -> float:
        """Input of the last applied sample."""
        return float(self.model.xlast[0])

    @property
    def output(self) -> float:
        """Forward output at the current state."""
        return self.model.output

    def step(self, y_d: float) -> InverseResult:
        """Input that makes the model output ``y_d`` now; applied tentatively (see ``sync``)."""
        m = self.model
        y = float(y_d)
        if not math.isfinite(y):
            self.last_status = mk.INV_NONFINITE
            return InverseResult(self.x, False, _REASONS[mk.INV_NONFINITE])
        st = mk.maxwell_inverse_step(
            m.force, m.xlast, self._saved, m.k_inc, m.k_dec, m.f_max, m.f_min, y, self._out
        )
        self._pending = True
        self.last_status = int(st)
        return InverseResult(float(self._out[0]), st != mk.INV_SINGULAR, _REASONS[int(st)])

    def sync(self, x: float) -> None:
        """Make the state what the forward model has after input ``x`` was really applied.

        Replaces the tentative step of the last ``step`` call (if not yet synced); otherwise
        applies ``x`` as a new sample. Non-finite x is ignored.
        """
        m = self.model
        if not math.isfinite(x):
            return
        if self._pending:
            mk.maxwell_restore_step(
                m.force, m.xlast, self._saved, m.k_inc, m.k_dec, m.f_max, m.f_min, float(x)
            )
            self._pending = False
        else:
            m.step(float(x))

    def run(self, y_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Batch inverse of a trajectory from the current state: (x, status codes)."""
        m = self.model
        ya = np.ascontiguousarray(y_d, dtype=np.float64).reshape(-1)
        x = np.empty_like(ya)
        st = np.empty(ya.size, dtype=np.int64)
        mk.maxwell_inverse_run(ya, m.force, m.xlast, m.k_inc, m.k_dec, m.f_max, m.f_min, x, st)
        self._pending = False
        return x, st


def warmup() -> None:
    """Compile (or load from cache) the inverse kernels; call at agent start."""
    mk.warmup()
    inv = MaxwellInverse(MaxwellModel.classical([1.0, 0.5], [1.0, 1.0]))
    inv.step(0.5)
    inv.sync(0.4)
    inv.run(np.array([0.1, 0.2]))
