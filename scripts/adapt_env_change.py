"""Environment change in the middle of a closed-loop run: FF+PI-P3 with and without online
adaptation, PI-P3 alone and FF+PI-P3 with a model freshly identified on the new plant; RMS
per reference cycle. ``python scripts/adapt_env_change.py COMPARE_JSON [scenario ...]`` prints JSON."""

from __future__ import annotations

import dataclasses
import json
import sys

import numpy as np

from actuator_agent.lab import experiment as ex
from actuator_agent.lab.closed_loop import rms, run_closed_loop, sine_reference
from sim.plant import SmaPlant
from sim.plant_params import PlantParams

#: name -> (plant fields before, fields after)
SCENARIOS = {
    "ambient_up": ({"ambient_c": 22.0}, {"ambient_c": 40.0}),
    "ambient_down": ({"ambient_c": 40.0}, {"ambient_c": 22.0}),
    "forced_air": ({"environment": "still-air"}, {"environment": "forced-air"}),
    "draught": ({"h_still_air_w_m2k": 80.0}, {"h_still_air_w_m2k": 120.0}),
    "calm": ({"h_still_air_w_m2k": 120.0}, {"h_still_air_w_m2k": 80.0}),
}
FREQ_HZ = 1.0 / 15.0
CYCLES_BEFORE = 3
CYCLES_AFTER = 6


def identified(plant: PlantParams):
    """The experiment config, the model identified on ``plant`` and its reference range."""
    cfg = ex.ExperimentConfig(plant=plant)
    probe = ex.probe_set(cfg)
    if probe.error:
        raise RuntimeError(probe.error)
    rec = ex.identification_run(cfg, probe)
    lo, hi = ex.reference_range(rec, cfg.range_frac)
    model, _ = ex.identify_model(cfg, rec)
    model.thermal_model = probe.thermal.to_dict()
    return cfg, model, lo, hi


def scenario(name: str, gains: dict) -> dict:
    before, after = SCENARIOS[name]
    p0 = PlantParams().replace(**before)
    p1 = PlantParams().replace(**after)
    cfg0, m0, lo, hi = identified(p0)
    try:
        cfg1, m1, _, _ = identified(p1)
    except RuntimeError as e:  # the new plant cannot be identified: no fresh model
        cfg1, m1 = None, str(e)
    dt = cfg0.period_s
    per = round(1.0 / FREQ_HZ / dt)
    n = per * (CYCLES_BEFORE + CYCLES_AFTER)
    t = np.arange(n) * dt
    sp = sine_reference(FREQ_HZ, t, lo, hi)
    t_change = CYCLES_BEFORE / FREQ_HZ
    out: dict = {"scenario": name, "before": before, "after": after, "lo_n": lo, "hi_n": hi}

    def cycles(r) -> list[float]:
        e = r["true_tension_n"] - r["setpoint_n"]
        return [rms(e[i * per : (i + 1) * per]) for i in range(CYCLES_BEFORE + CYCLES_AFTER)]

    def ctl(row, model, adapt=False, cfg=cfg0):
        c = ex._controller(cfg, row, gains, model)
        if adapt:
            from actuator_agent.control.controller import Controller

            c = Controller(dataclasses.replace(c.config, ff_adapt=True), model, dt)
        return c

    for label, c in (
        ("pi-p3", ctl("pi-p3", None)),
        ("ff+pi-p3", ctl("ff+pi-p3", m0)),
        ("ff+pi-p3 adapt", ctl("ff+pi-p3", m0, True)),
    ):
        r = run_closed_loop(c, SmaPlant(p0, seed=7), sp, changes=((t_change, after),))
        out[label] = cycles(r)
        if c.adapt is not None:
            out["events"] = c.adapt.history
    # fresh model on the new plant, run on the new plant from the start (steady cycles)
    if cfg1 is None:
        out["fresh"], out["fresh_error"] = [], m1
        return out
    c = ctl("ff+pi-p3", m1, cfg=cfg1)
    r = run_closed_loop(c, SmaPlant(p1, seed=7), sp)
    out["fresh"] = cycles(r)
    return out


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: adapt_env_change.py COMPARE_JSON [scenario ...] (gains from compare)")
    with open(sys.argv[1]) as fh:
        gains = json.load(fh)["gains"]
    names = sys.argv[2:] or list(SCENARIOS)
    print(json.dumps([scenario(nm, gains) for nm in names], indent=1))
