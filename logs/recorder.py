"""Record fleet traffic from zenoh into MCAP: one channel per key, JSON with its JSON Schema.

Subscribers use zenoh channel handlers (:meth:`Recorder.subscribe`): zenoh's receive
threads queue samples in Rust without taking the GIL, and the one writer thread pulls them in
batches of up to 500, stamps the receive time (when it takes them: within ~2 ms while it
keeps up) and owns the mcap Writer (not thread safe). A Python callback would need the GIL for every sample, so zenoh's
receive path would wait whenever the writer runs Python. Losses measured on 2 shared cores are
CongestionControl.DROP at the publishers' and the router's queues under CPU contention (a
trivial counting subscriber loses as much), not in the recorder: see bench/bench_logs.py.
The writer checks each payload lightly with msgspec (one JSON object, the key's schema id,
integer ``t_ns``, the key's set id and fleet),
writes it and flushes the open chunk at least every ``flush_period_s`` so a SIGKILL loses at
most that much. Payloads that fail the check and keys outside the contract are still written,
raw, on separate channels marked ``sma.raw`` in their metadata, and counted. Full range
validation is the reader's job.

Events first: with the default keys, agent, supervisor and plant events, commands and
setpoints (per set and the hosts' batches: the low-rate control traffic) have their own
subscribers (FIFO channels, never dropped)
which the writer empties before every batch of telemetry, so a lagging writer delays them by
one batch at most. Telemetry (State, DAQ, membrane) comes through a ring channel of
``rx_capacity`` samples: when the writer falls that far behind the oldest samples go (zenoh's
receive path never waits, so events keep arriving), and while the writer lags more than
``decimate_lag_s`` it skips the DAQ streams; both losses show as sequence gaps, counted per
message type (``seq_gaps``, skipped samples included), and the samples skipped are counted
apart too (``decimated``). Lag is how far the writer is behind: from the moment the oldest
sample of a batch entered zenoh (its timestamp, stamped by the router) to the batch's write,
or from the messages' own t_ns where samples carry no timestamp (samples queued by
:meth:`enqueue`). It is reported as the latest, the maximum and the seconds spent over
``warn_lag_s`` (``sma-logs info``), and written every flush to ``status_file`` (the demo's
live table shows it). A message's own age (a sensor frame's acquisition latency) is not lag. Models are queried
again every ``model_period_s`` (agents start after the recorder).
"""

from __future__ import annotations

import collections
import json
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
from mcap.writer import CompressionType

from contract import wire
from logs.mcap_write import FastWriter
from logs.reader import RAW_META_KEY, RECORDER_META

LIBRARY = "sma-logs recorder"
PROFILE = ""


@dataclass
class RecorderConfig:
    """What to record and where."""

    output: Path
    fleet: str = "demo"
    keys: list[str] = field(default_factory=list)  # default: sma/<fleet>/**
    split_size_mb: float | None = None
    split_duration_s: float | None = None
    flush_period_s: float = 0.5
    chunk_size_bytes: int = 1 << 20
    attachments: list[Path] = field(default_factory=list)  # fleet config, plan, model files
    query_models: bool = True
    model_timeout_s: float = 2.0
    # the sets whose models to query by their concrete keys (a secured router's ACL lets
    # the recorder reach each agent's own model key, not the wildcard); empty: the wildcard
    set_ids: list[int] = field(default_factory=list)
    # telemetry samples zenoh holds for the writer (a ring: when full the oldest go, counted
    # as sequence gaps); 65536 is ~10 s of the 20-set demo's whole traffic, ~50 MB while full
    rx_capacity: int = 65_536
    # events (never dropped: a FIFO, zenoh's receive path waits when it is full)
    event_capacity: int = 65_536
    # telemetry through a FIFO of rx_capacity instead of the ring: zenoh's receive path
    # waits when it is full, so CongestionControl.BLOCK publishers are held back instead of
    # losing samples. For measuring the writer's capacity only: a stalled recorder then
    # stalls the router's BLOCK traffic to it (events, commands).
    telemetry_backpressure: bool = False
    decimate_lag_s: float = 1.0  # writer lag above which the DAQ streams are skipped
    warn_lag_s: float = 1.0
    model_period_s: float = 5.0
    status_file: Path | None = None  # JSON with the lag and the losses, rewritten every flush

    def key_exprs(self) -> list[str]:
        return list(self.keys) or [wire.all_keys(self.fleet)]

    def validate(self) -> None:
        wire.check_fleet(self.fleet)
        if self.split_size_mb is not None and self.split_size_mb <= 0:
            raise ValueError(f"--split-size must be > 0 MB, got {self.split_size_mb}")
        if self.split_duration_s is not None and self.split_duration_s <= 0:
            raise ValueError(f"--split-duration must be > 0 s, got {self.split_duration_s}")
        if self.rx_capacity < 1:
            raise ValueError(f"rx capacity must be >= 1 sample, got {self.rx_capacity}")
        if not 0.01 <= self.flush_period_s <= 1.0:
            raise ValueError(f"flush period must be in [0.01, 1] s, got {self.flush_period_s}")
        for a in self.attachments:
            if not Path(a).is_file():
                raise ValueError(f"attachment {a}: no such file")


