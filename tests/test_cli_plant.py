"""``sma-sim plant-params | characterize | openloop`` through the real click group."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from sim.cli import main
from sim.plant_params import PlantParams


def _run(*args: str):
    return CliRunner().invoke(main, list(args))


def test_plant_params_prints_loadable_defaults(tmp_path: Path) -> None:
    r = _run("plant-params")
    assert r.exit_code == 0
    assert tomllib.loads(r.output)["plant"]["wire_length_m"] == 0.066
    f = tmp_path / "p.toml"
    f.write_text(r.output)
    assert PlantParams.from_toml(f) == PlantParams()


def test_characterize_json(tmp_path: Path) -> None:
    f = tmp_path / "p.toml"
    f.write_text("[plant]\npretension_n = 1.5\n")
    r = _run("characterize", "--plant", str(f), "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    for key in (
        "heat_t90_s",
        "cool_t10_s",
        "lag_s",
        "deadband_v",
        "tension_min_n",
        "tension_max_n",
        "max_temperature_c",
    ):
        assert isinstance(d[key], float)
    assert set(d["loop_area_ratio"]) == {"1/10", "1/15", "1/20", "1/25", "1/50"}
    assert d["tension_min_n"] == pytest.approx(1.5, abs=0.05)
    assert d["lag_at_search_limit"] is False
    text = _run("characterize", "--plant", str(f))
    assert text.exit_code == 0 and "heat_t90_s" in text.output


def test_characterize_json_is_valid_when_a_figure_is_never_reached(monkeypatch) -> None:
    """A wire that never cools has no cool_t10_s: JSON null, not a bare NaN (issue 13); a
    lag found at the search limit is flagged."""
    import math

    import sim.characterize as ch

    real = ch.characterize

    def never_cools(params=None, seed=0):
        c = real(params, seed)
        c.cool_t10_s = math.nan
        return c

    monkeypatch.setattr(ch, "characterize", never_cools)
    r = _run("characterize", "--json")
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)  # strict: NaN would be accepted by json.loads, so check text
    assert "NaN" not in r.output and d["cool_t10_s"] is None
    assert isinstance(d["lag_at_search_limit"], bool)


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    lines = path.read_text().splitlines()
    return lines[0].split(","), np.loadtxt(path, delimiter=",", skiprows=1)


def test_openloop_sine_csv(tmp_path: Path) -> None:
    out = tmp_path / "sine.csv"
    r = _run(
        "openloop",
        "--signal",
        "sine",
        "--freq-hz",
        "0.1",
        "--cycles",
        "2",
        "--seed",
        "4",
        "--out",
        str(out),
    )
    assert r.exit_code == 0, r.output
    header, data = _read_csv(out)
    assert header == ["t_s", "voltage_v", "tension_n", "temperature_c"]
    assert data.shape == (2000, 4)
    assert data[:, 1].max() == pytest.approx(6.0, abs=1e-3)
    assert np.ptp(data[:, 2]) > 1.0  # the tension moved
    # same seed, same file; the gauge noise depends on the seed
    out2 = tmp_path / "sine2.csv"
    _run(
        "openloop",
        "--signal",
        "sine",
        "--freq-hz",
        "0.1",
        "--cycles",
        "2",
        "--seed",
        "4",
        "--out",
        str(out2),
    )
    assert out.read_text() == out2.read_text()


def test_openloop_other_signals(tmp_path: Path) -> None:
    out = tmp_path / "d.csv"
    r = _run(
        "openloop",
        "--signal",
        "decaying-sine",
        "--freq-hz",
        "0.05",
        "--cycles",
        "4",
        "--period-s",
        "0.02",
        "--with-truth",
        "--out",
        str(out),
    )
    assert r.exit_code == 0, r.output
    header, data = _read_csv(out)
    assert header[-1] == "true_tension_n" and data.shape == (4000, 5)
    out = tmp_path / "s.csv"
    r = _run(
        "openloop", "--signal", "step", "--duration-s", "10", "--step-v", "6", "--out", str(out)
    )
    assert r.exit_code == 0, r.output
    _, data = _read_csv(out)
    assert data.shape == (1000, 4) and data[-1, 1] == 6.0
    src = tmp_path / "u.csv"
    src.write_text("t_s,voltage_v\n0,0\n1,5\n2,1\n")
    out = tmp_path / "c.csv"
    r = _run("openloop", "--signal", "custom", "--input", str(src), "--out", str(out))
    assert r.exit_code == 0, r.output
    _, data = _read_csv(out)
    assert data.shape == (201, 4) and data[150, 1] == 5.0 and data[-1, 1] == 1.0


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--signal", "sine", "--freq-hz", "-0.1"], "freq"),
        (["--signal", "sine"], "--freq-hz"),
        (["--signal", "sine", "--freq-hz", "0.1", "--offset-v", "5"], "exceeds"),
        (["--signal", "step", "--step-v", "9"], "outside"),
        (["--signal", "square", "--freq-hz", "0.1"], "square"),
        (["--signal", "custom"], "--input"),
        (["--signal", "custom", "--input", "/nonexistent/u.csv"], "cannot read"),
        (["--signal", "sine", "--freq-hz", "0.1", "--plant", "/nonexistent.toml"], "cannot read"),
        (["--signal", "sine", "--freq-hz", "0.1", "--period-s", "0"], "period"),
        (["--signal", "sine", "--freq-hz", "0.1", "--cycles", "0"], "cycles"),
    ],
)
def test_openloop_bad_args(tmp_path: Path, args: list[str], needle: str) -> None:
    r = _run("openloop", *args, "--out", str(tmp_path / "x.csv"))
    assert r.exit_code != 0
    assert needle in r.output
    assert "Traceback" not in r.output
    assert not (tmp_path / "x.csv").exists()


def test_console_script_bad_toml_no_traceback(tmp_path: Path) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("[plant]\nwire_length_m = 'x'\n")
    exe = Path(sys.executable).parent / "sma-sim"
    r = subprocess.run(
        [str(exe), "characterize", "--plant", str(f)], capture_output=True, text=True, timeout=60
    )
    assert r.returncode != 0
    assert "wire_length_m" in r.stderr and str(f) in r.stderr
    assert "Traceback" not in r.stderr
