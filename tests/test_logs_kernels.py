"""The MCAP chunk kernels agree with their plain-Python references, and the bulk msgspec
decoder of logs.columns keeps exactly the messages wire.decode accepts."""

from __future__ import annotations

import re
import struct

import msgspec
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from contract import wire
from logs import columns, synth
from logs import mcap_kernels as jk
from logs.reader import Batch


def _records(payloads: list[bytes]) -> bytes:
    out = b""
    for i, p in enumerate(payloads):
        body = struct.pack("<HIQQ", i % 3, i, 1000 + i, 2000 + i) + p
        out += bytes([0x05]) + struct.pack("<Q", len(body)) + body
        if i == 1:  # a non-message record in between (a channel)
            ch = struct.pack("<HH", 7, 0) + struct.pack("<I", 1) + b"t" + struct.pack("<I", 4)
            ch += b"json" + struct.pack("<I", 0)
            out += bytes([0x04]) + struct.pack("<Q", len(ch)) + ch
    return out


def test_scan_chunk_matches_reference_and_stops_at_a_cut_record() -> None:
    data = _records([b'{"a":1}', b"xyz", b"", b'{"b":[1,2]}'])
    n, op, rs, re_, cid, seq, lt, pt, ds = jk.scan_chunk(np.frombuffer(data, np.uint8))
    got = list(
        zip(
            op.tolist(),
            rs.tolist(),
            re_.tolist(),
            cid.tolist(),
            seq.tolist(),
            lt.tolist(),
            pt.tolist(),
            ds.tolist(),
            strict=True,
        )
    )
    assert got == jk.scan_chunk_ref(data)
    assert n == 5 and op.tolist().count(0x05) == 4
    cut = data[:-3]
    n2 = jk.scan_chunk(np.frombuffer(cut, np.uint8))[0]
    assert n2 == 4 == len(jk.scan_chunk_ref(cut))


def test_synth_templates_equal_wire_encode() -> None:
    cfg = synth.SynthConfig(sets=4, duration_s=0.5, rate_hz=100)
    for sid in range(4):
        _, pays = synth.state_payloads(cfg, sid)
        for p in pays[::7]:
            msg = wire.decode("state", p)
            assert wire.encode(msg) == p


