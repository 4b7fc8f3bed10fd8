"""Numba kernels of the discretised Preisach model, each beside a plain-Python reference.

Coordinates are *cell units*: ``x = (u - u_min) / d`` with ``d = (u_max - u_min) / L``, so
the plane is ``0 <= beta <= alpha <= L``. Cell ``(i, j)`` (``j <= i``) covers
``alpha in [i, i+1]``, ``beta in [j, j+1]``; diagonal cells are triangles. Each cell carries
the mass ``mu[i, j]`` spread uniformly over it, so the model is the exact continuous Preisach
integral (eq. 2.17) of a piecewise-constant density. At grid inputs it equals the relay sum
of eq. 2.21 with relay thresholds ``alpha = i + 1`` (switch on) and ``beta = j`` (switch off).

Tables (from :func:`everett_tables`):
- ``S[P, Q] = sum_{i < P, j >= Q} mu[i, j]``: the Everett function at grid nodes,
- ``RC[i, j] = sum_{j' < j} mu[i, j']`` (row prefix), ``CC[i, j] = sum_{i' < i} mu[i', j]``
  (column prefix).

Memory staircase state: ``vals[0..n-1]`` alternating extrema (``vals[0]`` the bottom minimum,
even indices minima, odd maxima), ``cum[k]`` the output of the links up to ``k``, ``istate =
[n, dir]`` (``dir = +1`` rising from ``vals[n-1]``), ``fstate = [cur]`` the current input.
The output is ``cum[n-1] + E(cur, vals[n-1])`` when rising and ``cum[n-1] - E(vals[n-1],
cur)`` when falling; wiping-out pops two entries when the input passes the previous extremum.
"""

from __future__ import annotations

import numpy as np

from actuator_agent._jit import njit

# ---------------------------------------------------------------------------------------------
# Everett tables


