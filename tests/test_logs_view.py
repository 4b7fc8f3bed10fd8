"""MCAP -> rerun: the .rrd verifies and holds exactly the recorded samples."""

from __future__ import annotations

import subprocess
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import BIN

from contract import wire
from logs import columns, synth
from logs.cli import main as cli

RERUN = BIN / "rerun"


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("view") / "demo.mcap"
    synth.write_mcap(p, synth.SynthConfig(sets=4, duration_s=6))
    return p


@pytest.fixture(scope="module")
def chunked(tmp_path_factory) -> Path:
    """The same kind of run in small chunks (~40 messages each), so loading streams."""
    p = tmp_path_factory.mktemp("view") / "chunked.mcap"
    synth.write_mcap(p, synth.SynthConfig(sets=4, duration_s=6), chunk_size=16_000)
    return p


def _read_rrd(path: Path) -> dict[str, list]:
    import rerun.chunk as rc

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = rc.RrdReader(str(path))
        out: dict[str, list] = {}
        for ch in reader.stream().to_chunks():
            out.setdefault(ch.entity_path, []).append(ch.to_record_batch())
    return out


def _column(batches: list, name: str, time_name: str = "time") -> tuple[np.ndarray, list]:
    ts, vals = [], []
    for rb in batches:
        if name not in rb.schema.names:
            continue
        ts.append(rb.column(time_name).cast("int64").to_numpy())
        vals.extend(rb.column(name).to_pylist())
    order = np.argsort(np.concatenate(ts), kind="stable")
    return np.concatenate(ts)[order], [vals[i] for i in order]


def test_view_rrd_verifies_and_reads_back_the_same_samples(recording, tmp_path) -> None:
    out = tmp_path / "demo.rrd"
    r = CliRunner().invoke(cli, ["view", str(recording), "--save", str(out)])
    assert r.exit_code == 0, r.output
    v = subprocess.run(
        [str(RERUN), "rrd", "verify", str(out)], capture_output=True, text=True, timeout=120
    )
    assert v.returncode == 0, v.stdout + v.stderr
    rrd = _read_rrd(out)
    ref = columns.decode_ref(recording)
    for sid in range(4):
        msgs = ref[wire.state_key("demo", sid)]
        t_ref = np.array([m.t_ns for m in msgs])
        for leaf, field in [
            ("tension", "tension_n"),
            ("setpoint", "setpoint_n"),
            ("voltage", "voltage_v"),
            ("u_ff", "u_ff_v"),
            ("u_fb", "u_fb_v"),
        ]:
            t, vals = _column(rrd[f"/sets/set_{sid:02d}/{leaf}"], "Scalars:scalars")
            assert np.array_equal(t, t_ref)
            assert np.array_equal(
                np.array([x[0] for x in vals]), np.array([getattr(m, field) for m in msgs])
            ), (sid, leaf)
        t, vals = _column(rrd[f"/sets/set_{sid:02d}/error"], "Scalars:scalars")
        assert np.array_equal(
            np.array([x[0] for x in vals]), np.array([m.setpoint_n - m.tension_n for m in msgs])
        )
        t, pts = _column(rrd[f"/sets/set_{sid:02d}/hysteresis"], "Points2D:positions")
        flat = np.array([p for batch in pts for p in batch])
        assert flat.shape == (len(msgs), 2)  # every sample appears once in the loop plot
        assert np.allclose(flat[:, 0], [m.voltage_v for m in msgs], atol=1e-5)
    n_events = sum(len(v) for k, v in ref.items() if k.endswith("event"))
    got = sum(len(_column(b, "TextLog:text")[1]) for e, b in rrd.items() if e.startswith("/events"))
    assert got == n_events > 0
    memb = ref[wire.membrane_state_key("demo")]
    t, vals = _column(rrd["/membrane/wrinkled_fraction"], "Scalars:scalars")
    assert [x[0] for x in vals] == [m.wrinkled_fraction for m in memb]
    assert "/membrane/stress" in rrd and "/membrane/wrinkles" in rrd
    # the blueprint is in the file
    import rerun.chunk as rc

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert rc.RrdReader(str(out)).blueprints()


def test_columns_load_equals_the_reference_decoder(recording) -> None:
    loaded = columns.load(recording)
    ref = columns.decode_ref(recording)
    assert set(loaded.tables) == set(ref)
    for topic, tab in loaded.tables.items():
        assert len(tab) == len(ref[topic]) and tab.invalid == 0
        if tab.msg_type == "state":
            for f in (
                "t_ns",
                "seq",
                "setpoint_n",
                "tension_n",
                "voltage_v",
                "temperature_c",
                "missed_deadlines",
            ):
                assert np.array_equal(tab.cols[f], [getattr(m, f) for m in ref[topic]]), f
            assert [wire.MODES[i] for i in tab.cols["mode"]] == [m.mode for m in ref[topic]]


def test_streamed_load_hands_over_the_same_rows_in_pieces(chunked) -> None:
    from logs import rerun_convert as rc

    full = columns.load(chunked)
    pieces: dict[str, list[columns.Table]] = {}
    loaded = columns.load(
        chunked,
        on_rows=lambda t: pieces.setdefault(t.topic, []).append(t),
        flush_rows=300,
        fields={"state": rc.STATE_FIELDS},
    )
    states = [t for t in full.tables if full.tables[t].msg_type == "state"]
    assert states and set(states) <= set(pieces)
    for topic in states:
        got = pieces[topic]
        assert len(got) > 2  # really streamed in several pieces
        ref = full.tables[topic]
        assert np.array_equal(np.concatenate([g.log_time for g in got]), ref.log_time)
        assert set(got[0].cols) == set(rc.STATE_FIELDS)
        for f in rc.STATE_FIELDS:
            assert np.array_equal(np.concatenate([g.cols[f] for g in got]), ref.cols[f]), f
        assert len(loaded.tables[topic]) == 0  # streamed rows are not kept
    # low-rate types are still loaded whole
    for topic, tab in full.tables.items():
        if tab.msg_type not in columns.FAST_TYPES:
            assert loaded.tables[topic].messages == tab.messages


