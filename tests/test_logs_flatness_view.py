"""The flatness loop in a recording: `sma-logs report` prints the moving phase's CV series
against the oracle's, and `sma-logs view` draws the truth, the loop's prediction and the oracle
in a "Flatness loop" tab (checked through the .rrd's chunks and the blueprint it is given)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import rrd_chunks

from contract import wire
from logs import rerun_convert as rc
from logs import synth
from logs.cli import main as cli

CFG = synth.SynthConfig(sets=2, duration_s=12, rate_hz=50, safe_set=None)
# the oracle series as the demo publishes it (t_ns, loop's truth CV, oracle CV)
SERIES_S = (2.0, 6.0, 10.0)
CV = (0.0712, 0.0534, 0.0481)
ORACLE = (0.0521, 0.0466, 0.0455)
PRED = (0.061, 0.052, 0.049, 0.0475)


def _flatness_messages(cfg: synth.SynthConfig) -> list[tuple[int, str, bytes]]:
    out = []
    sup = wire.supervisor_event_key(cfg.fleet)
    t0 = cfg.t0_ns
    for k, cv in enumerate(PRED):
        t = t0 + int((1.5 + 3 * k) * 1e9)
        sense = wire.MembraneSense(
            fleet=cfg.fleet, seq=k + 1, t_ns=t, points_m=(0.0, 0.0),
            strains_microstrain=(300.0, 310.0, 1.0),
        )  # fmt: skip
        out.append((t, wire.membrane_sense_key(cfg.fleet), wire.encode(sense)))
        est = wire.SupervisorEvent(
            fleet=cfg.fleet, seq=100 + 2 * k, t_ns=t + 1000, kind="flatness_estimate",
            message="flatness estimate",
            detail={"authority": [0.9, 0.5], "predicted_cv": cv, "sample_t_ns": t},
        )  # fmt: skip
        dec = wire.SupervisorEvent(
            fleet=cfg.fleet, seq=101 + 2 * k, t_ns=t + 2000, kind="flatness_decision",
            message="flatness feedback", detail={"action": "replan" if k < 2 else "keep"},
        )  # fmt: skip
        out += [(t + 1000, sup, wire.encode(est)), (t + 2000, sup, wire.encode(dec))]
    t_end = t0 + int(cfg.duration_s * 1e9)
    orc = wire.SupervisorEvent(
        fleet=cfg.fleet, seq=200, t_ns=t_end, kind="flatness_oracle", message="oracle",
        detail={"t_ns": [t0 + int(s * 1e9) for s in SERIES_S], "cv": list(CV),
                "oracle_cv": list(ORACLE)},
    )  # fmt: skip
    out.append((t_end, sup, wire.encode(orc)))
    return out


def _write(path: Path, cfg: synth.SynthConfig, extra: bool) -> Path:
    """The synthetic run (+ the loop's sensor frames and events) through the recorder's
    own writer, as synth.write_mcap does."""
    from logs.recorder import Recorder, RecorderConfig

    msgs = synth.all_messages(cfg) + (_flatness_messages(cfg) if extra else [])
    msgs.sort(key=lambda m: m[0])
    rec = Recorder(RecorderConfig(output=path, fleet=cfg.fleet, query_models=False))
    rec._open_next()
    for t, k, p in msgs:
        rec._write_one(t, k, p)
    rec.stats.received = len(msgs)
    assert rec._file is not None
    rec._file.finish(rec.stats)
    return path


@pytest.fixture(scope="module")
def loop_run(tmp_path_factory) -> Path:
    return _write(tmp_path_factory.mktemp("flat") / "loop.mcap", CFG, extra=True)


def test_report_prints_the_cv_series_against_the_oracle(loop_run) -> None:
    r = CliRunner().invoke(cli, ["report", str(loop_run)])
    assert r.exit_code == 0, r.output
    assert "flatness feedback: decisions keep 2, replan 2" in r.output
    for s, cv, ocv in zip(SERIES_S, CV, ORACLE, strict=True):
        want = f"interior CV {100 * cv:.2f} %, oracle {100 * ocv:.2f} %, ratio {cv / ocv:.2f}"
        assert want in r.output, r.output
        assert f"t {s:7.1f} s" in r.output


def _scalars(batches: list) -> list[float]:
    vals = []
    for rb in batches:
        for name in rb.schema.names:
            if name.endswith("scalars"):
                for v in rb.column(name).to_pylist():
                    vals += v if isinstance(v, list) else [v]
    return vals


def _view_contents(bp) -> dict[str, list[str]]:
    """Every view of a blueprint by name, with its contents (query expressions)."""
    out: dict[str, list[str]] = {}

    def walk(c) -> None:
        for v in getattr(c, "contents", []) or []:
            if hasattr(v, "contents") and not hasattr(v, "origin"):
                walk(v)
            else:
                out[str(getattr(v, "name", ""))] = [str(x) for x in (v.contents or [])]

    walk(bp.root_container)
    return out


def test_view_draws_truth_prediction_and_oracle(loop_run, tmp_path, monkeypatch) -> None:
    seen = []
    real = rc.blueprint

    def spy(*a, **kw):
        bp = real(*a, **kw)
        seen.append((kw.get("flatness"), bp))
        return bp

    monkeypatch.setattr(rc, "blueprint", spy)
    rrd = tmp_path / "loop.rrd"
    r = CliRunner().invoke(cli, ["view", str(loop_run), "--save", str(rrd)])
    assert r.exit_code == 0, r.output
    ch = rrd_chunks(rrd)
    assert np.allclose(_scalars(ch["/flatness/oracle_cv"]), ORACLE)
    assert np.allclose(_scalars(ch["/flatness/predicted_cv"]), PRED)
    assert _scalars(ch["/flatness/truth_cv"])  # the simulator's MembraneState CV
    assert np.allclose(_scalars(ch["/flatness/authority/set_01"]), [0.5] * len(PRED))
    # the blueprint the file was opened with has the tab, and its plot holds the three series
    ((flag, bp),) = seen
    assert flag is True
    views = _view_contents(bp)
    cv_view = next(v for n, v in views.items() if n.startswith("Interior tension CV"))
    for leaf in ("truth_cv", "predicted_cv", "oracle_cv"):
        assert any(f"/flatness/{leaf}" in c for c in cv_view), cv_view
    assert any("/flatness/authority" in c for c in views["Estimated authority per set (0-1)"])


def test_no_flatness_tab_without_the_loop(tmp_path, monkeypatch) -> None:
    path = _write(tmp_path / "plain.mcap", CFG, extra=False)
    seen = []
    real = rc.blueprint
    monkeypatch.setattr(
        rc, "blueprint", lambda *a, **kw: seen.append(kw.get("flatness")) or real(*a, **kw)
    )
    r = CliRunner().invoke(cli, ["view", str(path), "--save", str(tmp_path / "p.rrd")])
    assert r.exit_code == 0, r.output
    assert seen == [False]
    assert not any(n.startswith("Interior tension CV") for n in _view_contents(real([0, 1])))
