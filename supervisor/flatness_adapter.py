"""The bridge between plans/runner and the flatness planner (:mod:`supervisor.flatness`).

The plan and the runner ask for "the setpoints of this flatness phase without these sets";
:func:`plan_solver` answers with :func:`supervisor.flatness.compute_flatness_setpoints`
(confirmed by the full wrinkle iteration). A dead set gets the plan's minimum tension: it
receives no useful setpoint anyway, and the minimum keeps the plan inside its limits.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from supervisor.plan import FlatnessSolver, Limits


def plan_solver(compare_uniform: bool = False) -> FlatnessSolver:
    """A solver for :meth:`supervisor.plan.Plan.resolve_flatness` and the runner."""
    from supervisor import flatness

    def solve(
        n_sets: int,
        disturbance: str,
        dead_sets: Sequence[int],
        limits: Limits,
        mean_tension_n: float | None,
    ) -> np.ndarray:
        mem = flatness.default_membrane()
        if mem.n_sets != n_sets:
            raise ValueError(
                f"the membrane model holds {mem.n_sets} sets, the plan addresses {n_sets}"
            )
        res = flatness.compute_flatness_setpoints(
            None if disturbance in ("none", "") else disturbance,
            tension_min_n=limits.tension_min_n,
            tension_max_n=limits.tension_max_n,
            mean_tension_n=mean_tension_n,
            dead_sets=tuple(dead_sets),
            membrane=mem,
            compare_uniform=compare_uniform,
        )
        t = np.asarray(res.tensions_n, dtype=float).copy()
        dead = sorted(set(dead_sets) | {i for i in range(n_sets) if t[i] <= 0.0})
        t[dead] = limits.tension_min_n
        return t

    return solve


def write_flatness_plan(
    disturbance: str,
    out: Path,
    *,
    n_sets: int = 20,
    duration_s: float = 30.0,
    tension_min_n: float = 0.5,
    tension_max_n: float = 12.0,
    mean_tension_n: float | None = None,
) -> dict:
    """Compute the flatness setpoints for ``disturbance`` and write them as a plan file."""
    from supervisor import flatness

    mem = flatness.default_membrane()
    if mem.n_sets != n_sets:
        raise ValueError(f"the membrane model holds {mem.n_sets} sets, not {n_sets}")
    t0 = time.perf_counter()
    res = flatness.compute_flatness_setpoints(
        None if disturbance == "none" else disturbance,
        tension_min_n=tension_min_n,
        tension_max_n=tension_max_n,
        mean_tension_n=mean_tension_n,
        membrane=mem,
    )
    text = flatness.flatness_plan_toml(res, duration_s=duration_s)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    mp, mu = res.metrics_planned, res.metrics_uniform or {}
    return {
        "disturbance": res.disturbance,
        "seconds": round(time.perf_counter() - t0, 3),
        "planned_interior_cv_pct": round(100 * mp["interior_tension_cv"], 3),
        "planned_interior_wrinkled_pct": round(100 * mp["interior_wrinkled_fraction"], 3),
        "uniform_tension_n": round(float(res.uniform_tension_n), 3),
        "uniform_interior_cv_pct": round(100 * mu["interior_tension_cv"], 3) if mu else None,
        "tensions_n": [round(float(x), 4) for x in res.tensions_n],
    }
