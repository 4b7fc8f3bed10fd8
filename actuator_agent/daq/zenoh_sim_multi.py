"""A host's simulated device served by ``sma-sim fleet``: one message per device per tick.

``write_all`` publishes one :class:`contract.batch.DaqAoBatch` (every AO of the device) on
``device_ao_key`` (reliable, BLOCK: a lost command would leave the old voltages on); a
subscriber keeps the latest :class:`~contract.batch.DaqAiBatch` values per channel from
``device_ai_key``. A channel whose latest AI is older than ``stale_after_s`` (no fleet, fleet
hung, link cut) reads ``daq_stale`` and its set goes safe, as with the per-set backend
(:mod:`actuator_agent.daq.zenoh_sim`). The fleet server puts a set to 0 V by itself when its
AO stops (the simulated watchdog), so a dead or hung host leaves every channel at 0 V. Each
batch carries the fleet key's tag (:mod:`contract.ao_auth`): the plant applies no other.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import zenoh

from actuator_agent.clock import WallClock
from actuator_agent.daq.base import (
    FAULT_STALE,
    DaqConfig,
    DaqError,
    DaqReading,
    SensorCheck,
)
from actuator_agent.daq.multi import MultiDaq
from actuator_agent.daq.sim import plant_faults_to_reading
from actuator_agent.daq.zenoh_sim import load_ao_key, resolve_calibration, undeclare_all
from contract import ao_auth, batch

WIRE_MAX_V = 7.0


class ZenohSimMultiDaq(MultiDaq):
    """The channels of one simulated device of a ``sma-sim fleet`` process (module doc)."""

    name = "zenoh-sim"

    def __init__(
        self,
        configs: list[DaqConfig],
        session: zenoh.Session,
        clock: Any = None,
        device: str = "dev",
    ) -> None:
        super().__init__(configs, clock)
        self.clock = clock or WallClock()
        self.session = session
        self.fleet = configs[0].fleet
        self.device = batch.check_name(device, "device")
        self.index = {c.set_id: i for i, c in enumerate(configs)}
        self.checks = []
        plant = None
        for c in configs:
            off, k, plant = resolve_calibration(c, plant)
            self.checks.append(SensorCheck(c, off, k))
        self._stale_ns = np.array([int(c.stale_after_s * 1e9) for c in configs], dtype=np.int64)
        self._lock = threading.Lock()
        self._rx_ns = np.full(self.n, -(2**62), dtype=np.int64)
        self._gauge = np.full(self.n, math.nan)
        self._faults: list[tuple[str, ...]] = [()] * self.n
        self._seq = 0
        self.invalid_ai = 0
        self.ai_received = 0
        self._pub = None
        self._sub = None
        self._ids = list(self.set_ids)
        self._key = load_ao_key(self.fleet)

    def open(self) -> None:
        try:
            self._pub = self.session.declare_publisher(
                batch.device_ao_key(self.fleet, self.device),
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            self._sub = self.session.declare_subscriber(
                batch.device_ai_key(self.fleet, self.device), self._on_ai
            )
        except Exception as e:
            raise DaqError(f"zenoh-sim device {self.device}: cannot declare keys: {e}") from e
        self.is_open = True
        self.safe_all()

    def _on_ai(self, sample: zenoh.Sample) -> None:
        try:
            msg = batch.decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
        except Exception:
            self.invalid_ai += 1
            return
        # the batch's acquisition time in this clock (as in the one-set backend): its age on
        # arrival (epoch clocks) taken off the arrival time, so a batch that waited in a queue
        # is as old as it really is, whenever it arrived
        rx = self.clock.now_ns() - max(0, time.time_ns() - msg.t_ns)
        idx = self.index
        with self._lock:
            self.ai_received += 1
            for sid, g, f in zip(msg.set_ids, msg.gauge_v, msg.faults, strict=True):
                i = idx.get(sid)
                if i is None:
                    continue
                self._rx_ns[i] = rx
                self._gauge[i] = g
                self._faults[i] = tuple(f)

    def _read_all_raw(self) -> list[DaqReading]:
        now = self.clock.now_ns()
        with self._lock:
            rx = self._rx_ns.copy()
            gauge = self._gauge.tolist()
            faults = list(self._faults)
        stale = (now - rx) > self._stale_ns
        out = []
        for i in range(self.n):
            if stale[i]:
                out.append(DaqReading(now, math.nan, math.nan, False, (FAULT_STALE,)))
            else:
                out.append(
                    self.checks[i].reading(now, gauge[i], plant_faults_to_reading(faults[i]))
                )
        return out

    def _write_all_raw(self, volts: np.ndarray) -> None:
        if self._pub is None:
            return
        self._seq += 1
        # built without the decoder round trip: the values are clamped to [0, u_max] here and
        # the receiver validates every field
        t_ns = time.time_ns()  # epoch, like every channel (the clock is for staleness)
        v = np.minimum(volts, WIRE_MAX_V).tolist()
        msg = batch.DaqAoBatch(
            fleet=self.fleet,
            device=self.device,
            seq=self._seq,
            t_ns=t_ns,
            set_ids=self._ids,
            voltage_v=v,
            mac=ao_auth.batch_mac(
                self._key, self.fleet, self.device, self._seq, t_ns, self._ids, v
            ),
        )
        try:
            self._pub.put(batch.encode(msg))
        except Exception as e:
            raise DaqError(f"zenoh-sim device {self.device}: AO publish failed: {e}") from e

    def _close_raw(self) -> None:
        undeclare_all(self._sub, self._pub)
        self._sub = self._pub = None
