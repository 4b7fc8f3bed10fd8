"""In-process fleet: numba lockstep loop vs a reference loop of SmaPlant objects; coupling."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from contract import wire
from sim.fleet import SimFleet, fleet_step_ref
from sim.membrane import Membrane, MembraneConfig
from sim.plant import SmaPlant


@pytest.fixture(scope="module")
def membrane() -> Membrane:
    return Membrane(MembraneConfig(mesh_div=40))


def _volts(n: int) -> np.ndarray:
    return 2.0 + 4.5 * np.linspace(0, 1, n) ** 2


def test_numba_fleet_matches_reference_loop_of_plants(membrane: Membrane) -> None:
    fleet = SimFleet(params=None, seed=4, membrane=membrane)
    plants = []
    for i in range(20):
        pl = SmaPlant(fleet.params[i], seed=i)
        pl.state[:] = fleet._states[i]
        plants.append(pl)
    u = fleet.attach_disp_m
    volts = _volts(20)
    alive = np.ones(20, dtype=bool)
    n_steps = 1500
    for _ in range(n_steps):
        fleet_step_ref(plants, volts, alive, u, fleet._u_th, fleet._s, fleet._a, fleet.dt_s)
    fleet.advance(volts, n_steps * fleet.dt_s)
    ref_t = np.array([pl.tension_n for pl in plants])
    np.testing.assert_allclose(fleet.tensions_n, ref_t, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(fleet.attach_disp_m, u, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(fleet.temperatures_c, [pl.temperature_c for pl in plants])
    assert fleet.t_s == pytest.approx(1.5)
    assert np.ptp(ref_t) > 1.0  # the voltages really differ, so the check is not trivial


def test_coupling_is_in_equilibrium_and_visible(membrane: Membrane) -> None:
    coupled = SimFleet(seed=1, membrane=membrane)
    free = SimFleet(seed=1, membrane=False)
    v = np.full(20, 1.0)
    v[2] = 6.5  # heat one set on the bottom edge
    for f in (coupled, free):
        f.advance(v, 12.0)
    tc, tf = coupled.tensions_n, free.tensions_n
    # film equilibrium: S u = T (the relaxation has converged)
    s = coupled.film_stiffness_n_per_m
    np.testing.assert_allclose(s @ coupled.attach_disp_m, tc, atol=1e-4)  # one-step lag
    # the film gives way, so the heated set pulls less than on a rigid anchor
    assert tc[2] < tf[2] - 0.5
    # its pull loads the far (top) edge and drags its same-edge neighbours along
    rest = SimFleet(seed=1, membrane=membrane)
    rest.advance(np.full(20, 1.0), 12.0)
    d = tc - rest.tensions_n
    assert np.all(d[10:15] > 0.02)
    assert d[1] < 0 and d[3] < 0
    # the plants' coupling agrees with the membrane's tension coupling in sign
    g = membrane.coupling()[:, 2]
    far = np.r_[10:15]
    assert np.all(np.sign(g[far]) == np.sign(d[far]))
    a = coupled.coupling_matrix
    np.testing.assert_allclose(a, a.T, rtol=1e-9, atol=1e-15)


def test_dead_set_and_faults(membrane: Membrane) -> None:
    f = SimFleet(seed=2, membrane=membrane)
    f.set_dead(7)
    f.advance(np.full(20, 5.0), 5.0)
    assert f.tensions_n[7] == 0.0
    assert "dead" in f.faults(7) and "dead" not in f.faults(6)
    assert f.dead_sets == (7,)
    s = f.film_stiffness_n_per_m
    np.testing.assert_allclose(s @ f.attach_disp_m, f.tensions_n, atol=2e-3)  # 1 ms lag, heating
    hot = SimFleet(seed=2, membrane=False)
    hot.advance(np.full(20, 7.0), 40.0)
    assert "over_temperature" in hot.faults(0)
    with pytest.raises(ValueError, match="set id"):
        f.faults(20)


def test_gauge_calibration_and_membrane_state(membrane: Membrane) -> None:
    f = SimFleet(seed=3, membrane=membrane)
    f.advance(np.full(20, 4.5), 6.0)
    p = f.params[0]
    readings = np.array([f.gauge_v() for _ in range(200)])
    tens = (readings - p.calib_offset_v) * p.calib_n_per_v
    np.testing.assert_allclose(tens.mean(axis=0), f.tensions_n, atol=0.05)
    assert tens.std(axis=0).min() > 0  # noisy, as the amplifier is
    fields = f.membrane_state()
    msg = wire.MembraneState(fleet="x", seq=0, t_ns=0, **fields)
    assert wire.decode("membrane_state", wire.encode(msg)).converged
    np.testing.assert_allclose(fields["tensions_n"], f.tensions_n, rtol=1e-4)  # ~balanced


def test_thermal_disturbance_moves_the_attachments(membrane: Membrane) -> None:
    a = SimFleet(seed=5, membrane=membrane)
    b = SimFleet(seed=5, membrane=membrane)
    b.set_disturbance("hot-spot")
    for f in (a, b):
        f.advance(np.full(20, 4.5), 5.0)
    # the hot film expands toward the sets, slackening them: less tension on average
    assert b.tensions_n.mean() < a.tensions_n.mean() - 0.01


def test_bad_input(membrane: Membrane) -> None:
    f = SimFleet(seed=0, membrane=membrane)
    with pytest.raises(ValueError, match="20 voltages"):
        f.advance(np.ones(19), 0.1)
    with pytest.raises(ValueError, match=">= 0"):
        f.advance(np.ones(20), -1.0)
    with pytest.raises(ValueError, match="finite"):
        f.advance(np.ones(20), float("nan"))
    v = np.ones(20)
    v[0] = np.nan
    f.advance(v, 0.01)  # NaN volts -> 0 V, never a crash
    assert np.all(np.isfinite(f.tensions_n))
    with pytest.raises(ValueError, match="multiple of 4"):
        SimFleet(n_sets=3)
    small = SimFleet(n_sets=3, membrane=False)
    small.advance(np.full(3, 5.0), 1.0)
    assert small.tensions_n.shape == (3,)


def test_fleet_benchmark_simulates_what_it_reports(membrane: Membrane, monkeypatch) -> None:
    """The ``sim_fleet_realtime_factor`` entry really steps 20 coupled sets for the simulated
    time it divides by (no timing assertion: the figure itself is the benchmark's)."""
    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1]))  # the bench/ package
    from bench.bench_membrane import FLEET_VOLTS_V, fleet_realtime_factor

    res, fleet = fleet_realtime_factor(membrane, sim_s=0.5, repeats=3)
    assert res.name == "sim_fleet_realtime_factor" and res.unit == "x"
    assert res.target == 1000.0 and res.better == "higher"
    assert np.isfinite(res.value) and res.value > 0.0
    assert fleet.n_sets == 20 and fleet.dt_s == 1e-3 and fleet.membrane is membrane
    assert fleet.t_s == pytest.approx((1 + 3) * 0.5)  # one untimed call + three timed
    rest = SimFleet(membrane=membrane)
    assert np.all(fleet.temperatures_c[FLEET_VOLTS_V > 3.0] > rest.temperatures_c.max() + 5.0)
    assert np.any(fleet.attach_disp_m != rest.attach_disp_m)  # the coupling moved


