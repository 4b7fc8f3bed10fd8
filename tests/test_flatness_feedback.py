"""The flatness loop on disturbances it is not told (in process, coarse film, deterministic).

Truth: the linear membrane model of a 50-cell film (sim.disturbance_film) with first-order
set actuators; the loop sees only sensor frames (16 rosettes, a wrinkle map) and the measured
tensions. The oracle is the same planner told the true field and authority.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from contract import wire
from sim.disturbance import (
    DisturbanceSchedule,
    load_schedule,
    parse_schedule_spec,
    random_schedule,
    schedule_from_tables,
)
from sim.disturbance_film import FilmSim, FilmTruth
from sim.membrane import Membrane, MembraneConfig
from sim.membrane_sensor import MembraneSensor, SensorConfig, strains_of
from supervisor.flatness_feedback import (
    FeedbackConfig,
    FeedbackModel,
    FlatnessFeedback,
    oracle_setpoints,
    run_in_process,
)

LO, HI, MEAN, SLEW = 1.0, 6.0, 5.0, 5.0


@pytest.fixture(scope="module")
def mem() -> Membrane:
    return Membrane(MembraneConfig(mesh_div=50))


@pytest.fixture(scope="module")
def truth(mem) -> FilmTruth:
    return FilmTruth(mem)


@pytest.fixture(scope="module")
def model(mem) -> FeedbackModel:
    return FeedbackModel(mem)


def _loop(model, **kw) -> FlatnessFeedback:
    cfg = FeedbackConfig(
        tension_min_n=LO, tension_max_n=HI, mean_tension_n=MEAN, slew_n_per_s=SLEW, **kw
    )
    return FlatnessFeedback(model, cfg, np.full(model.n_sets, MEAN))


def _oracle(mem, truth, sch: DisturbanceSchedule, t_s: float):
    f, a = sch.at(t_s)
    t = oracle_setpoints(
        mem, f, a, LO, HI, MEAN, unit_pa=truth.unit_pa, thermal_pa=truth.thermal_pa(f)
    )
    return t, truth.evaluate(t, a, f)


def _check_bounds(run, loop) -> None:
    sp = np.array(run.setpoints_n)
    assert sp.min() >= LO - 1e-9 and sp.max() <= HI + 1e-9
    sent = [d.setpoints_n for d in run.decisions]
    steps = np.abs(np.diff(np.array(sent), axis=0))
    # at most one frame period (1 s) of slew and max_step_n per frame
    assert steps.max() <= min(loop.cfg.max_step_n, SLEW * 1.0) + 1e-9


CLASSES = {
    "hot-spot": [{"kind": "hot-spot", "delta_t_k": 25.0, "center_m": [0.08, 0.05]}],
    "eclipse": [{"kind": "eclipse", "delta_t_k": 20.0, "rise_s": 10.0, "hold_s": 1e6}],
    "authority": [{"kind": "authority", "set": 7, "fraction": 0.5}],
    "moving-hot-spot": [
        {
            "kind": "moving-hot-spot",
            "delta_t_k": 25.0,
            "center_m": [-0.1, 0.05],
            "velocity_m_per_s": [0.5 / 600, 0.0],
        }
    ],
}


def _score(mem, truth, model, sch, seed=1, duration_s=60.0, sensor=None):
    sim = FilmSim(mem, sch, sensor or SensorConfig(seed=seed), truth=truth, seed=seed)
    loop = _loop(model)
    run = run_in_process(sim, loop, duration_s)
    t_end = sim.t_s
    t_or, m_or = _oracle(mem, truth, sch, t_end)
    m_loop = sim.evaluate()
    m_uni = sim.evaluate(np.full(20, MEAN))
    return sim, loop, run, m_loop, m_or, m_uni, t_or


@pytest.mark.parametrize("kind", list(CLASSES))
def test_each_class_reaches_the_oracle_within_60_s(mem, truth, model, kind) -> None:
    sch = schedule_from_tables(CLASSES[kind], name=kind)
    _, loop, run, m_loop, m_or, m_uni, _ = _score(mem, truth, model, sch)
    cv, cv_or, cv_uni = (
        m_loop["interior_tension_cv"], m_or["interior_tension_cv"], m_uni["interior_tension_cv"],
    )  # fmt: skip
    assert cv_uni > 1.15 * cv_or  # the uniform start is not already good enough
    assert cv <= 1.15 * cv_or, (kind, cv, cv_or, cv_uni)
    # never wrinkled where the oracle keeps the interior taut
    inn = mem.interior
    assert not np.any(m_loop["wrinkled_elements"][inn] & ~m_or["wrinkled_elements"][inn])
    assert max(run.wrinkled) <= m_or["interior_wrinkled_fraction"] + 1e-12 or (
        max(run.wrinkled) == 0.0
    )
    _check_bounds(run, loop)


def test_full_wrinkle_solve_confirms_taut_interior(mem, truth, model) -> None:
    sch = schedule_from_tables(CLASSES["hot-spot"], name="hot-spot")
    sim, *_, t_or = _score(mem, truth, model, sch)
    full = sim.confirm(sim.tensions_n)
    full_or = sim.confirm(t_or)
    assert full.converged
    assert full.interior_wrinkled_fraction <= full_or.interior_wrinkled_fraction + 1e-12
    assert full.interior_tension_cv <= 1.15 * full_or.interior_tension_cv


@pytest.mark.parametrize("seed", range(8))
def test_random_cases_the_loop_is_not_told(mem, truth, model, seed) -> None:
    sch = random_schedule(seed)
    _, loop, run, m_loop, m_or, m_uni, _ = _score(mem, truth, model, sch, seed=seed)
    cv, cv_or = m_loop["interior_tension_cv"], m_or["interior_tension_cv"]
    assert cv <= 1.15 * cv_or, (sch.name, cv, cv_or, m_uni["interior_tension_cv"])
    inn = mem.interior
    assert not np.any(m_loop["wrinkled_elements"][inn] & ~m_or["wrinkled_elements"][inn])
    _check_bounds(run, loop)


def test_authority_loss_is_found(mem, truth, model) -> None:
    sch = schedule_from_tables(CLASSES["authority"], name="authority")
    _, loop, *_ = _score(mem, truth, model, sch)
    a = loop.est.authority
    assert abs(a[7] - 0.5) < 0.12, a
    others = np.delete(a, 7)
    assert others.min() > a[7] + 0.2  # the weak set stands out


@pytest.mark.parametrize(("kind", "bound_n"), [("hot-spot", 0.3), ("authority", 0.5)])
def test_no_chasing_noise_and_drops_outage_holds(mem, truth, model, kind, bound_n) -> None:
    sch = schedule_from_tables(CLASSES[kind], name=kind)
    sensor = SensorConfig(seed=3, strain_noise=4.0, drop_probability=0.25)
    sim = FilmSim(mem, sch, sensor, truth=truth, seed=3)
    loop = _loop(model)
    run_in_process(sim, loop, 60.0)
    settled = loop.setpoints_n.copy()
    run = run_in_process(sim, loop, 60.0)  # truth constant, noise and dropped frames
    drift = np.abs(np.array(run.setpoints_n) - settled).max()
    assert drift < bound_n, drift  # the stated bound (N): setpoints do not chase the noise
    held = loop.setpoints_n.copy()
    sim.outage = (sim.t_s, sim.t_s + 30.0)
    run = run_in_process(sim, loop, 30.0)
    assert any(d.action == "outage" for d in run.decisions)
    late = [sp for t, sp in zip(run.t_s, run.setpoints_n, strict=True) if t > sim.outage[0] + 1]
    assert late and all(np.array_equal(sp, held) for sp in late)
    run = run_in_process(sim, loop, 5.0)  # frames return
    assert any(d.action != "outage" for d in run.decisions)


def test_events_carry_estimate_and_decisions(mem, truth, model) -> None:
    sch = schedule_from_tables(CLASSES["authority"], name="authority")
    sim = FilmSim(mem, sch, SensorConfig(seed=1), truth=truth)
    got = []
    loop = _loop(model)
    loop.emit = lambda *ev: got.append(ev)
    run_in_process(sim, loop, 5.0)
    kinds = {e[0] for e in got}
    assert {"flatness_estimate", "flatness_decision"} <= kinds
    est = next(e for e in got if e[0] == "flatness_estimate")[3]
    assert len(est["authority"]) == 20 and "basis_k" in est


def test_rejects_stale_and_bad_frames(mem, truth, model) -> None:
    sensor = MembraneSensor(mem, SensorConfig(seed=0))
    s = truth.stress(np.full(20, 5.0), np.ones(20), schedule_from_tables([]).thermal_at(0))
    fr = sensor.frame(20.0, s, np.full(20, 5.0))
    loop = _loop(model)
    assert loop.on_frame(fr, np.full(20, 5.0), 20.5).action != "reject"
    assert loop.on_frame(fr, np.full(20, 5.0), 20.6).action == "reject"  # repeated seq
    old = sensor.frame(1.0, s, np.full(20, 5.0))
    assert loop.on_frame(old, np.full(20, 5.0), 20.7).action == "reject"  # too old
    fr2 = sensor.frame(21.0, s, np.full(20, 5.0))
    bad = np.full(20, 5.0)
    bad[3] = np.nan
    assert loop.on_frame(fr2, bad, 21.1).action == "reject"
    late = sensor.frame(22.0, s, np.full(20, 5.0))  # 5 s old on arrival: still used
    assert loop.on_frame(late, np.full(20, 5.0), 27.0).action != "reject"


# --------------------------------------------------------------------------- sensor, schedule


def test_sensor_reads_elastic_strain_with_noise_latency_and_drops(mem, truth) -> None:
    s = truth.stress(np.full(20, 5.0), np.ones(20), schedule_from_tables([]).thermal_at(0))
    clean = MembraneSensor(mem, SensorConfig(strain_noise=0.0))
    eps = strains_of(clean.frame(0.0, s, np.full(20, 5.0)))
    # uniform 5 N: about sigma = 100 N / (2 m * 25 um) = 2 MPa biaxial
    e_expected = 2e6 * (1 - 0.31) / 3e9 * 1e6
    assert np.allclose(eps[:, :2], e_expected, rtol=0.1)
    noisy = MembraneSensor(mem, SensorConfig(strain_noise=5.0, seed=1))
    diffs = np.concatenate(
        [(strains_of(noisy.frame(0.0, s, np.full(20, 5.0))) - eps).ravel() for _ in range(50)]
    )
    assert 4.0 < diffs.std() < 6.0
    lat = MembraneSensor(mem, SensorConfig(latency_s=0.5, drop_probability=0.3, seed=2))
    got = []
    for k in range(200):
        t = k * 0.1
        if lat.due(t):
            lat.sample(t, s, np.full(20, 5.0))
        for f in lat.poll(t):
            got.append((t, f.t_ns * 1e-9))
    assert all(abs(t - ts - 0.5) < 0.11 for t, ts in got)
    assert 0.15 < lat.dropped / (lat.dropped + len(got) + len(lat._pending)) < 0.45
    raw = wire.encode(lat.frame(0.0, s, np.full(20, 5.0)))
    assert wire.decode_for_key(wire.membrane_sense_key("sim"), raw).grid_n == 8
    d = wire.decode("membrane_sense", raw).to_dict()
    for bad in ({"strains_microstrain": [1.0]}, {"seq": "x"}, {"wrinkle_grid": [2.0] * 64}):
        with pytest.raises(wire.WireError, match="membrane_sense"):
            wire.decode("membrane_sense", json.dumps({**d, **bad}).encode())


def test_schedule_kinds_files_and_errors(tmp_path) -> None:
    sch = parse_schedule_spec(
        "moving-hot-spot,delta_t_k=25,center_m=-0.1:0,velocity_m_per_s=0.01:0;"
        "eclipse,delta_t_k=10,t_on_s=5,rise_s=5,hold_s=5,fall_s=5;authority,set=3,fraction=0.5"
    )
    xs = [sch.thermal_at(t).spots[0][1] for t in np.linspace(0, 200, 401)]
    assert max(xs) <= 0.2 + 1e-12 and min(xs) >= -0.2 - 1e-12  # reflected, stays on the film
    assert xs[20] == pytest.approx(0.0)  # -0.1 + 0.01 * 10
    gains = [sch.thermal_at(t).quadratic_k for t in (0, 7.5, 12, 17.5, 25)]
    assert gains == pytest.approx([0, 5, 10, 5, 0])
    assert sch.authority_at(1.0)[3] == 0.5 and sch.authority_at(1.0).sum() == 19.5
    p = tmp_path / "s.toml"
    p.write_text('name = "x"\n[[event]]\nkind = "hot-spot"\ndelta_t_k = 5.0\ncenter_m = [0, 0]\n')
    assert load_schedule(p).thermal_at(0).spots[0][0] == 5.0
    for bad, match in (
        ('[[event]]\nkind = "warp"\n', "kind"),
        ('[[event]]\nkind = "hot-spot"\n', "delta_t_k"),
        ('[[event]]\nkind = "authority"\nset = 30\nfraction = 0.5\n', "set"),
        ('[[event]]\nkind = "authority"\nset = 3\nfraction = 1.5\n', "fraction"),
        ('[[event]]\nkind = "hot-spot"\ndelta_t_k = 5.0\ncenter_m = [0.4, 0]\n', "center_m"),
        ('[[event]]\nkind = "hot-spot"\ndelta_t_k = nan\n', "finite"),
        ("x = 1\n", "unknown"),
    ):
        p.write_text(bad)
        with pytest.raises(ValueError, match=match):
            load_schedule(p)


def moving_series(mem, truth, model, duration_s: float, seed: int = 1):
    """A hot spot crossing the film at one membrane width (0.5 m) per 10 min: the loop's and
    the oracle's interior CV every 10 s (the oracle re-planned at each sample, told the truth)."""
    sch = schedule_from_tables(
        [
            {
                "kind": "moving-hot-spot",
                "delta_t_k": 25.0,
                "center_m": [-0.2, 0.05],
                "velocity_m_per_s": [0.5 / 600, 0.0],
            }
        ],
        name="moving-hot-spot",
    )
    sim = FilmSim(mem, sch, SensorConfig(seed=seed), truth=truth, seed=seed)
    loop = _loop(model)
    rows = []
    run_in_process(sim, loop, 60.0)  # from the uniform start: the first minute to converge
    while sim.t_s < duration_s - 1e-9:
        run = run_in_process(sim, loop, 10.0)
        _, m_or = _oracle(mem, truth, sch, sim.t_s)
        rows.append((sim.t_s, run.cv[-1], m_or["interior_tension_cv"], run))
    return rows, loop


