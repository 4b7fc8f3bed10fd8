"""Load a recording into per-topic columns (numpy arrays) for viewing, reports and export.

High-rate types (state, setpoint, daq_ao, daq_ai) are decoded by msgspec into row Structs
derived from the wire types (same fields, bounds, tag; one definition), then gathered into
numpy columns; validation is the contract's own (schema id, required fields, types, enums,
ranges, no unknown fields). Low-rate types (events, membrane state, commands) are kept as
``wire.decode`` messages. Messages that fail validation are counted per topic (with the
contract's reason for the first) and left out; raw channels are skipped.
"""

from __future__ import annotations

import operator
import os
from collections import deque
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Union

import msgspec
import numpy as np

from contract import wire
from logs.reader import Batch, RecordingError, Summary, require_sma, truncated_hint, walk

FAST_TYPES = ("state", "setpoint", "daq_ao", "daq_ai")

_DECODE_WORKERS = int(os.environ.get("SMA_LOGS_DECODE_WORKERS", "1"))
_DECODE_ERRORS = (msgspec.ValidationError, msgspec.DecodeError, RecursionError)


class _NoRow(msgspec.Struct, tag_field="schema", tag="sma.no-row/0", gc=False):
    """Never recorded: a second tagged member makes msgspec require the ``schema`` tag."""


def _row_type(cls: type[wire.Message]) -> type[msgspec.Struct]:
    """A Struct with ``cls``'s fields, bounds and tag for bulk decoding: not tracked by the
    garbage collector and without ``__post_init__`` (a decoded sequence is a tuple anyway)."""
    specs = []
    for f in msgspec.structs.fields(cls):
        if f.required:
            specs.append((f.name, f.type))
        elif f.default_factory is not msgspec.NODEFAULT:
            specs.append((f.name, f.type, msgspec.field(default_factory=f.default_factory)))
        else:
            specs.append((f.name, f.type, f.default))
    return msgspec.defstruct(
        f"{cls.__name__}Row",
        specs,
        tag_field="schema",
        tag=cls.__struct_config__.tag,
        forbid_unknown_fields=True,
        kw_only=True,
        gc=False,
    )


