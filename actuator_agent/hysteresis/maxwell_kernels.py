"""numba kernels of the modified Maxwell slip model (thesis eq. 2.26) and its inverse (Fig. 3.6).

Every kernel is a pure ``@njit(cache=True)`` function beside a plain-Python reference
(``*_ref``) that the tests compare to 1e-12. State lives in two small float64 arrays shared
with the Python objects: ``force`` (n element forces, N) and ``xlast`` (length 1: the input of
the previous sample). Kernels update them in place.

Element update (eq. 2.26, generalised to negative stiffness): with ``dx = x - xlast``,
``k = k_inc`` if ``dx > 0`` else ``k_dec``; ``F_i <- clip(F_i + k_i dx, f_min_i, f_max_i)``.
Stick = the clip is inactive, slip = the element sits on its bound. Output = sum of forces.

Inverse status codes: ``INV_OK`` (exact), ``INV_SATURATED`` (every element that could move is
on its bound: the target lies beyond the model's range; x is the input where the output
stopped changing, the closest reachable), ``INV_SINGULAR`` (the sum of the active stiffnesses
is ~0 or changed sign during the redistribution, thesis sec. 3.2.2: x is the turning point,
not trustworthy).
"""

from __future__ import annotations

import math

import numpy as np

from actuator_agent._jit import njit

INV_OK = 0
INV_SATURATED = 1
INV_SINGULAR = 2
INV_NONFINITE = 3

_SINGULAR_REL_TOL = 1e-12


@njit(cache=True)
def maxwell_step(force, xlast, k_inc, k_dec, f_max, f_min, x):
    """Advance one sample with input ``x``; return the output (sum of element forces)."""
    dx = x - xlast[0]
    k = k_inc if dx > 0.0 else k_dec
    y = 0.0
    for i in range(force.shape[0]):
        f = force[i] + k[i] * dx
        if f > f_max[i]:
            f = f_max[i]
        elif f < f_min[i]:
            f = f_min[i]
        force[i] = f
        y += f
    xlast[0] = x
    return y


@njit(cache=True)
def maxwell_run(x, force, xlast, k_inc, k_dec, f_max, f_min, y):
    """Advance over the whole array ``x`` writing outputs into ``y`` (same length)."""
    n = force.shape[0]
    xl = xlast[0]
    for t in range(x.shape[0]):
        xt = x[t]
        dx = xt - xl
        k = k_inc if dx > 0.0 else k_dec
        s = 0.0
        for i in range(n):
            f = force[i] + k[i] * dx
            if f > f_max[i]:
                f = f_max[i]
            elif f < f_min[i]:
                f = f_min[i]
            force[i] = f
            s += f
        y[t] = s
        xl = xt
    xlast[0] = xl


def maxwell_run_ref(x, force, xlast, k_inc, k_dec, f_max, f_min, y):
    """Plain-Python reference of ``maxwell_run`` (same semantics, same in-place updates)."""
    for t in range(len(x)):
        dx = float(x[t]) - float(xlast[0])
        k = k_inc if dx > 0.0 else k_dec
        s = 0.0
        for i in range(len(force)):
            f = min(max(float(force[i]) + float(k[i]) * dx, float(f_min[i])), float(f_max[i]))
            force[i] = f
            s += f
        y[t] = s
        xlast[0] = float(x[t])


@njit(cache=True)
def maxwell_inverse_solve(force, xlast, k_inc, k_dec, f_max, f_min, y_d, out):
    """Input x that drives the output from its current value to ``y_d`` (thesis Fig. 3.6).

    Does not change the state. Writes ``out[0] = x`` and returns a status code. The force
    change is distributed over the unsaturated elements in proportion to their stiffness
    (eq. 3.3: all sticking elements share one displacement); when some saturate first the
    remainder is redistributed over the rest, until nothing is left.
    """
    n = force.shape[0]
    x0 = xlast[0]
    if not math.isfinite(y_d):
        out[0] = x0
        return INV_NONFINITE
    y0 = 0.0
    for i in range(n):
        y0 += force[i]
    rem = y_d - y0
    if rem == 0.0:
        out[0] = x0
        return INV_OK
    if rem > 0.0:
        k = k_inc
        sgn = 1.0
    else:
        k = k_dec
        sgn = -1.0
    scale = 0.0
    for i in range(n):
        scale += abs(k[i])
    tol = _SINGULAR_REL_TOL * scale
    # Work on a copy of the forces; walk the input in direction sgn from breakpoint to breakpoint.
    f = force.copy()
    active = np.zeros(n, dtype=np.bool_)
    for i in range(n):
        ki = k[i]
        # dF_i / d|dx| = sgn * k_i; the element can move if it is not on the bound it heads to.
        d = sgn * ki
        if d > 0.0:
            active[i] = f[i] < f_max[i]
        elif d < 0.0:
            active[i] = f[i] > f_min[i]
    x = x0
    rem_abs = abs(rem)
    for _it in range(n + 1):
        # output change toward the target per unit input travel = sum of active stiffnesses
        slope = 0.0
        nact = 0
        for i in range(n):
            if active[i]:
                slope += k[i]
                nact += 1
        if nact == 0:
            out[0] = x
            return INV_SATURATED
        if slope <= tol:
            out[0] = x
            return INV_SINGULAR
        need = rem_abs / slope
        # shortest travel to the next saturation among the active elements
        tmin = math.inf
        for i in range(n):
            if active[i]:
                d = sgn * k[i]
                if d > 0.0:
                    ti = (f_max[i] - f[i]) / d
                else:
                    ti = (f_min[i] - f[i]) / d
                if ti < tmin:
                    tmin = ti
        if need <= tmin:
            out[0] = x + sgn * need
            return INV_OK
        # advance to the breakpoint, saturate those that reached their bound, redistribute
        x += sgn * tmin
        rem_abs -= slope * tmin
        for i in range(n):
            if active[i]:
                d = sgn * k[i]
                if d > 0.0:
                    ti = (f_max[i] - f[i]) / d
                    if ti <= tmin:
                        f[i] = f_max[i]
                        active[i] = False
                    else:
                        f[i] += d * tmin
                else:
                    ti = (f_min[i] - f[i]) / d
                    if ti <= tmin:
                        f[i] = f_min[i]
                        active[i] = False
                    else:
                        f[i] += d * tmin
        if rem_abs <= 0.0:
            out[0] = x
            return INV_OK
    out[0] = x
    return INV_SATURATED


