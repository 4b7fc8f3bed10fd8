"""numba kernels that split a decompressed MCAP chunk into its records, GIL-free.

An hour of a 20-set fleet is 7.2 M messages in a few thousand chunks; walking their record
headers with ``struct.unpack_from`` in Python holds the GIL for seconds, while
:func:`scan_chunk` runs in the reader's worker threads beside zstd. :func:`channel_stats`
counts a batch's messages per channel in one pass. The JSON payloads themselves are decoded
by msgspec (:mod:`logs.columns`). Each kernel has a plain-Python reference (``*_ref``) that
tests compare against; the figures that justify keeping them are in the benchmark notes.
"""

from __future__ import annotations

import struct

import numpy as np
from numba import njit

OP_MESSAGE = 0x05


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


def warm() -> None:
    """Compile (or load from cache) every kernel with the types used at run time."""
    scan_chunk(np.zeros(16, np.uint8))
    scan_chunk(np.frombuffer(bytes(16), np.uint8))  # chunks are read-only buffers
    channel_stats(np.zeros(1, np.int64), np.zeros(1, np.int64))
