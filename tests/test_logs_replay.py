"""Replay keeps the recorded timing (at rate 1 and 4) and never republishes command keys."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_for

from contract import wire
from contract.session import open_session
from logs.reader import RawMessage, iter_messages
from logs.recorder import Recorder, RecorderConfig
from logs.replay import ReplayConfig, remap, replay


def _recording(path: Path, duration_s: float = 4.0, rate_hz: float = 50.0) -> int:
    """Two sets' State at an irregular pace, plus setpoints and commands that must not leave."""
    rec = Recorder(RecorderConfig(output=path, query_models=False))
    rec._open_next()
    rng = np.random.default_rng(3)
    t0 = 1_700_000_000_000_000_000
    n = int(duration_s * rate_hz)
    ts = t0 + np.sort(rng.uniform(0, duration_s * 1e9, n)).astype(np.int64)
    for i, t in enumerate(ts.tolist()):
        sid = i % 2
        st = wire.State(
            fleet="demo",
            set_id=sid,
            seq=i,
            t_ns=t,
            mode="active",
            setpoint_n=6.0,
            tension_n=6.0 + 0.01 * i,
            voltage_v=3.0,
        )
        rec._write_one(t, wire.state_key("demo", sid), wire.encode(st))
        if i % 20 == 0:
            sp = wire.Setpoint(fleet="demo", set_id=sid, seq=i, t_ns=t, tension_n=7.0)
            rec._write_one(t, wire.setpoint_key("demo", sid), wire.encode(sp))
            cmd = wire.Command(fleet="demo", set_id=sid, seq=i, t_ns=t, cmd="arm")
            rec._write_one(t, wire.cmd_key("demo", sid), wire.encode(cmd))
    rec._file.finish(None)
    return n


@pytest.mark.processes
@pytest.mark.slow
@pytest.mark.parametrize("rate", [1.0, 4.0])
def test_replay_timing_within_5_percent_and_commands_withheld(
    procs, zenoh_router, tmp_path, rate
) -> None:
    path = tmp_path / "rec.mcap"
    n = _recording(path)
    orig = {
        json.loads(m.data)["seq"]: m.log_time for m in iter_messages(path) if m.msg_type == "state"
    }
    got: list[tuple[int, str, bytes]] = []
    with open_session([zenoh_router], mode="client") as s:
        sub = s.declare_subscriber(
            "sma/**",
            lambda x: got.append((time.perf_counter_ns(), str(x.key_expr), x.payload.to_bytes())),
        )
        p = procs.start(
            "sma-logs",
            "replay",
            str(path),
            "--rate",
            str(rate),
            "--connect",
            zenoh_router,
            name=f"replay-{rate}",
        )
        p.wait(timeout=60)
        assert p.returncode == 0, procs.log(p)
        wait_for(lambda: len(got) >= n, 10, "all replayed messages")
        time.sleep(0.2)
        sub.undeclare()
    keys = {k for _, k, _ in got}
    assert keys == {wire.state_key("demo", 0), wire.state_key("demo", 1)}  # no setpoint/cmd
    assert len(got) == n
    assert "withheld" in procs.log(p)
    seqs = [json.loads(pl)["seq"] for _, _, pl in got]
    recv = np.array([t for t, _, _ in got], dtype=np.int64)
    want = np.array([orig[q] for q in seqs], dtype=np.int64)
    d_recv = (recv - recv[0]) / 1e9
    d_want = (want - want[0]) / 1e9 / rate
    span = d_want[-1]
    assert abs(d_recv[-1] - span) <= 0.05 * span, (d_recv[-1], span)
    # every message on time within 5 % of the whole span (scheduling noise included)
    assert np.max(np.abs(d_recv - d_want)) <= 0.05 * span


def test_replay_filters_windows_keys_and_remaps_the_fleet() -> None:
    msgs = []
    for i in range(10):
        st = wire.State(
            fleet="demo",
            set_id=i % 2,
            seq=i,
            t_ns=i * 10_000_000,
            mode="active",
            setpoint_n=6.0,
            tension_n=6.0,
            voltage_v=1.0,
        )
        key = wire.state_key("demo", i % 2)
        msgs.append(RawMessage(key, 1, "state", i * 10_000_000, st.t_ns, i, wire.encode(st)))
        sp = wire.Setpoint(fleet="demo", set_id=0, seq=i, t_ns=i, tension_n=5.0)
        msgs.append(
            RawMessage(
                wire.setpoint_key("demo", 0), 2, "setpoint", i * 10_000_000, i, i, wire.encode(sp)
            )
        )
    out: list[tuple[str, bytes]] = []
    st = replay(
        msgs,
        lambda k, p: out.append((k, p)),
        ReplayConfig(
            rate=100.0,
            start_s=0.02,
            end_s=0.07,
            keys=["sma/demo/set/1/**", "sma/demo/set/0/setpoint"],
            prefix="sma/replay",
        ),
    )
    assert st.blocked_commands == 6  # setpoints in the window: withheld
    assert [k for k, _ in out] == ["sma/replay/set/1/state"] * 3
    for k, p in out:
        m = wire.decode_for_key(k, p)  # valid on the wire under the new fleet name
        assert m.fleet == "replay" and m.seq in (3, 5, 7)
    out.clear()
    st = replay(
        msgs,
        lambda k, p: out.append((k, p)),
        ReplayConfig(rate=1000.0, allow_commands=True, loop=True, max_loops=2),
    )
    assert st.loops == 2 and len(out) == 40 and st.blocked_commands == 0
    assert remap("sma/demo/membrane/state", b"{}", "lab/x") == ("lab/x/membrane/state", b"{}")
    with pytest.raises(ValueError):
        ReplayConfig(rate=0).validate()
