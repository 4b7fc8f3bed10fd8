"""Flatness planning: superposition screening + confirmed wrinkle solutions meet the targets."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from sim.membrane import Membrane, MembraneConfig, parse_disturbance
from supervisor.flatness import _Problem, compute_flatness_setpoints, flatness_plan_toml

LIMITS = (0.5, 12.0)


@pytest.fixture(scope="module")
def mem() -> Membrane:
    return Membrane(MembraneConfig(mesh_div=50))


@pytest.fixture(scope="module")
def healthy_cv(mem: Membrane) -> float:
    return mem.solve(np.full(20, 6.0)).interior_tension_cv


def _balanced(mem: Membrane, t: np.ndarray) -> bool:
    f = t[:, None] * mem.normals
    m = mem.points[:, 0] * f[:, 1] - mem.points[:, 1] * f[:, 0]
    return np.abs(f.sum(axis=0)).max() < 1e-6 * t.sum() and abs(m.sum()) < 1e-6 * t.sum()


def test_objective_gradients_match_finite_differences(mem: Membrane) -> None:
    live = np.arange(20)
    prob = _Problem(mem, parse_disturbance("hot-spot"), live, margin=0.5)  # penalty active
    rng = np.random.default_rng(0)
    t = 3.0 + 6.0 * rng.random(20)
    for fun in (prob.cv2,):
        _, grad = fun(t, 100.0)
        h = 1e-5
        fd = np.array(
            [(fun(t + h * e, 100.0)[0] - fun(t - h * e, 100.0)[0]) / (2 * h) for e in np.eye(20)]
        )
        np.testing.assert_allclose(grad, fd, rtol=2e-4, atol=1e-7 * np.abs(fd).max())


@pytest.mark.parametrize("dead", [2, 1])  # mid-edge and second-from-corner sets
@pytest.mark.slow
def test_dead_set_plan_restores_interior(mem: Membrane, healthy_cv: float, dead: int) -> None:
    r = compute_flatness_setpoints(f"dead-set:{dead}", *LIMITS, membrane=mem)
    mp, mu = r.metrics_planned, r.metrics_uniform
    assert mp["converged"]
    assert mp["interior_wrinkled_fraction"] == 0.0
    assert mp["interior_tension_cv"] <= 1.5 * healthy_cv
    assert mu["interior_tension_cv"] > 1.5 * healthy_cv  # uniform tension does not make it
    assert r.tensions_n[dead] == 0.0
    live = np.delete(r.tensions_n, dead)
    assert live.min() >= LIMITS[0] - 1e-9 and live.max() <= LIMITS[1] + 1e-9
    assert _balanced(mem, r.tensions_n)
    # no temperature field: the level stays where the uniform reference is
    assert live.mean() == pytest.approx(r.uniform_tension_n, rel=1e-6)


@pytest.mark.slow
def test_hot_spot_plan_beats_best_uniform(mem: Membrane) -> None:
    r = compute_flatness_setpoints("hot-spot", *LIMITS, membrane=mem)
    mp, mu = r.metrics_planned, r.metrics_uniform
    assert mp["converged"] and mu["converged"]
    assert mp["interior_wrinkled_fraction"] == 0.0
    assert mp["interior_tension_cv"] <= 0.8 * mu["interior_tension_cv"]
    # the best uniform setpoint under a hot spot is the highest allowed tension
    assert r.uniform_tension_n == pytest.approx(LIMITS[1])
    assert r.tensions_n.min() >= LIMITS[0] - 1e-9 and r.tensions_n.max() <= LIMITS[1] + 1e-9


@pytest.mark.slow
def test_mean_tension_is_held_and_plan_toml(mem: Membrane, tmp_path) -> None:
    r = compute_flatness_setpoints(
        "dead-set:7", *LIMITS, mean_tension_n=5.0, membrane=mem, compare_uniform=False
    )
    assert r.metrics_uniform is None
    assert np.delete(r.tensions_n, 7).mean() == pytest.approx(5.0, rel=1e-6)
    text = flatness_plan_toml(r, duration_s=20.0, name="lost-7")
    data = tomllib.loads(text)
    assert data["sets"] == 20 and data["limits"]["tension_min_n"] == LIMITS[0]
    (ph,) = data["phase"]
    assert ph["kind"] == "table" and ph["duration_s"] == 20.0
    assert 7 not in ph["sets"] and len(ph["sets"]) == 19
    np.testing.assert_allclose(ph["tensions_n"], np.delete(r.tensions_n, 7), atol=1e-4)
    assert "dead-set:7" in text  # the comment names the disturbance
    from supervisor.plan import load_plan

    p = tmp_path / "plan.toml"
    p.write_text(text)
    plan = load_plan(p)
    assert plan.n_sets == 20


def test_bad_arguments(mem: Membrane) -> None:
    with pytest.raises(ValueError, match="below"):
        compute_flatness_setpoints(None, 5.0, 1.0, membrane=mem)
    with pytest.raises(ValueError, match="mean_tension_n"):
        compute_flatness_setpoints(None, 0.5, 12.0, mean_tension_n=20.0, membrane=mem)
    with pytest.raises(ValueError, match="unknown disturbance"):
        compute_flatness_setpoints("sunburn", membrane=mem)
    with pytest.raises(ValueError, match=r"not in 0\.\.19"):
        compute_flatness_setpoints(None, dead_sets=(25,), membrane=mem)
