"""Open an MCAP recording robustly: clean, truncated (crashed recorder) or bad.

One sequential pass over the top-level records (mcap's StreamReader with ``emit_chunks``), so a
file cut anywhere by SIGKILL still yields every complete chunk; the numba chunk scanner
(:mod:`logs.json_kernels`) splits chunks into message batches without a Python object per
message. Bad input raises :class:`RecordingError` with a one-line reason (not MCAP, empty,
unknown compression...), which the CLIs print without a traceback.
"""

from __future__ import annotations

import io
import json
import os
import struct
import threading
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    Footer,
    Header,
    Message,
    Metadata,
    Schema,
)

from contract import wire
from contract.errors import SmaError
from logs import json_kernels as jk

MAGIC = b"\x89MCAP0\r\n"
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
RECORDER_META = "sma.recorder"  # metadata written by the recorder at clean shutdown
RAW_META_KEY = "sma.raw"  # channel metadata marking raw (unknown key / invalid payload) channels


class RecordingError(SmaError):
    """A recording that cannot be read as asked; the message names the file and the reason."""


@dataclass
class ChannelInfo:
    """One MCAP channel and what it carries."""

    id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]
    schema_id: int = 0
    schema_name: str = ""
    schema_encoding: str = ""
    msg_type: str | None = None  # wire message type if the schema is ours (sma.<type>/1)
    count: int = 0
    first_log_ns: int | None = None
    last_log_ns: int | None = None

    @property
    def raw(self) -> bool:
        return RAW_META_KEY in self.metadata


@dataclass
class Batch:
    """Messages of one chunk (or one loose message): parallel arrays into ``buf``."""

    buf: np.ndarray  # uint8 view of ``raw``
    raw: bytes
    channel_id: np.ndarray
    sequence: np.ndarray
    log_time: np.ndarray
    publish_time: np.ndarray
    data_start: np.ndarray
    data_end: np.ndarray

    def __len__(self) -> int:
        return int(self.channel_id.shape[0])

    def payload(self, i: int) -> bytes:
        return self.raw[int(self.data_start[i]) : int(self.data_end[i])]


@dataclass
class Summary:
    """What one pass over a file found."""

    path: Path
    size_bytes: int
    closed_cleanly: bool = False
    truncated: bool = False
    problem: str = ""  # why the pass stopped early (truncated files)
    library: str = ""
    profile: str = ""
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    attachments: list[Attachment] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    chunk_count: int = 0
    message_count: int = 0
    bytes_read: int = 0

    @property
    def start_ns(self) -> int | None:
        v = [c.first_log_ns for c in self.channels.values() if c.first_log_ns is not None]
        return min(v) if v else None

    @property
    def end_ns(self) -> int | None:
        v = [c.last_log_ns for c in self.channels.values() if c.last_log_ns is not None]
        return max(v) if v else None

    def topics(self) -> dict[str, list[ChannelInfo]]:
        out: dict[str, list[ChannelInfo]] = {}
        for c in self.channels.values():
            out.setdefault(c.topic, []).append(c)
        return out

    def recorder_stats(self) -> dict[str, object] | None:
        m = self.metadata.get(RECORDER_META)
        if m is None:
            return None
        out: dict[str, object] = {}
        for k, v in m.items():
            try:
                out[k] = json.loads(v)
            except ValueError:
                out[k] = v
        return out


def msg_type_of_schema(name: str) -> str | None:
    """``sma.state/1`` -> ``state``; None for schemas that are not ours or another major."""
    for t, cls in wire.MESSAGE_TYPES.items():
        if name == cls.schema_id():
            return t
    return None


def check_file(path: str | os.PathLike) -> Path:
    """Raise RecordingError unless ``path`` is an existing, non-empty file with MCAP magic."""
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{p}: no such file")
    if p.is_dir():
        raise RecordingError(f"{p}: is a directory, not an MCAP file")
    size = p.stat().st_size
    if size == 0:
        raise RecordingError(f"{p}: file is empty (0 bytes), not an MCAP recording")
    with open(p, "rb") as f:
        head = f.read(8)
    if head != MAGIC:
        raise RecordingError(
            f"{p}: not an MCAP file (starts with {head[:8]!r}, expected the MCAP magic)"
        )
    return p


