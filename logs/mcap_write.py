"""An mcap ``Writer`` whose ``add_message`` packs the record in one step (the recorder's path).

The stock ``Writer.add_message`` builds a ``Message`` record object and writes it field by
field through the record builder, which is most of the recorder's CPU per message. This
subclass does the same bookkeeping (file statistics, chunk time range, message index) and
appends the identical bytes with one ``struct.pack``. It reaches into the writer's private
state, so it checks that state once and falls back to the stock method if this mcap version
lays it out differently; tests/test_logs_mcap_write.py checks that both write identical files.
"""

from __future__ import annotations

import struct
from typing import Any

from mcap.records import MessageIndex
from mcap.writer import Writer

_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, seq, log, publish
_OP_MESSAGE = 0x05
_MESSAGE_FIXED = 22  # channel id (2) + sequence (4) + log time (8) + publish time (8)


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
                hasattr(cb, a) for a in ("num_messages", "message_start_time", "message_end_time")
            )
            and isinstance(getattr(cb, "message_indices", None), dict)
            and hasattr(getattr(cb, "record_writer", None), "write")
        )

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        if not self._fast:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        st = self._Writer__statistics  # type: ignore[attr-defined]
        if st.message_count == 0 or log_time < st.message_start_time:
            st.message_start_time = log_time
        if log_time > st.message_end_time:
            st.message_end_time = log_time
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        cb = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if cb.num_messages == 0 or log_time < cb.message_start_time:
            cb.message_start_time = log_time
        if log_time > cb.message_end_time:
            cb.message_end_time = log_time
        rw = cb.record_writer
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        index.records.append((log_time, rw.count))
        cb.num_messages += 1
        rw.write(
            _MESSAGE_HEAD.pack(
                _OP_MESSAGE,
                _MESSAGE_FIXED + len(data),
                channel_id,
                sequence,
                log_time,
                publish_time,
            )
        )
        rw.write(data)
        if rw.count > self._Writer__chunk_size:  # type: ignore[attr-defined]
            self._Writer__finalize_chunk()  # type: ignore[attr-defined]