def test_streamed_conversion_equals_the_one_shot_conversion(chunked, tmp_path) -> None:
    import rerun as rr

    from logs import rerun_convert as rc

    one, streamed = tmp_path / "one.rrd", tmp_path / "streamed.rrd"
    full = columns.load(chunked)
    rec = rr.RecordingStream("t", recording_id="one")
    rec.save(str(one))
    rc.convert(full, rec)
    rec.flush()
    rec.disconnect()
    rec = rr.RecordingStream("t", recording_id="streamed")
    rec.save(str(streamed))
    sids = sorted(full.set_tables("state"))
    rc.send_series_styles(rec, sids)
    stream = rc.StateStream(rec)
    # 250-row pieces cut the 1 s hysteresis windows (100 samples) mid-way
    loaded = columns.load(
        chunked,
        on_rows=lambda t: stream.add(t.set_id, rc.state_columns(t)),
        flush_rows=250,
        fields={"state": rc.STATE_FIELDS},
    )
    n = stream.finish()
    rc.convert_low_rate(loaded, rec)
    rec.flush()
    rec.disconnect()
    assert n == sum(len(t) for t in full.set_tables("state").values()) * len(rc.STATE_SERIES)
    a, b = _read_rrd(one), _read_rrd(streamed)
    assert set(a) == set(b)
    for sid in sids:
        for leaf in [*rc.STATE_SERIES, "hysteresis"]:
            ent = f"/sets/set_{sid:02d}/{leaf}"
            name = "Points2D:positions" if leaf == "hysteresis" else "Scalars:scalars"
            ta, va = _column(a[ent], name)
            tb, vb = _column(b[ent], name)
            assert np.array_equal(ta, tb) and va == vb, ent  # hysteresis: same batches


def test_columns_rejects_out_of_contract_messages(tmp_path) -> None:
    from logs.recorder import Recorder, RecorderConfig

    p = tmp_path / "mixed.mcap"
    rec = Recorder(RecorderConfig(output=p, query_models=False))
    rec._open_next()
    _, pays = synth.state_payloads(synth.SynthConfig(sets=1, duration_s=0.05), 0)
    key = wire.state_key("demo", 0)
    good = pays[0].decode()
    bad = [
        good.replace('"tension_n":', '"tension_n":1e9,"x":'),  # unknown field
        good.replace('"mode":"active"', '"mode":"flying"'),
        good.replace('"setpoint_n":6.0', '"setpoint_n":-1.0'),
        good.replace('"seq":0', '"seq":0.5'),
        good.replace('"faults":[]', '"faults":"none"'),
    ]
    for i, b in enumerate([good, *bad]):
        rec._write_one(1000 + i, key, b.encode())
    rec._file.finish(None)
    tab = columns.load(p).tables[key]
    assert len(tab) == 1 and tab.invalid == 5
    for b in bad:
        with pytest.raises(wire.WireError):
            wire.decode("state", b.encode())


@pytest.mark.browser
@pytest.mark.slow
def test_web_viewer_renders_in_headless_chromium(recording, tmp_path) -> None:
    import shutil

    chrome = shutil.which("chromium") or shutil.which("chromium-browser")
    if chrome is None:
        pytest.skip("no chromium installed (Debian: apt-get install chromium)")
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
    from readme_screenshot import screenshot

    png = tmp_path / "view.png"
    rrd = tmp_path / "v.rrd"
    assert CliRunner().invoke(cli, ["view", str(recording), "--save", str(rrd)]).exit_code == 0
    stats = screenshot(
        rrd, png, chrome=chrome, size=(1280, 800), wait_s=60.0, min_series_pixels=500
    )
    # not blank: many distinct colours, a real spread of brightness, and the plots' own
    # series colours on screen (not only the viewer's chrome or its welcome page)
    assert stats["distinct_colours"] > 200, stats
    assert stats["std"] > 10, stats
    assert stats["series_pixels"] >= 500, stats


def test_rgb_lookup_table_matches_matplotlib_colormap() -> None:
    """The cached colour table gives the same pixels as calling matplotlib (NaN, flat maps)."""
    import warnings

    import numpy as np

    from logs.rerun_convert import _rgb, _rgb_many, _rgb_ref

    rng = np.random.default_rng(0)
    for cmap in ("viridis", "magma"):
        grids = []
        for k in range(30):
            v = rng.normal(size=400) * rng.uniform(0.1, 1e6)
            if k % 5 == 0:
                v[rng.integers(0, 400, 5)] = np.nan
            if k % 7 == 0:
                v[:] = 3.0
            if k == 29:
                v[:] = np.nan
            else:
                assert np.array_equal(_rgb(v, 20, cmap), _rgb_ref(v, 20, cmap)), (cmap, k)
            grids.append(v.tolist())
        many = _rgb_many(grids, 20, cmap)  # all at once: the same pixels image by image
        for k, v in enumerate(grids):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # nanmin of the all-NaN grid
                one = _rgb(np.array(v), 20, cmap)
            assert np.array_equal(many[k], one), (cmap, k)
