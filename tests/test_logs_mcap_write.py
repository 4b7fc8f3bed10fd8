"""FastWriter writes the same MCAP bytes as mcap's stock Writer (and reads back)."""

from __future__ import annotations

import io

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from logs.mcap_write import FastWriter


def _write(cls, msgs, chunk_size: int, flush_every: int, batch: int = 0) -> bytes:
    buf = io.BytesIO()
    w = cls(buf, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    w.start(profile="", library="test")
    sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
    chans = [
        w.register_channel(topic=f"t{i}", message_encoding="json", schema_id=sid) for i in range(3)
    ]
    pending: list = []
    for k, (c, lt, pt, seq, data) in enumerate(msgs):
        if k == len(msgs) // 2:
            if pending:
                w.add_messages(pending)
                pending = []
            chans.append(w.register_channel(topic="late", message_encoding="json", schema_id=0))
        if batch:  # FastWriter.add_messages: the same records, several per call
            pending.append((chans[c % len(chans)], lt, data, pt, seq))
            if len(pending) >= batch or (flush_every and k % flush_every == flush_every - 1):
                w.add_messages(pending)
                pending = []
        else:
            w.add_message(
                channel_id=chans[c % len(chans)],
                log_time=lt,
                data=data,
                publish_time=pt,
                sequence=seq,
            )
        if flush_every and k % flush_every == flush_every - 1:
            w.flush()
    if pending:
        w.add_messages(pending)
    w.finish()
    return buf.getvalue()


def test_fast_writer_bytes_equal_the_stock_writer() -> None:
    rng = np.random.default_rng(3)
    n = 5000
    msgs = [
        (
            int(rng.integers(0, 4)),
            int(rng.integers(0, 2**62)),  # log times out of order: min/max bookkeeping
            int(rng.integers(0, 2**62)),
            int(rng.integers(0, 2**32)),
            bytes(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8)),
        )
        for _ in range(n)
    ]
    for chunk_size, flush_every in ((4096, 0), (1 << 20, 777), (1 << 20, 0)):
        fast = _write(FastWriter, msgs, chunk_size, flush_every)
        stock = _write(Writer, msgs, chunk_size, flush_every)
        assert fast == stock, (chunk_size, flush_every)
        for batch in (1, 37, 5000):  # batches that straddle chunk ends, flushes, a channel
            assert _write(FastWriter, msgs, chunk_size, flush_every, batch) == stock, batch
    assert FastWriter(io.BytesIO())._fast  # the fast path is the one that was compared
    got = [
        (m.channel_id, m.log_time, m.data)
        for _, _, m in make_reader(io.BytesIO(fast)).iter_messages(log_time_order=False)
    ]
    assert len(got) == n and got[0][2] == msgs[0][4]


def test_fast_writer_falls_back_when_the_private_layout_differs() -> None:
    w = FastWriter(io.BytesIO(), compression=CompressionType.ZSTD)
    w._fast = False  # what __init__ decides when an mcap version lays its state out differently
    w.start()
    cid = w.register_channel(topic="t", message_encoding="json", schema_id=0)
    w.add_message(channel_id=cid, log_time=1, data=b"{}", publish_time=1)
    w.add_messages([(cid, 2, b"{}", 2, 1)])
    w.finish()
    buf = io.BytesIO()
    w = FastWriter(buf, compression=CompressionType.ZSTD)
    w._fast = False
    w.start()
    cid = w.register_channel(topic="t", message_encoding="json", schema_id=0)
    w.add_messages([(cid, 2, b"{}", 2, 1), (cid, 3, b"{}", 3, 2)])
    w.finish()
    assert len(list(make_reader(io.BytesIO(buf.getvalue())).iter_messages())) == 2
