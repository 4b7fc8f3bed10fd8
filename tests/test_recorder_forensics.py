"""The recording keeps the forensics (issue 16): payloads an agent would reject go to their
key's invalid channel with the reason, never the typed channel; liveliness changes (with
supervisor instance ids) are recorded. Real zenoh through the test router."""

from __future__ import annotations

import json
import time

from conftest import wait_for

from contract import wire
from contract.session import open_session
from logs.reader import iter_messages, summarize
from logs.recorder import Recorder, RecorderConfig


def test_rejected_payloads_get_their_own_channel_with_the_reason(tmp_path) -> None:
    out = tmp_path / "f.mcap"
    r = Recorder(RecorderConfig(output=out, fleet="demo", query_models=False))
    r.start()
    key = wire.setpoint_key("demo", 0)
    good = wire.encode(wire.Setpoint(fleet="demo", set_id=0, seq=1, t_ns=5, tension_n=4.0))
    # schema, t_ns, set id and fleet right: the old shallow check let these through
    nan = good.replace(b'"tension_n":4.0', b'"tension_n":NaN')
    high = good.replace(b'"tension_n":4.0', b'"tension_n":1e9')
    extra = good.replace(b'"plan_t_ns"', b'"x":1,"plan_t_ns"')
    for p in (good, nan, high, extra):
        r.enqueue(key, p)
    st = r.stop()
    assert st.invalid == 3
    s = summarize(out)
    typed = [c for c in s.channels.values() if c.topic == key and not c.raw]
    assert len(typed) == 1 and typed[0].count == 1  # only the valid one
    bad = [c for c in s.channels.values() if c.topic == key and c.raw]
    assert sum(c.count for c in bad) == 3
    reasons = {c.metadata.get("sma.reason") for c in bad}
    assert all(reasons) and len(reasons) == 3, reasons


def test_liveliness_changes_and_supervisor_ids_are_recorded(zenoh_router, tmp_path) -> None:
    out = tmp_path / "live.mcap"
    r = Recorder(RecorderConfig(output=out, fleet="demo", query_models=False))
    r.start()
    with (
        open_session([zenoh_router], mode="client") as rs,
        open_session([zenoh_router], mode="client") as sup,
    ):
        subs = r.subscribe(rs)
        time.sleep(0.3)
        tok = sup.liveliness().declare_token(wire.supervisor_alive_key("demo", "abcdef0123456789"))
        time.sleep(0.5)
        tok.undeclare()
        wait_for(lambda: r.stats.received >= 2 or len(r._q) >= 2, 5, "token put + delete")
        time.sleep(0.5)
        for s_ in subs:
            s_.undeclare()
    r.stop()
    msgs = [m for m in iter_messages(out) if "/alive/" in m.topic]
    changes = [json.loads(m.data) for m in msgs]
    assert [c["alive"] for c in changes] == [True, False], changes
    assert all(c["supervisor_id"] == "abcdef0123456789" for c in changes)
    s = summarize(out)
    (ch,) = [c for c in s.channels.values() if "/alive/" in c.topic]
    assert ch.metadata.get("sma.raw") == "liveliness"
