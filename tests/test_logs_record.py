"""Recording real zenoh traffic between real processes: counts, validity, crash recovery."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import BIN, wait_for

from contract import wire
from logs.cli import main as cli
from logs.reader import iter_messages, summarize
from logs.recorder import Recorder, RecorderConfig, split_name

RERUN = BIN / "rerun"


def _publisher(procs, endpoint: str, *args: str) -> subprocess.Popen:
    return procs.start(
        sys.executable,
        "-m",
        "logs.synth",
        "publish",
        "--connect",
        endpoint,
        *args,
        name=f"pub-{len(procs.procs)}",
    )


def _published(procs, p: subprocess.Popen) -> dict:
    p.wait(timeout=60)
    lines = [ln for ln in procs.log(p).splitlines() if ln.startswith("{")]
    assert p.returncode == 0 and lines, procs.log(p)
    return json.loads(lines[-1])


def _start_recorder(procs, endpoint: str, out: Path, *extra: str) -> subprocess.Popen:
    rec = procs.start(
        "sma-logs",
        "record",
        "-o",
        str(out),
        "--fleet",
        "demo",
        "--connect",
        endpoint,
        *extra,
        name=f"rec-{len(procs.procs)}",
    )
    wait_for(
        lambda: "recording" in procs.log(rec) or rec.poll() is not None,
        30,
        "the recorder to subscribe",
    )
    assert rec.poll() is None, procs.log(rec)
    return rec


@pytest.mark.processes
@pytest.mark.slow
def test_record_fleet_run_counts_match_and_rerun_mcap_check_passes(
    procs, zenoh_router, tmp_path
) -> None:
    plan = tmp_path / "plan.toml"
    plan.write_text('name = "demo"\nrate_hz = 10\nsets = 20\n')
    out = tmp_path / "run.mcap"
    rec = _start_recorder(procs, zenoh_router, out, "--plan", str(plan))
    pub = _publisher(procs, zenoh_router, "--sets", "20", "--rate-hz", "100", "--duration", "2")
    sent = _published(procs, pub)
    time.sleep(0.5)
    assert procs.stop(rec, signal.SIGINT, timeout_s=20) == 0, procs.log(rec)
    s = summarize(out)
    assert s.closed_cleanly and not s.truncated
    got = {}
    for c in s.channels.values():
        got[c.topic] = got.get(c.topic, 0) + c.count
    assert got == sent["per_key"]  # every published message, per key, nothing else
    assert sent["published"] == s.message_count >= 20 * 200
    assert all(
        c.schema_name.startswith("sma.") and c.message_encoding == "json"
        for c in s.channels.values()
    )
    assert [a.name for a in s.attachments] == ["config/plan.toml"]
    stats = s.recorder_stats()
    assert stats and stats["written"] == s.message_count and stats["invalid"] == 0
    # publish_time is the sender's t_ns, log_time the receive time (after it)
    m = next(m for m in iter_messages(out) if m.msg_type == "state")
    assert m.publish_time == json.loads(m.data)["t_ns"] <= m.log_time
    chk = subprocess.run(
        [str(RERUN), "mcap", "check", str(out)], capture_output=True, text=True, timeout=120
    )
    assert chk.returncode == 0, chk.stdout + chk.stderr
    assert "sma/demo/set/19/state" in chk.stdout
    info = CliRunner().invoke(cli, ["info", str(out), "--json"])
    assert info.exit_code == 0 and json.loads(info.output)["closed_cleanly"] is True


@pytest.mark.processes
@pytest.mark.slow
def test_sigkill_recorder_loses_at_most_a_second_and_recover_rebuilds(
    procs, zenoh_router, tmp_path
) -> None:
    out = tmp_path / "crash.mcap"
    rec = _start_recorder(procs, zenoh_router, out)
    pub = _publisher(procs, zenoh_router, "--sets", "10", "--rate-hz", "100", "--duration", "4")
    wait_for(lambda: out.stat().st_size > 50_000, 30, "the recorder to flush data")
    time.sleep(1.0)
    t_kill = time.time_ns()
    os.kill(rec.pid, signal.SIGKILL)
    rec.wait(timeout=10)
    _published(procs, pub)
    r = CliRunner().invoke(cli, ["info", str(out)])
    assert r.exit_code == 3 and "closed cleanly: no" in r.output, r.output
    fixed = tmp_path / "fixed.mcap"
    r = CliRunner().invoke(cli, ["recover", str(out), str(fixed)])
    assert r.exit_code == 0, r.output
    s = summarize(fixed)
    assert s.closed_cleanly
    have = {
        (m.topic, json.loads(m.data)["seq"]) for m in iter_messages(fixed) if m.msg_type == "state"
    }
    # every state message sent more than 1 s before the kill is in the recovered file
    lost = []
    for sid in range(10):
        key = wire.state_key("demo", sid)
        seqs = sorted(q for k, q in have if k == key)
        assert seqs and seqs == list(range(len(seqs))), key  # no holes
    t0 = min(m.publish_time for m in iter_messages(fixed) if m.msg_type == "state")
    for sid in range(10):
        key = wire.state_key("demo", sid)
        n_have = sum(1 for k, _ in have if k == key)
        # message seq k was sent at about t0 + k * 10 ms
        n_due = int((t_kill - 1_000_000_000 - t0) / 10_000_000)
        if n_have < n_due:
            lost.append((key, n_due - n_have))
    assert not lost, lost
    assert len(have) < 10 * 400  # the kill did cut the recording
    chk = subprocess.run(
        [str(RERUN), "mcap", "check", str(fixed)], capture_output=True, text=True, timeout=120
    )
    assert chk.returncode == 0, chk.stdout + chk.stderr


def test_invalid_payloads_and_unknown_keys_are_recorded_raw_and_counted(tmp_path) -> None:
    out = tmp_path / "raw.mcap"
    r = Recorder(RecorderConfig(output=out, query_models=False))
    r.start()
    good = wire.encode(wire.Event(fleet="demo", set_id=1, seq=0, t_ns=5, kind="info", message="hi"))
    r.enqueue(wire.event_key("demo", 1), good)
    r.enqueue(wire.event_key("demo", 1), b"{not json")
    r.enqueue(wire.event_key("demo", 2), good)  # set id does not match the key
    r.enqueue(wire.state_key("demo", 1), good)  # wrong schema for the key
    r.enqueue("sma/demo/something/else", b"\x00\x01")
    st = r.stop()
    assert (st.written, st.invalid, st.unknown_key) == (5, 3, 1)
    s = summarize(out)
    assert s.message_count == 5
    raw = {(c.topic, c.metadata.get("sma.raw")): c.count for c in s.channels.values() if c.raw}
    assert raw == {
        (wire.event_key("demo", 1), "invalid"): 1,
        (wire.event_key("demo", 2), "invalid"): 1,
        (wire.state_key("demo", 1), "invalid"): 1,
        ("sma/demo/something/else", "unknown_key"): 1,
    }
    good_ch = [c for c in s.channels.values() if not c.raw]
    assert len(good_ch) == 1 and good_ch[0].count == 1 and good_ch[0].schema_name == "sma.event/1"
    m = next(m for m in iter_messages(out) if m.msg_type == "event")
    assert m.publish_time == 5 and m.data == good


def test_split_size_rotates_files_each_self_contained(tmp_path) -> None:
    att = tmp_path / "fleet.toml"
    att.write_text('fleet = "demo"\n')
    out = tmp_path / "big.mcap"
    r = Recorder(
        RecorderConfig(
            output=out,
            query_models=False,
            split_size_mb=0.05,
            flush_period_s=0.05,
            attachments=[att],
        )
    )
    r.start()
    from logs import synth

    _, pays = synth.state_payloads(synth.SynthConfig(sets=1, duration_s=20), 0)
    for i, p in enumerate(pays):
        r.enqueue(wire.state_key("demo", 0), p)
        if i % 200 == 0:
            time.sleep(0.06)
    st = r.stop()
    assert len(st.files) >= 2 and st.files[0] == str(split_name(out, 0))
    total = 0
    for f in st.files:
        s = summarize(f)
        assert s.closed_cleanly and [a.name for a in s.attachments] == ["config/fleet.toml"]
        total += s.message_count
    assert total == len(pays) == st.written
