"""Load a recording into per-topic columns (numpy arrays) for viewing, reports and export.

High-rate types (state, setpoint, daq_ao, daq_ai) take the numba path of
:mod:`logs.json_kernels`: fields are located and parsed in bulk and validated against the wire
contract's field specs (schema id, required fields, types, enums, ranges, no unknown fields)
with numpy. Low-rate types (events, membrane state, commands) go through ``wire.decode``. Messages
that fail validation are counted per topic and left out; raw channels are skipped.
"""

from __future__ import annotations

import json
import os
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from contract import wire
from logs import json_kernels as jk
from logs.reader import Batch, RecordingError, Summary, require_sma, truncated_hint, walk

FAST_TYPES = ("state", "setpoint", "daq_ao", "daq_ai")


@dataclass(frozen=True)
class _Spec:
    """How to pull one wire type's fields out of JSON in bulk."""

    msg_type: str
    keys: list[str]  # key order for find_fields; keys[0] == "schema"
    ints: list[str]
    floats: list[str]
    enums: dict[str, tuple[str, ...]]
    strs: list[str]  # kept as text (e.g. fleet), only checked to be JSON strings
    lists: list[str]  # kept as JSON text
    required: set[str]
    bounds: dict[str, tuple[float | None, float | None]]
    defaults: dict[str, object]
    nfields: int

    @classmethod
    def of(cls, msg_type: str) -> _Spec:
        ints, floats, enums, strs, lists, required, bounds, defaults = (
            [],
            [],
            {},
            [],
            [],
            set(),
            {},
            {},
        )
        fields = wire.field_specs(msg_type)
        for f in fields:
            if f.required:
                required.add(f.name)
            elif f.kind != "list":
                defaults[f.name] = f.default
            if f.kind == "int":
                ints.append(f.name)
            elif f.kind == "float":
                floats.append(f.name)
            elif f.kind == "enum":
                enums[f.name] = f.enum
            elif f.kind == "str":
                strs.append(f.name)
            elif f.kind == "list":
                lists.append(f.name)
            else:
                raise ValueError(f"{msg_type}.{f.name}: type {f.kind} has no fast path")
            if f.lo is not None or f.hi is not None:
                bounds[f.name] = (f.lo, f.hi)
        keys = ["schema", *(f.name for f in fields)]  # wire.encode's order: one compare per key
        return cls(
            msg_type,
            keys,
            ints,
            floats,
            enums,
            strs,
            lists,
            required,
            bounds,
            defaults,
            len(fields) + 1,
        )


SPECS = {t: _Spec.of(t) for t in FAST_TYPES}


@dataclass
class Table:
    """All valid messages of one topic, as columns in file (receive) order."""

    topic: str
    msg_type: str
    log_time: np.ndarray
    publish_time: np.ndarray
    cols: dict[str, np.ndarray] = field(default_factory=dict)
    messages: list = field(default_factory=list)  # decoded messages (slow-path types only)
    invalid: int = 0
    first_invalid: str = ""

    def __len__(self) -> int:
        return int(self.log_time.shape[0])

    @property
    def set_id(self) -> int | None:
        try:
            return wire.parse_key(self.topic).set_id
        except ValueError:
            return None


@dataclass
class Loaded:
    """A loaded recording: its summary and one table per sma topic."""

    summary: Summary
    tables: dict[str, Table]

    def by_type(self, msg_type: str) -> list[Table]:
        return [t for t in self.tables.values() if t.msg_type == msg_type]

    def set_tables(self, msg_type: str = "state") -> dict[int, Table]:
        out = {}
        for t in self.by_type(msg_type):
            sid = t.set_id
            if sid is not None:
                out[sid] = t
        return dict(sorted(out.items()))

    @property
    def invalid(self) -> int:
        return sum(t.invalid for t in self.tables.values())


class _Acc:
    """Per-topic accumulator of column pieces."""

    def __init__(self, topic: str, msg_type: str) -> None:
        self.topic, self.msg_type = topic, msg_type
        self.parts: dict[str, list[np.ndarray]] = {}
        self.messages: list = []
        self.invalid = 0
        self.first_invalid = ""

    def add(self, name: str, arr: np.ndarray) -> None:
        self.parts.setdefault(name, []).append(arr)

    def bad(self, n: int, why: str) -> None:
        if n and not self.first_invalid:
            self.first_invalid = why
        self.invalid += n

    def table(self) -> Table:
        cols = {k: np.concatenate(v) for k, v in self.parts.items()}
        lt = cols.pop("_log_time", np.zeros(0, np.int64))
        pt = cols.pop("_publish_time", np.zeros(0, np.int64))
        return Table(
            self.topic, self.msg_type, lt, pt, cols, self.messages, self.invalid, self.first_invalid
        )