def everett_tables(mu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cumulative tables ``(S, RC, CC)`` of a lower-triangular ``(L, L)`` cell-mass array."""
    mu = np.tril(np.asarray(mu, dtype=np.float64))
    L = mu.shape[0]
    # S[P, Q] = sum over rows i < P of sum over columns j >= Q
    tail = np.zeros((L, L + 1))
    tail[:, :L] = np.cumsum(mu[:, ::-1], axis=1)[:, ::-1]  # tail[i, Q] = sum_{j>=Q} mu[i, j]
    S = np.zeros((L + 1, L + 1))
    S[1:, :] = np.cumsum(tail, axis=0)
    RC = np.zeros((L, L + 1))
    RC[:, 1:] = np.cumsum(mu, axis=1)
    CC = np.zeros((L + 1, L))
    CC[1:, :] = np.cumsum(mu, axis=0)
    return S, RC, CC


@njit(cache=True, inline="always")
def everett(a, b, S, RC, CC, mu, L):
    """Exact Everett integral over ``b <= beta <= alpha <= a`` (cell units, ``a >= b``)."""
    p = int(a)
    s = a - p
    if p >= L:
        p = L - 1
        s = 1.0
    q = int(b)
    t = b - q
    if q >= L:
        q = L - 1
        t = 1.0
    if p == q:
        d = s - t
        return mu[p, p] * d * d
    u = 1.0 - t
    e = S[p, q + 1]
    e += u * (CC[p, q] - CC[q + 1, q])
    e += s * (RC[p, p] - RC[p, q + 1])
    e += s * u * mu[p, q]
    e += mu[q, q] * u * u + mu[p, p] * s * s
    return e


def everett_ref(a: float, b: float, mu: np.ndarray) -> float:
    """Reference Everett integral: overlap of the triangle with every cell, summed (O(K))."""
    L = mu.shape[0]
    total = 0.0
    for i in range(L):
        for j in range(i + 1):
            if i == j:
                lo = max(float(i), b)
                hi = min(float(i + 1), a)
                if hi > lo:
                    total += mu[i, i] * (hi - lo) ** 2
            else:
                fa = min(max(min(a, i + 1.0) - i, 0.0), 1.0)
                fb = min(max(j + 1.0 - max(b, float(j)), 0.0), 1.0)
                total += mu[i, j] * fa * fb
    return total


# ---------------------------------------------------------------------------------------------
# Memory staircase (fast path)


@njit(cache=True, inline="always")
def _stair_step(x, vals, cum, istate, fstate, S, RC, CC, mu, L):
    n = istate[0]
    direction = istate[1]
    cur = fstate[0]
    if x != cur:
        if direction > 0:
            if x < cur:  # reversal at a maximum
                if cur == vals[n - 1]:
                    n -= 1  # zero-length rise: resume the previous fall
                else:
                    cum[n] = cum[n - 1] + everett(cur, vals[n - 1], S, RC, CC, mu, L)
                    vals[n] = cur
                    n += 1
                direction = -1
                while n >= 4 and x <= vals[n - 2]:
                    n -= 2
            else:
                while n >= 3 and x >= vals[n - 2]:
                    n -= 2
        else:
            if x > cur:  # reversal at a minimum
                if cur == vals[n - 1]:
                    n -= 1
                else:
                    cum[n] = cum[n - 1] - everett(vals[n - 1], cur, S, RC, CC, mu, L)
                    vals[n] = cur
                    n += 1
                direction = 1
                while n >= 3 and x >= vals[n - 2]:
                    n -= 2
            else:
                while n >= 4 and x <= vals[n - 2]:
                    n -= 2
        cur = x
        istate[0] = n
        istate[1] = direction
        fstate[0] = cur
    if direction > 0:
        return cum[n - 1] + everett(cur, vals[n - 1], S, RC, CC, mu, L)
    return cum[n - 1] - everett(vals[n - 1], cur, S, RC, CC, mu, L)


@njit(cache=True)
def staircase_run(u, u_min, inv_d, vals, cum, istate, fstate, S, RC, CC, mu, out):
    """Advance the staircase over the input array ``u`` (input units); outputs into ``out``."""
    L = mu.shape[0]
    top = float(L)
    for k in range(u.shape[0]):
        x = (u[k] - u_min) * inv_d
        if x < 0.0:
            x = 0.0
        elif x > top:
            x = top
        elif x != x:  # NaN: hold the previous input
            x = fstate[0]
        out[k] = _stair_step(x, vals, cum, istate, fstate, S, RC, CC, mu, L)


@njit(cache=True)
def staircase_peek(x, vals, cum, istate, fstate, S, RC, CC, mu):
    """Output the staircase would give for the next input ``x`` (cell units), no mutation."""
    L = mu.shape[0]
    n = istate[0]
    direction = istate[1]
    cur = fstate[0]
    if x == cur:
        if direction > 0:
            return cum[n - 1] + everett(cur, vals[n - 1], S, RC, CC, mu, L)
        return cum[n - 1] - everett(vals[n - 1], cur, S, RC, CC, mu, L)
    if x > cur:
        # rising: the link from the top minimum, after wiping out passed maxima
        if direction > 0:
            base_n = n
            c = cum[n - 1]
            v = vals[n - 1]
        else:
            if cur == vals[n - 1]:
                base_n = n - 1
                c = cum[n - 2]
                v = vals[n - 2]
            else:
                base_n = n + 1
                c = cum[n - 1] - everett(vals[n - 1], cur, S, RC, CC, mu, L)
                v = cur
        m = base_n
        while m >= 3 and x >= vals[m - 2]:
            m -= 2
        if m != base_n:
            c = cum[m - 1]
            v = vals[m - 1]
        return c + everett(x, v, S, RC, CC, mu, L)
    # falling
    if direction < 0:
        base_n = n
        c = cum[n - 1]
        v = vals[n - 1]
    else:
        if cur == vals[n - 1]:
            base_n = n - 1
            c = cum[n - 2]
            v = vals[n - 2]
        else:
            base_n = n + 1
            c = cum[n - 1] + everett(cur, vals[n - 1], S, RC, CC, mu, L)
            v = cur
    m = base_n
    while m >= 4 and x <= vals[m - 2]:
        m -= 2
    if m != base_n:
        c = cum[m - 1]
        v = vals[m - 1]
    return c - everett(v, x, S, RC, CC, mu, L)


@njit(cache=True)
def staircase_invert(y, vals, cum, istate, fstate, S, RC, CC, mu, tol):
    """Bisection for the next input (cell units) whose output is ``y``.

    Returns ``(x, code)``: code 0 ok, 1 above the reachable range (x = L), 2 below (x = 0),
    3 singular (no output change over the whole input range).
    """
    L = mu.shape[0]
    lo = 0.0
    hi = float(L)
    y_lo = staircase_peek(lo, vals, cum, istate, fstate, S, RC, CC, mu)
    y_hi = staircase_peek(hi, vals, cum, istate, fstate, S, RC, CC, mu)
    if not (y_hi - y_lo > 1e-300):
        return fstate[0], 3
    if y > y_hi:
        return hi, 1
    if y < y_lo:
        return lo, 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if hi - lo <= tol or mid in (lo, hi):
            break
        ym = staircase_peek(mid, vals, cum, istate, fstate, S, RC, CC, mu)
        if ym < y:
            lo = mid
            y_lo = ym
        else:
            hi = mid
            y_hi = ym
    # Final secant inside the bracket (the output is piecewise quadratic, nearly linear here)
    if y_hi > y_lo:
        x = lo + (y - y_lo) * (hi - lo) / (y_hi - y_lo)
    else:
        x = 0.5 * (lo + hi)
    return x, 0


def staircase_run_ref(
    u: np.ndarray, u_min: float, inv_d: float, mu: np.ndarray
) -> tuple[np.ndarray, list[float], list[float]]:
    """Plain-Python staircase from the reset state, with the O(K) reference Everett integral.

    Written independently of the kernel (lists, explicit extremum bookkeeping). Returns the
    outputs and the final stack (values, cumulative outputs).
    """
    L = mu.shape[0]
    stack = [0.0]  # alternating extrema: index even = minimum, odd = maximum
    cums = [0.0]
    cur = 0.0
    rising = True
    out = np.empty(len(u))

    def output() -> float:
        if rising:
            return cums[-1] + everett_ref(cur, stack[-1], mu)
        return cums[-1] - everett_ref(stack[-1], cur, mu)

    for k, uk in enumerate(u):
        x = min(max((float(uk) - u_min) * inv_d, 0.0), float(L))
        if x != cur:
            if (rising and x < cur) or (not rising and x > cur):
                if cur == stack[-1]:
                    stack.pop()
                    cums.pop()
                else:
                    cums.append(output())
                    stack.append(cur)
                rising = not rising
            if rising:
                while len(stack) >= 3 and x >= stack[-2]:
                    del stack[-2:]
                    del cums[-2:]
            else:
                while len(stack) >= 4 and x <= stack[-2]:
                    del stack[-2:]
                    del cums[-2:]
            cur = x
        out[k] = output()
    return out, stack, cums


# ---------------------------------------------------------------------------------------------
# Naive relay sum (eq. 2.21): every relay visited every sample


def relay_grid(mu: np.ndarray, refine: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Relays ``(alpha, beta, mass)`` in cell units for the plane refined ``refine`` times.

    ``refine = 1`` is eq. 2.21 on the model's own cells. A finer grid splits each cell's mass
    by area (a diagonal triangle cell into sub-squares of twice the mass of its sub-triangles),
    so at inputs on the fine grid the relay sum equals the continuous model exactly.
    """
    L = mu.shape[0]
    m = int(refine)
    n = L * m
    ii, jj = np.tril_indices(n)
    base_i, base_j = ii // m, jj // m
    mass = mu[base_i, base_j] / (m * m)
    mass = np.where((base_i == base_j) & (ii != jj), 2.0 * mass, mass)
    alpha = (ii + 1) / m
    beta = jj / m
    return alpha.astype(np.float64), beta.astype(np.float64), mass.astype(np.float64)


@njit(cache=True)
def relay_run(x, alpha, beta, mass, state, out):
    """Naive relay sum over all relays for each input sample (cell units); ``state`` 0/1."""
    K = alpha.shape[0]
    for k in range(x.shape[0]):
        xk = x[k]
        y = 0.0
        for r in range(K):
            if xk >= alpha[r]:
                state[r] = 1.0
            elif xk <= beta[r]:
                state[r] = 0.0
            y += state[r] * mass[r]
        out[k] = y


def relay_run_ref(
    x: np.ndarray, alpha: np.ndarray, beta: np.ndarray, mass: np.ndarray, state: np.ndarray
) -> np.ndarray:
    """Numpy reference of :func:`relay_run` (vectorised over relays)."""
    out = np.empty(len(x))
    for k, xk in enumerate(x):
        state[xk >= alpha] = 1.0
        state[xk <= beta] = 0.0
        out[k] = float(np.dot(state, mass))
    return out
