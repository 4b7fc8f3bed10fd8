"""Sets grouped into host processes: fleet-file rules, the launcher's host mode, host identities.

- sets group by the device of their channels (a cDAQ module by its chassis) or an explicit
  ``host``; a host owns every device its sets use; a device in two hosts is an error naming
  the device and the hosts;
- the launcher starts one ``sma-agent host`` per group, with one agent file per set;
- `security init` from a fleet file makes one identity per host; against a real secured
  router a host may publish only its own sets' keys (and its device's batch keys).
"""

from __future__ import annotations

import time
import tomllib
from pathlib import Path

import pytest
import zenoh
from conftest import free_port, wait_for

from contract import wire
from contract.session import make_config
from supervisor.fleet_config import load_fleet
from supervisor.launcher import Launcher
from supervisor.security import client_settings, init_security, router_settings
from supervisor.tomlfile import ConfigFileError


def _fleet(tmp: Path, sets: str, head: str = "") -> Path:
    p = tmp / "fleet.toml"
    p.write_text(
        f'fleet = "hf"\n{head}[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\ninsecure = true\n{sets}'
    )
    return p


def _set(i: int, ao: str, ai: str, extra: str = "") -> str:
    return f'[[set]]\nid = {i}\nao = "{ao}"\nai = "{ai}"\n{extra}'


def test_sets_group_by_device_chassis_and_explicit_host(tmp_path):
    sets = (
        _set(0, "Dev1/ao0", "Dev1/ai0")
        + _set(1, "Dev1/ao1", "Dev1/ai1")
        + _set(2, "cDAQ1Mod1/ao0", "cDAQ1Mod2/ai0")  # two modules, one chassis
        + _set(3, "cDAQ1Mod1/ao1", "cDAQ1Mod3/ai0")
        + _set(4, "Dev7/ao0", "Dev8/ai0", 'host = "bench"\n')  # AO board + AI board
        + _set(5, "Dev7/ao1", "Dev8/ai1", 'host = "bench"\n')
        + "[[set]]\nid = 6\n"  # no channels: a host of its own
    )
    f = load_fleet(_fleet(tmp_path, sets))
    assert {h: [s.id for s in m] for h, m in f.hosts().items()} == {
        "Dev1": [0, 1],
        "cDAQ1": [2, 3],
        "bench": [4, 5],
        "set6": [6],
    }
    assert f.host_of(3) == "cDAQ1" and f.set_by_id(4).devices == ["Dev7", "Dev8"]


def test_a_device_in_two_hosts_is_an_error_naming_device_and_hosts(tmp_path):
    # set 1's AO is on Dev2, whose AI belongs to host Dev2 (set 2)
    sets = (
        _set(0, "Dev1/ao0", "Dev1/ai0")
        + _set(1, "Dev2/ao0", "Dev1/ai1")
        + _set(2, "Dev2/ao1", "Dev2/ai0")
    )
    with pytest.raises(ConfigFileError) as ei:
        load_fleet(_fleet(tmp_path, sets))
    msg = str(ei.value)
    assert "device Dev2" in msg and "Dev1" in msg and "Dev2" in msg and "one host" in msg
    # the explicit host key resolves it
    fixed = sets.replace('ai = "Dev2/ai0"\n', 'ai = "Dev2/ai0"\nhost = "Dev1"\n')
    assert list(load_fleet(_fleet(tmp_path, fixed)).hosts()) == ["Dev1"]


def test_a_host_with_mixed_rates_or_backends_is_an_error(tmp_path):
    sets = _set(0, "Dev1/ao0", "Dev1/ai0") + _set(1, "Dev1/ao1", "Dev1/ai1", "rate_hz = 200\n")
    with pytest.raises(ConfigFileError, match="rate_hz"):
        load_fleet(_fleet(tmp_path, sets))
    sets = _set(0, "Dev1/ao0", "Dev1/ai0") + _set(1, "Dev1/ao1", "Dev1/ai1", 'daq = "sim"\n')
    with pytest.raises(ConfigFileError, match="daq"):
        load_fleet(_fleet(tmp_path, sets))
    with pytest.raises(ConfigFileError, match="host"):
        load_fleet(_fleet(tmp_path, _set(0, "Dev1/ao0", "Dev1/ai0", 'host = "a b"\n')))