def _kernel_args(spec: _Spec) -> tuple:
    km, kl = jk.key_matrix(spec.keys)
    kinds = np.array(
        [
            jk.KIND_INT if k in spec.ints else jk.KIND_FLOAT if k in spec.floats else jk.KIND_TEXT
            for k in spec.keys
        ],
        np.int8,
    )
    req = np.array([k in spec.required or k == "schema" for k in spec.keys])
    lo = np.array([spec.bounds.get(k, (None, None))[0] for k in spec.keys], dtype=float)
    hi = np.array([spec.bounds.get(k, (None, None))[1] for k in spec.keys], dtype=float)
    return km, kl, kinds, req, np.nan_to_num(lo, nan=-np.inf), np.nan_to_num(hi, nan=np.inf)


_ARGS = {t: _kernel_args(s) for t, s in SPECS.items()}


def _reason(spec: _Spec, code: int) -> str:
    if code == jk.R_NOT_OBJECT:
        return "not a JSON object"
    if code == jk.R_UNKNOWN_FIELD:
        return "unknown field"
    if code < 8:
        return f"reason {code}"
    k, c = divmod(code - 8, 4)
    name = spec.keys[k]
    lo, hi = spec.bounds.get(name, (None, None))
    return [
        f"missing field {name!r}",
        f"field {name!r} has the wrong type",
        f"field {name!r} below the minimum {lo}",
        f"field {name!r} above the maximum {hi}",
    ][c]


@dataclass
class _Part:
    """The valid rows of one batch of one fast type, as contiguous columns grouped by channel
    (stable: file order within a channel); rows ``bounds[i]:bounds[i+1]`` are ``ids[i]``'s."""

    ids: list[int]
    bounds: list[int]
    log_time: np.ndarray
    publish_time: np.ndarray
    cols: dict[str, np.ndarray]
    bad: list[tuple[int, int, int]]  # (channel id, invalid count, first reason code)
    # the fused path: the number columns, then log_time and publish_time, as rows of one int64
    # matrix (floats as their bits) that _split slices once per channel; ``layout`` names
    # its column rows (name, row, dtype); ``cols`` then holds the text columns only
    mat: np.ndarray | None = None
    layout: tuple[tuple[str, int, str], ...] = ()
    names: tuple[str, ...] = ()  # all kept columns in key order (fused path)

    @property
    def rows(self) -> int:
        return self.bounds[-1]

    @classmethod
    def of(cls, chan, lt, pt, cols, bad) -> _Part:
        if chan.shape[0] > 1 and np.any(chan[1:] != chan[:-1]):
            order = np.argsort(chan, kind="stable")
            chan, lt, pt = chan[order], lt[order], pt[order]
            cols = {k: v[order] for k, v in cols.items()}
        cuts = (np.flatnonzero(chan[1:] != chan[:-1]) + 1).tolist()
        starts = [0, *cuts]
        ids = [int(chan[i]) for i in starts] if chan.shape[0] else []
        return cls(ids, [*starts, int(chan.shape[0])] if ids else [0], lt, pt, cols, bad)


@dataclass(frozen=True)
class _Fused:
    """Arguments of jk.extract_columns for one fast type and one set of kept columns."""

    args: tuple
    cols: list[tuple[str, int, int]]  # (name, kind, slot) of the kept columns, in key order
    layout: tuple[tuple[str, int, str], ...]  # _Part.layout
    ni: int  # int rows of the kernel's matrix (the float rows follow)
    names: tuple[str, ...]  # every kept column, in key order


_DTYPE = {jk.KIND_INT: "int64", jk.KIND_ENUM: "int16", jk.KIND_FLOAT: "float64"}
_FUSED: dict[tuple[str, frozenset[str] | None], _Fused] = {}