@dataclass(frozen=True)
class _Spec:
    """How one fast wire type becomes columns."""

    msg_type: str
    row: type
    decode: Callable[[Any], Any]
    kinds: dict[str, str]  # field -> kind of wire.FieldSpec, in wire order
    codes: dict[str, dict[str, int]]  # enum field -> value -> index in the declared order

    @classmethod
    def of(cls, msg_type: str) -> _Spec:
        row = _row_type(wire.MESSAGE_TYPES[msg_type])
        fields = wire.field_specs(msg_type)
        for f in fields:
            if f.kind not in ("int", "float", "enum", "str", "list"):
                raise ValueError(f"{msg_type}.{f.name}: type {f.kind} has no column")
        return cls(
            msg_type,
            row,
            msgspec.json.Decoder(Union[row, _NoRow]).decode,  # noqa: UP007 (a runtime type)
            {f.name: f.kind for f in fields},
            {f.name: {v: i for i, v in enumerate(f.enum)} for f in fields if f.kind == "enum"},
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


@dataclass
class _Part:
    """The valid rows of one batch of one fast type, as contiguous columns grouped by channel
    (stable: file order within a channel); rows ``bounds[i]:bounds[i+1]`` are ``ids[i]``'s."""

    ids: list[int]
    bounds: list[int]
    log_time: np.ndarray
    publish_time: np.ndarray
    cols: dict[str, np.ndarray]
    bad: list[tuple[int, int, str]]  # (channel id, invalid count, first reason)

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


def _decode_rows(spec: _Spec, b: Batch, rows: np.ndarray) -> tuple[list, np.ndarray | None]:
    """Decode the payloads of ``rows``: (decoded rows, None) when all are valid, else (valid
    rows, mask of the valid ones). One msgspec call per payload (a joined array would let a
    damaged payload shift its neighbours' boundaries)."""
    mv = memoryview(b.raw)
    dec, row = spec.decode, spec.row
    starts, ends = b.data_start[rows], b.data_end[rows]
    small = rows.shape[0] == 0 or int((ends - starts).max()) <= wire.MAX_PAYLOAD_BYTES
    pairs = list(zip(starts.tolist(), ends.tolist(), strict=True))
    if small:
        try:
            out = [dec(mv[s:e]) for s, e in pairs]
            if all(type(m) is row for m in out):
                return out, None
        except _DECODE_ERRORS:
            pass
    out, ok = [], np.zeros(rows.shape[0], bool)
    for i, (s, e) in enumerate(pairs):
        if e - s > wire.MAX_PAYLOAD_BYTES:
            continue
        try:
            m = dec(mv[s:e])
        except _DECODE_ERRORS:
            continue
        if type(m) is row:
            out.append(m)
            ok[i] = True
    return out, ok


def _text(values: list) -> np.ndarray:
    """JSON text of each value (strings quoted, sequences as arrays) as a bytes column."""
    memo: dict[Any, bytes] = {}
    enc = msgspec.json.encode
    out = []
    for v in values:
        t = memo.get(v)
        if t is None:
            t = memo[v] = enc(v)
        out.append(t)
    return np.array(out, dtype=bytes) if out else np.zeros(0, "S1")


def _columns(spec: _Spec, msgs: list, keep: frozenset[str] | None) -> dict[str, np.ndarray]:
    n = len(msgs)
    cols: dict[str, np.ndarray] = {}
    for name, kind in spec.kinds.items():
        if keep is not None and name not in keep:
            continue
        vals = map(operator.attrgetter(name), msgs)
        if kind == "int":
            cols[name] = np.fromiter(vals, np.int64, n)
        elif kind == "float":
            cols[name] = np.fromiter(vals, np.float64, n)
        elif kind == "enum":
            cols[name] = np.fromiter(map(spec.codes[name].__getitem__, vals), np.int16, n)
        else:
            cols[name] = _text(list(vals))
    return cols


def _fast_compute(
    spec: _Spec, b: Batch, rows: np.ndarray, keep: frozenset[str] | None = None
) -> _Part:
    """Decode and check one batch's messages of one fast type; keep the valid rows.

    ``keep`` names the columns to return (None: all); every field is checked either way."""
    msgs, ok = _decode_rows(spec, b, rows)
    chan = b.channel_id[rows]
    bad: list[tuple[int, int, str]] = []
    if ok is not None:
        for cid in np.unique(chan[~ok]).tolist():
            sel = np.flatnonzero((chan == cid) & ~ok)
            first = b.payload(int(rows[sel[0]]))
            bad.append((cid, int(sel.shape[0]), _why(spec.msg_type, first)))
        rows, chan = rows[ok], chan[ok]
    return _Part.of(chan, b.log_time[rows], b.publish_time[rows], _columns(spec, msgs, keep), bad)


def _why(msg_type: str, payload: bytes) -> str:
    """The contract's reason for rejecting ``payload`` (the bulk decoder only says no)."""
    try:
        wire.decode(msg_type, payload)
    except wire.WireError as e:
        return e.reason
    return "schema not of this type"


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
    for cid, sl in slices.items():
        c = {k: np.concatenate([p.cols[k][a:e] for p, a, e in sl]) for k in names}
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
            jobs = [(int(b.channel_id[i]), b.payload(i)) for i in slow.tolist()]
            kinds = {cid: chan_type[cid] for cid, _ in jobs}
            fut = pool.submit(_slow_compute, jobs, kinds)
            pending.append((None, (fut, b.log_time[slow], b.publish_time[slow])))

    # batches are decoded in a worker thread while the main thread reads the next chunks
    # (their zstd and record scan run GIL-free in the reader's threads); results are stored
    # in file order (FIFO). msgspec holds the GIL, so more decoders would only contend.
    workers = _DECODE_WORKERS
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
            for cid, n, why in part.bad:
                accs[cid].bad(n, why)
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
