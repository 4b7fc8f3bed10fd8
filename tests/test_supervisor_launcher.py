"""Launcher: agent files and flags, restart with exponential backoff, give up, stop by PID."""

from __future__ import annotations

import itertools
import os
import stat
import sys
import time
from pathlib import Path

import pytest
from conftest import launched_agent_config, wait_for

from actuator_agent.runtime.config import load_agent_config
from supervisor.fleet_config import load_fleet, minimal_fleet
from supervisor.launcher import Launcher, agent_file_text
from supervisor.tomlfile import ConfigFileError

FAKE = """#!{py}
import os, signal, sys, time
args = sys.argv[1:]
sid = args[args.index("--set-id") + 1]
mode = os.environ.get("FAKE_MODE", "crash")
open(os.environ["FAKE_LOG"], "a").write(f"{{sid}} {{time.monotonic()}}\\n")
if mode == "crash":
    sys.exit(3)
if mode == "stubborn":
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
while True:
    time.sleep(0.1)
"""


def fake_exe(tmp_path: Path) -> str:
    p = tmp_path / "fake-agent"
    p.write_text(FAKE.format(py=sys.executable))
    p.chmod(0o755)
    return str(p)


def test_agent_file_is_read_by_the_agent_config_loader(tmp_path: Path) -> None:
    f = tmp_path / "fleet.toml"
    f.write_text(
        'fleet = "lab"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7000"]\ninsecure = true\n[[set]]\nid = 4\n'
        'daq = "nidaqmx"\nao = "Dev1/ao2"\nai = "Dev1/ai2"\ncalib_offset_v = 0.2\n'
        'calib_n_per_v = 3.0\ncontroller = "ff+pi"\ngains = { kp_v_per_n = 0.5 }\n'
        "limits = { u_max_v = 6.0, tension_max_n = 11.0, setpoint_timeout_s = 0.7 }\n"
    )
    cfg = launched_agent_config(f, tmp_path)
    assert (cfg.fleet, cfg.set_id, cfg.controller) == ("lab", 4, "ff+pi")
    assert cfg.daq.backend == "nidaqmx" and cfg.daq.ao_channel == "Dev1/ao2"
    assert cfg.daq.calib_n_per_v == 3.0 and cfg.daq.calib_offset_v == 0.2
    assert cfg.gains == {"kp_v_per_n": 0.5} and cfg.limits == {"u_max_v": 6.0}
    assert cfg.tension_max_n == 11.0 and cfg.watchdog.setpoint_timeout_s == 0.7
    assert cfg.zenoh.mode == "client" and cfg.zenoh.connect == ["tcp/127.0.0.1:7001"]


def test_crashing_agent_restarts_with_backoff_then_gives_up(tmp_path: Path) -> None:
    log = tmp_path / "starts.log"
    events = []
    fleet = minimal_fleet("t", 1, ["tcp/127.0.0.1:1"])
    la = Launcher(
        fleet,
        tmp_path / "run",
        exe=fake_exe(tmp_path),
        env={"FAKE_MODE": "crash", "FAKE_LOG": str(log)},
        max_restarts=3,
        backoff_s=0.2,
        backoff_max_s=0.5,
        on_event=lambda *a: events.append(a),
    )
    la.start()
    wait_for(lambda: la.procs[0].gave_up, 20, "the launcher giving up")
    la.stop()
    starts = [float(x.split()[1]) for x in log.read_text().splitlines()]
    assert len(starts) == 4  # first start + 3 restarts
    gaps = [b - a for a, b in itertools.pairwise(starts)]
    # backoff 0.2, 0.4, then capped at 0.5 s (plus process start time)
    assert gaps[0] >= 0.2 and gaps[1] >= 0.4 and gaps[2] >= 0.5
    kinds = [e[0] for e in events]
    assert kinds.count("agent_exit") == 3 and kinds.count("restart") == 3
    assert kinds[-1] == "gave_up" and la.procs[0].exits == [3, 3, 3, 3]


def test_stop_kills_an_agent_that_ignores_sigterm(tmp_path: Path) -> None:
    fleet = minimal_fleet("t", 2, ["tcp/127.0.0.1:1"])
    la = Launcher(
        fleet,
        tmp_path / "run",
        exe=fake_exe(tmp_path),
        env={"FAKE_MODE": "stubborn", "FAKE_LOG": str(tmp_path / "l")},
    )
    la.start()
    wait_for(
        lambda: (tmp_path / "l").exists() and len((tmp_path / "l").read_text().split("\n")) > 2,
        10,
        "both fakes running",
    )
    pids = list(la.pids().values())
    t0 = time.monotonic()
    codes = la.stop(timeout_s=1.0)
    assert time.monotonic() - t0 < 8
    assert sorted(codes.values()) == [-9, -9]
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


