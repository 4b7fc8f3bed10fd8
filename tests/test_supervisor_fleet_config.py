"""Fleet files: the bundled one loads; bad ones are rejected naming file, line and key."""

from __future__ import annotations

from pathlib import Path

import pytest

from supervisor.fleet_config import load_fleet
from supervisor.tomlfile import ConfigFileError, find_line

REPO = Path(__file__).resolve().parent.parent
GOOD = """\
fleet = "lab"
[zenoh]
connect = ["tcp/127.0.0.1:7447"]
insecure = true
[defaults]
daq = "nidaqmx"
controller = "ff+pi"
[[set]]
id = 0
ao = "Dev1/ao0"
ai = "Dev1/ai0"
calib_offset_v = 0.1
calib_n_per_v = 2.5
model = "models/set0.json"
gains = { kp_v_per_n = 0.8, ki_v_per_ns = 0.3 }
limits = { u_max_v = 6.5, tension_max_n = 12.0 }
[[set]]
id = 3
ao = "Dev1/ao3"
ai = "Dev1/ai3"
"""


def write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "fleet.toml"
    p.write_text(text)
    return p


def test_bundled_sim20_fleet_loads() -> None:
    f = load_fleet(REPO / "supervisor/fleets/sim20.toml")
    assert f.fleet == "sim20"
    assert f.set_ids == list(range(20))
    assert all(s.daq == "zenoh-sim" and s.controller == "ff+pi-p3" for s in f.sets)
    assert f.sets[7].ao == "Dev2/ao3"
    assert f.sets[7].model == (REPO / ".cache/models/sim20/set_7.json").resolve()
    argv = f.agent_argv(f.sets[7], connect=["tcp/127.0.0.1:9999"])
    assert argv[:2] == ["sma-agent", "run"]
    assert argv[argv.index("--set-id") + 1] == "7"
    assert argv[argv.index("--connect") + 1] == "tcp/127.0.0.1:9999"


def test_good_file_with_defaults_and_relative_paths(tmp_path: Path) -> None:
    f = load_fleet(write(tmp_path, GOOD))
    assert [s.id for s in f.sets] == [0, 3]
    s0, s3 = f.sets
    assert s0.daq == s3.daq == "nidaqmx"
    assert s0.controller == "ff+pi"
    assert s0.model == (tmp_path / "models/set0.json").resolve()
    assert s0.gains == {"kp_v_per_n": 0.8, "ki_v_per_ns": 0.3}
    assert s0.tension_range_n == (0.0, 12.0)
    assert f.zenoh.settings().connect == ["tcp/127.0.0.1:7447"]


@pytest.mark.parametrize(
    ("old", "new", "key", "line"),
    [
        ('daq = "nidaqmx"', 'daq = "labview"', "defaults.daq", 6),
        ("id = 3", "id = 0", "set[1].id", 18),
        ('ao = "Dev1/ao3"', 'ao = "ao3"', "set[1].ao", 19),
        ('ai = "Dev1/ai3"\n', "", "set[1].ai", 17),  # nidaqmx needs an ai channel
        ("calib_n_per_v = 2.5", "calib_n_per_v = nan", "set[0].calib_n_per_v", 13),
        ("u_max_v = 6.5", "u_max_v = 9.0", "set[0].limits", 16),
        ("kp_v_per_n = 0.8", "kq = 0.8", "set[0].gains", 15),
        ('model = "models/set0.json"', "model = 3", "set[0].model", 14),
        ('fleet = "lab"', 'fleet = "my lab!"', "fleet", 1),
        ('connect = ["tcp/127.0.0.1:7447"]', 'connect = ["localhost"]', "zenoh.connect", 3),
        ("id = 0", "id = -1", "set[0].id", 9),
        ("calib_offset_v = 0.1", "calib_offset_v = 0.1\nvoltage = 3", "set[0].voltage", 13),
    ],
)
def test_bad_fleet_files_name_key_and_line(
    tmp_path: Path, old: str, new: str, key: str, line: int
) -> None:
    assert old in GOOD
    p = write(tmp_path, GOOD.replace(old, new, 1))
    with pytest.raises(ConfigFileError) as ei:
        load_fleet(p)
    e = ei.value
    assert e.key == key, str(e)
    assert e.line == line, str(e)
    assert str(e).startswith(f"{p}:{line}: {key}: ")


def test_syntax_error_names_line(tmp_path: Path) -> None:
    p = write(tmp_path, GOOD.replace('controller = "ff+pi"', "controller = = 1"))
    with pytest.raises(ConfigFileError, match="syntax") as ei:
        load_fleet(p)
    assert ei.value.line == 7


def test_missing_file_and_missing_sets(tmp_path: Path) -> None:
    with pytest.raises(ConfigFileError, match="file not found"):
        load_fleet(tmp_path / "nope.toml")
    with pytest.raises(ConfigFileError, match=r"no \[\[set\]\]"):
        load_fleet(write(tmp_path, 'fleet = "x"\n[zenoh]\ninsecure = true\n'))
    with pytest.raises(ConfigFileError, match="missing the fleet name"):
        load_fleet(write(tmp_path, "[[set]]\nid = 0\n"))


def test_find_line_locates_keys_in_tables() -> None:
    text = GOOD
    assert find_line(text, None, None, "fleet") == 1
    assert find_line(text, "zenoh", None, "connect") == 3
    assert find_line(text, "set", 1, "ai") == 20
    assert find_line(text, "set", 1, None) == 17
    assert find_line(text, "set", 0, "absent") == 8  # falls back to the header


def test_a_fleet_without_security_or_insecure_is_refused(tmp_path: Path) -> None:
    """Secure by default: neither ``security`` nor ``insecure = true`` (or no [zenoh] table
    at all) is an error naming zenoh.security and the two ways out."""
    for text in (
        GOOD.replace("insecure = true\n", ""),
        GOOD.replace('[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\ninsecure = true\n', ""),
    ):
        assert "insecure" not in text
        p = write(tmp_path, text)
        with pytest.raises(ConfigFileError) as ei:
            load_fleet(p)
        e = ei.value
        assert e.key == "zenoh.security", str(e)
        assert "security =" in str(e) and "first use" in str(e) and "insecure = true" in str(e)
    f = load_fleet(write(tmp_path, GOOD))
    assert f.zenoh.insecure and f.zenoh.security is None
    assert "INSECURE" in (f.zenoh.insecure_warning(f.fleet) or "")


def test_the_runner_counts_a_stall_from_the_shortest_setpoint_timeout(tmp_path: Path) -> None:
    """The plan runner's "supervisor stalled" gap is the fleet agents' own setpoint watchdog:
    the shortest ``setpoint_timeout_s`` of any set, the agents' default where none is given."""
    from actuator_agent.runtime.config import WatchdogConfig
    from supervisor.cli_run import stall_after_s

    p = tmp_path / "fleet.toml"
    p.write_text(GOOD)
    assert stall_after_s(load_fleet(p)) == WatchdogConfig().setpoint_timeout_s
    text = GOOD.replace(
        "limits = { u_max_v = 6.5, tension_max_n = 12.0 }",
        "limits = { u_max_v = 6.5, tension_max_n = 12.0, setpoint_timeout_s = 2.5 }",
    )
    p.write_text(
        text.replace("[defaults]\n", "[defaults]\nlimits = { setpoint_timeout_s = 4.0 }\n")
    )
    assert stall_after_s(load_fleet(p)) == 2.5
