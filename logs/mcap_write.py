"""An mcap ``Writer`` whose ``add_message`` appends to a pending buffer (the recorder's path).

The stock ``Writer.add_message`` builds a ``Message`` record object and writes it field by
field through the record builder, then the message index is written one ``struct.pack`` per
entry: most of the recorder's CPU per message. This subclass appends the identical record
bytes to a pending ``bytearray`` of the open chunk and the index entries to a flat
``array('Q')``, and hands both (with the chunk's and the file's statistics) to the stock
writer's private state before anything else writes to the chunk: a schema or channel record,
``flush``, ``finish``, or the chunk filling up. The file bytes are the stock writer's. It
reaches into the writer's private state, so it checks that state once and falls back to the
stock method if this mcap version lays it out differently; tests/test_logs_mcap_write.py
checks that both write identical files.
"""

from __future__ import annotations

import struct
import sys
from array import array
from typing import Any

from mcap.records import MessageIndex
from mcap.writer import Writer

_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, seq, log, publish
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel, entries' byte length
_OP_MESSAGE = 0x05
_OP_MESSAGE_INDEX = 0x07
_MESSAGE_FIXED = 22  # channel id (2) + sequence (4) + log time (8) + publish time (8)
_LITTLE = sys.byteorder == "little"


class _PackedIndex(MessageIndex):
    """A chunk's message index for one channel, kept as flat (log time, offset) pairs."""

    flat: array

    def write(self, stream: Any) -> None:
        flat = self.flat
        if not _LITTLE:
            flat = array("Q", flat)
            flat.byteswap()
        body = flat.tobytes()
        stream.write(_INDEX_HEAD.pack(_OP_MESSAGE_INDEX, 6 + len(body), self.channel_id, len(body)))
        stream.write(body)


class FastWriter(Writer):
    """``mcap.writer.Writer`` with a cheaper :meth:`add_message` (same file bytes)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        cb = getattr(self, "_Writer__chunk_builder", None)
        self._fast = (
            cb is not None
            and hasattr(self, "_Writer__statistics")
            and isinstance(getattr(self, "_Writer__chunk_size", None), int)
            and callable(getattr(self, "_Writer__finalize_chunk", None))
            and all(
                hasattr(cb, a)
                for a in ("num_messages", "message_start_time", "message_end_time", "count")
            )
            and isinstance(getattr(cb, "message_indices", None), dict)
            and hasattr(getattr(cb, "record_writer", None), "write")
        )
        self._limit = getattr(self, "_Writer__chunk_size", 0)
        self._reset_pending(0)

    def _reset_pending(self, base: int) -> None:
        self._base = base  # the chunk's size before the pending bytes
        self._pend = bytearray()
        self._index: dict[int, array] = {}
        self._counts: dict[int, int] = {}
        self._n = 0
        self._tmin = 0
        self._tmax = 0

    def _sync(self) -> None:
        """Hand the pending messages to the stock writer's chunk and statistics."""
        if not self._fast or self._n == 0:
            return
        st = self._Writer__statistics  # type: ignore[attr-defined]
        if st.message_count == 0 or self._tmin < st.message_start_time:
            st.message_start_time = self._tmin
        st.message_end_time = max(st.message_end_time, self._tmax)
        st.message_count += self._n
        for cid, k in self._counts.items():
            st.channel_message_counts[cid] += k
        cb = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if cb.num_messages == 0 or self._tmin < cb.message_start_time:
            cb.message_start_time = self._tmin
        cb.message_end_time = max(cb.message_end_time, self._tmax)
        cb.num_messages += self._n
        for cid, flat in self._index.items():
            ix = cb.message_indices.get(cid)
            if ix is None:
                ix = cb.message_indices[cid] = _PackedIndex(channel_id=cid, records=[])
                ix.flat = flat
            else:
                ix.flat.extend(flat)
        cb.record_writer.write(self._pend)
        self._reset_pending(cb.count)

    def _after_foreign_write(self) -> None:
        if self._fast:
            self._base = self._Writer__chunk_builder.count  # type: ignore[attr-defined]

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        if not self._fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        pend = self._pend
        off = self._base + len(pend)
        if self._n == 0:
            self._tmin = self._tmax = log_time
        elif log_time < self._tmin:
            self._tmin = log_time
        elif log_time > self._tmax:
            self._tmax = log_time
        self._n += 1
        counts = self._counts
        flat = self._index.get(channel_id)
        if flat is None:
            flat = self._index[channel_id] = array("Q")
            counts[channel_id] = 1
        else:
            counts[channel_id] += 1
        flat.append(log_time)
        flat.append(off)
        pend += _MESSAGE_HEAD.pack(
            _OP_MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence, log_time, publish_time
        )
        pend += data
        if off + 31 + len(data) > self._limit:
            self._sync()
            self._Writer__finalize_chunk()  # type: ignore[attr-defined]
            self._after_foreign_write()

    def add_messages(self, messages: list[tuple[int, int, bytes, int, int]]) -> None:
        """Add (channel id, log time, data, publish time, sequence) records in order: the
        same bytes as one :meth:`add_message` each, for a fraction of the calls."""
        if not self._fast:
            for cid, lt, data, pt, seq in messages:
                super().add_message(cid, lt, data, pt, seq)
            return
        head = _MESSAGE_HEAD.pack
        limit = self._limit
        pend = self._pend
        base = self._base
        index = self._index
        counts = self._counts
        n = self._n
        tmin, tmax = self._tmin, self._tmax
        for cid, lt, data, pt, seq in messages:
            off = base + len(pend)
            if n == 0:
                tmin = tmax = lt
            elif lt < tmin:
                tmin = lt
            elif lt > tmax:
                tmax = lt
            n += 1
            flat = index.get(cid)
            if flat is None:
                flat = index[cid] = array("Q")
                counts[cid] = 1
            else:
                counts[cid] += 1
            flat.append(lt)
            flat.append(off)
            pend += head(_OP_MESSAGE, _MESSAGE_FIXED + len(data), cid, seq, lt, pt)
            pend += data
            if off + 31 + len(data) > limit:
                self._n, self._tmin, self._tmax = n, tmin, tmax
                self._sync()
                self._Writer__finalize_chunk()  # type: ignore[attr-defined]
                self._after_foreign_write()
                pend, base, index, counts = self._pend, self._base, self._index, self._counts
                n, tmin, tmax = 0, 0, 0
        self._n, self._tmin, self._tmax = n, tmin, tmax

    def register_channel(self, *args: Any, **kwargs: Any) -> int:
        self._sync()
        cid = super().register_channel(*args, **kwargs)
        self._after_foreign_write()
        return cid

    def register_schema(self, *args: Any, **kwargs: Any) -> int:
        self._sync()
        sid = super().register_schema(*args, **kwargs)
        self._after_foreign_write()
        return sid

    def flush(self) -> None:
        self._sync()
        super().flush()
        self._after_foreign_write()

    def finish(self) -> None:
        self._sync()
        super().finish()
