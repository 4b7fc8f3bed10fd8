"""Preisach evaluation cost (staircase vs naive relay sum) and identification time at 60k samples."""

from __future__ import annotations

import time

import numpy as np

from bench.common import Result, median_time_s


def _decaying_sine(n: int, period_s: float = 0.01) -> np.ndarray:
    t = np.arange(n) * period_s
    return 3.0 - 3.0 * np.exp(-t / (0.4 * n * period_s)) * np.cos(2 * np.pi * t / 15.0)


def _record(model, n: int, period_s: float = 0.01):
    from actuator_agent.model.records import Record

    u = _decaying_sine(n, period_s)
    y = model.simulate(u, period_s)
    y = y + np.random.default_rng(0).standard_normal(n) * 0.01 * np.ptp(y)
    return Record.from_arrays(np.arange(n) * period_s, u, y, source="bench")


def run() -> list[Result]:
    from actuator_agent.hysteresis.maxwell import MaxwellModel
    from actuator_agent.hysteresis.preisach import PreisachModel, warmup
    from actuator_agent.model.identify import IdentifyOptions, identify
    from actuator_agent.model.set_model import SetModel

    warmup()
    out: list[Result] = []
    m = PreisachModel(0.0, 7.0, 100, a=1.0, h=1.5, sigma1=0.6, sigma2=0.9, eta=1.2)
    u = _decaying_sine(200_000)

    def fast() -> None:
        m.reset()
        m.run(u)

    t = median_time_s(fast, repeats=7)
    out.append(
        Result("preisach_l100_us", t / u.size * 1e6, "us", 0.2, note="staircase + Everett, batched")
    )
    un = u[:2000]
    m.run_naive(un[:10])
    t = median_time_s(lambda: m.run_naive(un), repeats=3)
    out.append(
        Result("preisach_l100_naive_us", t / un.size * 1e6, "us", note="eq. 2.21, all 5050 relays")
    )

    n = 60_000
    mx = SetModel(
        MaxwellModel(
            [0.3, 0.8, 1.2, 0.5],
            [0.6, 0.9, 0.7, 0.4],
            [0.3, 0.8, 1.5, 9.0],
            [-0.4, -1.0, -1.2, -9.0],
        ),
        "voltage",
        3.0,
        None,
        1.0,
    )
    pr = SetModel(
        PreisachModel(0, 7, 100, a=0.2, h=1.5, sigma1=0.5, sigma2=0.7, eta=1.3, u_center=3.5),
        "voltage",
        3.0,
        None,
        1.0,
    )
    for name, truth, kind, target in (
        ("identify_maxwell_60k_s", mx, "maxwell", 3.0),
        ("identify_preisach_60k_s", pr, "preisach", 15.0),
    ):
        rec = _record(truth, n)
        identify([rec], kind, options=IdentifyOptions(max_nfev=2))  # warm kernels
        times, fits = [], []
        for _ in range(3):
            t0 = time.perf_counter()
            res = identify([rec], kind)
            times.append(time.perf_counter() - t0)
            fits.append(res.fit_nrmse)
        out.append(
            Result(
                name,
                float(np.median(times)),
                "s",
                target,
                note=f"fit NRMSE {100 * float(np.median(fits)):.2f} % (1 % noise), voltage input",
            )
        )
    return out