@dataclass
class RecorderStats:
    """Counters; ``invalid`` and ``unknown_key`` messages are recorded raw, not dropped."""

    received: int = 0
    written: int = 0
    invalid: int = 0
    unknown_key: int = 0
    files: list[str] = field(default_factory=list)
    models: int = 0
    started_ns: int = 0
    stopped_ns: int = 0
    max_queue: int = 0
    per_topic: dict[str, int] = field(default_factory=dict)
    lag_s: float = 0.0  # the writer's lag at its last batch (see the module docstring)
    max_lag_s: float = 0.0
    lag_over_warn_s: float = 0.0  # seconds spent lagging more than warn_lag_s
    decimated: int = 0  # DAQ samples skipped while lagging
    seq_gaps: dict[str, int] = field(default_factory=dict)  # msg type -> messages missing


def split_name(base: Path, index: int) -> Path:
    """run.mcap -> run_000.mcap, run_001.mcap, ..."""
    return base.with_name(f"{base.stem}_{index:03d}{base.suffix or '.mcap'}")


_ATTACH = object()  # queue marker for attachments


class _Envelope(msgspec.Struct):
    """The members the writer checks; the others are parsed (the payload must be one JSON
    object) but not kept. Full validation is the reader's job."""

    schema: Any = None
    t_ns: Any = None
    set_id: Any = None
    fleet: Any = msgspec.UNSET
    seq: Any = None


_ENVELOPE = msgspec.json.Decoder(_Envelope).decode
_I64_MAX = wire.I64_MAX
_SCHEMA_IDS = {t: cls.schema_id() for t, cls in wire.MESSAGE_TYPES.items()}
# inputs that an agent or the plant validates and may reject: fully checked when recorded
_FULL_CHECK = frozenset(
    {"setpoint", "command", "daq_ao", "daq_ai", "setpoint_batch", "daq_ao_batch", "daq_ai_batch"}
)


