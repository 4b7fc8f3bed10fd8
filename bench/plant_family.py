"""Table 3.1 over the plant family (sim.plant_family): run ``sma-agent compare``'s experiment
on each family plant and print, per plant, the FF+PI-P3 cut against PI-P3 at every frequency,
whether PI-P3 alone tracks (NRMSE at 1/50 Hz <= 5 %), the peak command and the true wire's
peak over every row (every gate, the holds, the step) and over the identification, and the
observer's error against the true wire. CPU heavy (one compare per plant): run it on a quiet
machine, ``python -m bench.plant_family [NAME ...] [--json FILE] [--thermal-input observer] [--with-probe]``.
"""

from __future__ import annotations

import json
import math
import sys
import time

from actuator_agent.cli.compare import ALT_GATES
from actuator_agent.lab.experiment import FREQ_KEYS, ExperimentConfig, run_experiment
from contract.cli import json_null
from sim.plant_family import family

#: the issue's targets: cut at 1/15, 1/20, 1/25 Hz and at 1/50 Hz; PI-P3 "tracks" below this
TARGET_CUT = {"0.0667": 0.60, "0.05": 0.60, "0.04": 0.60, "0.02": 0.45}
TRACKS_NRMSE = 0.05


def summarise(name: str, res) -> dict:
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
            res = run_experiment(
                ExperimentConfig(
                    plant=fam[name],
                    alt_gates=ALT_GATES,
                    thermal_input=thermal_input,
                    ident_with_probe=with_probe,
                )
            )
        except Exception as e:  # a plant that cannot be identified is a row, not a crash
            table.append({"plant": name, "error": f"{type(e).__name__}: {e}"})
            print(f"{name:>18}: {type(e).__name__}: {e}", flush=True)
            continue
        s = summarise(name, res)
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
    if out_json:
        with open(out_json, "w") as f:
            json.dump(json_null(table), f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
