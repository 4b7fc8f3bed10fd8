"""numba kernels that turn a decompressed MCAP chunk into columns without a json.loads per message.

Converting an hour of a 20-set fleet means 7.2 M JSON messages; ``json.loads`` costs ~5 us each
(40 s), so the hot path scans the bytes instead: :func:`scan_chunk` splits a chunk into records,
:func:`find_fields` locates the top-level values of wanted keys in flat JSON objects, and
:func:`parse_numbers` converts them. Floats are exact on the Clinger fast path (<= 15
mantissa <= 2**53 and |exponent| <= 22); the rest are flagged and the caller
parses them exactly with numpy. :func:`extract_columns` fuses locating, parsing, checking and
grouping by channel into one nogil pass (the loader's hot path; :func:`extract` plus numpy is
its reference). Each kernel has a plain-Python reference (``*_ref``) that tests compare against.
"""

from __future__ import annotations

import json
import math
import struct

import numpy as np
from numba import njit

OP_MESSAGE = 0x05

_POW10 = np.array([10.0**i for i in range(23)], dtype=np.float64)


# --------------------------------------------------------------------------- chunk records


@njit(cache=True, nogil=True)
def scan_chunk(buf: np.ndarray) -> tuple:
    """Split the records of a decompressed chunk.

    Returns (n, opcode, rec_start, rec_end, channel_id, sequence, log_time, publish_time,
    data_start) where rec_start/rec_end bound the record body and, for messages, data runs from
    data_start to rec_end. A record running past the buffer ends the scan (n counts the whole
    records only).
    """
    size = buf.shape[0]
    cap = size // 23 + 1  # the smallest record (a schema) is 23 bytes
    opcode = np.empty(cap, np.uint8)
    rec_start = np.empty(cap, np.int64)
    rec_end = np.empty(cap, np.int64)
    channel_id = np.empty(cap, np.int64)
    sequence = np.empty(cap, np.int64)
    log_time = np.empty(cap, np.int64)
    publish_time = np.empty(cap, np.int64)
    data_start = np.empty(cap, np.int64)
    pos = 0
    n = 0
    while pos + 9 <= size:
        op = buf[pos]
        length = np.int64(0)
        for i in range(8):
            length |= np.int64(buf[pos + 1 + i]) << (8 * i)
        body = pos + 9
        if length < 0 or body + length > size:
            break
        opcode[n] = op if (op != OP_MESSAGE or length >= 22) else 0  # a too short message
        rec_start[n] = body
        rec_end[n] = body + length
        if op == OP_MESSAGE and length >= 22:
            channel_id[n] = np.int64(buf[body]) | (np.int64(buf[body + 1]) << 8)
            s = np.int64(0)
            for i in range(4):
                s |= np.int64(buf[body + 2 + i]) << (8 * i)
            sequence[n] = s
            lt = np.int64(0)
            pt = np.int64(0)
            for i in range(8):
                lt |= np.int64(buf[body + 6 + i]) << (8 * i)
                pt |= np.int64(buf[body + 14 + i]) << (8 * i)
            log_time[n] = lt
            publish_time[n] = pt
            data_start[n] = body + 22
        else:
            channel_id[n] = 0
            sequence[n] = 0
            log_time[n] = 0
            publish_time[n] = 0
            data_start[n] = 0
        n += 1
        pos = body + length
    return (
        n,
        opcode[:n],
        rec_start[:n],
        rec_end[:n],
        channel_id[:n],
        sequence[:n],
        log_time[:n],
        publish_time[:n],
        data_start[:n],
    )


def scan_chunk_ref(data: bytes) -> list[tuple[int, int, int, int, int, int, int, int]]:
    """Reference of :func:`scan_chunk`: (opcode, start, end, channel, seq, log, pub, data_start)."""
    out = []
    pos = 0
    while pos + 9 <= len(data):
        op = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        body = pos + 9
        if body + length > len(data):
            break
        if op == OP_MESSAGE and length >= 22:
            ch, seq, lt, pt = struct.unpack_from("<HIQQ", data, body)
            out.append((op, body, body + length, ch, seq, lt, pt, body + 22))
        else:
            out.append((op, body, body + length, 0, 0, 0, 0, 0))
        pos = body + length
    return out


