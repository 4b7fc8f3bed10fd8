"""Plant benchmarks: cost of one set-step in the numba kernel, and one set in real-time units."""

from __future__ import annotations

import numpy as np

from bench.common import Result, median_time_s
from sim import plant_kernel as pk
from sim.plant import SmaPlant
from sim.plant_params import PlantParams
from sim.signals import sine


def run() -> list[Result]:
    p = pk.pack_params(PlantParams())
    n = 200_000
    # a 1/15 Hz sine at 10 ms samples: transformation both ways, branch reversals included
    u = sine(1 / 15, np.arange(n // 10) * 0.01)
    steps = np.full(u.shape[0], 10, dtype=np.int64)
    out_t, out_c = np.empty(u.shape[0]), np.empty(u.shape[0])

    def kernel() -> None:
        s = pk.init_state(p)
        pk.run_open_loop_kernel(s, p, u, steps, 0.0, out_t, out_c)

    t_kernel = median_time_s(kernel, repeats=7)
    step_us = t_kernel / n * 1e6

    # one set as the in-process DAQ drives it: advance 10 ms + one gauge read per control tick
    plant = SmaPlant()
    ticks = 2000

    def driven() -> None:
        plant.reset()
        for k in range(ticks):
            plant.advance(u[k], 0.01)
            plant.gauge_v()

    t_driven = median_time_s(driven, repeats=5)
    rtf = ticks * 0.01 / t_driven
    return [
        Result(
            "plant_step_us",
            step_us,
            "us",
            target=0.2,
            better="lower",
            note="one set, one 1 ms internal step, numba",
        ),
        Result(
            "plant_realtime_factor",
            rtf,
            "x",
            target=1000.0,
            better="higher",
            note="one set via SmaPlant.advance(10 ms)+gauge_v at 100 Hz",
        ),
    ]