def _fused(spec: _Spec, keep: frozenset[str] | None) -> _Fused:
    got = _FUSED.get((spec.msg_type, keep))
    if got is not None:
        return got
    km, kl, _kinds, req, lo, hi = _ARGS[spec.msg_type]
    nk = len(spec.keys)
    kinds = np.empty(nk, np.int8)
    slot = np.full(nk, -1, np.int64)
    dflt_i = np.zeros(nk, np.int64)
    dflt_f = np.zeros(nk, np.float64)
    dflt_code = np.full(nk, -1, np.int64)
    texts: list[bytes] = []
    first = np.zeros(nk, np.int64)
    count = np.zeros(nk, np.int64)
    counters = {jk.KIND_INT: 0, jk.KIND_FLOAT: 0, jk.KIND_STR: 0}
    cols = []
    for k, name in enumerate(spec.keys):
        d = spec.defaults.get(name, 0) or 0
        if name == "schema" or name in spec.enums:
            kinds[k] = jk.KIND_ENUM
            choices = (
                (wire.MESSAGE_TYPES[spec.msg_type].schema_id(),)
                if name == "schema"
                else spec.enums[name]
            )
            first[k], count[k] = len(texts), len(choices)
            texts += [json.dumps(c).encode() for c in choices]
            if name in spec.defaults:
                dflt_code[k] = choices.index(spec.defaults[name])
        elif name in spec.ints:
            kinds[k], dflt_i[k] = jk.KIND_INT, int(d)
        elif name in spec.floats:
            kinds[k], dflt_f[k] = jk.KIND_FLOAT, float(d)
        else:
            kinds[k] = jk.KIND_STR if name in spec.strs else jk.KIND_LIST
        if name != "schema" and (keep is None or name in keep):
            group = {jk.KIND_ENUM: jk.KIND_INT, jk.KIND_LIST: jk.KIND_STR}.get(
                int(kinds[k]), int(kinds[k])
            )
            slot[k] = counters[group]
            counters[group] += 1
            cols.append((name, int(kinds[k]), int(slot[k])))
    w = max(len(t) for t in texts)
    cm = np.zeros((len(texts), w), np.uint8)
    for q, t in enumerate(texts):
        cm[q, : len(t)] = np.frombuffer(t, np.uint8)
    cl = np.array([len(t) for t in texts], np.int64)
    args = (km, kl, kinds, req, lo, hi, slot, dflt_i, dflt_f, cm, cl, first, count, dflt_code)
    ni = counters[jk.KIND_INT]
    layout = tuple(
        (name, ni + sl if kind == jk.KIND_FLOAT else sl, _DTYPE[kind])
        for name, kind, sl in cols
        if kind in _DTYPE
    )
    got = _FUSED[(spec.msg_type, keep)] = _Fused(args, cols, layout, ni, tuple(c[0] for c in cols))
    return got


def _fast_compute(
    spec: _Spec, b: Batch, rows: np.ndarray, keep: frozenset[str] | None = None
) -> _Part:
    """Parse and check one batch's messages of one fast type; keep the valid rows.

    ``keep`` names the columns to return (None: all); every field is checked either way.
    One nogil kernel pass (jk.extract_columns) does the parsing, the checks and the grouping
    by channel, so worker threads hardly hold the GIL; equal to :func:`_fast_compute_ref`.
    """
    fz = _fused(spec, keep)
    lo, hi = fz.args[4], fz.args[5]
    (uniq, counts, chan, mat, sout, reason, rtxt, nredo, rm, rk, rspan) = jk.extract_columns(
        b.buf,
        b.data_start,
        b.data_end,
        b.channel_id,
        b.log_time,
        b.publish_time,
        np.ascontiguousarray(rows, np.int64),
        *fz.args,
    )
    if nredo:  # floats the kernel could not round exactly: numpy's exact parser
        v = jk.gather_text(b.buf, np.ascontiguousarray(rspan), 40).view("S40").ravel()
        v = v.astype(np.float64)
        slot = fz.args[6]
        fbits = mat.view(np.float64)
        ni = fz.ni
        for m, k, x in zip(rm.tolist(), rk.tolist(), v.tolist(), strict=True):
            if slot[k] >= 0:
                fbits[ni + slot[k], m] = x
            if reason[m] == 0 and not lo[k] <= x <= hi[k]:
                reason[m] = 8 + 4 * k + (2 if x < lo[k] else 3)
    np.copyto(reason, rtxt, where=reason == 0)
    col: dict[str, np.ndarray] = {}
    for name, kind, sl in fz.cols:
        if kind not in _DTYPE:
            sp = sout[sl]
            wd = int(min(max(1, int((sp[:, 1] - sp[:, 0]).max(initial=1))), 4096))
            col[name] = jk.gather_text(b.buf, sp, wd).view(f"S{wd}").ravel()
    bad: list[tuple[int, int, int]] = []
    ok = reason == 0
    if not ok.all():
        for cid in np.unique(chan[~ok]).tolist():
            sel = (chan == cid) & ~ok
            bad.append((cid, int(sel.sum()), int(reason[sel][0])))
        idx = np.flatnonzero(ok)
        chan, mat, col = chan[idx], mat[:, idx], {k: v[idx] for k, v in col.items()}
        uniq, counts = np.unique(chan, return_counts=True)
    bounds = [0, *np.cumsum(counts).tolist()] if uniq.shape[0] else [0]
    return _Part(uniq.tolist(), bounds, mat[-2], mat[-1], col, bad, mat, fz.layout, fz.names)