@njit(cache=True, nogil=True)
def channel_stats(channel_id: np.ndarray, log_time: np.ndarray) -> tuple:
    """Per channel of a batch, in ascending id order: (ids, counts, min log_time, max log_time).

    One pass instead of np.unique and friends (measured ~2 s an hour on the reading thread).
    """
    n = channel_id.shape[0]
    cmax = 0
    for m in range(n):
        if channel_id[m] > cmax:
            cmax = channel_id[m]
    cnt = np.zeros(cmax + 1, np.int64)
    lo = np.zeros(cmax + 1, np.int64)
    hi = np.zeros(cmax + 1, np.int64)
    for m in range(n):
        c = channel_id[m]
        t = log_time[m]
        if cnt[c] == 0:
            lo[c] = t
            hi[c] = t
        elif t < lo[c]:
            lo[c] = t
        elif t > hi[c]:
            hi[c] = t
        cnt[c] += 1
    ids = np.flatnonzero(cnt)
    return ids.astype(np.int64), cnt[ids], lo[ids], hi[ids]


def channel_stats_ref(channel_id: np.ndarray, log_time: np.ndarray) -> tuple:
    """Reference of :func:`channel_stats` with numpy."""
    ids, inv, counts = np.unique(channel_id, return_inverse=True, return_counts=True)
    lo = np.full(ids.shape[0], np.iinfo(np.int64).max, np.int64)
    hi = np.full(ids.shape[0], np.iinfo(np.int64).min, np.int64)
    np.minimum.at(lo, inv, log_time)
    np.maximum.at(hi, inv, log_time)
    return ids, counts, lo, hi


# --------------------------------------------------------------------------- JSON fields


@njit(cache=True)
def _skip_ws(buf, i, end):
    while i < end and (buf[i] == 32 or buf[i] == 9 or buf[i] == 10 or buf[i] == 13):
        i += 1
    return i


@njit(cache=True)
def _skip_string(buf, i, end):
    """buf[i] is the opening quote; returns the index after the closing quote or -1."""
    i += 1
    while i < end:
        c = buf[i]
        if c == 92:  # backslash
            i += 2
            continue
        if c == 34:
            return i + 1
        i += 1
    return -1


@njit(cache=True)
def _skip_value(buf, i, end):
    """Index after the JSON value starting at buf[i], or -1 if malformed."""
    if i >= end:
        return -1
    c = buf[i]
    if c == 34:
        return _skip_string(buf, i, end)
    if c == 123 or c == 91:  # { [
        depth = 0
        while i < end:
            c = buf[i]
            if c == 34:
                i = _skip_string(buf, i, end)
                if i < 0:
                    return -1
                continue
            if c == 123 or c == 91:
                depth += 1
            elif c == 125 or c == 93:
                depth -= 1
                if depth == 0:
                    return i + 1
            i += 1
        return -1
    # number, true, false, null
    while i < end:
        c = buf[i]
        if c == 44 or c == 125 or c == 93 or c == 32 or c == 9 or c == 10 or c == 13:
            break
        i += 1
    return i


@njit(cache=True)
def _member_open(buf, i, end, nkeys):
    """Before a member of a flat object: (0, i at its key's opening quote), (1, i) at the
    closing brace, (-1, i) malformed (a trailing comma counts: ``nkeys`` members so far)."""
    i = _skip_ws(buf, i, end)
    if i >= end:
        return -1, i
    if buf[i] == 125:
        return (1 if nkeys == 0 else -1), i
    if buf[i] != 34:
        return -1, i
    return 0, i


@njit(cache=True)
def _member_value(buf, ke, end):
    """After a key's closing quote at ``ke``: where its value starts, or -1 (no colon)."""
    i = _skip_ws(buf, ke + 1, end)
    if i >= end or buf[i] != 58:
        return -1
    return _skip_ws(buf, i + 1, end)


@njit(cache=True)
def _member_close(buf, ve, end):
    """After a value ending at ``ve``: (0, i of the next member), (1, i) at the closing
    brace, (-1, i) malformed."""
    i = _skip_ws(buf, ve, end)
    if i < end and buf[i] == 44:
        return 0, i + 1
    if i < end and buf[i] == 125:
        return 1, i
    return -1, i


@njit(cache=True)
def _match_key(buf, ks, klen, keys, key_lens, start):
    """Index of the key ``buf[ks : ks + klen]`` in ``keys``, trying ``start`` first and then
    on (objects written in the order of ``keys`` cost one comparison per key), or -1."""
    nk = keys.shape[0]
    for t in range(nk):
        k = start + t
        if k >= nk:
            k -= nk
        if key_lens[k] != klen:
            continue
        same = True
        for j in range(klen):
            if buf[ks + j] != keys[k, j]:
                same = False
                break
        if same:
            return k
    return -1


