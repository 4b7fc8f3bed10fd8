"""Benchmarks of the MODELS share: Maxwell forward/inverse, PI forward, SetModel, feedforward."""

from __future__ import annotations

import math
import time

import numpy as np

from actuator_agent.control.feedforward import Feedforward
from actuator_agent.hysteresis import maxwell_kernels as mk
from actuator_agent.hysteresis import prandtl_ishlinskii as pim
from actuator_agent.hysteresis.maxwell import MaxwellModel
from actuator_agent.hysteresis.maxwell_inverse import MaxwellInverse
from actuator_agent.hysteresis.prandtl_ishlinskii import PrandtlIshlinskiiModel
from actuator_agent.model.set_model import SetModel, warmup
from bench.common import Result, median_time_s

N_ELEMENTS = 16
N_FORWARD = 1_000_000
N_INVERSE = 200_000
PERIOD_S = 0.01


def _model() -> MaxwellModel:
    rng = np.random.default_rng(0)
    n = N_ELEMENTS
    return MaxwellModel(
        rng.uniform(0.05, 1.0, n), rng.uniform(0.05, 1.0, n),
        rng.uniform(0.05, 1.0, n), -rng.uniform(0.05, 1.0, n),
    )  # fmt: skip


def _decaying_sine(n: int) -> np.ndarray:
    """Lagged-voltage-like input: 0-6 V decaying sine at 1/15 Hz sampled at 100 Hz."""
    t = np.arange(n) * PERIOD_S
    env = 0.5 + 0.5 * np.exp(-t / 300.0)
    return 3.0 * env * np.sin(2 * math.pi * t / 15.0 - math.pi / 2) + 3.0


def run() -> list[Result]:
    warmup()
    m = _model()
    x = _decaying_sine(N_FORWARD)
    y = np.empty_like(x)

    def fwd() -> None:
        m.reset()
        mk.maxwell_run(x, m.force, m.xlast, m.k_inc, m.k_dec, m.f_max, m.f_min, y)

    t_fwd = median_time_s(fwd, repeats=7)
    y_d = y[:N_INVERSE].copy()
    x_out = np.empty(N_INVERSE)
    st = np.empty(N_INVERSE, dtype=np.int64)

    def inv() -> None:
        m.reset()
        mk.maxwell_inverse_run(y_d, m.force, m.xlast, m.k_inc, m.k_dec, m.f_max, m.f_min, x_out, st)

    t_inv = median_time_s(inv, repeats=7)
    assert np.all(st == mk.INV_OK)

    # streaming inverse step from Python (what the agent calls per tick)
    mi = MaxwellInverse(m)
    ys = y_d[:20000]
    t0 = time.perf_counter()
    for v in ys:
        mi.step(float(v))
    t_inv_stream = (time.perf_counter() - t0) / ys.size

    p = PrandtlIshlinskiiModel.uniform(16, 3.0, np.linspace(1.0, 0.1, 16))
    yp = np.empty_like(x)

    def pi() -> None:
        p.reset()
        pim.pi_run(x, p.z, p.r, p.w, p.x_rest, yp)

    t_pi = median_time_s(pi, repeats=7)

    sm = SetModel(_model(), "voltage", 4.28)
    u60k = _decaying_sine(60_000)
    t_sim = median_time_s(lambda: sm.simulate(u60k, PERIOD_S), repeats=15)

    t_jac = median_time_s(lambda: sm.simulate_jac(u60k, PERIOD_S), repeats=7)

    ff = Feedforward(sm, PERIOD_S)
    yd = sm.simulate(u60k[:20000], PERIOD_S)
    t0 = time.perf_counter()
    for v in yd:
        u, _ = ff.step(float(v))
        ff.observe(u)
    t_ff = (time.perf_counter() - t0) / yd.size

    return [
        Result("maxwell_forward_us", t_fwd / N_FORWARD * 1e6, "us", 0.1,
               note=f"n={N_ELEMENTS}, batched numba over {N_FORWARD:.0e} samples"),
        Result("maxwell_inverse_us", t_inv / N_INVERSE * 1e6, "us", 1.0,
               note=f"n={N_ELEMENTS}, batched numba (solve + apply) over {N_INVERSE:.0e} samples"),
        Result("maxwell_inverse_step_us", t_inv_stream * 1e6, "us",
               note="streaming MaxwellInverse.step from Python (one njit call)"),
        Result("pi_forward_us", t_pi / N_FORWARD * 1e6, "us",
               note="16 play operators, batched numba; no target given"),
        Result("setmodel_simulate_60k_ms", t_sim * 1e3, "ms",
               note="lag + Maxwell n=16, 60k samples from rest (one identification residual)"),
        Result("setmodel_jac_60k_ms", t_jac * 1e3, "ms",
               note="simulate + exact Jacobian (66 columns), lag + Maxwell n=16, 60k samples"),
        Result("feedforward_step_us", t_ff * 1e6, "us",
               note="Feedforward.step + observe from Python, Maxwell n=16, voltage input"),
    ]  # fmt: skip