def test_moving_hot_spot_stays_within_1_3x_of_the_oracle(mem, truth, model) -> None:
    rows, loop = moving_series(mem, truth, model, 240.0)
    ratios = [cv / cv_or for _, cv, cv_or, _ in rows]
    assert max(ratios) <= 1.3, [
        (round(t), round(r, 3)) for (t, *_), r in zip(rows, ratios, strict=True)
    ]
    for *_, run in rows:
        _check_bounds(run, loop)


def test_late_regular_frames_are_no_outage(mem, truth, model) -> None:
    """A slow sensor: frames every 2.5 s, each arriving 1.5 s after its sample time. The
    outage hold counts from the last arrival, so it never fires while frames keep coming;
    when they stop it fires ``outage_s`` after the last one arrived."""
    sensor = MembraneSensor(mem, SensorConfig(seed=0))
    s = truth.stress(np.full(20, 5.0), np.ones(20), schedule_from_tables([]).thermal_at(0))
    loop = _loop(model)
    t, actions = 0.0, []
    for k in range(8):
        sample_s = 10.0 + 2.5 * k
        while t < sample_s + 1.5:
            d = loop.tick(t)
            actions += [d.action] if d is not None else []
            t = round(t + 0.1, 6)
        actions.append(loop.on_frame(sensor.frame(sample_s, s, np.full(20, 5.0)),
                                     np.full(20, 5.0), t).action)  # fmt: skip
    assert "outage" not in actions, actions
    last_rx = t
    while t < last_rx + loop.cfg.outage_s + 0.5:
        d = loop.tick(t)
        if d is not None:
            assert d.action == "outage" and t - last_rx > loop.cfg.outage_s
            break
        t = round(t + 0.1, 6)
    else:
        pytest.fail("no outage after the frames stopped")
