"""The typed seams between the agent's parts: clock, controller output, thermal carry-over,
default gains, and the two registries (hysteresis kinds, DAQ backends)."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest

from actuator_agent.clock import Clock, SimClock, WallClock
from actuator_agent.control.controller import DEFAULT_GAINS, Controller, ControlOutput
from actuator_agent.control.controller import ControllerConfig as CC
from actuator_agent.control.output_stage import (
    FAULT_OVER_TEMPERATURE,
    OutputLimits,
    OutputStage,
    ThermalState,
)
from actuator_agent.daq import base as daq_base
from actuator_agent.daq.base import BACKENDS, DaqConfig
from actuator_agent.daq.registry import FACTORIES, make_backend
from actuator_agent.daq.sim import SimDaq
from actuator_agent.hysteresis.preisach import PreisachInverse, PreisachModel
from actuator_agent.hysteresis.registry import INVERSES, OPERATORS, inverse_for
from actuator_agent.runtime.node import _carry_thermal, build_controller, default_gains

REPO = Path(__file__).resolve().parent.parent


def test_clocks_satisfy_the_protocol():
    assert isinstance(WallClock(), Clock) and isinstance(SimClock(), Clock)
    assert not isinstance(object(), Clock)


def test_controller_output_is_a_typed_record():
    c = Controller(CC(kind="pi", kp_v_per_n=0.8, ki_v_per_ns=0.5), None, 0.01)
    out = c.update(5.0, 1.0, True)
    assert type(out) is ControlOutput
    assert 1.0 <= out.voltage_v <= 7.0 and out.u_ff_v == 0.0 and isinstance(out.faults, tuple)


def _hot_tripped_stage() -> OutputStage:
    stage = OutputStage(OutputLimits(max_temperature_c=120.0, thermal_trip_s=0.5))
    for _ in range(5000):
        stage.apply(7.0, True, 0.01)
        if stage.faults == (FAULT_OVER_TEMPERATURE,):
            break
    assert stage.faults == (FAULT_OVER_TEMPERATURE,)
    return stage


def test_thermal_state_carries_estimate_and_trip_latch():
    old = _hot_tripped_stage()
    st = old.thermal_state()
    assert isinstance(st, ThermalState) and st.tripped and st.temperature_c > 100.0
    new = OutputStage(OutputLimits(max_temperature_c=120.0, thermal_trip_s=0.5))
    assert new.temperature_c < 30.0
    new.carry_thermal(st)
    assert new.temperature_c == pytest.approx(st.temperature_c)
    # the latch came along: the fresh stage refuses current like the old one
    assert new.apply(7.0, True, 0.01) == 0.0 and new.faults == (FAULT_OVER_TEMPERATURE,)


def test_thermal_state_without_observer_leaves_the_estimate_alone():
    st = OutputStage(OutputLimits(max_temperature_c=None)).thermal_state()
    assert math.isnan(st.temperature_c)
    new = OutputStage(OutputLimits())
    t0 = new.temperature_c
    new.carry_thermal(st)
    assert new.temperature_c == t0


def test_node_carries_thermal_state_between_real_controllers_only():
    cfg = CC(kind="pi", kp_v_per_n=0.8, ki_v_per_ns=0.5)
    old = Controller(cfg, None, 0.01)
    for _ in range(2000):
        old.update(12.0, 1.0, True)
    new = Controller(cfg, None, 0.01)
    _carry_thermal(new, old)
    assert new.stage.thermal_state() == old.stage.thermal_state()
    _carry_thermal(new, object())  # an injected controller without a stage: nothing to carry
    _carry_thermal(object(), old)


def test_default_gains_come_from_the_control_package():
    from actuator_agent.runtime.config import AgentConfig

    assert default_gains() == DEFAULT_GAINS and default_gains() is not DEFAULT_GAINS
    ctrl, _ = build_controller(AgentConfig(controller="pi"), None, 0.01)
    assert ctrl.config.kp_v_per_n == DEFAULT_GAINS["kp_v_per_n"]
    assert ctrl.config.ki_v_per_ns == DEFAULT_GAINS["ki_v_per_ns"]


def test_preisach_is_registered_unconditionally():
    assert OPERATORS["preisach"] is PreisachModel and INVERSES["preisach"] is PreisachInverse
    assert isinstance(inverse_for(PreisachModel()), PreisachInverse)
    src = (REPO / "actuator_agent/hysteresis/registry.py").read_text()
    assert "find_spec" not in src


def test_daq_registry_matches_the_names_a_config_may_give():
    assert set(FACTORIES) == set(BACKENDS)
    assert isinstance(make_backend(DaqConfig(backend="sim"), clock=SimClock()), SimDaq)


def test_daq_base_does_not_import_its_subclasses():
    tree = ast.parse(Path(daq_base.__file__).read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            imported.add(node.module)
        elif isinstance(node, ast.Import):
            imported.update(a.name for a in node.names)
    assert not {m for m in imported if m.startswith("actuator_agent.daq.")}
    assert not hasattr(daq_base, "make_backend")


def test_one_free_port_and_one_default_endpoint():
    import socket

    from contract import net, session

    assert session.DEFAULT_ENDPOINT is net.DEFAULT_ENDPOINT
    assert session.free_port is net.free_port
    port = net.free_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))  # free right now
    assert net.loopback_endpoint().startswith("tcp/127.0.0.1:")


def test_zenoh_options_are_the_same_on_every_logs_tool():
    import click

    from contract.cli import zenoh_options
    from contract.net import DEFAULT_ENDPOINT
    from logs.cli_record import record
    from logs.cli_replay import replay
    from logs.cli_view import live as view_live

    @click.command()
    @zenoh_options(listen=True)
    def probe(mode, connect, listen):
        pass

    want = {p.name: p for p in probe.params}
    assert want["connect"].default == [DEFAULT_ENDPOINT] and want["mode"].default == "client"
    for cmd, names in ((record, ("mode", "connect", "listen")), (replay, ("mode", "connect")),
                       (view_live, ("mode", "connect"))):  # fmt: skip
        got = {p.name: p for p in cmd.params}
        for n in names:
            assert got[n].default == want[n].default and got[n].multiple == want[n].multiple
            assert got[n].help == want[n].help


def test_cli_plumbing_does_not_load_zenoh():
    import subprocess
    import sys

    code = "import sys, contract.cli, contract.net; print('zenoh' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "False", out.stderr


@pytest.mark.parametrize("pkg", ["control", "model", "runtime", "hysteresis", "lab", "daq"])
def test_subpackages_export_their_public_names(pkg):
    import importlib

    m = importlib.import_module(f"actuator_agent.{pkg}")
    assert m.__doc__ and len(m.__all__) >= 5
    for name in m.__all__:
        assert getattr(m, name) is not None, name
    with pytest.raises(AttributeError):
        m.no_such_name  # noqa: B018


def test_the_control_path_imports_no_heavy_dependency():
    """Package exports are lazy: the loop, the controller and the output stage load neither
    numba nor scipy nor zenoh (the feedforward is imported only when an FF kind is built)."""
    import subprocess
    import sys

    code = (
        "import sys; import actuator_agent.runtime.loop, actuator_agent.control.controller, "
        "actuator_agent.control.output_stage, actuator_agent.control, actuator_agent.runtime; "
        "print(sorted(m for m in ('numba', 'scipy', 'zenoh') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "[]", out.stderr


def test_joining_a_secured_fleet_is_in_the_contract():
    """sim and logs join the secured router through contract.credentials (no import of the
    supervisor); supervisor.security re-exports the same objects."""
    from contract import credentials
    from supervisor import security

    for name in ("SecurityError", "identity", "load_bundle", "tool_settings", "client_settings"):
        assert getattr(security, name) is getattr(credentials, name), name