def test_secured_fleet_gives_each_agent_its_own_identity(tmp_path: Path) -> None:
    """`[zenoh] security = DIR`: the supervisor is `supervisor`, each agent `agent-<id>` with
    its own password file (not copied into the agent file), every process a client."""
    from supervisor.security import load_bundle

    ff = tmp_path / "fleet.toml"
    ff.write_text(
        'fleet = "sec3"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\nsecurity = "sec"\n'
        + "".join(f"[[set]]\nid = {i}\n" for i in range(3))
    )
    # the bundle is made on first use, with the host identities of the fleet's host processes
    fleet = load_fleet(ff)
    b = load_bundle(tmp_path / "sec")
    sup = fleet.zenoh.settings()
    assert (sup.user, sup.mode, sup.password) == ("supervisor", "client", b.password("supervisor"))
    text = agent_file_text(fleet, fleet.set_by_id(2), ["tcp/127.0.0.1:7447"])
    assert b.password("agent-2") not in text  # only the path to its own secret
    agent_file = tmp_path / "agent2.toml"
    agent_file.write_text(text)
    cfg = load_agent_config(agent_file)
    assert cfg.zenoh.user == "agent-2" and cfg.zenoh.mode == "client"
    assert cfg.zenoh.password == b.password("agent-2") != b.password("agent-1")


def test_secured_fleet_rejects_peer_mode_and_a_missing_bundle(tmp_path: Path) -> None:
    from supervisor.security import init_security, load_bundle
    from supervisor.tomlfile import ConfigFileError

    init_security("sec3", [0], tmp_path / "sec")
    ff = tmp_path / "fleet.toml"
    base = 'fleet = "sec3"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\n'
    ff.write_text(base + 'security = "sec"\nmode = "peer"\n[[set]]\nid = 0\n')
    with pytest.raises(ConfigFileError, match=r"zenoh\.mode.*client"):
        load_fleet(ff)
    # a bundle the fleet names but nobody made is generated on first use (secure by default),
    # with owner-only files; one for another fleet is refused, naming the key
    ff.write_text(base + 'security = "fresh"\n[[set]]\nid = 0\n')
    load_fleet(ff)
    made = tmp_path / "fresh"
    assert (made / "security.json").exists()
    b = load_bundle(made)
    for f in [b.dictionary_file, *b.secrets_dir.iterdir()]:
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    ff.write_text(base.replace("sec3", "other") + 'security = "sec"\n[[set]]\nid = 0\n')
    with pytest.raises(ConfigFileError, match=r"zenoh\.security"):
        load_fleet(ff)


def test_state_rate_sets_the_agents_state_decimation(tmp_path: Path) -> None:
    ff = tmp_path / "fleet.toml"
    ff.write_text(
        'fleet = "f"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\ninsecure = true\n'
        "[[set]]\nid = 0\n[[set]]\nid = 1\nstate_rate_hz = 100\n"
    )
    fleet = load_fleet(ff)
    for sid, every in ((0, 5), (1, 1)):
        p = tmp_path / f"a{sid}.toml"
        p.write_text(agent_file_text(fleet, fleet.set_by_id(sid), ["tcp/127.0.0.1:7447"]))
        assert load_agent_config(p).state_every == every


def test_realtime_key_reaches_the_agent(tmp_path: Path) -> None:
    ff = tmp_path / "fleet.toml"
    ff.write_text(
        'fleet = "f"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\ninsecure = true\n[defaults]\nrealtime = true\n'
        "[[set]]\nid = 0\n[[set]]\nid = 1\nrealtime = false\n"
    )
    fleet = load_fleet(ff)
    for sid, rt in ((0, True), (1, False)):
        s = fleet.set_by_id(sid)
        assert s.realtime is rt and ("--realtime" in fleet.agent_argv(s)) is rt
        p = tmp_path / f"a{sid}.toml"
        p.write_text(agent_file_text(fleet, s, ["tcp/127.0.0.1:7447"]))
        assert load_agent_config(p).realtime is rt
    ff.write_text(ff.read_text().replace("realtime = true", "realtime = 1"))
    with pytest.raises(ConfigFileError, match=r"defaults\.realtime: must be true or false"):
        load_fleet(ff)
