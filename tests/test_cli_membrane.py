"""``sma-sim membrane`` through the real click group (and once as a real process)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from click.testing import CliRunner

from sim.cli import main


def _run(*args: str):
    return CliRunner().invoke(main, ["membrane", *args])


def test_uniform_json_and_png(tmp_path: Path) -> None:
    png = tmp_path / "m.png"
    r = _run("--tensions-n", "uniform:6", "--mesh-div", "40", "--json", "--png", str(png))
    assert r.exit_code == 0, r.output
    m = json.loads(r.output)
    assert m["converged"] and m["interior_wrinkled_fraction"] == 0.0
    assert 0 < m["interior_tension_cv"] < 0.03
    assert all(abs(t - 6.0) < 1e-9 for t in m["tensions_n"])  # balanced: no reactions
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_tensions_file_and_dead_set_text(tmp_path: Path) -> None:
    f = tmp_path / "t.txt"
    f.write_text("\n".join(["6.0"] * 20))
    r = _run("--tensions-n", str(f), "--disturbance", "dead-set:3", "--mesh-div", "30")
    assert r.exit_code == 0, r.output
    assert "interior_tension_cv" in r.output and "dead-set:3" in r.output


def test_bad_input_is_a_clean_error(tmp_path: Path) -> None:
    for args, msg in (
        (["--tensions-n", "uniform:x"], "uniform needs a number"),
        (["--tensions-n", str(tmp_path / "none.txt")], "no such file"),
        (["--tensions-n", "uniform:6", "--disturbance", "meteor"], "unknown disturbance"),
        (["--tensions-n", "uniform:-1"], ">= 0"),
        (["--tensions-n", "uniform:nan"], "finite"),
    ):
        r = _run(*args)
        assert r.exit_code == 2, (args, r.output)
        assert msg in r.output and "Traceback" not in r.output


def test_runs_as_a_process() -> None:
    exe = Path(sys.executable).parent / "sma-sim"
    out = subprocess.run(
        [str(exe), "membrane", "--tensions-n", "uniform:6", "--mesh-div", "20", "--linear"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    assert "interior_wrinkled_fraction" in out.stdout
