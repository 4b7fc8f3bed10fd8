"""Bad recordings get one clear error line and a nonzero exit, never a traceback."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner
from mcap.writer import Writer

from logs import synth
from logs.cli import main as cli


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    good = d / "good.mcap"
    synth.write_mcap(good, synth.SynthConfig(sets=2, duration_s=3), chunk_size=16_000)
    out = {"good": good}
    (d / "text.mcap").write_text("hello, not a recording\n")
    out["not_mcap"] = d / "text.mcap"
    (d / "empty.mcap").write_bytes(b"")
    out["empty"] = d / "empty.mcap"
    data = good.read_bytes()
    (d / "cut.mcap").write_bytes(data[: len(data) // 2])
    out["truncated"] = d / "cut.mcap"
    with open(d / "ros.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(name="geometry_msgs/Twist", encoding="ros2msg", data=b"x")
        cid = w.register_channel(topic="/cmd_vel", message_encoding="cdr", schema_id=sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"\x00" * 8)
        w.finish()
    out["unknown_schema"] = d / "ros.mcap"
    with open(d / "v2.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema(name="sma.state/2", encoding="jsonschema", data=b"{}")
        cid = w.register_channel(
            topic="sma/demo/set/0/state", message_encoding="json", schema_id=sid
        )
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()
    out["future_schema"] = d / "v2.mcap"
    out["missing"] = d / "nope.mcap"
    return out


COMMANDS = [
    ["info"],
    ["view", "--save", "{tmp}/x.rrd"],
    ["report"],
    ["report", "--json"],
    ["export", "--csv", "{tmp}/csv"],
    ["replay", "--connect", "tcp/127.0.0.1:1"],
]
EXPECT = {
    "not_mcap": "not an MCAP file",
    "empty": "file is empty",
    "missing": "no such file",
    "truncated": "not closed cleanly",
    "unknown_schema": "no channel with a known schema",
    "future_schema": "no channel with a known schema",
}


# combinations that are not errors by design: `info` summarises truncated files and foreign
# schemas (tested below), and `replay` republishes any channel
NOT_ERRORS = {
    ("info", "truncated"), ("info", "unknown_schema"), ("info", "future_schema"),
    ("replay", "unknown_schema"), ("replay", "future_schema"),
}  # fmt: skip
CASES = [
    pytest.param(kind, cmd, id=f"{cmd[0]}{'-json' if '--json' in cmd else ''}-{kind}")
    for cmd in COMMANDS
    for kind in sorted(EXPECT)
    if (cmd[0], kind) not in NOT_ERRORS
]


@pytest.mark.parametrize(("kind", "cmd"), CASES)
def test_bad_file_clear_error_nonzero_exit(files, kind, cmd, tmp_path) -> None:
    args = [cmd[0], str(files[kind]), *[a.format(tmp=tmp_path) for a in cmd[1:]]]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code != 0, r.output
    assert isinstance(r.exception, SystemExit), r.exception  # no traceback, a clean exit
    assert "Traceback" not in r.output
    assert r.output.startswith("error: ") and EXPECT[kind] in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1


def test_info_reports_truncated_with_exit_3_and_unknown_schemas(files) -> None:
    r = CliRunner().invoke(cli, ["info", "--json", str(files["truncated"])])
    assert r.exit_code == 3
    d = json.loads(r.output)
    assert d["closed_cleanly"] is False and d["messages"] > 0 and "cut" in d["problem"]
    r = CliRunner().invoke(cli, ["info", "--json", str(files["unknown_schema"])])
    assert r.exit_code == 0
    d = json.loads(r.output)
    assert d["channels"][0]["schema"] == "geometry_msgs/Twist" and d["channels"][0]["count"] == 1


def test_recover_rejects_non_mcap_and_keeps_a_clean_file_whole(files, tmp_path) -> None:
    r = CliRunner().invoke(cli, ["recover", str(files["not_mcap"]), str(tmp_path / "o.mcap")])
    assert r.exit_code != 0 and "not an MCAP file" in r.output
    r = CliRunner().invoke(cli, ["recover", str(files["good"]), str(tmp_path / "g.mcap")])
    assert r.exit_code == 0, r.output
    a = json.loads(CliRunner().invoke(cli, ["info", "--json", str(files["good"])]).output)
    b = json.loads(CliRunner().invoke(cli, ["info", "--json", str(tmp_path / "g.mcap")]).output)
    assert a["messages"] == b["messages"]
    strip = [{k: v for k, v in c.items() if k != "id"} for c in a["channels"]]
    assert strip == [{k: v for k, v in c.items() if k != "id"} for c in b["channels"]]