def test_launcher_host_mode_one_process_per_host(tmp_path):
    sets = "".join(
        _set(i, f"Dev{1 + i // 2}/ao{i % 2}", f"Dev{1 + i // 2}/ai{i % 2}") for i in range(4)
    )
    f = load_fleet(_fleet(tmp_path, sets))
    la = Launcher(f, tmp_path / "run", exe="sma-agent", hosts=True)
    assert sorted(la.procs) == ["Dev1", "Dev2"]
    ap = la.proc_of(3)
    assert ap.host == "Dev2" and ap.set_ids == (2, 3) and "host Dev2" in ap.label
    argv = ap.argv
    assert argv[:4] == ["sma-agent", "host", "--name", "Dev2"]
    files = [Path(argv[i + 1]) for i, a in enumerate(argv) if a == "--config"]
    assert [tomllib.loads(p.read_text())["set_id"] for p in files] == [2, 3]
    assert set(la.pids()) == {0, 1, 2, 3}
    per_set = Launcher(f, tmp_path / "run2", exe="sma-agent")
    assert sorted(per_set.procs) == [0, 1, 2, 3]


# --------------------------------------------------------------------------- security


@pytest.fixture
def host_bundle(tmp_path):
    sets = "".join(
        _set(i, f"Dev{1 + i // 2}/ao{i % 2}", f"Dev{1 + i // 2}/ai{i % 2}") for i in range(4)
    )
    f = load_fleet(_fleet(tmp_path, sets))
    hosts = {h: [s.id for s in m] for h, m in f.hosts().items()}
    return init_security("hf", f.set_ids, tmp_path / "sec", host_sets=hosts)


def test_security_init_makes_one_identity_per_host(host_bundle):
    assert {"host-Dev1", "host-Dev2", "agent-0", "supervisor"} <= set(host_bundle.identities)
    assert host_bundle.password("host-Dev1") != host_bundle.password("host-Dev2")


def test_host_may_publish_only_its_own_sets_keys(host_bundle):
    ep = f"tcp/127.0.0.1:{free_port()}"
    opened = []

    def open_as(name: str | None) -> zenoh.Session:
        s = (
            router_settings(host_bundle, [ep])
            if name is None
            else client_settings(host_bundle, name, [ep])
        )
        z = zenoh.open(make_config(s))
        opened.append(z)
        return z

    try:
        open_as(None)
        got: list[str] = []
        sup = open_as("supervisor")
        sup.declare_subscriber(
            wire.all_keys("hf"), lambda s: got.append(s.payload.to_bytes().decode())
        )
        h1 = open_as("host-Dev1")
        h1.declare_subscriber(
            wire.host_setpoints_key("hf", "Dev1"),
            lambda s: got.append("h1:" + s.payload.to_bytes().decode()),
        )
        h2 = open_as("host-Dev2")
        time.sleep(0.3)
        attempts = [
            ("host-Dev1", h1, wire.state_key("hf", 0), True),
            ("host-Dev1", h1, wire.event_key("hf", 1), True),
            ("host-Dev1", h1, wire.device_ao_key("hf", "Dev1"), True),
            ("host-Dev1", h1, wire.state_key("hf", 2), False),  # Dev2's set
            ("host-Dev1", h1, wire.device_ao_key("hf", "Dev2"), False),
            ("host-Dev1", h1, wire.setpoint_key("hf", 0), False),
            ("host-Dev1", h1, wire.cmd_key("hf", 1), False),
            ("host-Dev2", h2, wire.host_setpoints_key("hf", "Dev1"), False),
            ("host-Dev2", h2, wire.state_key("hf", 3), True),
            ("supervisor", sup, wire.host_setpoints_key("hf", "Dev1"), True),
        ]
        for who, s, key, _ in attempts:
            s.put(key, f"{who}|{key}")
        wait_for(lambda: any(g.startswith("host-Dev2|") for g in got), 5, "host-Dev2's state")
        wait_for(lambda: any(g.startswith("h1:supervisor") for g in got), 5, "batched setpoints")
        time.sleep(0.3)
        seen = {g.removeprefix("h1:") for g in got}
        for who, _, key, allowed in attempts:
            assert (f"{who}|{key}" in seen) is allowed, (who, key, allowed)
        # a host's own tokens are allowed, another host's set's token is not
        keep = [
            h1.liveliness().declare_token(wire.agent_alive_key("hf", 1)),
            h1.liveliness().declare_token(wire.agent_alive_key("hf", 3)),
        ]
        wait_for(lambda: list(sup.liveliness().get("sma/hf/alive/**", timeout=1)), 5, "h1's token")
        toks = {str(r.ok.key_expr) for r in sup.liveliness().get("sma/hf/alive/**", timeout=1)}
        assert toks == {wire.agent_alive_key("hf", 1)}
        del keep
    finally:
        for z in reversed(opened):
            z.close()