@njit(cache=True)
def find_fields(
    buf: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    keys: np.ndarray,
    key_lens: np.ndarray,
) -> np.ndarray:
    """Spans of top-level values of ``keys`` in each flat JSON object buf[starts[m]:ends[m]].

    ``keys`` is a (k, w) uint8 matrix of key names padded with zeros. Returns an int64 array
    (m, k, 2) of [start, end) byte offsets; -1 where a key is absent or the object malformed
    (then every span of that message is -1 and span[m, 0, 0] is -2). Also returns the number of
    top-level keys of each object (to spot unknown fields).
    """
    nm = starts.shape[0]
    nk = keys.shape[0]
    out = np.full((nm, nk, 2), -1, np.int64)
    nkeys = np.zeros(nm, np.int64)
    for m in range(nm):
        i = _skip_ws(buf, starts[m], ends[m])
        end = ends[m]
        ok = i < end and buf[i] == 123
        i += 1
        while ok:
            i = _skip_ws(buf, i, end)
            if i >= end:
                ok = False
                break
            if buf[i] == 125:
                break
            if buf[i] != 34:
                ok = False
                break
            ks = i + 1
            ke = _skip_string(buf, i, end)
            if ke < 0:
                ok = False
                break
            ke -= 1  # closing quote
            i = _skip_ws(buf, ke + 1, end)
            if i >= end or buf[i] != 58:
                ok = False
                break
            i = _skip_ws(buf, i + 1, end)
            vs = i
            ve = _skip_value(buf, i, end)
            if ve < 0 or ve == vs:
                ok = False
                break
            nkeys[m] += 1
            k = _match_key(buf, ks, ke - ks, keys, key_lens, 0)
            if k >= 0:
                out[m, k, 0] = vs
                out[m, k, 1] = ve
            i = _skip_ws(buf, ve, end)
            if i < end and buf[i] == 44:
                i += 1
            elif i < end and buf[i] == 125:
                break
            else:
                ok = False
        if not ok:
            for k in range(nk):
                out[m, k, 0] = -1
                out[m, k, 1] = -1
            out[m, 0, 0] = -2
    return out, nkeys


KIND_INT = 0
KIND_FLOAT = 1
KIND_TEXT = 2  # strings, lists, enums: only the span is returned

# reason codes of extract(): 0 ok, 1 not a JSON object, 2 unknown field, then per key k:
# 8 + 4 * k + {0: missing, 1: wrong type, 2: below min, 3: above max}
R_OK = 0
R_NOT_OBJECT = 1
R_UNKNOWN_FIELD = 2