def maxwell_inverse_solve_ref(force, xlast, k_inc, k_dec, f_max, f_min, y_d, out):
    """Plain-Python reference of ``maxwell_inverse_solve``: the same walk, written plainly."""
    n = len(force)
    x0 = float(xlast[0])
    if not math.isfinite(y_d):
        out[0] = x0
        return INV_NONFINITE
    rem = y_d - sum(float(v) for v in force)
    if rem == 0.0:
        out[0] = x0
        return INV_OK
    sgn = 1.0 if rem > 0.0 else -1.0
    k = [float(v) for v in (k_inc if rem > 0.0 else k_dec)]
    tol = _SINGULAR_REL_TOL * sum(abs(v) for v in k)
    f = [float(v) for v in force]
    active = []
    for i in range(n):
        d = sgn * k[i]
        active.append((d > 0.0 and f[i] < f_max[i]) or (d < 0.0 and f[i] > f_min[i]))
    x = x0
    rem_abs = abs(rem)
    for _ in range(n + 1):
        idx = [i for i in range(n) if active[i]]
        if not idx:
            out[0] = x
            return INV_SATURATED
        slope = sum(k[i] for i in idx)
        if slope <= tol:
            out[0] = x
            return INV_SINGULAR
        need = rem_abs / slope

        def travel(i):
            d = sgn * k[i]
            return (f_max[i] - f[i]) / d if d > 0.0 else (f_min[i] - f[i]) / d

        tmin = min(travel(i) for i in idx)
        if need <= tmin:
            out[0] = x + sgn * need
            return INV_OK
        x += sgn * tmin
        rem_abs -= slope * tmin
        for i in idx:
            d = sgn * k[i]
            if travel(i) <= tmin:
                f[i] = float(f_max[i]) if d > 0.0 else float(f_min[i])
                active[i] = False
            else:
                f[i] += d * tmin
        if rem_abs <= 0.0:
            out[0] = x
            return INV_OK
    out[0] = x
    return INV_SATURATED


@njit(cache=True)
def maxwell_inverse_run(y_d, force, xlast, k_inc, k_dec, f_max, f_min, x_out, status_out):
    """Invert a whole trajectory: per sample solve for x, then apply it with the forward step."""
    buf = np.empty(1)
    for t in range(y_d.shape[0]):
        st = maxwell_inverse_solve(force, xlast, k_inc, k_dec, f_max, f_min, y_d[t], buf)
        x = buf[0]
        maxwell_step(force, xlast, k_inc, k_dec, f_max, f_min, x)
        x_out[t] = x
        status_out[t] = st


@njit(cache=True)
def maxwell_inverse_step(force, xlast, saved, k_inc, k_dec, f_max, f_min, y_d, out):
    """Streaming inverse: save the state into ``saved`` (n + 1), solve, apply x; status code."""
    n = force.shape[0]
    for i in range(n):
        saved[i] = force[i]
    saved[n] = xlast[0]
    st = maxwell_inverse_solve(force, xlast, k_inc, k_dec, f_max, f_min, y_d, out)
    maxwell_step(force, xlast, k_inc, k_dec, f_max, f_min, out[0])
    return st


@njit(cache=True)
def maxwell_restore_step(force, xlast, saved, k_inc, k_dec, f_max, f_min, x):
    """Restore the state saved by ``maxwell_inverse_step``, then apply input ``x``."""
    n = force.shape[0]
    for i in range(n):
        force[i] = saved[i]
    xlast[0] = saved[n]
    return maxwell_step(force, xlast, k_inc, k_dec, f_max, f_min, x)