def test_batches_leave_from_the_hosted_router_session_under_the_acl(host_bundle):
    """With the router in the supervisor's process, SupervisorClient publishes the hosts'
    batches from the router's own session: they reach each host although the supervisor's
    client session here is joined to another network, and the ACL still applies on the way
    out (host-Dev2 subscribed to Dev1's batches gets none)."""
    from contract.session import ZenohSettings
    from supervisor.client import SupervisorClient

    ep, other = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    opened: list[zenoh.Session] = []

    def keep(z: zenoh.Session) -> zenoh.Session:
        opened.append(z)
        return z

    try:
        router = keep(zenoh.open(make_config(router_settings(host_bundle, [ep]))))
        keep(zenoh.open(make_config(ZenohSettings(mode="router", connect=[], listen=[other]))))
        elsewhere = keep(zenoh.open(make_config(ZenohSettings(mode="client", connect=[other]))))
        got: dict[str, list] = {"h1": [], "h2": [], "h2-spy": []}

        def rec(name: str):
            return lambda s: got[name].append(
                wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())
            )

        h1 = keep(zenoh.open(make_config(client_settings(host_bundle, "host-Dev1", [ep]))))
        h2 = keep(zenoh.open(make_config(client_settings(host_bundle, "host-Dev2", [ep]))))
        h1.declare_subscriber(wire.host_setpoints_key("hf", "Dev1"), rec("h1"))
        h2.declare_subscriber(wire.host_setpoints_key("hf", "Dev2"), rec("h2"))
        h2.declare_subscriber(wire.host_setpoints_key("hf", "Dev1"), rec("h2-spy"))
        time.sleep(0.3)
        with SupervisorClient(
            "hf",
            [0, 1, 2, 3],
            ZenohSettings(mode="client", connect=[other]),
            session=elsewhere,
            hosts={"Dev1": [0, 1], "Dev2": [2, 3]},
            router_session=router,
        ) as c:
            for _ in range(3):
                c.send_setpoints({0: 1.0, 1: 2.0, 2: 3.0, 3: 4.0})
                time.sleep(0.05)
            wait_for(lambda: len(got["h1"]) == 3 and len(got["h2"]) == 3, 5, "both hosts' batches")
        time.sleep(0.3)  # anything still in flight would arrive now
        assert [(m.set_ids, m.tension_n) for m in got["h1"]] == [((0, 1), (1.0, 2.0))] * 3
        assert [(m.set_ids, m.tension_n) for m in got["h2"]] == [((2, 3), (3.0, 4.0))] * 3
        assert got["h2-spy"] == []
    finally:
        for z in reversed(opened):
            z.close()
