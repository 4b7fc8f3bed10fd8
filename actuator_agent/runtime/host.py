"""A host process: every set of one DAQ device (or device group) in one process and one cycle.

NI's rules (DESIGN.md section 5: one AI task per multiplexed device, one watchdog per device)
and the cost of waking one process per set put all of a device's sets into one process, as a
ros2_control System component owns one bus with many joints. Each set is still its own agent
(:class:`~actuator_agent.runtime.node.AgentNode`): its own model, controller, limits,
lifecycle, keys, liveliness token, events and identification. What the host adds:

- one cycle per period: one :meth:`MultiDaq.read_all`, every set's tick (the unchanged
  :meth:`ControlLoop.tick`, on a :class:`~actuator_agent.daq.multi.ChannelView`), one
  :meth:`MultiDaq.write_all`;
- faults stay per set: a set whose reading is bad, whose model or controller raises, or whose
  limits trip goes safe on its own channel (0 V there) while the others keep running; only a
  failed device write (the whole device is gone) takes every set of the host safe;
- one subscriber for the host's batched setpoints (:class:`contract.batch.SetpointBatch`),
  beside each set's own setpoint key;
- deadlines and tick lateness are the host's: missed deadlines are copied into every set's
  loop statistics (the State messages carry them per set), the sets' lateness window is
  the host's own (:attr:`LoopStats.lateness_of`);
- one State publisher for all its sets: the cycle wakes it at most once, after its write,
  and only when a set queued a State; it encodes and sends them while the cycle thread
  sleeps, so no wake and no encode lands between a cycle's read and its write.
"""

from __future__ import annotations

import collections
import os
import threading
import time
from typing import Any

import numpy as np
import zenoh

from actuator_agent.clock import WallClock
from actuator_agent.daq.base import DaqError
from actuator_agent.daq.multi import MultiDaq, make_multi_backend
from actuator_agent.runtime.config import AgentConfig, ConfigError
from actuator_agent.runtime.lifecycle import Mode
from actuator_agent.runtime.loop import LoopStats
from actuator_agent.runtime.node import AgentNode
from contract import batch


def check_host_configs(name: str, cfgs: list[AgentConfig]) -> None:
    """The sets of one host must share fleet, rate and DAQ backend (one cycle, one device)."""
    batch.check_name(name, "host name")
    if not cfgs:
        raise ConfigError(f"host {name}: no sets")
    ids = [c.set_id for c in cfgs]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"host {name}: set ids repeat: {ids}")
    for key in ("fleet", "rate_hz"):
        vals = {getattr(c, key) for c in cfgs}
        if len(vals) != 1:
            raise ConfigError(f"host {name}: every set needs the same {key}, got {sorted(vals)}")
    kinds = {c.daq.backend for c in cfgs}
    if len(kinds) != 1:
        raise ConfigError(f"host {name}: every set needs the same daq backend, got {kinds}")


