"""The numba chunk/JSON kernels agree with their plain-Python references (and with wire)."""

from __future__ import annotations

import json
import re
import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from contract import wire
from logs import json_kernels as jk
from logs import synth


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


def _decimal_texts(vals: list[float]) -> list[bytes]:
    return [json.dumps(v).encode() for v in vals]


def _parse(texts: list[bytes]):
    data = b" ".join(texts)
    spans, pos = [], 0
    for t in texts:
        spans.append((pos, pos + len(t)))
        pos += len(t) + 1
    return jk.parse_numbers(np.frombuffer(data, np.uint8), np.array(spans, np.int64))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=50))
def test_parse_numbers_is_exact_where_it_claims(vals: list[float]) -> None:
    texts = _decimal_texts(vals)
    v, _, status, _ = _parse(texts)
    ref = jk.parse_numbers_ref(texts)
    for i, r in enumerate(ref):
        assert status[i] in (1, 2)
        if status[i] == 1:
            assert v[i] == r and np.signbit(v[i]) == np.signbit(r), texts[i]


def test_parse_numbers_fast_path_covers_typical_values_and_rejects_bad_ones() -> None:
    rng = np.random.default_rng(0)
    vals = np.concatenate(
        [rng.normal(6, 2, 5000), rng.uniform(0, 7, 5000), rng.normal(0, 1e-7, 2000)]
    ).tolist()
    v, _, status, _ = _parse(_decimal_texts(vals))
    assert (status == 1).mean() > 0.999  # the exact fallback is for rare values only
    assert np.array_equal(v[status == 1], np.array(vals)[status == 1])
    bad = [b"01", b"1.", b"-", b"1e", b"+1", b"NaN", b"true", b'"1"', b"1.5x", b".5"]
    _, _, status, _ = _parse(bad)
    assert (status == -1).all()
    _, iv, _, iok = _parse(
        [
            b"9223372036854775807",
            b"-9223372036854775808",
            b"9223372036854775808",
            b"1.0",
            b"1700000000123456789",
        ]
    )
    assert iok.tolist() == [True, True, False, False, True]
    assert iv[0] == 2**63 - 1 and iv[1] == -(2**63) and iv[4] == 1700000000123456789


def test_extract_matches_json_loads() -> None:
    objs = [
        b'{"schema":"x","a":1,"b":2.5,"c":"s\\"}","d":[1,{"e":"]"}]}',
        b' { "b" : -3e2 , "a" : 7 } ',
        b'{"a":1,}',
        b"[1,2]",
        b'{"a":"1"}',
        b'{"zz":1}',
        b'{"a":1.5}',
        b"{}",
    ]
    data = b"".join(objs)
    starts, ends, pos = [], [], 0
    for o in objs:
        starts.append(pos)
        pos += len(o)
        ends.append(pos)
    keys = ["schema", "a", "b", "c", "d"]
    km, kl = jk.key_matrix(keys)
    kinds = np.array([2, 0, 1, 2, 2], np.int8)
    req = np.array([False, True, False, False, False])
    lo = np.full(5, -np.inf)
    hi = np.full(5, np.inf)
    buf = np.frombuffer(data, np.uint8)
    fval, ival, spans, _status, reason = jk.extract(
        buf, np.array(starts), np.array(ends), km, kl, kinds, req, lo, hi
    )
    ref = jk.find_fields_ref(data, starts, ends, keys)
    assert reason.tolist()[:3] == [0, 0, jk.R_NOT_OBJECT]
    assert reason[3] == jk.R_NOT_OBJECT and ref[3] == ["BAD"] * 5
    assert reason[4] == 8 + 4 * 1 + 1  # "a" must be an integer
    assert reason[5] == jk.R_UNKNOWN_FIELD
    assert reason[6] == 8 + 4 * 1 + 1
    assert reason[7] == 8 + 4 * 1  # missing required "a"
    assert ival[0, 1] == ref[0][1] == 1 and fval[0, 2] == ref[0][2] == 2.5
    assert ival[1, 1] == 7 and fval[1, 2] == -300.0
    for k in (3, 4):
        s, e = spans[0, k]
        assert json.loads(data[s:e]) == ref[0][k]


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


def test_extract_columns_equals_the_unfused_path_on_damaged_messages() -> None:
    """The fused kernel gives the unfused path's columns, channel grouping and first reasons."""
    from logs import columns
    from logs import rerun_convert as rc
    from logs.reader import Batch

    rng = np.random.default_rng(5)
    _, pays = synth.state_payloads(synth.SynthConfig(sets=1, duration_s=0.5), 0)
    good = pays[0]
    payloads = [*pays, *_mutants(good, rng, 1500)]
    rng.shuffle(payloads)
    raw = b"".join(payloads)
    ends = np.cumsum([len(p) for p in payloads])
    starts = ends - np.array([len(p) for p in payloads])
    n = len(payloads)
    chan = rng.integers(1, 6, n).astype(np.int64)
    b = Batch(
        np.frombuffer(raw, np.uint8),
        raw,
        chan,
        np.arange(n, dtype=np.int64),
        np.arange(n, dtype=np.int64) + 10,
        np.arange(n, dtype=np.int64) + 20,
        starts.astype(np.int64),
        ends.astype(np.int64),
    )
    rows = np.flatnonzero(rng.random(n) < 0.9)
    spec = columns.SPECS["state"]
    for keep in (None, frozenset(rc.STATE_FIELDS)):
        new = columns._fast_compute(spec, b, rows, keep)
        ref = columns._fast_compute_ref(spec, b, rows, keep)
        assert new.ids == ref.ids and new.bounds == ref.bounds
        assert new.bad == ref.bad and sum(x[1] for x in new.bad) > 500
        assert {x[2] for x in new.bad} >= {jk.R_NOT_OBJECT, jk.R_UNKNOWN_FIELD}
        np.testing.assert_array_equal(new.log_time, ref.log_time)
        np.testing.assert_array_equal(new.publish_time, ref.publish_time)
        got, want = columns._split([new, new]), columns._split([ref, ref])
        assert list(got) == list(want)
        for cid, c in got.items():
            assert list(c) == list(want[cid])
            for k, v in c.items():
                assert v.dtype == want[cid][k].dtype, k
                np.testing.assert_array_equal(v, want[cid][k], err_msg=k)
        # the rows kept are the messages wire.decode accepts (the fast path also rejects
        # duplicate keys, which json.loads would resolve to the last)
        valid = [i for i in rows.tolist() if _decodes(payloads[i])]
        assert new.rows == len(valid)
        mask = np.isin(np.arange(n), valid)
        kept = np.argsort(chan[mask], kind="stable")
        got_u_fb = np.concatenate([c["u_fb_v"][: len(c["u_fb_v"]) // 2] for c in got.values()])
        want_u_fb = [wire.decode("state", payloads[i]).u_fb_v for i in np.array(valid)[kept]]
        np.testing.assert_array_equal(got_u_fb, want_u_fb)


def _decodes(p: bytes) -> bool:
    """wire.decode accepts it and no key repeats."""
    try:
        wire.decode("state", p)
    except wire.WireError:
        return False
    pairs = json.loads(p, object_pairs_hook=lambda kv: [k for k, _ in kv])
    return len(pairs) == len(set(pairs))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 40), st.integers(-(2**62), 2**62)), min_size=1))
def test_channel_stats_matches_numpy(rows: list[tuple[int, int]]) -> None:
    cid = np.array([r[0] for r in rows], np.int64)
    lt = np.array([r[1] for r in rows], np.int64)
    got = jk.channel_stats(cid, lt)
    want = jk.channel_stats_ref(cid, lt)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)