@njit(cache=True)
def maxwell_run_jac(x, gx, force, xlast, k_inc, k_dec, f_max, f_min, y, jac, dyds):
    """Forward run from rest with exact sensitivities (forward-mode, piecewise linear).

    ``jac[t]`` = dy_t / d[k_inc, k_dec, f_max, f_min] (shape (N, 4n)); ``gx[t, j]`` = dx_t/ds_j
    for m external parameters (e.g. the lag's tau), ``dyds[t, j]`` = dy_t/ds_j. The state
    must be the virgin state (its sensitivities are zero there); it advances like
    ``maxwell_run``.
    """
    n = force.shape[0]
    m = gx.shape[1]
    sk_inc = np.zeros(n)
    sk_dec = np.zeros(n)
    s_max = np.zeros(n)
    s_min = np.zeros(n)
    ss = np.zeros((n, m))
    gprev = np.zeros(m)
    dg = np.zeros(m)
    xl = xlast[0]
    for t in range(x.shape[0]):
        xt = x[t]
        dx = xt - xl
        rising = dx > 0.0
        k = k_inc if rising else k_dec
        for j in range(m):
            dg[j] = gx[t, j] - gprev[j]
            gprev[j] = gx[t, j]
            dyds[t, j] = 0.0
        s = 0.0
        for i in range(n):
            f = force[i] + k[i] * dx
            if f > f_max[i]:
                f = f_max[i]
                sk_inc[i] = 0.0
                sk_dec[i] = 0.0
                s_max[i] = 1.0
                s_min[i] = 0.0
                for j in range(m):
                    ss[i, j] = 0.0
            elif f < f_min[i]:
                f = f_min[i]
                sk_inc[i] = 0.0
                sk_dec[i] = 0.0
                s_max[i] = 0.0
                s_min[i] = 1.0
                for j in range(m):
                    ss[i, j] = 0.0
            else:
                if rising:
                    sk_inc[i] += dx
                else:
                    sk_dec[i] += dx
                for j in range(m):
                    ss[i, j] += k[i] * dg[j]
            force[i] = f
            s += f
            jac[t, i] = sk_inc[i]
            jac[t, n + i] = sk_dec[i]
            jac[t, 2 * n + i] = s_max[i]
            jac[t, 3 * n + i] = s_min[i]
            for j in range(m):
                dyds[t, j] += ss[i, j]
        y[t] = s
        xl = xt
    xlast[0] = xl


def maxwell_run_jac_ref(x, gx, force, xlast, k_inc, k_dec, f_max, f_min, y, jac, dyds):
    """Plain-Python reference of ``maxwell_run_jac``."""
    n = len(force)
    m = gx.shape[1]
    sens = [[0.0, 0.0, 0.0, 0.0] for _ in range(n)]
    ss = [[0.0] * m for _ in range(n)]
    gprev = [0.0] * m
    for t in range(len(x)):
        dx = float(x[t]) - float(xlast[0])
        rising = dx > 0.0
        k = k_inc if rising else k_dec
        dg = [float(gx[t, j]) - gprev[j] for j in range(m)]
        gprev = [float(gx[t, j]) for j in range(m)]
        for i in range(n):
            f = float(force[i]) + float(k[i]) * dx
            if f > f_max[i]:
                force[i] = f_max[i]
                sens[i] = [0.0, 0.0, 1.0, 0.0]
                ss[i] = [0.0] * m
            elif f < f_min[i]:
                force[i] = f_min[i]
                sens[i] = [0.0, 0.0, 0.0, 1.0]
                ss[i] = [0.0] * m
            else:
                force[i] = f
                sens[i][0 if rising else 1] += dx
                ss[i] = [ss[i][j] + float(k[i]) * dg[j] for j in range(m)]
            for c in range(4):
                jac[t, c * n + i] = sens[i][c]
        y[t] = sum(float(v) for v in force)
        for j in range(m):
            dyds[t, j] = sum(ss[i][j] for i in range(n))
        xlast[0] = float(x[t])


def warmup() -> None:
    """Compile (or load from cache) every kernel here on tiny inputs; call at agent start."""
    n = 2
    k = np.ones(n)
    fmax = np.ones(n)
    fmin = -np.ones(n)
    force = np.zeros(n)
    xlast = np.zeros(1)
    y = np.zeros(2)
    maxwell_step(force, xlast, k, k, fmax, fmin, 0.1)
    maxwell_run(np.array([0.2, 0.1]), force, xlast, k, k, fmax, fmin, y)
    out = np.zeros(1)
    maxwell_inverse_solve(force, xlast, k, k, fmax, fmin, 0.5, out)
    maxwell_inverse_run(
        np.array([0.3, 0.1]), force, xlast, k, k, fmax, fmin, y, np.zeros(2, np.int64)
    )
    saved = np.zeros(n + 1)
    maxwell_inverse_step(force, xlast, saved, k, k, fmax, fmin, 0.2, out)
    maxwell_restore_step(force, xlast, saved, k, k, fmax, fmin, 0.1)
    maxwell_run_jac(
        np.array([0.2, 0.1]), np.zeros((2, 1)), np.zeros(n), np.zeros(1), k, k, fmax, fmin, y,
        np.zeros((2, 4 * n)), np.zeros((2, 1)),
    )  # fmt: skip
