"""The fleet's coupled plant loop: every set's plant step plus the film's relaxation sweep.

Its own module so that :mod:`sim.fleet_aot` can key its ahead-of-time build on this file and
:mod:`sim.plant_kernel` alone. Compiled by numba just in time (engine ``numba`` of
:mod:`sim._jit`) or ahead of time with the same flags (:mod:`sim.fleet_aot`, bit-identical).
"""

from __future__ import annotations

import numpy as np

from sim import plant_kernel as pk
from sim._jit import njit

#: numba flags of :func:`fleet_run`, for the just-in-time and the ahead-of-time build alike
FLAGS = {"error_model": "numpy", "fastmath": {"contract"}}

#: the argument types of :func:`fleet_run` as SimFleet calls it (the ahead-of-time export)
SIGNATURE = (
    "void(f8[:,::1], f8[:,::1], f8[::1], b1[::1], f8[::1], f8[::1], f8[::1], f8[:,::1], i8, f8, b1)"
)


@njit(cache=True, **FLAGS)
def fleet_run(states, params, volts, alive, u, k_nom, offset, a_t, n_steps, dt_s, coupled):
    """Advance all sets ``n_steps`` plant steps in lockstep, holding ``volts`` (in place).

    After every step the attachment displacements take one relaxation sweep
    ``u = A (T + K u) + offset``; its fixed point is ``S (u - u_th) = T`` (:mod:`sim.fleet`'s doc).
    ``a_t`` is ``A`` transposed (C-contiguous): the mat-vec runs column by column (four
    columns per pass over ``u``), so every ``u[i]`` still sums ``offset[i] + A[i, 0] x[0] +
    A[i, 1] x[1] + ...`` in that order while the inner loop over ``i`` vectorises.

    Compiler flags (they also govern the inlined ``pk.step_row``): FMA contraction only
    (results move by ~1e-14 relative against the uncontracted single-set kernels; NaN
    handling unchanged), and numpy's error model: no ZeroDivisionError checks, which cannot
    fire here (every divisor is guarded or positive by the parameter ranges) but cost a
    branch each in the hot loop.
    """
    n = states.shape[0]
    x = np.empty(n)
    for _ in range(n_steps):
        for i in range(n):
            if alive[i]:
                pk.step_row(states, i, params, volts[i], u[i], dt_s)
                x[i] = states[i, pk.S_TENSION_N] + k_nom[i] * u[i]
            else:
                x[i] = 0.0
        if coupled:
            for i in range(n):
                u[i] = offset[i]
            j = 0
            while j + 3 < n:
                x0, x1, x2, x3 = x[j], x[j + 1], x[j + 2], x[j + 3]
                for i in range(n):
                    acc = u[i] + a_t[j, i] * x0
                    acc = acc + a_t[j + 1, i] * x1
                    acc = acc + a_t[j + 2, i] * x2
                    u[i] = acc + a_t[j + 3, i] * x3
                j += 4
            while j < n:
                xj = x[j]
                for i in range(n):
                    u[i] += a_t[j, i] * xj
                j += 1
