"""Membrane, in-process fleet and flatness planning figures (DESIGN.md section 7).

- ``membrane_dof``: unknowns of the default film (0.5 m, 100 x 100 cells).
- ``membrane_solve_s``: one assembly + factorisation + solve of that system (linear model).
- ``membrane_wrinkle_s``: the converged wrinkle state for uniform 6 N.
- ``sim_fleet_realtime_factor``: simulated seconds per wall second, 20 sets + membrane
  coupling at the 1 ms plant step (median of 9 one-call advances of 20 s, steady state).
- ``flatness_plan_s``: one flatness plan (screening, confirmation, and the best uniform
  setpoint confirmed for comparison) on the default film; ``flatness_recompute_s``: the
  run-time recompute when a set is lost (no comparison solve).
- ``flatness_feedback_step_s``: the supervisor's flatness loop, compute per sensor frame
  (estimate update, re-plan check, re-plan when due) on the default film, median over a 120 s
  in-process run under a moving hot spot it is not told (``feedback_step_times``);
  ``flatness_feedback_replan_s``: the median of the frames that re-planned.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from bench.common import Result, median_time_s

if TYPE_CHECKING:
    from sim.fleet import SimFleet
    from sim.membrane import Membrane


FLEET_VOLTS_V = 2.0 + 4.0 * np.linspace(0.0, 1.0, 20)  # cold .. hot, some mid-transformation


def fleet_realtime_factor(
    mem: Membrane, sim_s: float = 20.0, repeats: int = 9
) -> tuple[Result, SimFleet]:
    """``sim_fleet_realtime_factor`` on the film ``mem``: median over ``repeats`` calls of
    ``advance(volts, sim_s)`` (one numba call each) after one untimed call of the same length
    (kernel loaded at construction, thermal transient over: steady state). Returns the
    Result and the fleet, so a test can check what was simulated."""
    from sim.fleet import SimFleet

    fleet = SimFleet(membrane=mem)
    if fleet.n_sets != 20 or fleet.membrane is None:
        raise ValueError(f"fleet benchmark needs 20 coupled sets, got {fleet.n_sets}")

    def advance() -> None:
        fleet.advance(FLEET_VOLTS_V, sim_s)

    wall = median_time_s(advance, repeats=repeats)
    res = Result(
        "sim_fleet_realtime_factor",
        sim_s / wall,
        "x",
        target=1000.0,
        better="higher",
        note=f"20 sets + coupling, {fleet.dt_s * 1e3:g} ms step, median of {repeats} x "
        f"{sim_s:g} s held",
    )
    return res, fleet


def feedback_step_times(mem: Membrane, duration_s: float = 120.0) -> list[Result]:
    """``flatness_feedback_step_s`` / ``flatness_feedback_replan_s`` (module doc)."""
    from sim.disturbance import schedule_from_tables
    from sim.disturbance_film import FilmSim
    from sim.membrane_sensor import SensorConfig
    from supervisor.flatness_feedback import (
        FeedbackConfig,
        FeedbackModel,
        FlatnessFeedback,
        run_in_process,
    )

    sch = schedule_from_tables(
        [
            {
                "kind": "moving-hot-spot",
                "delta_t_k": 25.0,
                "center_m": [-0.15, 0.05],
                "velocity_m_per_s": [0.5 / 600, 0.0],
            }
        ],
        name="moving-hot-spot",
    )
    model = FeedbackModel(mem)  # unit and basis fields: cached on disk after the first run
    sim = FilmSim(mem, sch, SensorConfig(seed=1, drop_probability=0.1))
    cfg = FeedbackConfig(mean_tension_n=5.0, slew_n_per_s=5.0)
    loop = FlatnessFeedback(model, cfg, np.full(mem.n_sets, 5.0))
    run = run_in_process(sim, loop, duration_s)
    frames = [d for d in run.decisions if d.action in ("replan", "keep")]
    replans = [d.seconds for d in frames if d.action == "replan"]
    return [
        Result(
            "flatness_feedback_step_s",
            float(np.median(run.step_s)),
            "s",
            target=0.5,
            note=f"{len(run.step_s)} frames ({len(replans)} re-plans), default film, moving "
            f"hot spot; max {max(run.step_s):.3f} s",
        ),
        Result(
            "flatness_feedback_replan_s",
            float(np.median(replans)) if replans else float("nan"),
            "s",
            note="median of the frames that re-planned",
        ),
    ]


def run() -> list[Result]:
    from sim.membrane import Membrane, MembraneConfig
    from supervisor.flatness import compute_flatness_setpoints

    out: list[Result] = []
    mem = Membrane(MembraneConfig())
    out.append(Result("membrane_dof", float(mem.n_dof), "dof", note="P1, 100x100 cells"))
    tan = np.broadcast_to(mem.d_pa, (mem.el_full.shape[0], 3, 3))
    rhs = mem._load(np.full(20, 6.0))

    def one_solve() -> None:
        mem._factor(tan).solve(rhs)

    out.append(
        Result(
            "membrane_solve_s",
            median_time_s(one_solve, repeats=7),
            "s",
            target=0.5,
            note="assemble + SuperLU (fixed MMD order) + solve",
        )
    )
    passes = []

    def wrinkle() -> None:
        passes.append(mem.solve(np.full(20, 6.0)).passes)

    out.append(
        Result(
            "membrane_wrinkle_s",
            median_time_s(wrinkle, repeats=3),
            "s",
            target=3.0,
            note=f"uniform 6 N, {passes[-1]} Newton passes",
        )
    )

    out.append(fleet_realtime_factor(mem)[0])
    out += feedback_step_times(mem)

    compute_flatness_setpoints("dead-set:7", membrane=mem, compare_uniform=False)  # fields
    for name, compare, note in (
        ("flatness_plan_s", True, "plan + confirm + best-uniform confirm"),
        ("flatness_recompute_s", False, "run-time recompute (no uniform comparison)"),
    ):
        ts = []
        for spec in ("dead-set:7", "dead-set:0", "hot-spot"):
            t0 = time.perf_counter()
            compute_flatness_setpoints(spec, membrane=mem, compare_uniform=compare)
            ts.append(time.perf_counter() - t0)
        out.append(
            Result(
                name,
                float(np.median(ts)),
                "s",
                target=5.0,
                note=f"median of dead-set:7, dead-set:0, hot-spot; {note}",
            )
        )
    return out


def feedback_cases(seeds: int = 20, mesh_div: int = 50, moving_s: float = 600.0) -> dict:
    """The flatness loop's figures for the notes (not a timed bench): every named disturbance
    class and ``seeds`` random cases the loop is not told, 60 s from uniform, CV against the
    oracle; the hot spot moving one width per 10 min, sampled every 10 s; authority found.
    ``python -m bench.bench_membrane feedback``."""
    from sim.disturbance import random_schedule, schedule_from_tables
    from sim.disturbance_film import FilmSim, FilmTruth
    from sim.membrane import Membrane, MembraneConfig
    from sim.membrane_sensor import SensorConfig
    from supervisor.flatness_feedback import (
        FeedbackConfig,
        FeedbackModel,
        FlatnessFeedback,
        oracle_setpoints,
        run_in_process,
    )

    mem = Membrane(MembraneConfig(mesh_div=mesh_div))
    truth, model = FilmTruth(mem), FeedbackModel(mem)
    lo, hi, mean = 1.0, 6.0, 5.0

    def loop() -> FlatnessFeedback:
        cfg = FeedbackConfig(lo, hi, mean_tension_n=mean, slew_n_per_s=5.0)
        return FlatnessFeedback(model, cfg, np.full(mem.n_sets, mean))

    def oracle_cv(sch, t_s: float) -> float:
        f, a = sch.at(t_s)
        t = oracle_setpoints(mem, f, a, lo, hi, mean, truth.unit_pa, truth.thermal_pa(f))
        return truth.evaluate(t, a, f)["interior_tension_cv"]

    named = {
        "hot-spot": [{"kind": "hot-spot", "delta_t_k": 25.0, "center_m": [0.08, 0.05]}],
        "eclipse": [{"kind": "eclipse", "delta_t_k": 20.0, "rise_s": 10.0, "hold_s": 1e6}],
        "authority-7-0.5": [{"kind": "authority", "set": 7, "fraction": 0.5}],
    }
    cases = [(k, schedule_from_tables(v, name=k)) for k, v in named.items()]
    cases += [(random_schedule(s).name, random_schedule(s)) for s in range(seeds)]
    out: dict = {"cases": []}
    for name, sch in cases:
        sim = FilmSim(mem, sch, SensorConfig(seed=1), truth=truth, seed=1)
        lp = loop()
        run = run_in_process(sim, lp, 60.0)
        _, a = sch.at(sim.t_s)
        row = {
            "case": name,
            "uniform_cv": sim.evaluate(np.full(mem.n_sets, mean))["interior_tension_cv"],
            "oracle_cv": oracle_cv(sch, sim.t_s),
            "loop_cv": run.cv[-1],
            "max_interior_wrinkled": max(run.wrinkled),
        }
        row["ratio"] = row["loop_cv"] / row["oracle_cv"]
        if a.min() < 1.0:
            i = int(np.argmin(a))
            row["authority"] = {
                "set": i,
                "true": float(a[i]),
                "estimated": float(lp.est.authority[i]),
            }
        out["cases"].append(row)
    sch = schedule_from_tables(
        [{"kind": "moving-hot-spot", "delta_t_k": 25.0, "center_m": [-0.2, 0.05],
          "velocity_m_per_s": [0.5 / 600, 0.0]}], name="moving",
    )  # fmt: skip
    sim = FilmSim(mem, sch, SensorConfig(seed=1), truth=truth, seed=1)
    lp = loop()
    run_in_process(sim, lp, 60.0)
    series = []
    while sim.t_s < moving_s - 1e-9:
        run = run_in_process(sim, lp, 10.0)
        ocv = oracle_cv(sch, sim.t_s)
        series.append([round(sim.t_s, 1), run.cv[-1], ocv, run.cv[-1] / ocv])
    out["moving"] = series
    return out


if __name__ == "__main__":
    import json
    import sys

    if sys.argv[1:2] == ["feedback"]:
        print(json.dumps(feedback_cases(), indent=1))