@njit(cache=True, nogil=True)
def extract(
    buf: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    keys: np.ndarray,
    key_lens: np.ndarray,
    kinds: np.ndarray,
    required: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
) -> tuple:
    """Locate, parse and check the fields of flat JSON objects in one pass.

    Keys are tried in the order of ``keys`` starting after the last match, so objects written
    in that order (wire.encode's) cost one comparison per key.

    Returns (fval (n, k) float64, ival (n, k) int64, spans (n, k, 2), status (n, k) int8,
    reason (n,) int32). status: 0 absent, 1 parsed, 2 float that needs an exact parse
    elsewhere (range not checked yet). ``reason`` is the first problem of each message
    (see R_*); lo/hi bound numbers (NaN = no bound).
    """
    nm = starts.shape[0]
    nk = keys.shape[0]
    fval = np.full((nm, nk), np.nan)
    ival = np.zeros((nm, nk), np.int64)
    spans = np.full((nm, nk, 2), -1, np.int64)
    status = np.zeros((nm, nk), np.int8)
    reason = np.zeros(nm, np.int32)
    for m in range(nm):
        end = ends[m]
        i = _skip_ws(buf, starts[m], end)
        if i >= end or buf[i] != 123:
            reason[m] = R_NOT_OBJECT
            continue
        i += 1
        bad = 0
        found = 0
        nkeys = 0
        nxt = 0
        while True:
            st, i = _member_open(buf, i, end, nkeys)
            if st != 0:
                if st < 0:
                    bad = R_NOT_OBJECT
                break
            ks = i + 1
            ke = _skip_string(buf, i, end)
            if ke < 0:
                bad = R_NOT_OBJECT
                break
            ke -= 1
            vs = _member_value(buf, ke, end)
            ve = _skip_value(buf, vs, end) if vs >= 0 else -1
            if ve < 0 or ve == vs:
                bad = R_NOT_OBJECT
                break
            nkeys += 1
            k = _match_key(buf, ks, ke - ks, keys, key_lens, nxt)
            if k >= 0:
                if spans[m, k, 0] < 0:
                    found += 1
                spans[m, k, 0] = vs
                spans[m, k, 1] = ve
                nxt = k + 1
            st, i = _member_close(buf, ve, end)
            if st == 0:
                continue
            if st < 0:
                bad = R_NOT_OBJECT
            break
        if bad != 0:
            reason[m] = bad
            for k in range(nk):
                spans[m, k, 0] = -1
                spans[m, k, 1] = -1
            continue
        if nkeys > found:
            reason[m] = R_UNKNOWN_FIELD
        for k in range(nk):
            s0 = spans[m, k, 0]
            if s0 < 0:
                if required[k] and reason[m] == 0:
                    reason[m] = 8 + 4 * k
                continue
            kind = kinds[k]
            if kind == KIND_TEXT:
                status[m, k] = 1
                continue
            st, f, iv, iok = _parse_number(buf, s0, spans[m, k, 1])
            if kind == KIND_INT:
                if not iok:
                    if reason[m] == 0:
                        reason[m] = 8 + 4 * k + 1
                    continue
                ival[m, k] = iv
                fval[m, k] = np.float64(iv)
                status[m, k] = 1
                v = np.float64(iv)
            else:
                if st < 1:
                    if reason[m] == 0:
                        reason[m] = 8 + 4 * k + 1
                    continue
                status[m, k] = st
                if st == 2:
                    continue
                fval[m, k] = f
                v = f
            if v < lo[k] and reason[m] == 0:
                reason[m] = 8 + 4 * k + 2
            elif v > hi[k] and reason[m] == 0:
                reason[m] = 8 + 4 * k + 3
    return fval, ival, spans, status, reason


def find_fields_ref(data: bytes, starts, ends, keys: list[str]) -> list[list[object]]:
    """Reference of :func:`find_fields`: the decoded values (None if absent, 'BAD' if malformed)."""
    rows = []
    for s, e in zip(starts, ends, strict=True):
        try:
            obj = json.loads(data[s:e])
            if not isinstance(obj, dict):
                raise ValueError
        except ValueError:
            rows.append(["BAD"] * len(keys))
            continue
        rows.append([obj.get(k) for k in keys])
    return rows


