"""CSV records: loading, validation errors that name the file and the problem, resampling."""

from __future__ import annotations

import numpy as np
import pytest

from actuator_agent.model.records import MIN_SAMPLES, Record, RecordError, load_record, load_records


def write(path, header, rows):
    lines = [header] + [",".join(str(v) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def good_rows(n=200, period=0.01):
    t = np.arange(n) * period
    u = 3 - 3 * np.cos(2 * np.pi * t / (n * period))
    y = 1 + 0.5 * u
    return [(f"{a:.6f}", b, c) for a, b, c in zip(t, u, y, strict=True)]


def test_loads_good_record_and_roundtrips(tmp_path):
    p = write(tmp_path / "r.csv", "t_s,voltage_v,tension_n", good_rows())
    r = load_record(p)
    assert r.n == 200 and r.period_s == pytest.approx(0.01) and not r.resampled
    assert r.source == str(p) and r.temperature_c is None
    q = tmp_path / "copy.csv"
    r.save_csv(q)
    r2 = load_record(q)
    np.testing.assert_allclose(r2.voltage_v, r.voltage_v, rtol=1e-8)
    np.testing.assert_allclose(r2.tension_n, r.tension_n, rtol=1e-8)


def test_optional_temperature_extra_columns_comments(tmp_path):
    rows = [(*r, 25.0 + k, "x") for k, r in enumerate(good_rows())]
    p = tmp_path / "r.csv"
    p.write_text(
        "# a comment\ntension_n,t_s,voltage_v,temperature_c,note\n"
        + "\n".join(f"{c},{a},{b},{d},{e}" for a, b, c, d, e in rows)
        + "\n"
    )
    r = load_record(p)
    assert r.temperature_c is not None and r.temperature_c[3] == 28.0
    assert r.tension_n[0] == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("header", "mutate", "message"),
    [
        ("t_s,voltage_v", None, "missing column(s) tension_n"),
        ("time,voltage_v,tension_n", None, "missing column(s) t_s"),
        ("t_s,voltage_v,tension_n", ("nan", 1), "non-finite value(s) (NaN/inf), first at line 12"),
        ("t_s,voltage_v,tension_n", ("abc", 2), "line 12, column tension_n: not a number: 'abc'"),
        ("t_s,voltage_v,tension_n", ("time", 0), "time is not strictly increasing"),
        ("t_s,voltage_v,tension_n", ("short", 0), "too short"),
        ("t_s,voltage_v,tension_n", ("constant", 1), "voltage_v is constant"),
        ("t_s,voltage_v,tension_n", ("gap", 0), "gap in sampling"),
        ("t_s,voltage_v,tension_n", ("ragged", 0), "line 5 has 2 field(s)"),
    ],
)
def test_bad_records_name_file_and_problem(tmp_path, header, mutate, message):
    rows = [list(r) for r in good_rows()]
    if mutate is not None:
        what, col = mutate
        if what in ("nan", "abc"):
            rows[10][col] = what
        elif what == "time":
            rows[20][0], rows[21][0] = rows[21][0], rows[20][0]
        elif what == "short":
            rows = rows[: MIN_SAMPLES - 1]
        elif what == "constant":
            for r in rows:
                r[1] = 2.5
        elif what == "gap":
            for r in rows[100:]:
                r[0] = f"{float(r[0]) + 1.0:.6f}"
        elif what == "ragged":
            rows[3] = rows[3][:2]
    if header == "t_s,voltage_v":
        rows = [r[:2] for r in rows]
    p = write(tmp_path / "bad.csv", header, rows)
    with pytest.raises(RecordError) as ei:
        load_record(p)
    assert str(p) in str(ei.value)
    assert message in str(ei.value)


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(RecordError, match="no such file"):
        load_record(tmp_path / "nope.csv")
    (tmp_path / "empty.csv").write_text("# only a comment\n")
    with pytest.raises(RecordError, match="empty file"):
        load_record(tmp_path / "empty.csv")


def test_jittered_sampling_is_resampled_onto_a_uniform_grid(tmp_path):
    rng = np.random.default_rng(0)
    n = 400
    t = np.arange(n) * 0.01 + rng.uniform(-0.002, 0.002, n)
    t[0] = 0.0
    u = 3 + 3 * np.sin(t)
    y = 2 * u
    r = Record.from_arrays(t, u, y, source="jitter")
    assert r.resampled and "resampled" in r.notes[0]
    assert np.allclose(np.diff(r.t_s), r.period_s)
    np.testing.assert_allclose(r.tension_n, 2 * r.voltage_v, atol=1e-12)  # linear interp
    with pytest.raises(RecordError, match="non-uniform sampling"):
        Record.from_arrays(t, u, y, source="jitter", resample=False)


def test_load_records_stops_at_first_bad(tmp_path):
    good = write(tmp_path / "g.csv", "t_s,voltage_v,tension_n", good_rows())
    bad = write(tmp_path / "b.csv", "t_s,voltage_v", [r[:2] for r in good_rows()])
    assert len(load_records([str(good), str(good)])) == 2
    with pytest.raises(RecordError, match=r"b\.csv"):
        load_records([str(good), str(bad)])
