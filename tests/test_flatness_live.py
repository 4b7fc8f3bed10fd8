"""A flatness-feedback phase end to end over zenoh: sensor frames in, setpoints and events out.

Eight fake agents on a small 8-set film (two sets per edge); the test plays the simulator: it
publishes MembraneSense frames sampled from the true film (a hot spot the runner is not told)
for the tensions the agents report.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest
from supervisor_fake_agent import FakeAgent

from contract import wire
from contract.session import ZenohSettings
from sim.disturbance import schedule_from_tables
from sim.disturbance_film import FilmTruth
from sim.membrane import Membrane, MembraneConfig
from sim.membrane_sensor import MembraneSensor, SensorConfig
from supervisor import flatness_live
from supervisor.client import SupervisorClient
from supervisor.flatness_feedback import FeedbackModel
from supervisor.plan import load_plan
from supervisor.runner import EXIT_COMPLETED, PlanRunner

pytestmark = [pytest.mark.processes]

FLEET = "fbk"
PLAN = """\
name = "fb"
rate_hz = 20
sets = 8
initial_tension_n = 4.0
[limits]
tension_min_n = 0.5
tension_max_n = 8.0
slew_n_per_s = 5.0
[[phase]]
name = "hold"
kind = "uniform"
duration_s = 1.0
tension_n = 4.0
[[phase]]
name = "feedback"
kind = "flatness-feedback"
duration_s = 8.0
min_tension_n = 2.0
max_tension_n = 6.0
mean_tension_n = 4.0
max_step_n = 0.4
[[phase]]
name = "after"
kind = "uniform"
duration_s = 1.0
tension_n = 4.0
"""


@pytest.fixture(scope="module")
def small_film() -> Membrane:
    return Membrane(MembraneConfig(sets_per_edge=2, mesh_div=24, clamp_width_m=0.2))


def test_feedback_phase_streams_the_loops_setpoints(zenoh_router, tmp_path: Path, small_film):
    mem = small_film
    model = FeedbackModel(mem, cache_dir=None)
    truth = FilmTruth(mem)
    sch = schedule_from_tables(
        [{"kind": "hot-spot", "delta_t_k": 10.0, "center_m": [0.1, 0.0], "radius_m": 0.08}],
        n_sets=8,
    )
    field = sch.thermal_at(0.0)
    sensor = MembraneSensor(mem, SensorConfig(seed=0), fleet=FLEET)
    agents = [FakeAgent(zenoh_router, FLEET, i) for i in range(8)]
    client = SupervisorClient(FLEET, range(8), ZenohSettings(mode="client", connect=[zenoh_router]))
    events: list[wire.SupervisorEvent] = []
    built: list[flatness_live.LiveFlatness] = []
    stop = threading.Event()

    def simulator() -> None:  # the film: frames at 2 Hz for what the agents hold
        pub = client.session.declare_publisher(wire.membrane_sense_key(FLEET))
        while not stop.wait(0.5):
            t = np.array([a.tension_n for a in agents])
            s = truth.stress(t, np.ones(8), field)
            pub.put(wire.encode(sensor.frame(0.0, s, t, t0_ns=time.time_ns())))
            pub.put(b"\x00not a frame")  # bad input is counted, never a crash

    def factory(runner, phase):
        lf = flatness_live.for_phase(runner, phase)
        built.append(lf)
        return lf

    real_default = flatness_live.default_model
    flatness_live.default_model = lambda: model
    sim = threading.Thread(target=simulator, daemon=True)
    try:
        sub = client.session.declare_subscriber(
            wire.supervisor_event_key(FLEET),
            lambda s: events.append(wire.decode("supervisor_event", s.payload.to_bytes())),
        )
        sim.start()
        plan = load_plan(_write(tmp_path, PLAN))
        res = PlanRunner(plan, client, start_timeout_s=10, flatness_feedback=factory).run()
        sub.undeclare()
    finally:
        stop.set()
        sim.join(timeout=2)
        flatness_live.default_model = real_default
        client.close()
        for a in agents:
            a.close()
    assert res.completed and res.exit_code == EXIT_COMPLETED, res.reason
    assert len(built) == 1
    lf = built[0]
    assert lf.error is None
    assert lf.frames >= 5 and lf.bad_frames >= 5
    assert lf._stop.is_set()  # closed when the phase ended
    kinds = [e.kind for e in events]
    assert "flatness_estimate" in kinds and "flatness_decision" in kinds
    decisions = [e.detail for e in events if e.kind == "flatness_decision"]
    assert any(d["action"] == "replan" for d in decisions), [
        (d["action"], d["reason"], d["predicted_cv"]) for d in decisions
    ]
    # the loop moved the setpoints off uniform, within its range, the step bound per frame
    sps = np.array([d["setpoints_n"] for d in decisions])
    assert sps.min() >= 2.0 - 1e-9 and sps.max() <= 6.0 + 1e-9
    assert np.abs(np.diff(sps, axis=0)).max() <= 0.4 + 1e-6
    assert np.ptp(sps[-1]) > 0.1


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "plan.toml"
    p.write_text(text)
    return p


def test_run_flatness_feedback_option_converts_told_phases(tmp_path: Path) -> None:
    from supervisor.flatness_live import feedback_plan

    p = tmp_path / "p.toml"
    p.write_text(
        PLAN.replace(
            'kind = "flatness-feedback"', 'kind = "flatness"\ndisturbance = "hot-spot"'
        ).replace("max_step_n = 0.4\n", "")
        + '[[phase]]\nname = "dead"\nkind = "flatness"\nduration_s = 1.0\n'
        'disturbance = "dead-set:3"\n'
    )
    plan = load_plan(p)
    assert [ph.kind for ph in plan.phases][1] == "flatness"
    plan = feedback_plan(plan)
    ph = plan.phases[1]
    assert ph.kind == "flatness-feedback" and "disturbance" not in ph.params
    assert ph.params["mean_tension_n"] == 4.0 and plan.flatness_limits(ph).tension_max_n == 6.0
    assert plan.phases[3].kind == "flatness"  # a lost set stays a told contingency
    assert plan.unresolved_flatness() == [plan.phases[3]]
