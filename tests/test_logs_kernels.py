"""The numba chunk/JSON kernels agree with their plain-Python references (and with wire)."""

from __future__ import annotations

import json
import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from actuator_agent import wire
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