def test_a_given_boundary_stiffness_couples_exactly_as_the_film(membrane: Membrane) -> None:
    """``sma-sim fleet`` couples its plants with the stiffness its membrane worker computed,
    without building a second film: the same trajectory, bit for bit, dead set included."""
    with_film = SimFleet(seed=2, membrane=membrane)
    given = SimFleet(seed=2, boundary_stiffness_n_per_m=membrane.boundary_stiffness())
    assert given.membrane is None and given.coupled
    np.testing.assert_array_equal(given.coupling_matrix, with_film.coupling_matrix)
    u_th = np.linspace(-2e-5, 2e-5, 20)
    for f in (with_film, given):
        f.advance(_volts(20), 0.7)
        f.set_dead(3)
        f.set_thermal_displacement(u_th)
        f.advance(_volts(20)[::-1], 0.6)
    np.testing.assert_array_equal(given.tensions_n, with_film.tensions_n)
    np.testing.assert_array_equal(given.attach_disp_m, with_film.attach_disp_m)
    assert np.ptp(given.attach_disp_m) > 0  # really coupled
    with pytest.raises(ValueError, match="20x20"):
        SimFleet(boundary_stiffness_n_per_m=np.eye(4))
    with pytest.raises(ValueError, match="not both"):
        SimFleet(membrane=False, boundary_stiffness_n_per_m=np.eye(20))
    with pytest.raises(ValueError, match="has no membrane"):
        given.membrane_result()


PLANT_PROCESS = """
import json, sys, numpy as np
import sim.cli_fleet, sim.fleet_server
sim.cli_fleet.numba_without_scipy_linalg()
import sim.fleet, sim.membrane
from sim.membrane import MembraneConfig, parse_disturbance
parse_disturbance("hot-spot", 20)
f = sim.fleet.SimFleet(seed=1, boundary_stiffness_n_per_m=np.eye(20) * 1e4)
f.set_disturbance("hot-spot")
f.advance(2.0 + 4.5 * np.linspace(0, 1, 20) ** 2, 0.5)
heavy = sorted(m for m in sys.modules if m.startswith(("scipy.sparse", "skfem", "scipy.linalg")))
import scipy.linalg  # importable again after numba's BLAS probe
print(json.dumps([heavy, f.tensions_n.tolist()]))
"""


def test_the_plant_process_imports_no_film_solver_and_no_scipy_linalg() -> None:
    """The modules ``sma-sim fleet``'s plant process runs (fleet, server, membrane config and
    disturbances) import neither scipy.sparse nor scikit-fem (only the film's builder does),
    and its numba comes without scipy.linalg; its plants step exactly as here, where numba
    loaded scipy.linalg as usual."""
    import subprocess
    import sys

    p = subprocess.run(
        [sys.executable, "-c", PLANT_PROCESS],
        capture_output=True,
        timeout=300,
        cwd=Path(__file__).parents[1],
    )
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    heavy, tensions = json.loads(p.stdout.decode().strip().splitlines()[-1])
    assert heavy == []
    f = SimFleet(seed=1, boundary_stiffness_n_per_m=np.eye(20) * 1e4)
    f.set_disturbance("hot-spot")
    f.advance(_volts(20), 0.5)
    np.testing.assert_array_equal(np.array(tensions), f.tensions_n)
