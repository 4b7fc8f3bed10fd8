"""Benchmarks of the CONTROL share: one FF+FB control step, the whole thesis experiment.

``agent_step_us``: ``Controller.update`` for ff+pi-p3 with an invertible 8-element Maxwell
model (the agent's default model type; voltage input through the lead) and the output stage
with its thermal observer, replayed over a recorded closed-loop run at 1/15 Hz, no I/O. The
note gives the share of ticks whose inverse was trusted (ok), so a singular shortcut cannot
pass for speed. ``agent_step_preisach_us``: the same with the experiment's default model
(identified Preisach, voltage input). ``compare_s``: ``run_experiment()`` with the defaults.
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


def _maxwell_model():
    from actuator_agent.hysteresis.maxwell import MaxwellModel
    from actuator_agent.set_model import SetModel

    k = np.array([0.3, 0.5, 0.8, 1.2, 1.6, 1.2, 0.6, 0.3])
    f = np.array([0.2, 0.4, 0.7, 1.0, 1.5, 2.0, 2.5, 50.0])
    return SetModel(MaxwellModel.classical(k, f), "voltage", lag_tau_s=4.28, y_offset_n=1.0)


def _step_us(model=None) -> tuple[float, float]:
    cfg = ExperimentConfig()
    rec = identification_run(cfg)
    lo, hi = reference_range(rec, cfg.range_frac)
    if model is None:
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

    us = median_time_s(replay, repeats=5, warmup=1) / len(pairs) * 1e6
    ctl.reset()
    ok = sum("ff_singular" not in upd(sp, y, True).faults for sp, y in pairs) / len(pairs)
    return us, ok


def run() -> list[Result]:
    step_us, ok = _step_us(_maxwell_model())
    pre_us, pre_ok = _step_us()
    t0 = time.perf_counter()
    res = run_experiment()
    compare_s = time.perf_counter() - t0
    t = res.timings_s
    return [
        Result(
            "agent_step_us",
            step_us,
            "us",
            target=20.0,
            note=f"ff+pi-p3, Maxwell n=8, no I/O; inverse ok {ok:.0%}",
        ),
        Result(
            "agent_step_preisach_us",
            pre_us,
            "us",
            target=20.0,
            note=f"ff+pi-p3, identified Preisach (experiment default); inverse ok {pre_ok:.0%}",
        ),
        Result(
            "compare_s",
            compare_s,
            "s",
            note=f"identify {t['identify']:.1f} s, tune {t['tune']:.1f} s, runs {t['runs']:.1f} s",
        ),
    ]
