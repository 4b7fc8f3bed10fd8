"""The sma-supervisor CLI: plan validate/show, one-off commands, router, clean errors."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import pytest
from click.testing import CliRunner
from conftest import wait_for
from supervisor_fake_agent import FakeAgent

from supervisor.cli import main

REPO = Path(__file__).resolve().parent.parent
DEMO_PLAN = REPO / "supervisor/plans/demo.toml"


def cli(*args: str):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def test_plan_validate_ok_and_json() -> None:
    r = cli("plan", "validate", str(DEMO_PLAN))
    assert r.exit_code == 0, r.output
    assert "ok: plan 'demo'" in r.output and "flatness-hot-spot" in r.output
    r = cli("plan", "validate", str(DEMO_PLAN), "--json")
    d = json.loads(r.stdout)
    assert d["sets"] == 20 and d["duration_s"] == pytest.approx(
        150.0
    )  # with the 40 s flatness-moving phase
    assert [p["kind"] for p in d["phases"]][:3] == ["uniform", "step", "sine"]


def test_plan_validate_rejects_bad_plan_cleanly(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(
        'sets = 2\n[[phase]]\nname = "x"\nkind = "uniform"\nduration_s = 1\ntension_n = nan\n'
    )
    r = CliRunner().invoke(main, ["plan", "validate", str(p)])
    assert r.exit_code == 2
    assert f"error: {p}:6: phase[0] 'x'.tension_n: must be finite" in r.output
    assert "Traceback" not in r.output


def test_plan_show_png_and_csv(tmp_path: Path) -> None:
    plan = tmp_path / "p.toml"
    plan.write_text(
        'sets = 3\nrate_hz = 5\n[[phase]]\nkind = "sine"\nduration_s = 10\n'
        "offset_n = 5\namplitude_n = 2\nfreq_hz = 0.1\nphase_step_rad = 1.0\n"
    )
    png, csv = tmp_path / "p.png", tmp_path / "p.csv"
    r = cli("plan", "show", str(plan), "--png", str(png), "--csv", str(csv))
    assert r.exit_code == 0, r.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    rows = csv.read_text().splitlines()
    assert rows[0] == "t_s,set_0,set_1,set_2" and len(rows) == 51
    assert float(rows[1].split(",")[1]) == pytest.approx(3.0)  # eq. 3.4 starts at the minimum


def test_one_off_errors_are_clean(tmp_path: Path) -> None:
    r = CliRunner().invoke(main, ["arm"])
    assert r.exit_code == 2 and "give --set-id N or --all" in r.output
    r = CliRunner().invoke(main, ["set", "--set-id", "3", "--tension-n", "99"])
    assert r.exit_code == 2 and "outside set 3's limits" in r.output
    r = CliRunner().invoke(main, ["estop", "--set-id", "42"])
    assert r.exit_code == 2 and "set 42 is not in fleet 'sim20'" in r.output
    bad = tmp_path / "f.toml"
    bad.write_text('fleet = "x"\n[zenoh]\ninsecure = true\n[[set]]\nid = 0\ndaq = "usb"\n')
    r = CliRunner().invoke(main, ["launch", str(bad)])
    assert r.exit_code == 2 and f"{bad}:6: set[0].daq: must be one of" in r.output
    r = CliRunner().invoke(
        main, ["launch", str(REPO / "supervisor/fleets/sim20.toml"), "--sets", "99"]
    )
    assert r.exit_code == 2 and "not in" in r.output


def _fleet_file(tmp_path: Path, ep: str, n: int) -> Path:
    f = tmp_path / "fleet.toml"
    f.write_text(
        f'fleet = "clitest"\n[zenoh]\nconnect = ["{ep}"]\ninsecure = true\n'
        + "".join(f"[[set]]\nid = {i}\n" for i in range(n))
    )
    return f


def test_status_arm_estop_against_agents(zenoh_router: str, tmp_path: Path) -> None:
    f = _fleet_file(tmp_path, zenoh_router, 2)
    agents = [FakeAgent(zenoh_router, "clitest", i) for i in range(2)]
    try:
        r = cli("status", "--fleet", str(f), "--json")
        d = json.loads(r.stdout)
        assert r.exit_code == 0 and [s["link"] for s in d["sets"]] == ["live", "live"]
        assert d["sets"][0]["mode"] == "inactive"
        r = cli("arm", "--fleet", str(f), "--all")
        assert r.exit_code == 0 and r.output.count("arm ack") == 2, r.output
        r = cli("set", "--fleet", str(f), "--set-id", "1", "--tension-n", "4.5")
        assert r.exit_code == 0
        wait_for(lambda: agents[1].setpoint_n == 4.5, 3, "setpoint at set 1")
        r = cli("estop", "--fleet", str(f), "--set-id", "0", "--json")
        assert json.loads(r.stdout)["sets"][0]["result"] == "ack"
        assert agents[0].mode == "safe" and agents[1].mode == "active"
        agents[1].kill()
        r = cli("disarm", "--fleet", str(f), "--set-id", "1", "--timeout-s", "0.5")
        assert r.exit_code == 1 and "no answer" in r.output
    finally:
        for a in agents:
            a.close()


@pytest.mark.processes
def test_router_command_hosts_a_router(procs, endpoint: str) -> None:
    from contract.session import open_session

    p = procs.start("sma-supervisor", "router", "--listen", endpoint)
    wait_for(lambda: "listening" in procs.log(p), 20, "router up")
    with open_session([endpoint], mode="client") as a, open_session([endpoint], mode="client") as b:
        got = []
        sub = b.declare_subscriber("sma/x/**", lambda s: got.append(s.payload.to_bytes()))
        time.sleep(0.2)
        a.put("sma/x/y", b"hello")
        wait_for(lambda: got, 5, "message through the router")
        sub.undeclare()
    assert procs.stop(p, signal.SIGINT) == 0
    assert "router stopped" in procs.log(p)


@pytest.mark.slow
@pytest.mark.processes
def test_launch_status_arm_and_ctrl_c(procs, endpoint: str, tmp_path: Path) -> None:
    """`launch` starts real agents (sim backend), one-offs reach them, Ctrl-C stops all at 0 V."""
    import psutil

    f = tmp_path / "fleet.toml"
    f.write_text(
        f'fleet = "launchtest"\n[zenoh]\nconnect = ["{endpoint}"]\ninsecure = true\n'
        '[defaults]\ndaq = "sim"\ncontroller = "pi-p3"\n'
        + "".join(f"[[set]]\nid = {i}\n" for i in range(3))
    )
    p = procs.start(
        "sma-supervisor",
        "launch",
        str(f),
        "--router",
        "--no-live",
        "--run-dir",
        str(tmp_path / "run"),
    )
    wait_for(lambda: "all 3 agents live" in procs.log(p), 120, "3 agents live")
    kids = psutil.Process(p.pid).children(recursive=True)
    assert len([k for k in kids if "sma-agent" in " ".join(k.cmdline())]) == 3
    r = cli("status", "--fleet", str(f), "--json")
    d = json.loads(r.stdout)
    assert [s["link"] for s in d["sets"]] == ["live"] * 3, r.output
    assert all(s["voltage_v"] == 0.0 for s in d["sets"])
    # launch is not a supervisor (issue 16): it holds no token, so without a running
    # supervisor session a one-off arm reaches the agent and is refused
    r = cli("arm", "--fleet", str(f), "--set-id", "1")
    assert r.exit_code == 1 and "holds no liveliness token" in r.output, r.output
    assert procs.stop(p, signal.SIGINT, timeout_s=30) == 0
    log = procs.log(p)
    assert "disarmed 3/3 agents (0 V), stopped 3 processes" in log, log[-1500:]
    for k in kids:
        assert not k.is_running() or k.status() == psutil.STATUS_ZOMBIE
    for i in range(3):  # sets without channels run in a host of their own, `set<id>`
        assert "stopped at 0 V" in (tmp_path / "run" / "logs" / f"host_set{i}.log").read_text()


def test_unsecured_fleet_is_refused_and_insecure_true_runs_with_a_warning(
    zenoh_router: str, tmp_path: Path
) -> None:
    """Secure by default: a fleet file with neither ``security`` nor ``insecure = true`` is
    refused before any session opens, naming the key and both ways out; ``insecure = true``
    runs (status against a real router) and warns on stderr."""
    f = tmp_path / "fleet.toml"
    body = f'fleet = "nosec"\n[zenoh]\nconnect = ["{zenoh_router}"]\n[[set]]\nid = 0\n'
    f.write_text(body)
    r = CliRunner().invoke(main, ["status", "--fleet", str(f), "--wait-s", "0.2", "--json"])
    assert r.exit_code == 2, r.output
    err = json.loads(r.stdout)["error"]
    assert "zenoh.security" in err and "insecure = true" in err and "first use" in err, err
    assert "INSECURE" not in r.output  # refused, not run
    f.write_text(body.replace("\n[[set]]", "\ninsecure = true\n[[set]]"))
    r = CliRunner().invoke(main, ["status", "--fleet", str(f), "--wait-s", "0.2", "--json"])
    assert r.exit_code == 1, r.output  # ran: no agent, so 0/1 sets live
    assert json.loads(r.stdout)["fleet"] == "nosec"
    assert "WARNING: INSECURE fleet 'nosec'" in r.stderr
    assert "insecure = true: on purpose" in r.stderr
