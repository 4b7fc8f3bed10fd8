"""Benchmarks of the CONTROL share: one FF+FB control step, the whole thesis experiment.

``agent_step_us``: ``Controller.update`` of the DEFAULT controller (``ControllerConfig()``:
ff+pi-p3 with the default gate) with the model identified the DEFAULT way (the experiment's
open-loop 1/15 Hz record, ``ExperimentConfig()``'s model kind, input and identification
options), the output stage with its thermal observer, replayed over a recorded closed-loop
run at 1/15 Hz, no I/O. The note gives the model and the share of ticks whose inverse was
trusted (ok), so a singular shortcut cannot pass for speed. ``agent_step_maxwell_voltage_us``:
the same with the thesis' structure (identified Maxwell on the lagged voltage, lead filter).
``compare_s``: ``run_experiment()`` with the defaults.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from actuator_agent.control.controller import Controller, ControllerConfig
from actuator_agent.lab.closed_loop import run_closed_loop, sine_reference
from actuator_agent.lab.experiment import (
    ExperimentConfig,
    identification_run,
    identify_model,
    reference_range,
    run_experiment,
)
from bench.common import Result, median_time_s
from sim.plant import SmaPlant

# the gains `sma-agent tune` finds on the default plant (pi-p3); they do not change the cost
GAINS = {"kp_v_per_n": 7.524, "ki_v_per_ns": 6.621, "kt_v_per_n3": 1.608}


def _step_us(cfg: ExperimentConfig) -> tuple[float, float, str]:
    rec = identification_run(cfg)
    lo, hi = reference_range(rec, cfg.range_frac)
    model, _ = identify_model(cfg, rec)
    ctl = Controller(replace(ControllerConfig(), **GAINS), model, cfg.period_s)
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
    return us, ok, f"{model.kind}/{model.input_kind}"


def run() -> list[Result]:
    cfg = ExperimentConfig()
    step_us, ok, what = _step_us(cfg)
    mx_us, mx_ok, _ = _step_us(replace(cfg, model_kind="maxwell", input_kind="voltage"))
    t0 = time.perf_counter()
    res = run_experiment()
    compare_s = time.perf_counter() - t0
    t = res.timings_s
    gate = ControllerConfig().ff_gate
    return [
        Result(
            "agent_step_us",
            step_us,
            "us",
            target=20.0,
            note=f"default controller (ff+pi-p3, gate {gate}), identified {what}, no I/O; "
            f"inverse ok {ok:.0%}",
        ),
        Result(
            "agent_step_maxwell_voltage_us",
            mx_us,
            "us",
            target=20.0,
            note=f"default controller, identified Maxwell n=8 on lagged voltage; "
            f"inverse ok {mx_ok:.0%}",
        ),
        Result(
            "compare_s",
            compare_s,
            "s",
            note=f"identify {t['identify']:.1f} s, tune {t['tune']:.1f} s, runs {t['runs']:.1f} s",
        ),
    ]