def _fast_compute_ref(
    spec: _Spec, b: Batch, rows: np.ndarray, keep: frozenset[str] | None = None
) -> _Part:
    """Reference of :func:`_fast_compute`: jk.extract, then the checks and the grouping by
    channel in numpy (the unfused path, kept for the tests that compare both)."""
    km, kl, kinds, req, lo, hi = _ARGS[spec.msg_type]
    starts = np.ascontiguousarray(b.data_start[rows])
    ends = np.ascontiguousarray(b.data_end[rows])
    fval, ival, spans, status, reason = jk.extract(b.buf, starts, ends, km, kl, kinds, req, lo, hi)
    reason = reason.copy()
    # floats the kernel could not round exactly: numpy's exact parser, then their range check
    redo = np.argwhere(status == 2)
    if redo.size:
        txt = jk.gather_text(b.buf, np.ascontiguousarray(spans[redo[:, 0], redo[:, 1]]), 40)
        v = txt.view("S40").ravel().astype(np.float64)
        fval[redo[:, 0], redo[:, 1]] = v
        for (m, k), x in zip(redo.tolist(), v.tolist(), strict=True):
            if reason[m] == 0 and not lo[k] <= x <= hi[k]:
                reason[m] = 8 + 4 * k + (2 if x < lo[k] else 3)
    col: dict[str, np.ndarray] = {}
    for j, name in enumerate(spec.keys):
        pj = status[:, j] > 0
        want_col = keep is None or name in keep
        if name in spec.ints or name in spec.floats:
            if want_col:
                is_int = name in spec.ints
                v = (ival if is_int else fval)[:, j].copy()
                if not pj.all():
                    d = spec.defaults.get(name, 0) or 0
                    v[~pj] = int(d) if is_int else float(d)
                col[name] = v
            continue
        sp = np.ascontiguousarray(spans[:, j, :])
        if name == "schema" or name in spec.enums:
            txt = jk.gather_text(b.buf, sp, 32).view("S32").ravel()
            if name == "schema":
                want = json.dumps(wire.MESSAGE_TYPES[spec.msg_type].schema_id()).encode()
                reason[(reason == 0) & (txt != want)] = 8 + 4 * j + 1
                continue
            choices = spec.enums[name]
            code = np.full(txt.shape[0], -1, np.int16)
            for ci, c in enumerate(choices):
                code[txt == json.dumps(c).encode()] = ci
            if name in spec.defaults:
                code[~pj] = choices.index(spec.defaults[name])
            reason[(reason == 0) & (code < 0)] = 8 + 4 * j + 1
            if want_col:
                col[name] = code
            continue
        kind = ord('"') if name in spec.strs else ord("[")
        first = b.buf[np.where(pj, sp[:, 0], 0)]
        reason[(reason == 0) & pj & (first != kind)] = 8 + 4 * j + 1
        if want_col:
            w = int(min(max(1, int((sp[:, 1] - sp[:, 0]).max(initial=1))), 4096))
            col[name] = jk.gather_text(b.buf, sp, w).view(f"S{w}").ravel()
    chan = b.channel_id[rows]
    ok = reason == 0
    bad: list[tuple[int, int, int]] = []
    if ok.all():
        return _Part.of(chan, b.log_time[rows], b.publish_time[rows], col, bad)
    for cid in np.unique(chan[~ok]).tolist():
        sel = (chan == cid) & ~ok
        bad.append((cid, int(sel.sum()), int(reason[sel][0])))
    idx = np.flatnonzero(ok)
    r = rows[idx]
    return _Part.of(
        chan[idx], b.log_time[r], b.publish_time[r], {k: v[idx] for k, v in col.items()}, bad
    )