def _mutants(good: bytes, rng: np.random.Generator, n: int) -> list[bytes]:
    """Valid State payloads and damaged ones (every reason code of the checks)."""
    g = good.decode()
    edits = [
        lambda s: s,
        lambda s: s.replace('"tension_n":', '"tension_n":1e9,"x":'),  # unknown field
        lambda s: s.replace('"mode":"active"', '"mode":"flying"'),  # bad enum
        lambda s: s.replace(',"mode":"active"', ""),  # missing required enum
        lambda s: s.replace('"setpoint_n":6.0', '"setpoint_n":-1.0'),  # below min
        lambda s: s.replace('"voltage_v":', '"voltage_v":8,"voltage_v":'),  # duplicate key
        lambda s: s.replace('"seq":0', '"seq":0.5'),  # int with a fraction
        lambda s: s.replace('"seq":0', '"seq":"0"'),  # int as text
        lambda s: s.replace('"faults":[]', '"faults":"none"'),  # list as text
        lambda s: s.replace('"fleet":"demo"', '"fleet":7'),  # str as number
        lambda s: s.replace('"schema":"sma.state/1"', '"schema":"sma.state/2"'),
        lambda s: s.replace(',"u_ff_v":', ',"u_ff_v":2.9000000000000004,"q":'),
        lambda s: re.sub(r'"u_fb_v":[^,]*', '"u_fb_v":1e-30', s),  # exact parse elsewhere
        lambda s: re.sub(r'"u_fb_v":[^,]*', '"u_fb_v":1e999', s),  # inf: above max
        lambda s: re.sub(r'"u_fb_v":[^,]*', '"u_fb_v":0.12345678901234567891', s),
        lambda s: re.sub(r'"u_ff_v":[^,]*', '"u_ff_v":-1234.5678901234567e-1', s),
        lambda s: s.replace(',"temperature_c":', ' , "temperature_c" : '),  # whitespace
        lambda s: s.replace(',"temperature_c":', ',"temperature_c":true,"t":'),
        lambda s: s.replace('"temperature_c":', '"temperature_c":-'),
        lambda s: s.replace(',"u_ff_v":', ',"u_ff_v":1,"u_ff_v":"x","z":'),
        lambda s: s.replace(',"missed_deadlines":0', ""),  # optional: the default
        lambda s: s.replace('"t_ns":', '"t_ns":-'),  # below min
        lambda s: s[:-1] + ",}",  # trailing comma
        lambda s: s[: len(s) // 2],  # cut
        lambda s: "[" + s + "]",
        lambda s: s.replace("{", "{ ", 1).replace("}", " }"),
    ]
    return [edits[int(rng.integers(len(edits)))](g).encode() for _ in range(n)]


def _batch(payloads: list[bytes], chan: np.ndarray, gap: bytes = b"") -> Batch:
    raw = gap.join(payloads)
    lens = np.array([len(p) for p in payloads], np.int64)
    ends = np.cumsum(lens + len(gap)) - len(gap)
    n = len(payloads)
    return Batch(
        np.frombuffer(raw, np.uint8),
        raw,
        chan,
        np.arange(n, dtype=np.int64),
        np.arange(n, dtype=np.int64) + 10,
        np.arange(n, dtype=np.int64) + 20,
        (ends - lens).astype(np.int64),
        ends.astype(np.int64),
    )


def _reason(p: bytes) -> str:
    try:
        wire.decode("state", p)
    except wire.WireError as e:
        return e.reason
    return ""


def test_bulk_decode_keeps_what_wire_decode_accepts_on_damaged_messages() -> None:
    """Columns, channel grouping, invalid counts and first reasons equal wire.decode's."""
    from logs import rerun_convert as rc

    rng = np.random.default_rng(5)
    _, pays = synth.state_payloads(synth.SynthConfig(sets=1, duration_s=0.5), 0)
    payloads = [*pays, *_mutants(pays[0], rng, 1500)]
    rng.shuffle(payloads)
    n = len(payloads)
    chan = rng.integers(1, 6, n).astype(np.int64)
    b = _batch(payloads, chan)
    rows = np.flatnonzero(rng.random(n) < 0.9)
    spec = columns.SPECS["state"]
    valid = [i for i in rows.tolist() if not _reason(payloads[i])]
    assert 100 < len(valid) < len(rows) - 500  # both kinds are well represented
    order = sorted(valid, key=lambda i: chan[i])  # grouped by channel, file order inside
    want = [wire.decode("state", payloads[i]) for i in order]
    for keep in (None, frozenset(rc.STATE_FIELDS)):
        part = columns._fast_compute(spec, b, rows, keep)
        assert part.rows == len(valid)
        assert part.ids == sorted({int(chan[i]) for i in valid})
        np.testing.assert_array_equal(part.log_time, [i + 10 for i in order])
        np.testing.assert_array_equal(part.publish_time, [i + 20 for i in order])
        names = rc.STATE_FIELDS if keep else [f.name for f in wire.field_specs("state")]
        assert set(part.cols) == set(names)
        for name in names:
            got = part.cols[name]
            if name == "mode":
                assert [wire.MODES[i] for i in got] == [m.mode for m in want]
            elif name in ("fleet", "faults"):
                assert [msgspec.json.decode(t) for t in got.tolist()] == [
                    list(getattr(m, name)) if name == "faults" else m.fleet for m in want
                ]
            else:
                np.testing.assert_array_equal(got, [getattr(m, name) for m in want], name)
        bad = {cid: (cnt, why) for cid, cnt, why in part.bad}
        for cid in set(chan[rows].tolist()):
            mine = [i for i in rows.tolist() if chan[i] == cid and i not in set(valid)]
            if mine:
                assert bad[cid] == (len(mine), _reason(payloads[mine[0]]))
        got_split = columns._split([part, part])
        for cid, c in got_split.items():
            k = part.ids.index(cid)
            a, e = part.bounds[k], part.bounds[k + 1]
            np.testing.assert_array_equal(c["_log_time"], np.tile(part.log_time[a:e], 2))


def test_a_payload_cannot_borrow_its_neighbours_bytes() -> None:
    """Payloads that form valid States only when joined are each rejected (one decode per
    payload: nothing spans a message boundary), and oversized ones like wire.decode does."""
    good = wire.encode(
        wire.State(
            fleet="f",
            set_id=1,
            seq=1,
            t_ns=1,
            mode="active",
            setpoint_n=1.0,
            tension_n=1.0,
            voltage_v=1.0,
        )
    ).decode()
    head, tail = good[: good.index('"faults":[') + 10], good[good.index('"faults":[') + 10 :]
    halves = [head.encode(), tail.encode()]  # '{..."faults":[' + ']...}'
    big = good.replace('"fleet":"f"', '"fleet":"f","pad":"' + "x" * 70000 + '"').encode()
    payloads = [good.encode(), *halves, good.encode(), big, b"", b"{", b"}"]
    assert (halves[0] + halves[1]).decode() == good  # the buffer holds a valid State there
    b = _batch(payloads, np.ones(len(payloads), np.int64))
    part = columns._fast_compute(columns.SPECS["state"], b, np.arange(len(payloads)))
    assert part.rows == 2 and part.bad[0][1] == len(payloads) - 2
    np.testing.assert_array_equal(part.log_time, [10, 13])


def test_row_types_are_the_wire_types() -> None:
    """The bulk rows have the wire types' fields, annotations (bounds), defaults and tag."""
    for t, spec in columns.SPECS.items():
        cls = wire.MESSAGE_TYPES[t]
        want = [(f.name, f.type, f.required) for f in msgspec.structs.fields(cls)]
        got = [(f.name, f.type, f.required) for f in msgspec.structs.fields(spec.row)]
        assert got == want
        assert spec.row.__struct_config__.tag == cls.schema_id()
        assert spec.row.__struct_config__.forbid_unknown_fields


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 40), st.integers(-(2**62), 2**62)), min_size=1))
def test_channel_stats_matches_numpy(rows: list[tuple[int, int]]) -> None:
    cid = np.array([r[0] for r in rows], np.int64)
    lt = np.array([r[1] for r in rows], np.int64)
    got = jk.channel_stats(cid, lt)
    want = jk.channel_stats_ref(cid, lt)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)