def key_matrix(keys: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Pack key names for :func:`find_fields`."""
    w = max(len(k) for k in keys)
    mat = np.zeros((len(keys), w), np.uint8)
    for i, k in enumerate(keys):
        mat[i, : len(k)] = np.frombuffer(k.encode(), np.uint8)
    return mat, np.array([len(k) for k in keys], np.int64)


# --------------------------------------------------------------------------- numbers


_TWO53 = 9007199254740992


@njit(cache=True)
def _split(a):
    c = 134217729.0 * a
    ah = c - (c - a)
    return ah, a - ah


@njit(cache=True)
def _two_prod(a, b):
    p = a * b
    ah, al = _split(a)
    bh, bl = _split(b)
    return p, ((ah * bh - p) + ah * bl + al * bh) + al * bl


@njit(cache=True)
def _to_float(mant, exp10):
    """(value, exact) of mant * 10**exp10 for mant > 0: exact unless a fallback is needed.

    Clinger's fast path when mant <= 2**53 and |exp10| <= 22; otherwise, for exponents down
    to -44, a double-double quotient (error ~2**-104) rounded to nearest, accepted only when
    it is clearly away from a halfway point (else exact=False and the caller parses the text).
    """
    if mant <= np.uint64(_TWO53) and -22 <= exp10 <= 22:
        f = np.float64(mant)
        if exp10 < 0:
            return f / _POW10[-exp10], True
        if exp10 > 0:
            return f * _POW10[exp10], True
        return f, True
    if exp10 < -44 or exp10 >= 0 or mant >= np.uint64(1 << 62):
        return np.nan, False
    k = -exp10
    if k <= 22:
        p_hi, p_lo = _POW10[k], 0.0
    else:  # 10**k = 10**22 * 10**(k-22) exactly, as a double-double
        p_hi, p_lo = _two_prod(_POW10[22], _POW10[k - 22])
    mh = np.float64(mant)
    ml = np.float64(np.int64(mant) - np.int64(mh))
    q1 = mh / p_hi
    ph, pl = _two_prod(q1, p_hi)
    r = (((mh - ph) - pl) - q1 * p_lo) + ml
    q2 = r / p_hi
    sm = q1 + q2
    bb = sm - q1
    err = (q1 - (sm - bb)) + (q2 - bb)
    fr, ex = math.frexp(sm)
    half = math.ldexp(1.0, ex - 54)  # half an ulp of sm (sm in [2**(ex-1), 2**ex))
    if fr == 0.5 and err < 0:
        half *= 0.5  # below a power of two the spacing halves
    if half - abs(err) > math.ldexp(abs(sm), -90):
        return sm, True
    return np.nan, False


@njit(cache=True)
def _parse_number(buf, s, e):
    """Parse the JSON number buf[s:e] -> (status, float value, int value, is_int64).

    status 1 = float value exact, 2 = valid but not exactly convertible here, -1 = not a JSON
    number.
    """
    i = s
    neg = False
    if i < e and buf[i] == 45:
        neg = True
        i += 1
    d0 = i
    mant = np.uint64(0)
    ndig = 0  # significant digits held in mant
    dropped = False
    exp10 = 0
    nint = 0
    while i < e and 48 <= buf[i] <= 57:
        if ndig < 19:
            if mant != 0 or buf[i] != 48:
                ndig += 1
            mant = mant * np.uint64(10) + np.uint64(buf[i] - 48)
        else:
            exp10 += 1
            if buf[i] != 48:
                dropped = True
        i += 1
        nint += 1
    if nint == 0 or (nint > 1 and buf[d0] == 48):
        return -1, np.nan, np.int64(0), False
    is_int = True
    if i < e and buf[i] == 46:
        is_int = False
        i += 1
        nfrac = 0
        while i < e and 48 <= buf[i] <= 57:
            if ndig < 19:
                if mant != 0 or buf[i] != 48:
                    ndig += 1
                mant = mant * np.uint64(10) + np.uint64(buf[i] - 48)
                exp10 -= 1
            elif buf[i] != 48:
                dropped = True
            i += 1
            nfrac += 1
        if nfrac == 0:
            return -1, np.nan, np.int64(0), False
    if i < e and (buf[i] == 101 or buf[i] == 69):
        is_int = False
        i += 1
        eneg = False
        if i < e and (buf[i] == 43 or buf[i] == 45):
            eneg = buf[i] == 45
            i += 1
        ev = 0
        nexp = 0
        while i < e and 48 <= buf[i] <= 57:
            if ev < 100000:
                ev = ev * 10 + (buf[i] - 48)
            i += 1
            nexp += 1
        if nexp == 0:
            return -1, np.nan, np.int64(0), False
        exp10 += -ev if eneg else ev
    if i != e:
        return -1, np.nan, np.int64(0), False
    ival = np.int64(0)
    int_ok = False
    if is_int and not dropped:
        if mant <= np.uint64(9223372036854775807):
            ival = np.int64(mant)
            if neg:
                ival = -ival
            int_ok = True
        elif neg and mant == np.uint64(9223372036854775808):
            ival = np.int64(-9223372036854775807) - 1
            int_ok = True
    if mant == 0:
        return 1, (-0.0 if neg else 0.0), ival, int_ok
    if dropped:
        return 2, np.nan, ival, int_ok
    f, exact = _to_float(mant, exp10)
    if not exact:
        return 2, np.nan, ival, int_ok
    return 1, (-f if neg else f), ival, int_ok


@njit(cache=True)
def parse_numbers(buf: np.ndarray, spans: np.ndarray) -> tuple:
    """Parse JSON numbers at spans (n, 2).

    Returns (value float64, as_int int64, status int8, int_ok bool): status 1 = value is the
    exactly rounded float, 2 = a valid number this kernel cannot round exactly (parse it
    elsewhere), 0 = absent, -1 = not a number; int_ok marks JSON integers that fit int64 (then
    as_int holds them exactly).
    """
    n = spans.shape[0]
    val = np.full(n, np.nan)
    ival = np.zeros(n, np.int64)
    status = np.zeros(n, np.int8)
    int_ok = np.zeros(n, np.bool_)
    for r in range(n):
        if spans[r, 0] < 0:
            continue
        st, f, iv, ok = _parse_number(buf, spans[r, 0], spans[r, 1])
        status[r] = st
        val[r] = f
        ival[r] = iv
        int_ok[r] = ok
    return val, ival, status, int_ok


def parse_numbers_ref(texts: list[bytes | None]) -> list[float | None]:
    """Reference of :func:`parse_numbers`: Python's exact float() (None if absent or bad)."""
    out: list[float | None] = []
    for t in texts:
        if t is None:
            out.append(None)
            continue
        try:
            v = json.loads(t)
        except ValueError:
            out.append(None)
            continue
        out.append(float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None)
    return out


@njit(cache=True, nogil=True)
def gather_text(buf: np.ndarray, spans: np.ndarray, width: int) -> np.ndarray:
    """Copy each span into a fixed-width zero-padded row (n, width) (longer spans are cut)."""
    n = spans.shape[0]
    out = np.zeros((n, width), np.uint8)
    for r in range(n):
        s = spans[r, 0]
        e = spans[r, 1]
        if s < 0:
            continue
        ln = min(e - s, width)
        for j in range(ln):
            out[r, j] = buf[s + j]
    return out


def warm() -> None:
    """Compile (or load from cache) every kernel with the types used at run time."""
    buf = np.frombuffer(b'{"a":1.5,"b":"x"}', np.uint8).copy()
    starts = np.array([0], np.int64)
    ends = np.array([buf.shape[0]], np.int64)
    km, kl = key_matrix(["a", "b"])
    sp, _ = find_fields(buf, starts, ends, km, kl)
    parse_numbers(buf, np.ascontiguousarray(sp[:, 0, :]))
    gather_text(buf, np.ascontiguousarray(sp[:, 1, :]), 8)
    scan_chunk(np.zeros(16, np.uint8))
    channel_stats(np.zeros(1, np.int64), np.zeros(1, np.int64))
    ro = np.frombuffer(b'{"a":1.5,"b":"x"}', np.uint8)  # chunks are read-only buffers
    i1 = np.zeros(1, np.int64)
    km1 = np.zeros((1, 1), np.uint8)
    extract_columns(
        ro,
        starts,
        ends,
        i1,
        i1,
        i1,
        i1,
        km,
        kl,
        np.array([KIND_FLOAT, KIND_STR], np.int8),
        np.array([True, False]),
        np.array([-np.inf, -np.inf]),
        np.array([np.inf, np.inf]),
        np.array([0, 0], np.int64),
        np.zeros(2, np.int64),
        np.zeros(2),
        km1,
        i1,
        np.zeros(2, np.int64),
        np.zeros(2, np.int64),
        np.full(2, -1, np.int64),
    )
    extract(
        buf,
        starts,
        ends,
        km,
        kl,
        np.array([1, 2], np.int8),
        np.array([True, False]),
        np.array([np.nan, np.nan]),
        np.array([np.nan, np.nan]),
    )


# --------------------------------------------------------------------------- fused columns

# field kinds of extract_columns (KIND_INT, KIND_FLOAT as above)
KIND_ENUM = 3  # a string out of a fixed list (the schema id is an enum of one choice)
KIND_STR = 4  # any JSON string (span only)
KIND_LIST = 5  # any JSON array (span only)


@njit(cache=True)
def _is_delim(c):
    return c == 44 or c == 125 or c == 93 or c == 32 or c == 9 or c == 10 or c == 13


@njit(cache=True, nogil=True)
def extract_columns(
    buf: np.ndarray,
    data_start: np.ndarray,
    data_end: np.ndarray,
    channel_id: np.ndarray,
    log_time: np.ndarray,
    publish_time: np.ndarray,
    rows: np.ndarray,
    keys: np.ndarray,
    key_lens: np.ndarray,
    kinds: np.ndarray,
    required: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    slot: np.ndarray,
    dflt_i: np.ndarray,
    dflt_f: np.ndarray,
    choices: np.ndarray,
    choice_lens: np.ndarray,
    choice_first: np.ndarray,
    choice_count: np.ndarray,
    dflt_code: np.ndarray,
) -> tuple:
    """:func:`extract` fused with the checks and the column layout its caller needs.

    Parses the messages ``rows`` of a batch (record arrays of the chunk scan) and returns them
    grouped by channel (stable counting sort, file order kept within a channel), as rows of one
    int64 matrix ``mat`` (so the caller regroups all columns with one slice): ints and enum
    codes in ``mat[slot]``, floats (their bits) in ``mat[ni + slot]``, then log_time and
    publish_time; [start, end) spans of strings and lists in ``sout[slot]``;
    absent fields hold their default (``dflt_*``, enum ``dflt_code``, -1 = none). Numbers are
    parsed while the object is scanned (one pass). Enum (and schema) values are compared
    with their quoted JSON texts ``choices[choice_first[k] : + choice_count[k]]``.

    Returns (uniq channel ids, counts, chan, mat, sout, rnum, rtxt, nredo,
    redo_m, redo_k, redo_span). ``rnum`` is :func:`extract`'s reason (number and presence
    checks); ``rtxt`` the first failing enum / string / list check (wrong type): the caller
    applies ``rnum``, then the range checks of the ``nredo`` floats it parses exactly itself
    (output row redo_m, key redo_k, text redo_span), then ``rtxt`` where still 0 — the order
    of the unfused path, so the first reason of each message is the same.
    """
    nm = rows.shape[0]
    nk = keys.shape[0]
    ni = 0
    nf = 0
    ns = 0
    for k in range(nk):
        if slot[k] >= 0:
            if kinds[k] == KIND_FLOAT:
                nf = max(nf, slot[k] + 1)
            elif kinds[k] == KIND_INT or kinds[k] == KIND_ENUM:
                ni = max(ni, slot[k] + 1)
            else:
                ns = max(ns, slot[k] + 1)
    # stable counting sort by channel
    cmax = 0
    for m in range(nm):
        c = channel_id[rows[m]]
        if c > cmax:
            cmax = c
    cnt = np.zeros(cmax + 2, np.int64)
    for m in range(nm):
        cnt[channel_id[rows[m]] + 1] += 1
    nu = 0
    for c in range(cmax + 1):
        if cnt[c + 1] > 0:
            nu += 1
    uniq = np.empty(nu, np.int64)
    counts = np.empty(nu, np.int64)
    u = 0
    for c in range(cmax + 1):
        if cnt[c + 1] > 0:
            uniq[u] = c
            counts[u] = cnt[c + 1]
            u += 1
    for c in range(cmax + 1):
        cnt[c + 1] += cnt[c]
    chan = np.empty(nm, np.int64)
    mat = np.empty((ni + nf + 2, nm), np.int64)
    fbits = np.empty(1, np.float64)
    ibits = fbits.view(np.int64)
    sout = np.empty((ns, nm, 2), np.int64)
    rnum = np.zeros(nm, np.int32)
    rtxt = np.zeros(nm, np.int32)
    redo_m = np.empty(nm * nk, np.int64)
    redo_k = np.empty(nm * nk, np.int64)
    redo_span = np.empty((nm * nk, 2), np.int64)
    nredo = 0
    vs_ = np.empty(nk, np.int64)
    ve_ = np.empty(nk, np.int64)
    st_ = np.empty(nk, np.int8)
    f_ = np.empty(nk, np.float64)
    i_ = np.empty(nk, np.int64)
    iok_ = np.empty(nk, np.bool_)
    for m in range(nm):
        r = rows[m]
        c = channel_id[r]
        o = cnt[c]
        cnt[c] += 1
        chan[o] = c
        mat[ni + nf, o] = log_time[r]
        mat[ni + nf + 1, o] = publish_time[r]
        for k in range(nk):
            vs_[k] = -1
        end = data_end[r]
        i = _skip_ws(buf, data_start[r], end)
        bad = 0
        found = 0
        nkeys = 0
        if i >= end or buf[i] != 123:
            bad = R_NOT_OBJECT
        else:
            i += 1
            nxt = 0
            while True:
                st, i = _member_open(buf, i, end, nkeys)
                if st != 0:
                    if st < 0:
                        bad = R_NOT_OBJECT
                    break
                ks = i + 1
                kk = -1
                if nxt < nk:  # the key wire.encode writes next: one compare, no string scan
                    ke = ks + key_lens[nxt]
                    if ke < end and buf[ke] == 34:
                        kk = nxt
                        for j in range(key_lens[nxt]):
                            if buf[ks + j] != keys[nxt, j]:
                                kk = -1
                                break
                if kk < 0:
                    ke = _skip_string(buf, i, end)
                    if ke < 0:
                        bad = R_NOT_OBJECT
                        break
                    ke -= 1
                else:
                    nxt = kk + 1
                i = _member_value(buf, ke, end)
                if i < 0:
                    bad = R_NOT_OBJECT
                    break
                vs = i
                nkeys += 1
                if kk < 0:
                    kk = _match_key(buf, ks, ke - ks, keys, key_lens, nxt)
                    if kk >= 0:
                        nxt = kk + 1
                if kk >= 0 and (kinds[kk] == KIND_INT or kinds[kk] == KIND_FLOAT):
                    if i < end and (buf[i] == 45 or 48 <= buf[i] <= 57):
                        # the number's own end; the value runs to the next delimiter
                        ne = i + 1
                        while ne < end and not _is_delim(buf[ne]):
                            ne += 1
                        st, f, iv, iok = _parse_number(buf, vs, ne)
                        ve = ne
                    else:
                        ve = _skip_value(buf, i, end)
                        st, f, iv, iok = -1, np.nan, np.int64(0), False
                    st_[kk] = st
                    f_[kk] = f
                    i_[kk] = iv
                    iok_[kk] = iok
                else:
                    ve = _skip_value(buf, i, end)
                if ve < 0 or ve == vs:
                    bad = R_NOT_OBJECT
                    break
                if kk >= 0:
                    if vs_[kk] < 0:
                        found += 1
                    vs_[kk] = vs
                    ve_[kk] = ve
                st, i = _member_close(buf, ve, end)
                if st == 0:
                    continue
                if st < 0:
                    bad = R_NOT_OBJECT
                break
        if bad != 0:
            rnum[o] = bad
            for k in range(nk):
                vs_[k] = -1
        elif nkeys > found:
            rnum[o] = R_UNKNOWN_FIELD
        for k in range(nk):
            kind = kinds[k]
            s0 = vs_[k]
            sl = slot[k]
            v_i = dflt_i[k]
            v_f = dflt_f[k]
            if s0 < 0:
                if bad == 0 and required[k] and rnum[o] == 0:
                    rnum[o] = 8 + 4 * k
                if kind == KIND_ENUM:
                    v_i = dflt_code[k]
                    if v_i < 0 and rtxt[o] == 0:
                        rtxt[o] = 8 + 4 * k + 1
            elif kind == KIND_ENUM:
                v_i = -1
                ln = ve_[k] - s0
                for q in range(choice_first[k], choice_first[k] + choice_count[k]):
                    if choice_lens[q] != ln:
                        continue
                    same = True
                    for j in range(ln):
                        if buf[s0 + j] != choices[q, j]:
                            same = False
                            break
                    if same:
                        v_i = q - choice_first[k]
                        break
                if v_i < 0 and rtxt[o] == 0:
                    rtxt[o] = 8 + 4 * k + 1
            elif kind in (KIND_STR, KIND_LIST):
                want = 34 if kind == KIND_STR else 91
                if buf[s0] != want and rtxt[o] == 0:
                    rtxt[o] = 8 + 4 * k + 1
            elif kind == KIND_INT:
                if not iok_[k]:
                    if rnum[o] == 0:
                        rnum[o] = 8 + 4 * k + 1
                else:
                    v_i = i_[k]
                    v = np.float64(v_i)
                    if v < lo[k] and rnum[o] == 0:
                        rnum[o] = 8 + 4 * k + 2
                    elif v > hi[k] and rnum[o] == 0:
                        rnum[o] = 8 + 4 * k + 3
            else:  # float
                st = st_[k]
                if st < 1:
                    if rnum[o] == 0:
                        rnum[o] = 8 + 4 * k + 1
                elif st == 2:
                    redo_m[nredo] = o
                    redo_k[nredo] = k
                    redo_span[nredo, 0] = s0
                    redo_span[nredo, 1] = ve_[k]
                    nredo += 1
                    v_f = np.nan
                else:
                    v_f = f_[k]
                    if v_f < lo[k] and rnum[o] == 0:
                        rnum[o] = 8 + 4 * k + 2
                    elif v_f > hi[k] and rnum[o] == 0:
                        rnum[o] = 8 + 4 * k + 3
            if sl >= 0:
                if kind == KIND_FLOAT:
                    fbits[0] = v_f
                    mat[ni + sl, o] = ibits[0]
                elif kind in (KIND_INT, KIND_ENUM):
                    mat[sl, o] = v_i
                else:
                    sout[sl, o, 0] = s0
                    sout[sl, o, 1] = ve_[k] if s0 >= 0 else -1
    return (
        uniq,
        counts,
        chan,
        mat,
        sout,
        rnum,
        rtxt,
        nredo,
        redo_m[:nredo],
        redo_k[:nredo],
        redo_span[:nredo],
    )