def _slow_compute(
    jobs: list[tuple[int, bytes]], kinds: dict[int, str]
) -> list[tuple[int, wire.Message | None, str]]:
    """wire.decode each (channel id, payload): (channel id, message or None, reason)."""
    out: list[tuple[int, wire.Message | None, str]] = []
    for cid, payload in jobs:
        try:
            out.append((cid, wire.decode(kinds[cid], payload), ""))
        except wire.WireError as e:
            out.append((cid, None, e.reason))
    return out


def _split(parts: list[_Part]) -> dict[int, dict[str, np.ndarray]]:
    """Rows of consecutive parts grouped by channel (file order kept within each channel);
    one copy per column: each channel's slices of every part are concatenated."""
    slices: dict[int, list[tuple[_Part, int, int]]] = {}
    for p in parts:
        for i, cid in enumerate(p.ids):
            slices.setdefault(cid, []).append((p, p.bounds[i], p.bounds[i + 1]))
    out: dict[int, dict[str, np.ndarray]] = {}
    names = list(parts[0].cols) if parts else []
    fused = bool(parts) and all(p.mat is not None for p in parts)
    for cid, sl in slices.items():
        c = {k: np.concatenate([p.cols[k][a:e] for p, a, e in sl]) for k in names}
        if fused:
            m = np.concatenate([p.mat[:, a:e] for p, a, e in sl], axis=1)
            for name, row, dt in parts[0].layout:
                v = m[row]
                c[name] = v.view(np.float64) if dt == "float64" else v.astype(dt, copy=False)
            c["_log_time"], c["_publish_time"] = m[-2], m[-1]
            c = {k: c[k] for k in (*parts[0].names, "_log_time", "_publish_time")}
        else:
            c["_log_time"] = np.concatenate([p.log_time[a:e] for p, a, e in sl])
            c["_publish_time"] = np.concatenate([p.publish_time[a:e] for p, a, e in sl])
        out[cid] = c
    return out


