"""bench.plant_family's error split (issue 13): what limits FF+PI-P3 on a family plant.

Synthetic traces with a known make-up: a slow error (what a better model removes), white
jitter (what it cannot), and a stretch with the command at the armed minimum and the tension
above the setpoint (passive cooling). The split must recover each part.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from actuator_agent.lab.experiment import FREQ_KEYS, FREQS_HZ, ExperimentConfig


def _trace(f_hz: float, dt: float, slow_n: float, jitter_n: float, cool: bool, seed: int):
    n = round(3 / f_hz / dt)
    t = np.arange(n) * dt
    sp = 5.0 + 3.0 * np.sin(2 * math.pi * f_hz * t)
    rng = np.random.default_rng(seed)
    e = slow_n * np.sin(2 * math.pi * f_hz * t + 0.3) + jitter_n * rng.standard_normal(n)
    u = np.full(n, 3.0)
    if cool:
        # the falling quarter of every period: command at the armed minimum, tension above
        ph = (t * f_hz) % 1.0
        at_min = (ph > 0.5) & (ph < 0.75)
        u[at_min] = 1.0
        e[at_min] = np.abs(e[at_min]) + 0.05
    return {"true_tension_n": sp + e, "setpoint_n": sp, "voltage_v": u, "t_s": t}


def _res(cool: bool, slow_n: float = 0.004, jitter_n: float = 0.006):
    cfg = ExperimentConfig()
    traces = {
        f"ff+pi-p3@{c}": _trace(f, cfg.period_s, slow_n, jitter_n, cool, i)
        for i, (f, c) in enumerate(zip(FREQS_HZ, FREQ_KEYS, strict=True))
    }
    rms_pi = {c: 0.02 for c in FREQ_KEYS}
    return SimpleNamespace(
        traces=traces, model={"armed_minimum_v": 1.0}, rms_n={"pi-p3": rms_pi}
    ), cfg


def test_split_recovers_jitter_and_model_parts():
    from bench.plant_family import error_limits

    res, cfg = _res(cool=False)
    out = error_limits(res, cfg)
    assert set(out) == set(FREQ_KEYS)
    for col in ("0.0667", "0.05", "0.04", "0.02"):
        d = out[col]
        # white jitter of 6 mN rms: the residual about a 2 s mean keeps nearly all of it
        assert d["jitter_rms_n"] == pytest.approx(0.006, rel=0.05)
        # the slow 4 mN amplitude sine: 2.83 mN rms, minus what the 2 s mean leaks
        assert d["model_rms_n"] == pytest.approx(0.004 / math.sqrt(2), rel=0.1)
        assert d["armed_min_rms_n"] == 0.0
        assert d["cut_bound"] == pytest.approx(1 - d["jitter_rms_n"] / 0.02, abs=1e-9)


def test_split_counts_passive_cooling_at_the_armed_minimum():
    from bench.plant_family import error_limits

    res, cfg = _res(cool=True)
    d = error_limits(res, cfg)["0.0667"]
    # a quarter of the scored samples carry >= 50 mN: >= 25 mN rms from those alone
    assert d["armed_min_rms_n"] >= 0.025
    # no model removes that: the bound leaves at most 1 - 25/20 < 0 of a cut
    assert d["cut_bound"] < 0.0
    assert 0.0 <= d["model_rms_n"] <= d["rms_n"]


def test_bench_module_imports_and_writes_valid_json(tmp_path):
    """The bench ran against a helper that a dedup pass removed (ImportError on start)."""
    import json

    import bench.plant_family as pf

    assert pf.TARGET_CUT["0.02"] == 0.45
    path = tmp_path / "t.json"
    path.write_text(json.dumps(pf.json_null([{"x": float("nan")}])))
    assert json.loads(path.read_text()) == [{"x": None}]