def _parse_record(cls, body: bytes):
    return cls.read(ReadDataStream(io.BytesIO(body)))


def _parse_inner(cls, body: bytes, where: str):
    """Parse a record found inside a chunk; damage becomes a RecordingError naming the chunk."""
    try:
        return _parse_record(cls, body)
    except Exception as e:  # struct.error, UnicodeDecodeError, EndOfFile from a damaged chunk
        raise RecordingError(f"{where}: damaged {cls.__name__} record: {e!r}") from None


_TLS = threading.local()  # a ZstdDecompressor is not safe to share between threads


def _zstd() -> zstandard.ZstdDecompressor:
    d = getattr(_TLS, "zstd", None)
    if d is None:
        d = _TLS.zstd = zstandard.ZstdDecompressor()
    return d


def _decompress(chunk: Chunk, where: str) -> bytes:
    try:
        return _decompress_raw(chunk, where)
    except RecordingError:
        raise
    except Exception as e:  # zstandard.ZstdError, lz4 errors: a corrupted chunk
        raise RecordingError(
            f"{where}: corrupted {chunk.compression or 'raw'} chunk: {e}"
        ) from None


def _decompress_raw(chunk: Chunk, where: str) -> bytes:
    if chunk.compression == "zstd":
        return _zstd().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    if chunk.compression == "":
        return chunk.data
    if chunk.compression == "lz4":
        try:
            import lz4.frame  # type: ignore[import-not-found]
        except ImportError:
            raise RecordingError(
                f"{where}: chunk compressed with lz4 but the lz4 package is not installed"
            ) from None
        return lz4.frame.decompress(chunk.data)
    raise RecordingError(f"{where}: unknown chunk compression {chunk.compression!r}")


_WORKERS = max(1, min(4, os.cpu_count() or 1))


def _decode_chunk(chunk: Chunk, where: str) -> tuple[bytes, tuple]:
    """Decompress and scan one chunk (runs in a worker thread)."""
    data = _decompress(chunk, where)
    return data, jk.scan_chunk(np.frombuffer(data, np.uint8))


_RECORD_TYPES = {
    0x01: Header,
    0x02: Footer,
    0x03: Schema,
    0x04: Channel,
    0x05: Message,
    0x06: Chunk,
    0x09: Attachment,
    0x0C: Metadata,
}


def _records(f, size: int) -> Iterator[tuple[int, bytes, str, int]]:
    """Top-level (opcode, body, error, end offset) of the records we use; index records are
    skipped. The last item carries an error text if the file ends inside a record.
    """
    pos = f.tell()
    while True:
        head = f.read(9)
        if not head:
            yield 0, b"", "file ends without a footer", pos
            return
        if len(head) < 9:
            yield 0, b"", f"file cut inside a record header at byte {pos}", pos
            return
        op = head[0]
        (length,) = struct.unpack_from("<Q", head, 1)
        if pos + 9 + length > size:
            yield (
                0,
                b"",
                (
                    f"file cut inside a record (opcode 0x{op:02x}) at byte {pos}: "
                    f"{size - pos - 9} of {length} bytes present"
                ),
                pos,
            )
            return
        end = pos + 9 + length
        if op not in _RECORD_TYPES:
            # message/chunk indexes, statistics, summary offsets, data end: a relative seek
            # drops the read buffer (measured 35 us each, 2 s per hour of fleet data), so
            # small records are read past instead
            if length <= 65536:
                f.read(length)
            else:
                f.seek(length, 1)
            pos = end
            continue
        body = f.read(length)
        pos = end
        yield op, body, "", end
        if op == 0x02:
            return


