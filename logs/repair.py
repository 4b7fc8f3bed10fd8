"""Rewrite a (possibly truncated) recording into a clean, indexed MCAP with the same content."""

from __future__ import annotations

import os
from pathlib import Path

from mcap.writer import CompressionType, Writer

from logs.reader import Batch, Summary, walk

LIBRARY = "sma-logs recover"


def rewrite(src: str | os.PathLike, dst: str | os.PathLike) -> tuple[Summary, int]:
    """Copy every readable message, schema, channel, attachment and metadata record.

    Returns the source summary and the number of messages written. Schemas and channels are
    registered on first use, so channel ids may change; topics, encodings and metadata do not.
    """
    dst = Path(dst)
    tmp = dst.with_name(dst.name + ".part")
    written = 0
    with open(tmp, "wb") as out:
        w = Writer(out, compression=CompressionType.ZSTD)
        w.start(profile="", library=LIBRARY)
        schema_map: dict[int, int] = {}
        chan_map: dict[int, int] = {}

        def channel(s: Summary, cid: int) -> int:
            new = chan_map.get(cid)
            if new is None:
                info = s.channels[cid]
                sid = 0
                if info.schema_id:
                    sid = schema_map.get(info.schema_id, 0)
                    if not sid and info.schema_id in s.schemas:
                        sc = s.schemas[info.schema_id]
                        sid = w.register_schema(name=sc.name, encoding=sc.encoding, data=sc.data)
                        schema_map[info.schema_id] = sid
                new = w.register_channel(
                    topic=info.topic,
                    message_encoding=info.message_encoding,
                    schema_id=sid,
                    metadata=info.metadata,
                )
                chan_map[cid] = new
            return new

        def on_batch(s: Summary, b: Batch) -> None:
            nonlocal written
            for i in range(len(b)):
                w.add_message(
                    channel_id=channel(s, int(b.channel_id[i])),
                    log_time=int(b.log_time[i]),
                    publish_time=int(b.publish_time[i]),
                    data=b.payload(i),
                    sequence=int(b.sequence[i]) & 0xFFFFFFFF,
                )
                written += 1

        try:
            s = walk(src, on_batch)
            for a in s.attachments:
                w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
            for name, meta in s.metadata.items():
                w.add_metadata(name, meta)
            if s.truncated:
                w.add_metadata(
                    "sma.recovered",
                    {"from": str(src), "problem": s.problem, "messages": str(written)},
                )
            w.finish()
        except BaseException:
            out.close()
            tmp.unlink(missing_ok=True)
            raise
    os.replace(tmp, dst)
    return s, written
