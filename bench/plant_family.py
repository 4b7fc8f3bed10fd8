"""Table 3.1 over the plant family (sim.plant_family): run ``sma-agent compare``'s experiment
on each family plant and print, per plant, the FF+PI-P3 cut against PI-P3 at every frequency,
whether PI-P3 alone tracks (NRMSE at 1/50 Hz <= 5 %), the peak command and the true wire's
peak over every row (every gate, the holds, the step) and over the identification, and the
observer's error against the true wire. With ``--limits`` it also splits FF+PI-P3's error at
every sine (``limits``): what no identified model can remove (jitter faster than
``JITTER_S``, and the error while the command sits at the armed minimum with the tension above
the setpoint: the wire cooling passively) against the rest, and the cut a perfect model
would then leave at most (``cut_bound``). ``--thermal-input observer`` and ``--with-probe``
select the experiment's temperature input and probe record (``ExperimentConfig``). CPU heavy
(one compare per plant): run it on a quiet machine, ``python -m bench.plant_family [NAME ...]
[--json FILE] [--limits] [--thermal-input observer] [--with-probe]``.
"""

from __future__ import annotations

import json
import math
import sys
import time

import numpy as np

from actuator_agent.cli.compare import ALT_GATES
from actuator_agent.lab.experiment import (
    FREQ_KEYS,
    FREQS_HZ,
    ExperimentConfig,
    ExperimentResult,
    run_experiment,
)
from contract.cli import json_null
from sim.plant_family import family

#: the issue's targets: cut at 1/15, 1/20, 1/25 Hz and at 1/50 Hz; PI-P3 "tracks" below this
TARGET_CUT = {"0.0667": 0.60, "0.05": 0.60, "0.04": 0.60, "0.02": 0.45}
TRACKS_NRMSE = 0.05
#: the error's part faster than this (its residual about a centred moving average) is jitter
JITTER_S = 2.0


def error_limits(res: ExperimentResult, cfg: ExperimentConfig) -> dict[str, dict[str, float]]:
    """Per sine column, FF+PI-P3's error (true tension, the scored periods) split into what a
    better model cannot remove: ``jitter_rms_n`` (faster than ``JITTER_S``: the noise the
    gate and the feedback pass to the wire) and ``armed_min_rms_n`` (samples with the command
    at the armed minimum and the tension above the setpoint: passive cooling), against the
    ``model_rms_n`` rest. ``cut_bound``: the cut against PI-P3 if that rest were zero (per
    sample the whole error where cooling-limited, else its jitter). Needs the traces."""
    u_arm = float(res.model.get("armed_minimum_v", cfg.limits.u_min_v))
    dt = cfg.period_s
    w = max(1, round(JITTER_S / dt))
    out: dict[str, dict[str, float]] = {}
    for f, col in zip(FREQS_HZ, FREQ_KEYS, strict=True):
        r = res.traces.get(f"ff+pi-p3@{col}")
        if r is None:
            continue
        skip = round(cfg.skip_periods / f / dt)
        e_all = r["true_tension_n"] - r["setpoint_n"]
        slow = np.convolve(e_all, np.ones(w) / w, mode="same")[skip:]
        e = e_all[skip:]
        fast = e - slow
        cooling = (r["voltage_v"][skip:] <= u_arm + 1e-3) & (e > 0.0)
        n = e.size
        floor_sq = np.where(cooling, e * e, fast * fast)
        bound = float(np.sqrt(np.sum(floor_sq) / n))
        out[col] = {
            "rms_n": float(np.sqrt(np.mean(e * e))),
            "jitter_rms_n": float(np.sqrt(np.mean(fast * fast))),
            "armed_min_rms_n": float(np.sqrt(np.sum(e[cooling] ** 2) / n)),
            "model_rms_n": float(np.sqrt(max(0.0, np.sum(e * e - floor_sq)) / n)),
            "cut_bound": 1.0 - bound / res.rms_n["pi-p3"][col],
        }
    return out


