"""`sma-sim fleet` publishes membrane sensor frames (and keeps the truth on its own key)."""

from __future__ import annotations

import json
import signal
import threading
import time

import numpy as np
import pytest
from conftest import wait_for

from contract import wire
from contract.session import open_session
from sim.membrane_sensor import points_of, strains_of

pytestmark = [pytest.mark.processes, pytest.mark.slow]

FLEET = "fleetsense"
N = 8


def test_fleet_publishes_sensor_frames_under_a_moving_schedule(procs, zenoh_router) -> None:
    ep = zenoh_router
    lock = threading.Lock()
    frames: list[tuple[int, dict]] = []
    states: list[wire.MembraneState] = []

    def on_sense(smp):
        with lock:
            frames.append((time.time_ns(), smp.payload.to_bytes()))

    def on_state(smp):
        states.append(wire.decode_for_key(str(smp.key_expr), smp.payload.to_bytes()))

    with open_session([ep], mode="client") as s:
        s.declare_subscriber(wire.membrane_sense_key(FLEET), on_sense)
        s.declare_subscriber(wire.membrane_state_key(FLEET), on_state)
        fleet = procs.start(
            "sma-sim", "fleet", "--fleet", FLEET, "--sets", str(N), "--connect", ep,
            "--mesh-div", "30", "--membrane-hz", "2", "--sensor-latency-s", "0.3",
            "--disturbance-schedule",
            "moving-hot-spot,delta_t_k=30,center_m=-0.15:0,velocity_m_per_s=0.03:0",
            "--json", name="fleet",
        )  # fmt: skip
        wait_for(lambda: len(frames) >= 4, 120, "4 sensor frames")
        wait_for(lambda: len(states) >= 1, 30, "a MembraneState")
        assert procs.stop(fleet, signal.SIGTERM) == 0
    with lock:
        got = list(frames)
    msgs = []
    for rx_ns, raw in got:
        # only measurements: no stress field, no disturbance, no tensions
        assert set(json.loads(raw)) == {
            "schema", "fleet", "seq", "t_ns", "points_m", "strains_microstrain", "grid_n",
            "wrinkle_grid", "side_m",
        }  # fmt: skip
        m = wire.decode("membrane_sense", raw)
        assert m.fleet == FLEET and len(points_of(m)) == 25
        assert rx_ns - m.t_ns >= 0.2e9  # delivered after its latency
        assert abs(m.t_ns - time.time_ns()) < 300e9  # epoch nanoseconds
        msgs.append(m)
    seqs = [m.seq for m in msgs]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    # the hot spot moves (0.03 m/s): the strains change by far more than the 2 microstrain noise
    change = np.abs(strains_of(msgs[-1]) - strains_of(msgs[0])).max()
    assert change > 20.0, change
    out = procs.log(fleet)
    counters = json.loads(next(ln for ln in out.splitlines() if ln.startswith("{")))
    assert counters["sense_sent"] >= 4
