"""The real ``sma-agent identify`` / ``models compare`` CLI on CSV records (click CliRunner)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from actuator_agent.cli import main
from actuator_agent.hysteresis.preisach import PreisachModel
from actuator_agent.model.records import Record
from actuator_agent.model.set_model import SetModel

PERIOD_S = 0.05


def write_record(path, amp=3.0, offset=3.0, freq_hz=1 / 15, duration_s=120.0, decay_s=None):
    truth = SetModel(
        PreisachModel(0, 7, 40, a=0.5, h=1.5, sigma1=0.5, sigma2=0.7, eta=1.3, u_center=3.5),
        "voltage",
        3.0,
        None,
        1.0,
    )
    t = np.arange(int(duration_s / PERIOD_S)) * PERIOD_S
    env = np.exp(-t / decay_s) if decay_s else 1.0
    u = offset - amp * env * np.cos(2 * np.pi * freq_hz * t)
    y = truth.simulate(u, PERIOD_S)
    y += np.random.default_rng(0).standard_normal(y.size) * 0.01 * np.ptp(y)
    Record.from_arrays(t, u, y).save_csv(path)
    return str(path)


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    return {
        "fit": write_record(d / "fit.csv", decay_s=80.0, duration_s=200.0),
        "val1": write_record(d / "val1.csv", amp=2.0, offset=2.5),
        "val2": write_record(d / "val2.csv", freq_hz=1 / 25),
    }


def run(*args):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def test_identify_json_and_model_file_provenance(data, tmp_path):
    out = tmp_path / "m.json"
    r = run(
        "identify", data["fit"], "--model", "preisach", "--input", "voltage", "--out", str(out),
        "--validate", data["val1"], data["val2"], "--json",
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    j = json.loads(r.output)
    assert {"model", "fit_nrmse", "validation", "seconds"} <= set(j)
    assert j["model"] == "preisach" and j["fit_nrmse"] < 0.02
    assert [v["file"] for v in j["validation"]] == [data["val1"], data["val2"]]
    assert all(v["nrmse"] < 0.03 for v in j["validation"])
    m = SetModel.load(out)
    assert m.kind == "preisach" and m.input_kind == "voltage"
    prov = m.provenance
    assert prov["files"] == [data["fit"]] and prov["validation_files"] == [
        data["val1"],
        data["val2"],
    ]
    assert prov["date"].startswith("20") and prov["metrics"]["fit_nrmse"] == j["fit_nrmse"]


def test_identify_table_output_and_temperature_input(data, tmp_path):
    out = tmp_path / "t.json"
    r = run(
        "identify", data["fit"], "--model", "prandtl-ishlinskii", "--input", "temperature",
        "--out", str(out), "--validate", data["val2"], "-q",
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    assert "fit NRMSE" in r.output and "validation NRMSE" in r.output
    assert SetModel.load(out).input_kind == "temperature"


@pytest.mark.slow
def test_models_compare_json(data):
    r = run("models", "compare", data["fit"], "--validate", data["val1"], "--json")
    assert r.exit_code == 0, r.output
    j = json.loads(r.output)
    combos = {(x["model"], x["input"]) for x in j["results"]}
    assert combos == {
        (k, i)
        for k in ("maxwell", "preisach", "prandtl-ishlinskii")
        for i in ("voltage", "temperature")
    }
    for x in j["results"]:
        assert x["us_per_sample"] > 0 and 0 <= x["fit_nrmse"] < 1
        assert x["validation"][0]["file"] == data["val1"]
    best = min(j["results"], key=lambda x: x["validation_nrmse"])
    assert (j["best"]["model"], j["best"]["input"]) == (best["model"], best["input"])


def test_models_compare_table_subset(data):
    r = run("models", "compare", data["fit"], "--model", "preisach", "--input", "voltage", "-q")
    assert r.exit_code == 0, r.output
    assert "us/sample" in r.output and "preisach" in r.output


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("t_s,voltage_v\n0,1\n", "missing column(s) tension_n"),
        ("t_s,voltage_v,tension_n\n" + "".join(f"{k * 0.1},1.0,{k}\n" for k in range(100)),
         "voltage_v is constant"),
        ("t_s,voltage_v,tension_n\n" + "".join(f"{k * 0.1},{k},nan\n" for k in range(100)),
         "non-finite"),
    ],
)  # fmt: skip
def test_bad_record_clear_error_no_traceback(tmp_path, content, message):
    bad = tmp_path / "bad.csv"
    bad.write_text(content)
    r = CliRunner().invoke(
        main, ["identify", str(bad), "--model", "maxwell", "--out", str(tmp_path / "m.json")]
    )
    assert r.exit_code != 0
    assert message in r.output and str(bad) in r.output
    assert "Traceback" not in r.output
    assert not (tmp_path / "m.json").exists()


def test_missing_file_and_bad_option(tmp_path):
    r = CliRunner().invoke(main, ["identify", "nope.csv", "--model", "maxwell", "--out", "m.json"])
    assert r.exit_code != 0 and "no such file" in r.output and "Traceback" not in r.output
    r = CliRunner().invoke(main, ["identify", "x.csv", "--model", "bouc", "--out", "m.json"])
    assert r.exit_code == 2 and "Invalid value" in r.output


def test_help_explains():
    r = run("identify", "--help")
    assert r.exit_code == 0 and "--validate" in r.output and "provenance" in r.output
    r = run("models", "compare", "--help")
    assert r.exit_code == 0 and "us/sample" in r.output


def test_identify_defaults_are_compares(data, tmp_path, monkeypatch):
    """``sma-agent identify`` fits what ``sma-agent compare`` identifies inside (issue 13):
    Maxwell on the estimated temperature with the same focus mask, unless told otherwise."""
    import actuator_agent.model.identify as ident
    from actuator_agent.cli.identify import DEFAULT_FOCUS
    from actuator_agent.lab.experiment import ExperimentConfig

    cfg = ExperimentConfig()
    assert cfg.ident_focus == DEFAULT_FOCUS
    seen = []
    real = ident.identify

    def spy(records, kind, input_kind="voltage", options=None):
        seen.append((kind, input_kind, options.focus))
        return real(records, "prandtl-ishlinskii", input_kind, options)

    monkeypatch.setattr(ident, "identify", spy)
    out = tmp_path / "m.json"
    assert run("identify", data["fit"], "--out", str(out), "-q").exit_code == 0
    assert seen[-1] == (cfg.model_kind, cfg.input_kind, cfg.ident_focus)
    assert run("identify", data["fit"], "--out", str(out), "-q", "--no-focus").exit_code == 0
    assert seen[-1][2] is None
