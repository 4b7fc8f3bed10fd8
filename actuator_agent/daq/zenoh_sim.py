"""Simulated set served over zenoh by ``sma-sim fleet``: the channels of a remote plant.

``write`` publishes :class:`~contract.wire.DaqAo` on ``daq_ao_key`` (reliable, BLOCK: a
lost command would leave the old voltage on); a subscriber keeps the latest valid
:class:`~contract.wire.DaqAi` from ``daq_ai_key``. ``read`` returns that sample while it is
younger than ``stale_after_s`` by its acquisition time (``DaqAi.t_ns``, epoch): a sample
that waited in a queue is as stale as its age, however recently it arrived. Otherwise (no
fleet, fleet hung, link cut, a backlog) the reading is not ok (``daq_stale``) and the loop
goes safe. Invalid AI messages are counted and ignored. Every AO carries the fleet key's tag
(:mod:`contract.ao_auth`; the key file is made on first use): the simulated plant applies
no untagged output, as hardware applies none that did not come from its own task.
The fleet's plant faults arrive in ``DaqAi.faults`` and are passed on as ``sim_<fault>``.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import zenoh

from actuator_agent.clock import Clock, WallClock
from actuator_agent.daq.base import (
    FAULT_NOT_OPEN,
    FAULT_STALE,
    DaqBackend,
    DaqConfig,
    DaqError,
    DaqReading,
    SensorCheck,
)
from actuator_agent.daq.sim import plant_faults_to_reading
from contract import ao_auth, wire


def resolve_calibration(config: DaqConfig, plant: Any = None) -> tuple[float, float, Any]:
    """The sensor calibration (offset V, N/V): the config's, or the plant's where it is unset.

    The plant is loaded (``config.plant_file`` or the built-in set) only when needed and not
    given; it is returned so a caller with several configs loads it once."""
    off, k = config.calib_offset_v, config.calib_n_per_v
    if off is None or k is None:
        if plant is None:
            from sim.plant_params import PlantParams

            plant = PlantParams.from_toml(config.plant_file) if config.plant_file else PlantParams()
        off = plant.calib_offset_v if off is None else off
        k = plant.calib_n_per_v if k is None else k
    return off, k, plant


def load_ao_key(fleet: str) -> bytes:
    """The fleet's output key (:func:`contract.ao_auth.load_or_create`), as a DaqError."""
    try:
        return ao_auth.load_or_create(fleet)[0]
    except ao_auth.AoKeyError as e:
        raise DaqError(f"zenoh-sim: {e}") from e


def undeclare_all(*declared: Any) -> None:
    """Undeclare each zenoh publisher/subscriber that is not None; closing never raises."""
    for d in declared:
        if d is not None:
            try:
                d.undeclare()
            except Exception:
                pass


class ZenohSimDaq(DaqBackend):
    """DAQ channels of one set of a ``sma-sim fleet`` process (see module doc)."""

    name = "zenoh-sim"

    def __init__(
        self, config: DaqConfig, session: zenoh.Session, clock: Clock | None = None
    ) -> None:
        super().__init__(config)
        self.session = session
        self.clock = clock or WallClock()
        self._lock = threading.Lock()
        self._latest: tuple[int, float, tuple[str, ...], int] | None = None  # rx_ns, v, faults, seq
        self._seq = 0
        self.invalid_ai = 0
        self.ai_received = 0
        self._pub = None
        self._sub = None
        off, k, _ = resolve_calibration(config)
        self.check = SensorCheck(config, off, k)
        self._stale_ns = int(config.stale_after_s * 1e9)
        self._key = load_ao_key(config.fleet)

    def open(self) -> None:
        f, i = self.config.fleet, self.config.set_id
        try:
            self._pub = self.session.declare_publisher(
                wire.daq_ao_key(f, i), congestion_control=zenoh.CongestionControl.BLOCK
            )
            self._sub = self.session.declare_subscriber(wire.daq_ai_key(f, i), self._on_ai)
        except Exception as e:
            raise DaqError(f"zenoh-sim set {i}: cannot declare DAQ keys: {e}") from e
        self.is_open = True
        self._write_raw(0.0)

    def _on_ai(self, sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
        except Exception:
            self.invalid_ai += 1
            return
        rx = self.clock.now_ns()
        # the sample's acquisition time in this clock: its age on arrival (epoch clocks,
        # shared by the processes of a host) taken off the arrival time, so a sample that
        # waited in a queue is as old as it really is, whenever it arrived
        age_ns = max(0, time.time_ns() - msg.t_ns)
        with self._lock:
            self.ai_received += 1
            self._latest = (rx - age_ns, msg.gauge_v, tuple(msg.faults), msg.seq)

    def read(self) -> DaqReading:
        now = self.clock.now_ns()
        if not self.is_open:
            return DaqReading(now, math.nan, math.nan, False, (FAULT_NOT_OPEN,))
        with self._lock:
            latest = self._latest
        if latest is None or now - latest[0] > self._stale_ns:
            return DaqReading(now, math.nan, math.nan, False, (FAULT_STALE,))
        return self.check.reading(latest[0], latest[1], plant_faults_to_reading(latest[2]))

    def _write_raw(self, voltage_v: float) -> None:
        if self._pub is None:
            return
        self._seq += 1
        sid = self.config.set_id
        t_ns = time.time_ns()  # epoch, like every channel (the clock is for staleness only)
        v = float(voltage_v)
        mac = ao_auth.ao_mac(self._key, self.config.fleet, sid, self._seq, t_ns, v)
        payload = wire.encode(
            wire.DaqAo(set_id=sid, seq=self._seq, t_ns=t_ns, voltage_v=v, mac=mac)
        )
        try:
            self._pub.put(payload)
        except Exception as e:
            raise DaqError(f"zenoh-sim set {self.config.set_id}: AO publish failed: {e}") from e

    def _close_raw(self) -> None:
        undeclare_all(self._sub, self._pub)
        self._sub = self._pub = None