class Host:
    """The agents of one device group and their shared cycle (module doc)."""

    def __init__(
        self,
        name: str,
        cfgs: list[AgentConfig],
        session: zenoh.Session,
        clock: Any | None = None,
        *,
        models: list[Any] | None = None,
        device: MultiDaq | None = None,
    ) -> None:
        check_host_configs(name, cfgs)
        self.name = name
        self.cfgs = list(cfgs)
        self.fleet = cfgs[0].fleet
        self.session = session
        self.clock = clock or WallClock()
        self.rate_hz = cfgs[0].rate_hz
        self.device = device or make_multi_backend(
            [c.daq for c in cfgs], clock=self.clock, session=session, device=name
        )
        self.views = self.device.views()
        models = models or [None] * len(cfgs)
        self.nodes = [
            AgentNode(c, session, v, self.clock, model=m, model_path=c.model)
            for c, v, m in zip(cfgs, self.views, models, strict=True)
        ]
        for k, n in enumerate(self.nodes):
            n.listen_host_batches = False  # the host subscribes once for all its sets
            n.wake_state_thread = False  # the host's one publisher sends every set's State
            # State every state_every ticks per set, the sets' turns spread over those
            # ticks: one cycle never encodes every set's State at once
            n.state_phase = (k * n.cfg.state_every) // len(self.nodes)
        self.by_id = {n.set_id: n for n in self.nodes}
        self.stats = LoopStats(lateness_ns=np.zeros(1 << 17, dtype=np.int64))
        # wall time from each cycle's start to its end (read, every tick, write): with the
        # lateness it tells a late start (scheduling) from a long cycle (the sets' work)
        self.cycle_time = LoopStats(lateness_ns=np.zeros(1 << 17, dtype=np.int64))
        for n in self.nodes:
            n.loop.stats.lateness_of = self.stats  # the sets' jitter is the cycle's
        self.crashes = 0  # set ticks that raised (each took only its own set safe)
        self.write_failures = 0
        self.batches_received = 0
        self.batches_rejected = 0
        self._sub = None
        self._pub_wake = threading.Event()
        self._pub_stop = False
        self._pub_thread: threading.Thread | None = None
        # (batch seq, sender t_ns, epoch ns once every set of it is in its inbox, epoch ns
        # on entering the callback, the router's timestamp or 0): the setpoint fan-out
        # benchmark reads it from the exit summary; kept only with SMA_HOST_BATCH_TRACE=1
        self._trace = os.environ.get("SMA_HOST_BATCH_TRACE") == "1"
        # the one concrete key the batch subscriber listens on: a sample's key can only be
        # this one, so the callback does not build it from the sample (a KeyExpr object and
        # its string on every batch); the body's fleet and host are still checked against it
        self._batch_key = batch.host_setpoints_key(self.fleet, self.name)
        self.batch_trace: collections.deque = collections.deque(maxlen=100_000)

    # ------------------------------------------------------------------ setup / teardown

    def prime(self) -> None:
        for n in self.nodes:
            n.prime()

    def start(self) -> None:
        """Open the device (0 V everywhere), start every set's agent, then batched setpoints."""
        self.device.open()
        for n in self.nodes:
            n.start()
        self._pub_stop = False
        self._pub_thread = threading.Thread(
            target=self._state_publisher, name=f"host-{self.name}-state", daemon=True
        )
        self._pub_thread.start()
        self._sub = self.session.declare_subscriber(self._batch_key, self._on_batch)

    def close(self) -> None:
        """0 V on every channel, close every agent and the device; idempotent."""
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception:
                pass
            self._sub = None
        self.device.in_cycle = False
        self.device.safe_all()
        if self._pub_thread is not None:
            self._pub_stop = True
            self._pub_wake.set()
            self._pub_thread.join(timeout=2.0)
            self._pub_thread = None
            self.publish_states()  # what the last cycles queued
        for n in self.nodes:
            try:
                n.close()
            except Exception:
                pass
        self.device.close()

    # ------------------------------------------------------------------ State publisher

    def publish_states(self) -> int:
        """Send every set's queued State (in each set's order); returns how many."""
        sent = 0
        for n in self.nodes:
            if n._states:
                sent += n.publish_states()
        return sent

    def _state_publisher(self) -> None:
        wake = self._pub_wake
        while True:
            wake.wait()
            wake.clear()
            if self._pub_stop:
                return
            try:
                self.publish_states()
            except Exception:  # telemetry never breaks control (each set counts its own)
                pass

    def _wake_publisher(self) -> None:
        """After a cycle's write: one wake for whatever States its sets queued."""
        queued = False
        for n in self.nodes:
            if n.state_queued:
                n.state_queued = False
                queued = True
        if queued and not self._pub_wake.is_set():
            self._pub_wake.set()

    # ------------------------------------------------------------------ batched setpoints

    def _on_batch(self, sample: zenoh.Sample) -> None:
        entry_ns = time.time_ns() if self._trace else 0
        try:
            msg = batch.decode_for_key(self._batch_key, sample.payload.to_bytes())
        except Exception as e:
            self.batches_rejected += 1
            # tell every set (each counts its own rejected input)
            for n in self.nodes:
                n._reject("setpoint", f"batch: {e}"[:300])
            return
        self.batches_received += 1
        for sid, seq, t in zip(msg.set_ids, msg.seqs, msg.tension_n, strict=True):
            node = self.by_id.get(sid)
            if node is None:
                self.batches_rejected += 1
                continue
            node.accept_setpoint(t, seq, msg.supervisor_id)
        if self._trace:
            done_ns = time.time_ns()
            ts = sample.timestamp
            router_ns = 0 if ts is None else int(ts.get_time_as_ntp64().as_nanos())
            self.batch_trace.append((msg.seq, msg.t_ns, done_ns, entry_ns, router_ns))

    # ------------------------------------------------------------------ the cycle

    def cycle(self) -> None:
        """One read of every channel, every set's tick, one write of every channel."""
        dev = self.device
        readings = dev.read_all()
        dev.in_cycle = True
        try:
            for node, view, r in zip(self.nodes, self.views, readings, strict=True):
                view.offer(r)
                try:
                    node.loop.tick()
                except Exception as e:  # this set only: its channel goes to 0 V
                    self._crashed(node, view.index, e)
        finally:
            dev.in_cycle = False
        try:
            dev.write_all()
        except DaqError as e:
            self.write_failures += 1
            for node in self.nodes:
                try:
                    if node.loop.mode is not Mode.FAULT:
                        node.loop.go_safe(
                            "daq_write_error", f"device write failed: {e}", retryable=False
                        )
                except Exception:
                    pass
            dev.safe_all()
        self._wake_publisher()

    def _crashed(self, node: AgentNode, index: int, e: Exception) -> None:
        self.crashes += 1
        self.device.set_output(index, 0.0)
        try:
            if node.loop.mode not in (Mode.SAFE, Mode.FAULT):
                node.loop.go_safe("agent_internal_error", f"control step raised {e!r}"[:500])
        except Exception:
            pass
        self.device.set_output(index, 0.0)

    def run(self, stop: threading.Event, max_cycles: int | None = None) -> LoopStats:
        """Cycle at the sets' rate until ``stop``; 0 V on every channel on the way out.
        Deadlines as in :meth:`ControlLoop.run` (``start + k * period``, realign on overrun)."""
        period = round(1e9 / self.rate_hz)
        clock = self.clock
        nxt = clock.now_ns()
        n = 0
        loops = [node.loop for node in self.nodes]
        try:
            while not stop.is_set() and (max_cycles is None or n < max_cycles):
                clock.sleep_until_ns(nxt)
                t0 = clock.now_ns()
                self.stats.add_lateness(max(0, t0 - nxt))  # the sets read it (lateness_of)
                self.cycle()
                self.stats.ticks += 1
                n += 1
                t1 = clock.now_ns()
                self.cycle_time.add_lateness(t1 - t0)
                nxt += period
                if t1 > nxt:
                    skipped = int((t1 - nxt) // period + 1)
                    self.stats.missed_deadlines += skipped
                    for lp in loops:
                        lp.stats.missed_deadlines += skipped
                    nxt += skipped * period
        finally:
            self.device.in_cycle = False
            self.device.safe_all()
        return self.stats

    def _over_period_pct(self) -> float:
        c = self.cycle_time.lateness()
        if c.size == 0:
            return 0.0
        return float(100.0 * np.count_nonzero(c > round(1e9 / self.rate_hz)) / c.size)

    def summary(self) -> dict[str, Any]:
        """The exit summary (one row per set plus the host's own counters)."""
        st = self.stats
        return {
            "host": self.name,
            "fleet": self.fleet,
            "sets": [n.set_id for n in self.nodes],
            "cycles": st.ticks,
            "missed_deadlines": st.missed_deadlines,
            "jitter_us": st.jitter_us(),
            "cycle_us": {
                **self.cycle_time.jitter_us(),
                "over_period_pct": self._over_period_pct(),
            },
            "crashes": self.crashes,
            "write_failures": self.write_failures,
            "batches_received": self.batches_received,
            "batches_rejected": self.batches_rejected,
            "final_voltage_v": [float(v) for v in self.device.last_v],
            **({"batch_trace": list(self.batch_trace)} if self._trace else {}),
            "per_set": {
                str(n.set_id): {
                    "mode": n.loop.mode.value,
                    "ticks": n.loop.stats.ticks,
                    "rejected_inputs": n.rejected_inputs,
                    "state_published": n.state_published,
                    "state_dropped": n.state_dropped,
                }
                for n in self.nodes
            },
        }
