"""Agent configuration: TOML layouts, errors that name the file and the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from actuator_agent.runtime.config import AgentConfig, ConfigError, load_agent_config

AGENT_FILE = """
fleet = "lab"
set_id = 7
rate_hz = 200
tension_min_n = 0.5
tension_max_n = 12.0
controller = "ff+pi-p3"
model = "models/set7.json"
gains = { kp_v_per_n = 0.9, ki_v_per_ns = 0.4 }
limits = { u_max_v = 6.5 }
[daq]
backend = "nidaqmx"
ao_channel = "Dev3/ao1"
ai_channel = "Dev3/ai1"
calib_offset_v = 0.3
calib_n_per_v = 2.1
hardware_timed = true
[watchdog]
setpoint_timeout_s = 0.5
[zenoh]
mode = "client"
connect = ["tcp/127.0.0.1:7000"]
lease_ms = 1000
"""

FLEET_FILE = """
fleet = "demo"
[zenoh]
connect = ["tcp/127.0.0.1:7447"]
insecure = true
[[set]]
id = 0
daq = "sim"
[[set]]
id = 4
daq = "nidaqmx"
ao = "Dev1/ao4"
ai = "Dev1/ai4"
calib_offset_v = 0.2
calib_n_per_v = 1.9
controller = "pi"
gains = { kp_v_per_n = 1.1 }
host = "lab-pc-2"
"""


def test_agent_file(tmp_path):
    p = tmp_path / "agent.toml"
    p.write_text(AGENT_FILE)
    c = load_agent_config(p)
    assert (c.fleet, c.set_id, c.rate_hz) == ("lab", 7, 200.0)
    assert c.daq.backend == "nidaqmx" and c.daq.ao_channel == "Dev3/ao1"
    assert c.daq.hardware_timed and c.daq.calib_n_per_v == 2.1
    assert c.daq.fleet == "lab" and c.daq.set_id == 7  # propagated to the channel config
    assert c.gains == {"kp_v_per_n": 0.9, "ki_v_per_ns": 0.4} and c.limits == {"u_max_v": 6.5}
    assert c.watchdog.setpoint_timeout_s == 0.5 and c.zenoh.connect == ["tcp/127.0.0.1:7000"]


def test_fleet_file_picks_the_set(tmp_path):
    p = tmp_path / "fleet.toml"
    p.write_text(FLEET_FILE)
    c = load_agent_config(p, set_id=4)
    assert c.fleet == "demo" and c.set_id == 4 and c.controller == "pi"
    assert c.daq.backend == "nidaqmx" and c.daq.ai_channel == "Dev1/ai4"
    assert c.daq.calib_offset_v == 0.2 and c.gains == {"kp_v_per_n": 1.1}
    with pytest.raises(ConfigError, match=r"fleet\.toml: set: no \[\[set\]\] entry with id = 9"):
        load_agent_config(p, set_id=9)


def test_launcher_generated_file_loads(tmp_path):
    from supervisor.fleet_config import minimal_fleet
    from supervisor.launcher import agent_file_text

    fl = minimal_fleet("gen", 2, ["tcp/127.0.0.1:7447"])
    p = tmp_path / "a.toml"
    p.write_text(agent_file_text(fl, fl.sets[1], ["tcp/127.0.0.1:7447"]))
    c = load_agent_config(p)
    assert c.fleet == "gen" and c.set_id == 1


@pytest.mark.parametrize(
    ("text", "key"),
    [
        ("rate_hz = 'fast'", "rate_hz: must be a number"),
        ("rate_hz = 5000", "rate_hz: must be in (0, 1000]"),
        ("bogus = 1", "bogus: unknown key"),
        ("[daq]\nbackend = 'labjack'", "daq: daq backend 'labjack' unknown"),
        ("[daq]\nwat = 1", "daq.wat: unknown key"),
        ("[watchdog]\nsetpoint_timeout_s = 0.0", "watchdog.setpoint_timeout_s"),
        ("controller = 'magic'", "controller: must be one of"),
        ("gains = { kp_v_per_n = 'x' }", "gains.kp_v_per_n: must be a finite number"),
        ("fleet = 'bad fleet!'", "fleet:"),
        ("set_id = 5000", "set_id"),
        ("tension_min_n = 10.0\ntension_max_n = 5.0", "tension_min_n/tension_max_n"),
        ("[zenoh]\nmode = 'mesh'", "zenoh:"),
        ("daq = 3", "daq: must be a table"),
        ("this is not toml", "not valid TOML"),
    ],
)
def test_errors_name_file_and_key(tmp_path, text, key):
    p = tmp_path / "bad.toml"
    p.write_text(text + "\n")
    with pytest.raises(ConfigError) as ei:
        load_agent_config(p)
    assert str(ei.value).startswith(str(p)) and key in str(ei.value)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_agent_config(tmp_path / "nope.toml")


def test_defaults_validate():
    c = AgentConfig()
    c.validate()
    assert c.zenoh.mode == "client" and c.rate_hz == 100.0


def test_fleet_file_defaults_state_rate_limits_and_realtime_reach_the_agent(tmp_path):
    """`sma-agent run --config fleet.toml` reads a set as the supervisor does: [defaults]
    apply, state_rate_hz becomes the State decimation, the limits table's tension range and
    setpoint watchdog are split out of the output-stage limits."""
    p = tmp_path / "fleet.toml"
    p.write_text(
        'fleet = "lab"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7000"]\ninsecure = true\n'
        '[defaults]\ndaq = "sim"\ncontroller = "pi"\nrate_hz = 100\nstate_rate_hz = 20\n'
        "realtime = true\n"
        "limits = { u_max_v = 6.5, tension_min_n = 0.5, tension_max_n = 11.0, "
        "setpoint_timeout_s = 0.7 }\n"
        "[[set]]\nid = 0\n[[set]]\nid = 1\nrealtime = false\nstate_rate_hz = 100\n"
    )
    c0 = load_agent_config(p, set_id=0)
    assert (c0.daq.backend, c0.controller, c0.realtime, c0.state_every) == ("sim", "pi", True, 5)
    assert c0.limits == {"u_max_v": 6.5}
    assert (c0.tension_min_n, c0.tension_max_n) == (0.5, 11.0)
    assert c0.watchdog.setpoint_timeout_s == 0.7
    c1 = load_agent_config(p, set_id=1)
    assert (c1.realtime, c1.state_every) == (False, 1)
    p.write_text(p.read_text().replace("realtime = true", 'realtime = "yes"'))
    with pytest.raises(ConfigError, match=r"fleet\.toml: set\[0\]\.realtime"):
        load_agent_config(p, set_id=0)


def test_lean_zenoh_runtime_is_only_a_default():
    """use_lean_zenoh_runtime sets ZENOH_RUNTIME only when unset (tests/conftest.py restores
    the variable after each test: later routers must not inherit the single worker)."""
    import os

    from actuator_agent.runtime.config import LEAN_ZENOH_RUNTIME, use_lean_zenoh_runtime

    os.environ.pop("ZENOH_RUNTIME", None)
    use_lean_zenoh_runtime()
    assert os.environ["ZENOH_RUNTIME"] == LEAN_ZENOH_RUNTIME
    os.environ["ZENOH_RUNTIME"] = "(rx: (worker_threads: 2))"
    use_lean_zenoh_runtime()
    assert os.environ["ZENOH_RUNTIME"] == "(rx: (worker_threads: 2))"  # the user's wins


def _fleet(tmp_path, zenoh_extra: str) -> object:
    p = tmp_path / "fleet.toml"
    p.write_text(
        f'fleet = "lab"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7000"]\n{zenoh_extra}'
        '[defaults]\ndaq = "sim"\n[[set]]\nid = 0\n[[set]]\nid = 1\nhost = "Dev9"\n'
    )
    return p


def test_fleet_file_must_be_secured_or_insecure_on_purpose(tmp_path):
    """`sma-agent run --config fleet.toml` checks the fleet file as every other process does:
    neither security nor insecure = true is refused (naming the file and both ways out);
    insecure = true loads and is remembered for the warning; both together contradict."""
    p = _fleet(tmp_path, "")
    with pytest.raises(ConfigError, match=r"fleet\.toml: zenoh\.security: .*neither") as e:
        load_agent_config(p, set_id=0)
    assert "insecure = true" in str(e.value)
    c = load_agent_config(_fleet(tmp_path, "insecure = true\n"), set_id=0)
    assert c.insecure and c.security_dir is None and c.zenoh.user is None
    with pytest.raises(ConfigError, match="contradicts"):
        load_agent_config(_fleet(tmp_path, 'insecure = true\nsecurity = "sec"\n'), set_id=0)
    with pytest.raises(ConfigError, match="must be true or false"):
        load_agent_config(_fleet(tmp_path, 'insecure = "yes"\n'), set_id=0)


def test_secured_fleet_file_gives_the_agent_its_own_identity(tmp_path):
    from supervisor.security import init_security

    b = init_security("lab", [0, 1], tmp_path / "sec", host_sets={"Dev9": [1]})
    c = load_agent_config(_fleet(tmp_path, 'security = "sec"\n'), set_id=0)
    assert c.security_dir == str(b.root) and c.zenoh.mode == "client"
    assert c.zenoh.user == "agent-0" and c.zenoh.password == b.password("agent-0")
    from actuator_agent.runtime.config import use_bundle_identity

    c1 = load_agent_config(_fleet(tmp_path, 'security = "sec"\n'), set_id=1)
    use_bundle_identity(c1, "host-Dev9")  # what `sma-agent host --name Dev9` does
    assert c1.zenoh.user == "host-Dev9" and c1.zenoh.password == b.password("host-Dev9")
    with pytest.raises(ConfigError, match=r"zenoh\.security"):
        load_agent_config(_fleet(tmp_path, 'security = "nowhere"\n'), set_id=0)


def test_agent_cli_refuses_an_undecided_fleet_file_and_warns_on_insecure(tmp_path):
    from click.testing import CliRunner

    from actuator_agent.cli import main

    r = CliRunner().invoke(main, ["run", "--config", str(_fleet(tmp_path, "")), "--set-id", "0"])
    assert r.exit_code == 2 and "neither secured nor insecure" in r.output
    assert "Traceback" not in r.output
    # insecure on purpose: the warning, then the run goes on (here to a missing model file)
    ff = _fleet(tmp_path, "insecure = true\n")
    args = ["run", "--config", str(ff), "--set-id", "0", "--model", str(tmp_path / "no.json")]
    r = CliRunner().invoke(main, args)
    assert "WARNING: INSECURE fleet 'lab'" in r.output and "on purpose" in r.output
    assert r.exit_code == 2 and "no.json" in r.output
    for args in (["--config", str(_fleet(tmp_path, ""))], ["--config", str(ff)]):
        r = CliRunner().invoke(main, ["host", "--name", "Dev9", *args, "--set-id", "1",
                                      "--duration-s", "0"])  # fmt: skip
        if "insecure" in Path(args[1]).read_text():
            assert "WARNING: INSECURE fleet 'lab'" in r.output
        else:
            assert r.exit_code == 2 and "neither secured nor insecure" in r.output
