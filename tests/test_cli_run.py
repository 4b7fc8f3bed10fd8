"""``sma-agent run`` / ``warmup`` command lines: user errors end in one clear line."""

from __future__ import annotations

import json

from click.testing import CliRunner
from conftest import free_port

from actuator_agent.cli import main


def _run(*args):
    r = CliRunner().invoke(main, list(args))
    return r.exit_code, r.output


def test_required_options():
    code, out = _run("run", "--set-id", "1", "--daq", "sim")
    assert code == 2 and "--fleet, --set-id and --daq are required" in out
    assert "Traceback" not in out


def test_bad_config_names_file_and_key(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text("[daq]\nrate_hz = 'x'\n")
    code, out = _run("run", "--config", str(p), "--set-id", "0")
    assert code == 2 and f"{p}: daq.rate_hz: must be a number" in out and "Traceback" not in out


def test_bad_rate_rejected():
    code, out = _run("run", "--fleet", "f", "--set-id", "0", "--daq", "sim", "--rate-hz", "5000")
    assert code == 2 and "rate_hz" in out


def test_missing_model_file(tmp_path, zenoh_router):
    code, out = _run(
        "run", "--fleet", "f", "--set-id", "0", "--daq", "sim", "--connect", zenoh_router,
        "--model", str(tmp_path / "none.json"),
    )  # fmt: skip
    assert code == 2 and "none.json" in out and "Traceback" not in out


def test_nidaqmx_without_calibration_or_driver(tmp_path, zenoh_router):
    code, out = _run(
        "run", "--fleet", "f", "--set-id", "0", "--daq", "nidaqmx", "--connect", zenoh_router
    )
    assert code == 1 and "calib_offset_v and calib_n_per_v must be given" in out
    p = tmp_path / "a.toml"
    p.write_text("[daq]\ncalib_offset_v = 0.25\ncalib_n_per_v = 2.0\n")
    code, out = _run(
        "run", "--config", str(p), "--fleet", "f", "--set-id", "0", "--daq", "nidaqmx",
        "--ao", "Dev7/ao0", "--connect", zenoh_router,
    )  # fmt: skip
    assert code == 1 and "NI-DAQmx driver not found" in out and "Dev7/ao0" in out
    assert "Traceback" not in out


def test_warmup_is_idempotent():
    for _ in range(2):
        code, out = _run("warmup", "--json")
        assert code == 0
        rows = json.loads(out)["modules"]
        assert not [r for r in rows if r["status"].startswith("error")]
        assert any(
            r["module"] == "actuator_agent.model.set_model" and r["status"] == "ok" for r in rows
        )


def test_nidaqmx_without_router_names_the_driver_not_zenoh(tmp_path):
    """No router and no driver: the driver message comes first, no zenoh/Rust text."""
    p = tmp_path / "a.toml"
    p.write_text("[daq]\ncalib_offset_v = 0.25\ncalib_n_per_v = 2.0\n")
    code, out = _run(
        "run", "--config", str(p), "--fleet", "f", "--set-id", "0", "--daq", "nidaqmx",
        "--connect", f"tcp/127.0.0.1:{free_port()}",
    )  # fmt: skip
    assert code == 1 and "NI-DAQmx driver not found" in out, out
    assert "zenoh session" not in out and ".rs:" not in out and "Traceback" not in out


def test_zenoh_error_has_no_rust_source_path():
    code, out = _run(
        "run", "--fleet", "f", "--set-id", "0", "--daq", "sim",
        "--connect", f"tcp/127.0.0.1:{free_port()}",
    )  # fmt: skip
    assert code == 1 and "cannot open a zenoh session" in out, out
    assert ".rs:" not in out and "router running" in out


def test_an_error_exit_releases_the_device_claim(tmp_path):
    """A refused start (no driver) releases its NI device claim at once, not whenever the
    garbage collector frees the exiting frame: the same device is free for the next try
    while the first result (and its traceback) is still alive."""
    p = tmp_path / "a.toml"
    p.write_text("[daq]\ncalib_offset_v = 0.25\ncalib_n_per_v = 2.0\n")
    args = ["run", "--config", str(p), "--fleet", "f", "--set-id", "0", "--daq", "nidaqmx",
            "--connect", f"tcp/127.0.0.1:{free_port()}"]  # fmt: skip
    first = CliRunner().invoke(main, args)
    assert first.exit_code == 1 and "NI-DAQmx driver not found" in first.output
    second = CliRunner().invoke(main, args)
    assert second.exit_code == 1 and "NI-DAQmx driver not found" in second.output, second.output
    assert first.exc_info is not None  # still alive here