def walk(
    path: str | os.PathLike,
    on_batch: Callable[[Summary, Batch], None] | None = None,
) -> Summary:
    """One pass over the file; calls ``on_batch`` for every chunk's messages in file order.

    Never raises for a truncated or damaged tail: the pass stops there and the summary says so
    (``truncated``, ``problem``). Raises RecordingError for files that are not MCAP at all.
    """
    p = check_file(path)
    s = Summary(path=p, size_bytes=p.stat().st_size)
    schemas = s.schemas

    def add_schema(sc: Schema) -> None:
        schemas[sc.id] = sc

    def add_channel(ch: Channel) -> None:
        if ch.id in s.channels:
            return
        info = ChannelInfo(
            ch.id, ch.topic, ch.message_encoding, dict(ch.metadata), schema_id=ch.schema_id
        )
        sc = schemas.get(ch.schema_id)
        if sc is not None:
            info.schema_name = sc.name
            info.schema_encoding = sc.encoding
            info.msg_type = msg_type_of_schema(sc.name)
        s.channels[ch.id] = info

    def emit(b: Batch) -> None:
        if len(b) == 0:
            return
        ids, counts, los, his = jk.channel_stats(b.channel_id, b.log_time)
        for cid, cnt, lo, hi in zip(
            ids.tolist(), counts.tolist(), los.tolist(), his.tolist(), strict=True
        ):
            info = s.channels.get(cid)
            if info is None:
                raise RecordingError(f"{p}: message on channel {cid} which was never defined")
            info.count += cnt
            info.first_log_ns = lo if info.first_log_ns is None else min(info.first_log_ns, lo)
            info.last_log_ns = hi if info.last_log_ns is None else max(info.last_log_ns, hi)
        s.message_count += len(b)
        if on_batch is not None:
            on_batch(s, b)

    def finish_chunk(data: bytes, scanned: tuple, where: str) -> None:
        buf = np.frombuffer(data, np.uint8)
        _n, op_, rs, re_, cid, seq, lt, pt, ds = scanned
        # schemas and channels may live inside chunks (before their messages)
        is_msg = op_ == jk.OP_MESSAGE
        for i in np.flatnonzero(~is_msg).tolist():
            inner = data[int(rs[i]) : int(re_[i])]
            if op_[i] == OP_SCHEMA:
                add_schema(_parse_inner(Schema, inner, where))
            elif op_[i] == OP_CHANNEL:
                add_channel(_parse_inner(Channel, inner, where))
        if is_msg.all():
            emit(Batch(buf, data, cid, seq, lt, pt, ds, re_))
        elif is_msg.any():
            emit(
                Batch(
                    buf,
                    data,
                    cid[is_msg],
                    seq[is_msg],
                    lt[is_msg],
                    pt[is_msg],
                    ds[is_msg],
                    re_[is_msg],
                )
            )

    def handle(rec) -> bool:
        """Apply one non-chunk record in file order; True at the footer."""
        if isinstance(rec, Header):
            s.library, s.profile = rec.library, rec.profile
        elif isinstance(rec, Schema):
            add_schema(rec)
        elif isinstance(rec, Channel):
            add_channel(rec)
        elif isinstance(rec, Message):
            raw = bytes(rec.data)
            emit(
                Batch(
                    np.frombuffer(raw, np.uint8),
                    raw,
                    np.array([rec.channel_id], np.int64),
                    np.array([rec.sequence], np.int64),
                    np.array([rec.log_time], np.int64),
                    np.array([rec.publish_time], np.int64),
                    np.array([0], np.int64),
                    np.array([len(raw)], np.int64),
                )
            )
        elif isinstance(rec, Attachment):
            s.attachments.append(rec)
        elif isinstance(rec, Metadata):
            s.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Footer):
            s.closed_cleanly = True
            return True
        return False

    # chunks are decompressed and scanned in worker threads (zstd and the kernel release the
    # GIL) a few chunks ahead; every record is still applied on this thread in file order
    pending: deque[tuple] = deque()

    def drain(limit: int) -> None:
        while len(pending) > limit:
            item = pending.popleft()
            if item[0] == "chunk":
                data, scanned = item[1].result()
                finish_chunk(data, scanned, item[2])
            else:
                handle(item[1])

    with (
        # a 1 MiB buffer: the ~100 small index records after each chunk are then read from
        # memory (measured 1.5 s of read() calls an hour with the default 8 KiB buffer)
        open(p, "rb", buffering=1 << 20) as f,
        ThreadPoolExecutor(max_workers=_WORKERS, thread_name_prefix="mcap-read") as pool,
    ):
        try:
            f.seek(len(MAGIC))
            for op, body, err, end in _records(f, s.size_bytes):
                if err:
                    s.truncated = True
                    s.problem = err
                    break
                s.bytes_read = end
                try:
                    rec = _parse_record(_RECORD_TYPES[op], body)
                except RecordingError:
                    raise
                except Exception as e:  # a damaged record: keep what was read before it
                    s.truncated = True
                    s.problem = f"damaged record (opcode 0x{op:02x}) at byte {s.bytes_read}: {e}"
                    break
                if isinstance(rec, Chunk):
                    s.chunk_count += 1
                    where = f"{p} chunk {s.chunk_count}"
                    pending.append(("chunk", pool.submit(_decode_chunk, rec, where), where))
                    drain(2 * _WORKERS)
                elif isinstance(rec, Footer):
                    drain(0)
                    handle(rec)
                    break
                else:
                    pending.append(("rec", rec))
                    drain(2 * _WORKERS)
            drain(0)
        finally:
            for item in pending:
                if item[0] == "chunk":
                    item[1].cancel()
    if not s.closed_cleanly and not s.truncated:
        s.truncated = True
        s.problem = s.problem or "file ends without a footer"
    return s