def load(
    path: str | os.PathLike,
    *,
    types: tuple[str, ...] | None = None,
    allow_truncated: bool = False,
    on_rows: Callable[[Table], None] | None = None,
    flush_rows: int = 1_000_000,
    fields: dict[str, tuple[str, ...]] | None = None,
) -> Loaded:
    """Read every sma topic (optionally only some message types) into columns.

    With ``on_rows``, the high-rate types (FAST_TYPES) are not kept: whenever about
    ``flush_rows`` of their valid rows are held (and at the end), each topic's rows so far are
    handed to ``on_rows`` as a Table piece, in file order, so a converter can stream an hour
    of fleet data without holding it (their tables in the result keep only the invalid
    counts). A RecordingError can then come after some pieces were delivered.
    ``fields`` limits the columns kept per fast type (every field is still validated).
    """
    accs: dict[int, _Acc] = {}
    chan_type: dict[int, str] = {}
    # channel id -> index in FAST_TYPES, SLOW for the other sma types, -1 not loaded
    SLOW = len(FAST_TYPES)
    kind_of = np.full(1 << 16, -1, np.int8)

    seen = [0]  # channels of the summary looked at so far

    def on_batch(s: Summary, b: Batch) -> None:
        if len(s.channels) != seen[0]:  # channels only ever get added
            seen[0] = len(s.channels)
            for cid, info in s.channels.items():
                if cid in chan_type or info.msg_type is None or info.raw:
                    continue
                if types is not None and info.msg_type not in types:
                    continue
                chan_type[cid] = info.msg_type
                accs[cid] = _Acc(info.topic, info.msg_type)
                t = info.msg_type
                kind_of[cid] = FAST_TYPES.index(t) if t in FAST_TYPES else SLOW
        kinds_b = kind_of[b.channel_id]
        present = np.flatnonzero(np.bincount(kinds_b + 1, minlength=SLOW + 2)) - 1
        present = present.tolist()
        for ti, t in enumerate(FAST_TYPES):
            if ti in present:
                rows = np.flatnonzero(kinds_b == ti)
                spec = SPECS[t]
                fut = pool.submit(_fast_compute, spec, b, rows, keep.get(t))
                pending.append((t, fut))
        drain(2 * workers)
        if on_rows is not None and held[0] >= flush_rows:
            hand_over()
        if SLOW in present:
            slow = np.flatnonzero(kinds_b == SLOW)
            # wire.decode is pure Python: in a worker it runs while this thread waits for
            # GIL-free work (zstd, the kernels) instead of adding to the serial path
            jobs = [(int(b.channel_id[i]), b.payload(i)) for i in slow.tolist()]
            kinds = {cid: chan_type[cid] for cid, _ in jobs}
            fut = pool.submit(_slow_compute, jobs, kinds)
            pending.append((None, (fut, b.log_time[slow], b.publish_time[slow])))

    # fast-type batches are parsed in worker threads while the main thread reads and
    # decompresses the next chunks; results are stored in file order (FIFO)
    workers = max(1, min(4, os.cpu_count() or 1))
    pending: deque[tuple] = deque()

    keep = {t: frozenset(f) for t, f in (fields or {}).items()}
    parts: dict[str, list[_Part]] = {t: [] for t in FAST_TYPES}
    held = [0]  # valid fast rows in ``parts``

    def hand_over() -> None:
        """Group the held rows by channel: to ``on_rows`` as pieces, or into the tables."""
        for plist in parts.values():
            if not plist:
                continue
            for cid, cols in _split(plist).items():
                acc = accs[cid]
                if on_rows is None:
                    for k, v in cols.items():
                        acc.add(k, v)
                else:
                    lt, pt = cols.pop("_log_time"), cols.pop("_publish_time")
                    on_rows(Table(acc.topic, acc.msg_type, lt, pt, cols))
            plist.clear()
        held[0] = 0

    def drain(limit: int) -> None:
        while len(pending) > limit:
            t, fut = pending.popleft()
            if t is None:  # low-rate messages, decoded one by one
                fut, lts, pts = fut
                for (cid, msg, why), lt, pt in zip(fut.result(), lts, pts, strict=True):
                    acc = accs[cid]
                    if msg is None:
                        acc.bad(1, why)
                        continue
                    acc.messages.append(msg)
                    acc.add("_log_time", np.array([lt], np.int64))
                    acc.add("_publish_time", np.array([pt], np.int64))
                continue
            part = fut.result()
            for cid, n, code in part.bad:
                accs[cid].bad(n, _reason(SPECS[t], code))
            if part.rows:
                parts[t].append(part)
                held[0] += part.rows

    with ThreadPoolExecutor(max_workers=workers, thread_name_prefix="logs-load") as pool:
        try:
            s = walk(path, on_batch)
            drain(0)
            if not (s.truncated and not allow_truncated and on_rows is not None):
                hand_over()
        finally:
            for t, fut in pending:
                (fut if t is not None else fut[0]).cancel()
    if s.truncated and not allow_truncated:
        raise RecordingError(truncated_hint(s))
    require_sma(s)
    for info in s.channels.values():
        if info.msg_type is None and not info.raw and info.schema_name.startswith("sma."):
            raise RecordingError(
                f"{s.path}: channel {info.topic!r} has schema {info.schema_name!r}, which this "
                f"version does not read (expected major {wire.SCHEMA_MAJOR})"
            )
    tables: dict[str, Table] = {}
    for _cid, acc in accs.items():
        t = acc.table()
        if t.topic in tables:  # the same topic on two channels (e.g. split files merged)
            old = tables[t.topic]
            for k in old.cols:
                old.cols[k] = np.concatenate([old.cols[k], t.cols.get(k, old.cols[k][:0])])
            old.log_time = np.concatenate([old.log_time, t.log_time])
            old.publish_time = np.concatenate([old.publish_time, t.publish_time])
            old.messages.extend(t.messages)
            old.invalid += t.invalid
        else:
            tables[t.topic] = t
    return Loaded(s, tables)


def decode_ref(path: str | os.PathLike) -> dict[str, list[wire.Message]]:
    """Reference loader (wire.decode per message) that tests compare :func:`load` with."""
    from logs.reader import iter_messages

    out: dict[str, list[wire.Message]] = {}
    for m in iter_messages(path):
        if m.msg_type is None:
            continue
        try:
            out.setdefault(m.topic, []).append(wire.decode(m.msg_type, m.data))
        except wire.WireError:
            out.setdefault(m.topic, [])
    return out
