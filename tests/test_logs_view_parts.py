"""Pieces of the rerun view: set colours, gaps, map colours, markers, the worst sets."""

from __future__ import annotations

import itertools

import numpy as np
from conftest import rrd_chunks

from contract import wire
from logs import rerun_convert as rc
from logs.palette import SET_COLORS, set_color


def test_twenty_set_colours_are_stable_and_far_apart() -> None:
    cols = [set_color(i) for i in range(20)]
    assert cols == list(SET_COLORS) and cols == [set_color(i) for i in range(20)]
    d = min(max(abs(a - b) for a, b in zip(p, q, strict=True))
            for p, q in itertools.combinations(cols, 2))  # fmt: skip
    assert d >= 40, d
    assert len({set_color(i) for i in range(60)}) == 60


def test_pauses_longer_than_the_gap_become_clears_inside_them() -> None:
    t = np.array([0, 10, 20, 2_000_000_000, 2_000_000_010], np.int64)
    g = rc.gap_times(t)
    assert g.tolist() == [21]
    assert rc.gap_times(t[3:], prev_t_ns=20).tolist() == [21]  # across streamed pieces
    assert rc.gap_times(t[:3]).size == 0


def test_stress_map_marks_slack_and_uses_one_scale() -> None:
    hi = 4e6
    g = np.array([[[0.0, 0.01 * hi], [0.5 * hi, hi]]])
    img = rc.stress_rgb(g, hi)
    assert tuple(img[0, 0, 0]) == rc.SLACK_COLOR and tuple(img[0, 0, 1]) == rc.SLACK_COLOR
    assert tuple(img[0, 1, 1]) != tuple(img[0, 1, 0])  # half and full scale differ
    same = rc.stress_rgb(g * 1.0, hi)
    assert np.array_equal(img, same)


def test_wrinkle_map_tells_edge_band_from_interior() -> None:
    n = 20
    w = np.zeros((1, n, n))
    img = rc.wrinkle_rgb(w)
    assert tuple(img[0, 0, 0]) == rc.WRINKLE_COLORS[("edge", "taut")]
    assert tuple(img[0, n // 2, n // 2]) == rc.WRINKLE_COLORS[("interior", "taut")]
    w[0, n // 2, n // 2] = 1.0
    assert (
        tuple(rc.wrinkle_rgb(w)[0, n // 2, n // 2]) == rc.WRINKLE_COLORS[("interior", "wrinkled")]
    )


def test_markers_for_phases_trips_and_faults() -> None:
    sup = wire.SupervisorEvent(fleet="demo", seq=1, t_ns=5, kind="phase", message="p")
    trip = wire.Event(fleet="demo", set_id=1, seq=1, t_ns=6, kind="lifecycle", message="x",
                      detail={"to": "safe"})  # fmt: skip
    ok = wire.Event(fleet="demo", set_id=1, seq=2, t_ns=7, kind="lifecycle", message="x",
                    detail={"to": "active"})  # fmt: skip
    fault = wire.Event(fleet="demo", set_id=1, seq=3, t_ns=8, kind="fault", message="f")
    assert [rc.marker_kind(m) for m in (sup, trip, ok, fault)] == ["phase", "trip", None, "fault"]


def test_blueprint_follows_the_end_and_shows_the_worst_sets() -> None:
    bp = rc.blueprint([0, 1, 2], True, worst=[2, 0])
    assert str(bp.time_panel.play_state).lower().endswith("following")
    names = []

    def walk(c) -> None:
        for v in getattr(c, "contents", []) or []:
            if hasattr(v, "contents") and not hasattr(v, "origin"):
                walk(v)
            else:
                names.append(str(getattr(v, "name", "")))

    walk(bp.root_container)
    assert any("Worst 2 sets" in n for n in names), names
    assert any("applied command" in n for n in names)


def test_map_legend_labels_stay_apart_at_any_zoom(tmp_path) -> None:
    """Labels keep their size on screen, so they must be spaced by a share of the map (>= a
    fifth of its height) and sit right of it; read back from a saved recording."""
    import rerun as rr

    from logs.rerun_convert import send_map_legends

    n = 160
    rec = rr.RecordingStream("legend-test")
    path = tmp_path / "legend.rrd"
    rec.save(path)
    send_map_legends(rec, n, 4e6)
    rec.flush()
    rec.disconnect()
    cols = {
        f"{ent}|{name}": [
            v for rb in batches if name in rb.schema.names for v in rb.column(name).to_pylist()
        ]
        for ent, batches in rrd_chunks(path).items()
        for name in {n for rb in batches for n in rb.schema.names}
    }
    for ent in ("/membrane/stress_legend/labels", "/membrane/wrinkle_legend/labels"):
        (pos,) = cols[f"{ent}|Points2D:positions"]
        pos = np.asarray(pos, float)
        ys = np.sort(pos[:, 1])
        assert np.diff(ys).min() >= n / 5, (ent, ys)
        assert pos[:, 0].min() > n, (ent, pos)