def summary_channels(path: str | os.PathLike) -> dict[int, ChannelInfo] | None:
    """Channels listed in the summary section of a cleanly closed file, without reading the
    data (a seek to the footer); None when the file has no readable summary.
    """
    from mcap.reader import make_reader

    try:
        with open(check_file(path), "rb") as f:
            summ = make_reader(f).get_summary()
    except Exception:  # no summary, truncated, damaged: the caller reads the data instead
        return None
    if summ is None:
        return None
    out: dict[int, ChannelInfo] = {}
    for ch in summ.channels.values():
        info = ChannelInfo(
            ch.id, ch.topic, ch.message_encoding, dict(ch.metadata), schema_id=ch.schema_id
        )
        sc = summ.schemas.get(ch.schema_id)
        if sc is not None:
            info.schema_name, info.schema_encoding = sc.name, sc.encoding
            info.msg_type = msg_type_of_schema(sc.name)
        out[ch.id] = info
    return out


def summarize(path: str | os.PathLike) -> Summary:
    """Channels, counts, time range, attachments and whether the file was closed cleanly."""
    return walk(path)


@dataclass(frozen=True)
class RawMessage:
    """One recorded message (for replay and recover): bytes and its MCAP times."""

    topic: str
    channel_id: int
    msg_type: str | None
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


def iter_messages(
    path: str | os.PathLike, *, allow_truncated: bool = False
) -> Iterator[RawMessage]:
    """Messages in file order (the recorder writes in receive order, so log_time ascends).

    Reads the file in one pass into memory-light batches; a truncated file raises
    RecordingError unless ``allow_truncated`` (recover uses it).
    """
    msgs: list[RawMessage] = []

    def on_batch(s: Summary, b: Batch) -> None:
        for i in range(len(b)):
            info = s.channels[int(b.channel_id[i])]
            msgs.append(
                RawMessage(
                    info.topic,
                    info.id,
                    info.msg_type,
                    int(b.log_time[i]),
                    int(b.publish_time[i]),
                    int(b.sequence[i]),
                    b.payload(i),
                )
            )

    s = walk(path, on_batch)
    if s.truncated and not allow_truncated:
        raise RecordingError(truncated_hint(s))
    yield from msgs


def truncated_hint(s: Summary) -> str:
    return (
        f"{s.path}: recording was not closed cleanly ({s.problem}); "
        f"{s.message_count} messages are readable: run `sma-logs recover {s.path} FIXED.mcap`"
    )


def require_sma(s: Summary) -> None:
    """Raise RecordingError if the file holds no channel with an sma schema."""
    if not any(c.msg_type for c in s.channels.values()):
        names = sorted({c.schema_name or "(none)" for c in s.channels.values()})
        if not s.channels:
            raise RecordingError(f"{s.path}: the recording holds no channels")
        raise RecordingError(
            f"{s.path}: no channel with a known schema (found schemas: {', '.join(names)}; "
            f"expected sma.<type>/{wire.SCHEMA_MAJOR})"
        )