def summarise(name: str, res: ExperimentResult) -> dict:
    """The per-plant figures the family table shows."""
    has_ff = "ff+pi-p3" in res.rms_n
    cuts = {
        c: res.reduction("ff+pi-p3", "pi-p3", c) if has_ff else math.nan
        for c in (*FREQ_KEYS, "step")
    }
    rows = res.extra.get("rows", {})
    tmax = max((r["max_wire_temperature_c"] for r in rows.values()), default=math.nan)
    worst_row = max(rows, key=lambda k: rows[k]["max_wire_temperature_c"]) if rows else ""
    tracks = res.nrmse["pi-p3"]["0.02"] <= TRACKS_NRMSE
    met = (
        tracks
        and all(cuts[c] >= t for c, t in TARGET_CUT.items())
        and all(cuts[c] >= 0.0 for c in FREQ_KEYS)
    )
    return {
        "plant": name,
        "range_n": [res.lo_n, res.hi_n],
        "fit_nrmse": res.model.get("fit_nrmse"),
        "pi_p3_nrmse_50": res.nrmse["pi-p3"]["0.02"],
        "pi_p3_tracks": tracks,
        "cuts": cuts,
        "targets_met": met,
        "max_wire_temperature_c": tmax,
        "hottest_row": worst_row,
        "ident_max_wire_temperature_c": res.model.get("max_wire_temperature_c"),
        "max_command_v": max((r["max_command_v"] for r in rows.values()), default=math.nan),
        "observer_error_c_rms_worst": max(
            (r["observer_error_c_rms"] for r in rows.values()), default=math.nan
        ),
        "observer_error_c_max": max(
            (r["observer_error_c_max"] for r in rows.values()), default=math.nan
        ),
        "over_temperature_samples": sum(r["over_temperature_samples"] for r in rows.values()),
        "trackable": res.extra.get("trackable"),
        "wall_s": res.timings_s.get("total"),
    }


def main(argv: list[str]) -> int:
    out_json = None
    limits = "--limits" in argv
    argv = [a for a in argv if a != "--limits"]
    if "--json" in argv:
        i = argv.index("--json")
        out_json = argv[i + 1]
        argv = argv[:i] + argv[i + 2 :]
    thermal_input = "linear"
    if "--thermal-input" in argv:  # linear (default) or observer (ExperimentConfig)
        i = argv.index("--thermal-input")
        thermal_input = argv[i + 1]
        argv = argv[:i] + argv[i + 2 :]
    with_probe = "--with-probe" in argv  # ExperimentConfig.ident_with_probe
    argv = [a for a in argv if a != "--with-probe"]
    fam = family()
    names = argv or list(fam)
    unknown = [n for n in names if n not in fam]
    if unknown:
        print(f"unknown plant(s) {unknown}; known: {list(fam)}", file=sys.stderr)
        return 2
    table = []
    for name in names:
        t0 = time.perf_counter()
        try:
            cfg = ExperimentConfig(
                plant=fam[name],
                alt_gates=ALT_GATES,
                thermal_input=thermal_input,
                ident_with_probe=with_probe,
            )
            res = run_experiment(cfg, keep_traces=limits)
        except Exception as e:  # a plant that cannot be identified is a row, not a crash
            table.append({"plant": name, "error": f"{type(e).__name__}: {e}"})
            print(f"{name:>18}: {type(e).__name__}: {e}", flush=True)
            continue
        s = summarise(name, res)
        if limits:
            s["limits"] = error_limits(res, cfg)
            res.traces.clear()
        table.append(s)
        cut = " ".join(f"{100 * s['cuts'][c]:6.1f}" for c in (*FREQ_KEYS, "step"))
        print(
            f"{name:>18}: cuts % {cut} | PI-P3 NRMSE@1/50 {100 * s['pi_p3_nrmse_50']:.2f} % "
            f"tracks={s['pi_p3_tracks']} met={s['targets_met']} | Tmax {s['max_wire_temperature_c']:.0f} C "
            f"({s['hottest_row']}), ident {s['ident_max_wire_temperature_c']} | obs err rms<= "
            f"{s['observer_error_c_rms_worst']:.1f} max {s['observer_error_c_max']:.1f} C | "
            f"over-T samples {s['over_temperature_samples']} | {time.perf_counter() - t0:.0f} s",
            flush=True,
        )
        for col, d in s.get("limits", {}).items():
            print(
                f"{'':>18}  @{col}: ff+pi-p3 {1000 * d['rms_n']:.2f} mN = jitter "
                f"{1000 * d['jitter_rms_n']:.2f}, at armed min {1000 * d['armed_min_rms_n']:.2f},"
                f" model {1000 * d['model_rms_n']:.2f}; cut bound {100 * d['cut_bound']:.0f} %",
                flush=True,
            )
    if out_json:
        with open(out_json, "w") as f:
            json.dump(json_null(table), f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
