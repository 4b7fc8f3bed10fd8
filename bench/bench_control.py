"""Benchmarks of the CONTROL share: one FF+FB control step, the whole thesis experiment.

``agent_step_us``: ``Controller.update`` for ff+pi-p3 with the identified default model
(Maxwell, temperature input) and the output stage with its thermal observer, replayed over a
recorded closed-loop run at 1/15 Hz (so the inverse takes its real paths), no I/O.
``compare_s``: ``run_experiment()`` with the defaults (identify, tune, 36 runs).
"""

from __future__ import annotations

import time

import numpy as np

from actuator_agent.closed_loop import run_closed_loop, sine_reference
from actuator_agent.controller import Controller, ControllerConfig
from actuator_agent.experiment import (
    ExperimentConfig,
    identification_run,
    identify_model,
    reference_range,
    run_experiment,
)
from bench.common import Result, median_time_s
from sim.plant import SmaPlant

GAINS = {"kp_v_per_n": 7.5, "ki_v_per_ns": 6.6, "kt_v_per_n3": 1.6}


def _step_us() -> float:
    cfg = ExperimentConfig()
    rec = identification_run(cfg)
    lo, hi = reference_range(rec, cfg.range_frac)
    model, _ = identify_model(cfg, rec)
    ctl = Controller(ControllerConfig(kind="ff+pi-p3", **GAINS), model, cfg.period_s)
    t = np.arange(3000) * cfg.period_s
    ref = sine_reference(1 / 15, t, lo, hi)
    r = run_closed_loop(ctl, SmaPlant(), ref)
    pairs = list(zip(ref.tolist(), r["tension_n"].tolist(), strict=True))
    upd = ctl.update

    def replay() -> None:
        ctl.reset()
        for sp, y in pairs:
            upd(sp, y, True)

    return median_time_s(replay, repeats=7, warmup=1) / len(pairs) * 1e6


def run() -> list[Result]:
    step_us = _step_us()
    t0 = time.perf_counter()
    res = run_experiment()
    compare_s = time.perf_counter() - t0
    t = res.timings_s
    return [
        Result("agent_step_us", step_us, "us", target=20.0, note="ff+pi-p3 update, no I/O"),
        Result(
            "compare_s",
            compare_s,
            "s",
            note=f"identify {t['identify']:.1f} s, tune {t['tune']:.1f} s, runs {t['runs']:.1f} s",
        ),
    ]