class _File:
    """One open MCAP output with its schema/channel tables."""

    def __init__(self, path: Path, chunk_size: int) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.stream = open(path, "wb")  # noqa: SIM115 - closed in finish()
        self.w = FastWriter(self.stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self.w.start(profile=PROFILE, library=LIBRARY)
        self.schemas: dict[str, int] = {}
        self.channels: dict[tuple[str, str, str], tuple[int, list[int]]] = {}
        self._reasons: dict[str, set[str]] = {}  # distinct invalid-payload reasons per key
        # key -> (message type, schema id, set id, fleet, channel id, counter): the fast path
        # for keys whose messages were written typed before (the envelope checked, as always)
        self.typed: dict[str, tuple[str, str, int | None, str | None, int, list[int]]] = {}
        self.opened_ns = time.time_ns()

    def schema_id(self, msg_type: str) -> int:
        sid = self.schemas.get(msg_type)
        if sid is None:
            cls = wire.MESSAGE_TYPES[msg_type]
            sid = self.w.register_schema(
                name=cls.schema_id(),
                encoding="jsonschema",
                data=json.dumps(wire.json_schema(msg_type)).encode(),
            )
            self.schemas[msg_type] = sid
        return sid

    def channel(
        self, key: str, msg_type: str | None, raw: str | None, reason: str = ""
    ) -> tuple[int, list[int]]:
        """(channel id, [sequence counter]) for a key; raw channels carry no schema. An
        invalid payload goes to a raw channel per (key, reason): the reason is in its
        metadata (``sma.reason``; after 32 distinct reasons per key, "other")."""
        if raw == "invalid":
            n = self._reasons.setdefault(key, set())
            if reason not in n and len(n) >= 32:
                reason = "other"
            n.add(reason)
        ck = (key, raw or "", reason)
        ch = self.channels.get(ck)
        if ch is None:
            if raw is None and msg_type is not None:
                cid = self.w.register_channel(
                    topic=key, message_encoding="json", schema_id=self.schema_id(msg_type)
                )
            else:
                cid = self.w.register_channel(
                    topic=key,
                    message_encoding="application/octet-stream",
                    schema_id=0,
                    metadata={RAW_META_KEY: raw or "unknown_key", "sma.reason": reason[:500]},
                )
            ch = (cid, [0])
            self.channels[ck] = ch
        return ch

    def size(self) -> int:
        return self.stream.tell()

    def finish(self, stats: RecorderStats | None) -> None:
        if stats is not None:
            meta = {
                k: json.dumps(v)
                for k, v in vars(stats).items()
                if k not in ("per_topic",) and not isinstance(v, list)
            }  # (seq_gaps goes in as a JSON object)
            meta["per_topic"] = json.dumps(stats.per_topic)
            meta["clean_shutdown"] = "true"
            self.w.add_metadata(RECORDER_META, meta)
        self.w.finish()
        self.stream.close()


class Recorder:
    """Subscribe to the fleet and write everything to MCAP until :meth:`stop`."""

    def __init__(self, cfg: RecorderConfig) -> None:
        cfg.validate()
        self.cfg = cfg
        self.stats = RecorderStats()
        self._q: collections.deque = collections.deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._file: _File | None = None
        self._file_index = 0
        self._attach: list[tuple[str, str, bytes]] = []  # re-attached to every split file
        self._key_info: dict[str, tuple[str | None, int | None, str | None]] = {}
        self._error: BaseException | None = None
        self._handlers: list[Any] = []  # zenoh FIFO handlers the writer thread pulls from
        self._event_handlers: list[Any] = []  # pulled first, before every telemetry batch
        self._split_events = False  # events come through their own subscriber
        self._last_seq: dict[str, int] = {}
        self._models: dict[int, bytes] = {}
        self._model_revs: dict[int, int] = {}
        self._lag_since: int | None = None
        for a in cfg.attachments:
            p = Path(a)
            self._attach.append((f"config/{p.name}", _media_type(p), p.read_bytes()))

    # ------------------------------------------------------------------ zenoh side

    def subscribe(self, session: Any) -> list[Any]:
        """Declare one FIFO-handler subscriber per key expression; the writer pulls from them.

        Returns the subscribers: undeclare them to stop receiving (what they already hold is
        still written by :meth:`stop`).
        """
        import zenoh

        subs = []
        if not self.cfg.keys:  # the whole fleet: events through their own FIFO, first
            f = self.cfg.fleet
            for k in (
                wire.all_event_keys(f),
                wire.supervisor_event_key(f),
                wire.sim_event_key(f),  # the plant's refusals (ends in /event)
                wire.all_cmd_keys(f),
                wire.all_setpoint_keys(f),
                wire.all_host_setpoint_keys(f),  # the hosts' setpoint batches
            ):
                sub = session.declare_subscriber(
                    k, zenoh.handlers.FifoChannel(self.cfg.event_capacity)
                )
                subs.append(sub)
                self._event_handlers.append(sub.handler)
            self._split_events = True
        channel = (
            zenoh.handlers.FifoChannel
            if self.cfg.telemetry_backpressure
            else zenoh.handlers.RingChannel
        )
        for k in self.cfg.key_exprs():
            sub = session.declare_subscriber(k, channel(self.cfg.rx_capacity))
            subs.append(sub)
            self._handlers.append(sub.handler)
        if not self.cfg.keys:
            subs.append(self.subscribe_liveliness(session))
        return subs

    def subscribe_liveliness(self, session: Any) -> Any:
        """Record every liveliness change of the fleet (agents, supervisor sessions with
        their instance ids) as JSON on the token's own key, in a raw ``liveliness`` channel:
        who was alive, and which supervisor session, is part of the forensics."""
        import zenoh

        def on_token(sample: Any) -> None:
            key = str(sample.key_expr)
            alive = sample.kind == zenoh.SampleKind.PUT
            info: dict[str, Any] = {"key": key, "alive": alive, "t_ns": time.time_ns()}
            sid = wire.supervisor_id_of(key)
            if sid is not None:
                info["supervisor_id"] = sid
            self._q.append((info["t_ns"], key, json.dumps(info).encode()))

        return session.liveliness().declare_subscriber(
            wire.all_alive_keys(self.cfg.fleet), on_token, history=True
        )

    def on_sample(self, sample: Any) -> None:
        """zenoh callback alternative to :meth:`subscribe`: stamp and enqueue (never blocks)."""
        self._q.append((time.time_ns(), str(sample.key_expr), sample.payload.to_bytes()))

    def enqueue(self, key: str, payload: bytes, log_time_ns: int | None = None) -> None:
        """Record a sample that did not come through a subscriber (tests, tools)."""
        self._q.append((log_time_ns or time.time_ns(), key, payload))

    def add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        """Attach a file (written by the writer thread, repeated in every split file)."""
        self._q.append((_ATTACH, name, (media_type, data)))

    def query_models(self, session: Any) -> int:
        """Ask every agent's model queryable (by the concrete keys of ``set_ids``, else the
        wildcard) and attach the replies that are new: a set's first model as
        ``models/set_N.json``, a changed one as ``models/set_N_rK.json``. Returns how many
        were attached."""
        if self.cfg.set_ids:
            sels = [wire.model_key(self.cfg.fleet, i) for i in self.cfg.set_ids]
        else:
            sels = [wire.all_model_keys(self.cfg.fleet)]
        n = 0
        try:
            pending = [session.get(sel, timeout=self.cfg.model_timeout_s) for sel in sels]
            replies = [r for handler in pending for r in handler]
            for r in replies:
                ok = getattr(r, "ok", None)
                if ok is None:
                    continue
                key = str(ok.key_expr)
                try:
                    sid = wire.parse_key(key).set_id
                except ValueError:
                    continue
                if sid is None:
                    continue
                data = ok.payload.to_bytes()
                old = self._models.get(sid)
                if old == data:
                    continue
                rev = self._model_revs[sid] = self._model_revs.get(sid, -1) + 1
                name = f"models/set_{sid}.json" if old is None else f"models/set_{sid}_r{rev}.json"
                self._models[sid] = data
                self.add_attachment(name, "application/json", data)
                self.stats.models += 1
                n += 1
        except Exception as e:  # a failing query must not stop the recording
            self.add_attachment("models/error.txt", "text/plain", str(e).encode())
        return n

    def watch_models(self, session: Any, stop: threading.Event) -> None:
        """Query the models now and every ``model_period_s`` until ``stop``: agents that
        start (or restart with a new model) after the recorder are attached too."""
        while True:
            self.query_models(session)
            if stop.wait(self.cfg.model_period_s):
                return

    # ------------------------------------------------------------------ writer side

    def start(self) -> None:
        self.stats.started_ns = time.time_ns()
        self._open_next()
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    def stop(self) -> RecorderStats:
        """Drain the queue, write the summary metadata and close the file."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.stats.stopped_ns = time.time_ns()
        if self._lag_since is not None:
            self.stats.lag_over_warn_s += (self.stats.stopped_ns - self._lag_since) / 1e9
            self._lag_since = None
        self._write_status()
        if self._file is not None:
            self._file.finish(self.stats)
            self._file = None
        if self._error is not None:
            raise RuntimeError(f"recorder writer failed: {self._error}") from self._error
        return self.stats

    def _open_next(self) -> None:
        if self._file is not None:
            self._file.finish(self.stats)
        split = self.cfg.split_size_mb is not None or self.cfg.split_duration_s is not None
        path = split_name(self.cfg.output, self._file_index) if split else self.cfg.output
        self._file_index += 1
        self._file = _File(path, self.cfg.chunk_size_bytes)
        self.stats.files.append(str(path))
        now = time.time_ns()
        self._file.w.add_metadata(
            "sma.recording",
            {
                "fleet": self.cfg.fleet,
                "keys": json.dumps(self.cfg.key_exprs()),
                "started_ns": str(self.stats.started_ns),
                "file_index": str(self._file_index - 1),
                "schema_major": str(wire.SCHEMA_MAJOR),
            },
        )
        for name, media, data in self._attach:
            self._file.w.add_attachment(now, now, name, media, data)

    def _classify(self, key: str) -> tuple[str | None, int | None, str | None]:
        info = self._key_info.get(key)
        if info is None:
            try:
                k = wire.parse_key(key)
                info = (k.msg_type, k.set_id, k.fleet)
            except ValueError:
                info = (None, None, None)
            if len(self._key_info) < 100_000:
                self._key_info[key] = info
        return info

    def _write_one(self, log_ns: int, key: str, payload: bytes) -> None:
        """Check and write one queued sample (:meth:`enqueue`, liveliness, tools): the checked
        path; only zenoh's telemetry, the hot path, goes through :meth:`_write_samples`."""
        self._write_checked(log_ns, key, payload)

    def _write_checked(self, log_ns: int, key: str, payload: bytes, note_lag: bool = True) -> None:
        """Write one sample with every check spelled out (and learn the key's fast path);
        ``note_lag`` False when the caller measures the lag itself."""
        f = self._file
        assert f is not None
        msg_type, set_id, fleet = self._classify(key)
        if msg_type in _DAQ_TYPES and self.stats.lag_s > self.cfg.decimate_lag_s:
            self.stats.decimated += 1  # the writer is behind: the DAQ streams wait their turn
            return
        raw: str | None = None
        reason = ""
        pub_ns = log_ns
        seq: int | None = None
        if msg_type is None and key.split("/", 3)[2:3] == ["alive"]:
            raw = "liveliness"  # a token change (subscribe_liveliness), JSON
        elif msg_type is None or msg_type == "model":
            raw = "unknown_key"
            self.stats.unknown_key += 1
        else:
            # the envelope for every message; the full contract check for the inputs an agent
            # or the plant rejects, so such a payload never lands in the typed channel but
            # in the key's "invalid" channel that names the reason (forensics)
            try:
                env = _ENVELOPE(payload)
                t = env.t_ns
                if not _envelope_ok(env, _SCHEMA_IDS[msg_type], set_id, fleet):
                    raise ValueError("envelope: schema, t_ns, set_id or fleet wrong for the key")
                if msg_type in _FULL_CHECK:
                    wire.decode(msg_type, payload)  # what the receiving agent/plant applies
                pub_ns = t
                s = env.seq
                if type(s) is int:
                    seq = s & 0xFFFFFFFF
                    last = self._last_seq.get(key)
                    if last is not None and s > last + 1:
                        g = self.stats.seq_gaps
                        g[msg_type] = g.get(msg_type, 0) + s - last - 1
                    self._last_seq[key] = s
            except (ValueError, RecursionError) as e:  # msgspec's errors are ValueErrors
                raw = "invalid"
                reason = getattr(e, "reason", None) or str(e)
                self.stats.invalid += 1
        cid, counter = f.channel(key, msg_type, raw, reason)
        counter[0] += 1
        if raw is None and msg_type not in _FULL_CHECK and len(f.typed) < 100_000:
            assert msg_type is not None
            f.typed[key] = (msg_type, _SCHEMA_IDS[msg_type], set_id, fleet, cid, counter)
        f.w.add_message(
            channel_id=cid,
            log_time=log_ns,
            publish_time=pub_ns,
            data=payload,
            sequence=(counter[0] & 0xFFFFFFFF) if seq is None else seq,
        )
        self.stats.written += 1
        if raw is None and note_lag:
            self._note_lag(log_ns, pub_ns)
        pt = self.stats.per_topic
        pt[key] = pt.get(key, 0) + 1

    def _note_lag(self, now_ns: int, t_ns: int) -> None:
        """Writer lag from the message's t_ns (sender clock, epoch) to now."""
        st = self.stats
        lag = max(0.0, (now_ns - t_ns) / 1e9)
        st.lag_s = lag
        if lag > st.max_lag_s:
            st.max_lag_s = lag
        if lag > self.cfg.warn_lag_s:
            if self._lag_since is None:
                self._lag_since = now_ns
        elif self._lag_since is not None:
            st.lag_over_warn_s += (now_ns - self._lag_since) / 1e9
            self._lag_since = None

    def _pull_events(self) -> int:
        """Write every event waiting (they go before any telemetry)."""
        n = 0
        for h in self._event_handlers:
            while batch := _drain(h, 500):
                # events always go first, so they would say "no lag": the lag (and the DAQ
                # decimation it drives) is the telemetry's
                n += self._write_samples(batch, False, measure_lag=False)
        return n

    def _pull(self, limit: int) -> int:
        """Write the waiting events, then up to ``limit`` telemetry samples (events again
        every batch of 500); returns how many."""
        n = self._pull_events()
        split = self._split_events
        for h in self._handlers:
            while n < limit and (batch := _drain(h, min(500, limit - n))):
                n += self._write_samples(batch, split)
                n += self._pull_events()
        return n

    def _write_samples(
        self, samples: list[Any], skip_events: bool, measure_lag: bool = True
    ) -> int:
        """:meth:`_write_checked` for a batch of zenoh samples, the fast path inlined (the
        recorder's hot loop: one pass, locals only, one call into the writer)."""
        f = self._file
        assert f is not None
        typed = f.typed
        st = self.stats
        last_seq = self._last_seq
        pt = st.per_topic
        decode = _ENVELOPE
        envelope_ok = _envelope_ok
        time_ns = time.time_ns
        out: list[tuple[int, int, bytes, int, int]] = []
        n = 0
        max_lag_ns = 0
        last_log = last_t = 0
        # the writer's lag: from the oldest sample's entry into zenoh (the router's timestamp)
        # to now; without a timestamp, from the messages' own t_ns (which for a sensor frame
        # also holds its acquisition latency)
        entered_ns = _entry_ns(samples[0]) if measure_lag else None
        by_t_ns = measure_lag and entered_ns is None
        for smp in samples:
            key = str(smp.key_expr)
            if skip_events and key.endswith(_FIFO_SUFFIXES):
                continue  # came through the events' subscriber
            n += 1
            payload = smp.payload.to_bytes()
            log_ns = time_ns()
            ent = typed.get(key)
            env = None
            if ent is not None:
                msg_type, schema, set_id, fleet, cid, counter = ent  # never a DAQ type
                try:
                    env = decode(payload)
                except (ValueError, RecursionError):
                    env = None
                if env is not None and not envelope_ok(env, schema, set_id, fleet):
                    env = None
            if env is None:  # not the fast path: everything checked, in order
                if out:
                    f.w.add_messages(out)
                    st.written += len(out)
                    out = []
                self._write_checked(log_ns, key, payload, note_lag=by_t_ns)
                continue
            t = env.t_ns
            counter[0] += 1
            s = env.seq
            if type(s) is int:
                last = last_seq.get(key)
                if last is not None and s > last + 1:
                    g = st.seq_gaps
                    g[msg_type] = g.get(msg_type, 0) + s - last - 1
                last_seq[key] = s
                seq = s & 0xFFFFFFFF
            else:
                seq = counter[0] & 0xFFFFFFFF
            out.append((cid, log_ns, payload, t, seq))
            pt[key] = pt.get(key, 0) + 1
            if by_t_ns:  # no zenoh timestamp: the lag from the messages' own t_ns
                if log_ns - t > max_lag_ns:
                    max_lag_ns = log_ns - t
                last_log, last_t = log_ns, t
        if out:
            f.w.add_messages(out)
            st.written += len(out)
        if measure_lag and entered_ns is not None:
            self._note_lag(time_ns(), entered_ns)
        elif by_t_ns and last_log:
            if max_lag_ns / 1e9 > st.max_lag_s:
                st.max_lag_s = max_lag_ns / 1e9
            self._note_lag(last_log, last_t)
        st.received += n
        return n

    def status(self) -> dict:
        """Lag and losses now (the status file's content)."""
        st = self.stats
        over = st.lag_over_warn_s
        if self._lag_since is not None:
            over += (time.time_ns() - self._lag_since) / 1e9
        return {
            "t_ns": time.time_ns(),
            "lag_s": round(st.lag_s, 3),
            "max_lag_s": round(st.max_lag_s, 3),
            "lag_over_warn_s": round(over, 3),
            "warn_lag_s": self.cfg.warn_lag_s,
            "written": st.written,
            "decimated": st.decimated,
            "seq_gaps": dict(st.seq_gaps),
            "models": st.models,
        }

    def _write_status(self) -> None:
        p = self.cfg.status_file
        if p is None:
            return
        tmp = Path(str(p) + ".tmp")
        tmp.write_text(json.dumps(self.status()))
        tmp.replace(p)

    def _run(self) -> None:
        q = self._q
        period_ns = int(self.cfg.flush_period_s * 1e9)
        next_flush = time.monotonic_ns() + period_ns
        dirty = False
        try:
            while True:
                stopping = self._stop.is_set()
                n = self._pull(5000)
                dirty = dirty or n > 0
                while q and n < 10000:
                    item = q.popleft()
                    n += 1
                    if item[0] is _ATTACH:
                        media, data = item[2]
                        self._attach.append((item[1], media, data))
                        now = time.time_ns()
                        assert self._file is not None
                        self._file.w.add_attachment(now, now, item[1], media, data)
                        continue
                    self.stats.received += 1
                    self._write_one(*item)
                    dirty = True
                if len(q) > self.stats.max_queue:
                    self.stats.max_queue = len(q)
                now = time.monotonic_ns()
                if dirty and now >= next_flush:
                    assert self._file is not None
                    self._file.w.flush()
                    self._write_status()
                    dirty = False
                    next_flush = now + period_ns
                    self._maybe_split()
                elif not dirty:
                    next_flush = max(next_flush, now)
                # stopping: once the queue and the handlers were emptied in one pass (the
                # subscribers are normally undeclared by then; a live stream cannot hold us)
                if stopping and not q and n < 5000:
                    break
                if n == 0:
                    time.sleep(0.002)
        except BaseException as e:  # surfaced by stop(); the file keeps what was flushed
            self._error = e

    def _maybe_split(self) -> None:
        f = self._file
        assert f is not None
        if (self.cfg.split_size_mb is not None and f.size() >= self.cfg.split_size_mb * 1e6) or (
            self.cfg.split_duration_s is not None
            and time.time_ns() - f.opened_ns >= self.cfg.split_duration_s * 1e9
        ):
            self._open_next()


_DAQ_TYPES = frozenset(("daq_ai", "daq_ao", "daq_ai_batch", "daq_ao_batch"))
# never dropped: with the events (the hosts' batches end in /setpoints)
_FIFO_SUFFIXES = ("/event", "/cmd", "/setpoint", "/setpoints")


def _envelope_ok(env: _Envelope, schema: str, set_id: int | None, fleet: str | None) -> bool:
    """The recorder's light check: the key's schema id, an integer epoch t_ns, and the key's
    set id and fleet where the message names them."""
    t = env.t_ns
    return (
        env.schema == schema
        and type(t) is int
        and 0 <= t <= _I64_MAX
        and (set_id is None or env.set_id == set_id)
        and (env.fleet is msgspec.UNSET or env.fleet == fleet)
    )


def _drain(handler: Any, most: int) -> list[Any]:
    """Up to ``most`` samples waiting in a zenoh channel handler (none once it is closed)."""
    out = []
    for _ in range(most):
        try:
            smp = handler.try_recv()
        except Exception:  # the subscriber is gone and its channel empty
            return out
        if smp is None:
            return out
        out.append(smp)
    return out


def _entry_ns(sample: Any) -> int | None:
    """When a zenoh sample entered the network (its HLC timestamp, set by the router or the
    publisher, epoch ns), or None."""
    try:
        ts = sample.timestamp
        return None if ts is None else int(ts.get_time_as_ntp64().as_nanos())
    except (AttributeError, ValueError, TypeError):
        return None


def _media_type(p: Path) -> str:
    return {
        ".toml": "application/toml",
        ".json": "application/json",
        ".csv": "text/csv",
        ".txt": "text/plain",
    }.get(p.suffix.lower(), "application/octet-stream")
