"""The demo's moving-phase series: one row per truth sample, even when the membrane worker
gives states more rarely than the series' step (on a loaded machine)."""

from __future__ import annotations

from types import SimpleNamespace

from supervisor import flatness_demo


def test_oracle_series_one_row_per_truth_sample() -> None:
    t0 = 1_800_000_000.0
    # truth every 25 s, series step 10 s: samples at 0, 10 (nearest 0 again), 20 (-> 25), ...
    rows = [(int((t0 + s) * 1e9), 0.05 + 0.001 * s, []) for s in (0.0, 25.0)]
    out = flatness_demo.oracle_series(SimpleNamespace(rows=rows), t0, 1.0, 6.0, 5.0, every_s=10.0)
    assert [r["t_ns"] for r in out] == [r[0] for r in rows]
    assert [r["t_s"] for r in out] == [0.0, 25.0]
    for r, (_, cv, _) in zip(out, rows, strict=True):
        assert r["cv"] == cv and r["oracle_cv"] > 0 and r["ratio"] == cv / r["oracle_cv"]
