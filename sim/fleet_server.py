"""The simulated fleet served over zenoh: each set's DAQ channels plus the membrane state.

:class:`FleetServer` runs :class:`sim.fleet.SimFleet` (20 plants coupled through the
membrane) in real time. Agents with the ``zenoh-sim`` backend publish :class:`DaqAo` on
``daq_ao_key`` and read :class:`DaqAi` from ``daq_ai_key``, as if the channels were hardware:

- the plant loop advances the fleet by the wall time elapsed since the last pass (internal
  1 ms steps), holding each set's last commanded voltage;
- after each pass, every set that received an AO message since the last pass gets a fresh
  :class:`DaqAi` (one AI per AO, so the AI rate follows each agent's loop rate), and every set
  gets one at least every ``1 / ai_rate_hz`` (default 10 Hz) so an idle agent still reads;
- like the hardware watchdog of the NI backend, a set whose AO stops for ``ao_timeout_s``
  (agent killed or hung) is put to 0 V by the simulator itself;
- invalid AO messages (wrong schema, out of range, unknown set) are counted and ignored;
- the membrane's wrinkle state is costly (a nonlinear FE solve), so it runs in a separate
  worker process on a snapshot of the tensions and is published as :class:`MembraneState`
  on ``membrane_state_key`` at about ``membrane_hz``; the real-time loop never waits for it.
  The worker runs at a low priority (``nice``) and at most ``membrane_max_duty`` of one core
  (the next solve starts no sooner than ``solve_s * (1 / duty - 1)`` after the last one):
  unbounded, one solve after another took ~60 % of a core on 2 cores and starved the 20
  agents' 100 Hz loops into ``daq_stale`` trips.
- an optional film disturbance (``--disturbance hot-spot|quadratic|dead-set:N``, see
  :func:`sim.membrane.parse_disturbance`) acts on both: the coupled tensions (through the
  clamps' thermal displacements in :meth:`sim.fleet.SimFleet.set_disturbance`) and the
  worker's wrinkle solve (the MembraneState metrics).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from contract import wire


@dataclass
class FleetServerConfig:
    """How the served fleet runs (rates and timeouts)."""

    fleet: str = "demo"
    n_sets: int = 20
    # plant pass period (the plant steps 1 ms internally); 2 ms: an AI answers an AO within
    # ~2 ms, well inside the 10 ms agent tick, at half the wake-ups of a 1 ms pass
    loop_period_s: float = 0.002
    ai_rate_hz: float = 10.0  # minimum AI rate per set, independent of AO traffic
    ao_timeout_s: float = 0.5  # no AO for this long -> 0 V on that set
    membrane_hz: float = 1.0  # 0 disables the membrane worker
    membrane_max_duty: float = 0.5  # at most this fraction of one core for the membrane solves
    membrane_nice: int = 3  # the worker's niceness increment (below the real-time loops)
    mesh_div: int | None = None  # membrane mesh (None: the MembraneConfig default)

    def validate(self) -> None:
        wire.check_fleet(self.fleet)
        if not 1 <= self.n_sets <= wire.MAX_SET_ID + 1:
            raise ValueError(f"sets = {self.n_sets}: must be 1..{wire.MAX_SET_ID + 1}")
        if not 1e-4 <= self.loop_period_s <= 0.1:
            raise ValueError(f"loop_period_s = {self.loop_period_s}: must be in [1e-4, 0.1] s")
        if not (self.ai_rate_hz >= 0 and self.ao_timeout_s > 0 and self.membrane_hz >= 0):
            raise ValueError("ai_rate_hz and membrane_hz must be >= 0, ao_timeout_s > 0")
        if not 0.0 < self.membrane_max_duty <= 1.0:
            raise ValueError(f"membrane_max_duty = {self.membrane_max_duty}: must be in (0, 1]")


def _membrane_worker(
    conn: Any, n_sets: int, mesh_div: int | None, nice: int = 0, disturbance: str | None = None
) -> None:
    """Separate process: solve the membrane for each tensions vector received (niced, and
    without numpy's huge pages, which stalled the agents' real-time loops: sim.background)."""
    from sim.background import background_numerics

    background_numerics(nice)
    from sim.membrane import Membrane, MembraneConfig

    kw = {"sets_per_edge": n_sets // 4}
    if mesh_div is not None:
        kw["mesh_div"] = mesh_div
    mem = Membrane(MembraneConfig(**kw))
    conn.send({"ready": True})
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        try:
            res = mem.solve(np.asarray(msg, dtype=np.float64)[:n_sets], disturbance)
            conn.send(res.wire_fields())
        except Exception as e:
            conn.send({"error": repr(e)[:500]})


class MembraneWorker:
    """A spawned process computing MembraneState fields; ``submit`` never blocks."""

    def __init__(
        self, n_sets: int, mesh_div: int | None, nice: int = 3, disturbance: str | None = None
    ) -> None:
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(
            target=_membrane_worker,
            args=(child, n_sets, mesh_div, nice, disturbance),
            daemon=True,
        )
        self.proc.start()
        child.close()
        self.busy = True  # until "ready"
        self.ready = False
        self.errors = 0
        self._t_submit = 0.0
        self.last_solve_s = 0.0  # wall time of the last solve (submit -> result)

    def poll(self) -> dict | None:
        """A finished result (or None). Marks the worker free."""
        if not self.conn.poll():
            return None
        try:
            msg = self.conn.recv()
        except (EOFError, OSError):
            return None
        self.busy = False
        self.last_solve_s = time.monotonic() - self._t_submit
        if msg.get("ready"):
            self.ready = True
            return None
        if "error" in msg:
            self.errors += 1
            return None
        return msg

    def submit(self, tensions_n: np.ndarray) -> bool:
        if self.busy or not self.proc.is_alive():
            return False
        self.conn.send([float(x) for x in tensions_n])
        self._t_submit = time.monotonic()
        self.busy = True
        return True

    def close(self) -> None:
        try:
            self.conn.send(None)
        except (OSError, ValueError):
            pass
        self.proc.join(timeout=2.0)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout=2.0)


class FleetServer:
    """Serve a :class:`sim.fleet.SimFleet` on a zenoh session in real time (module doc)."""

    def __init__(self, cfg: FleetServerConfig, session: zenoh.Session, fleet: Any) -> None:
        cfg.validate()
        self.cfg = cfg
        self.session = session
        self.fleet = fleet
        n = cfg.n_sets
        self._lock = threading.Lock()
        self.voltages_v = np.zeros(n)
        self._ao_rx = np.full(n, -math.inf)
        self._pending = np.zeros(n, dtype=bool)
        self._expired = np.ones(n, dtype=bool)
        self._ai_seq = np.zeros(n, dtype=np.int64)
        self._last_ai = np.full(n, -math.inf)
        self.counters = {
            "ao_ok": 0,
            "ao_invalid": 0,
            "ai_sent": 0,
            "membrane_sent": 0,
            "ao_timeouts": 0,
            "passes": 0,
            "overruns": 0,
        }
        self._pub_ai: list[Any] = []
        self._pub_mem = None
        self._sub = None
        self._mem_seq = 0
        self.worker: MembraneWorker | None = None

    def start(self, worker: MembraneWorker | None = None) -> None:
        f = self.cfg.fleet
        s = self.session
        self._pub_ai = [
            s.declare_publisher(
                wire.daq_ai_key(f, i), congestion_control=zenoh.CongestionControl.DROP
            )
            for i in range(self.cfg.n_sets)
        ]
        self._pub_mem = s.declare_publisher(wire.membrane_state_key(f))
        self._sub = s.declare_subscriber(f"{wire.fleet_prefix(f)}/set/*/daq/ao", self._on_ao)
        self.worker = worker

    def _on_ao(self, sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
            sid = msg.set_id
            if sid >= self.cfg.n_sets:
                raise ValueError(f"set {sid} is not served")
        except Exception:
            self.counters["ao_invalid"] += 1
            return
        now = time.monotonic()
        with self._lock:
            self.voltages_v[sid] = msg.voltage_v
            self._ao_rx[sid] = now
            self._pending[sid] = True
            self._expired[sid] = False
        self.counters["ao_ok"] += 1

    def run(self, stop: threading.Event) -> None:
        cfg = self.cfg
        period = cfg.loop_period_s
        ai_every = 1.0 / cfg.ai_rate_hz if cfg.ai_rate_hz > 0 else math.inf
        mem_every = 1.0 / cfg.membrane_hz if cfg.membrane_hz > 0 else math.inf
        last = time.monotonic()
        next_mem = last + mem_every
        nxt = last + period
        while not stop.is_set():
            now = time.monotonic()
            if now < nxt:
                time.sleep(nxt - now)
                now = time.monotonic()
            nxt += period
            if now > nxt + 10 * period:
                self.counters["overruns"] += 1
                nxt = now + period
            with self._lock:
                stale = (now - self._ao_rx > cfg.ao_timeout_s) & ~self._expired
                if stale.any():
                    self.voltages_v[stale] = 0.0
                    self._expired |= stale
                    self.counters["ao_timeouts"] += int(stale.sum())
                volts = self.voltages_v.copy()
                pending = self._pending.copy()
                self._pending[:] = False
            dt = now - last
            last = now
            if dt > 0:
                self.fleet.advance(volts, min(dt, 0.5))
            self.counters["passes"] += 1
            due = pending | (now - self._last_ai >= ai_every)
            if due.any():
                self._publish_ai(np.flatnonzero(due), now)
            if self.worker is not None:
                res = self.worker.poll()
                if res is not None:
                    self._publish_membrane(res)
                    idle_s = self.worker.last_solve_s * (1.0 / cfg.membrane_max_duty - 1.0)
                    next_mem = max(next_mem, now + idle_s)
                if (
                    now >= next_mem
                    and self.worker.ready
                    and not self.worker.busy
                    and self.worker.submit(np.asarray(self.fleet.tensions_n))
                ):
                    next_mem = now + mem_every

    def _publish_ai(self, ids: np.ndarray, now: float) -> None:
        g = np.asarray(self.fleet.gauge_v())
        tens = np.asarray(self.fleet.tensions_n)
        temps = np.asarray(self.fleet.temperatures_c)
        t_ns = time.time_ns()
        for i in ids.tolist():
            self._ai_seq[i] += 1
            try:
                payload = wire.encode(
                    wire.DaqAi.clamped(
                        set_id=i,
                        seq=int(self._ai_seq[i]),
                        t_ns=t_ns,
                        gauge_v=float(g[i]),
                        true_tension_n=float(tens[i]),
                        true_temperature_c=float(temps[i]),
                        faults=sorted(self.fleet.faults(i)),
                    )
                )
                self._pub_ai[i].put(payload)
                self.counters["ai_sent"] += 1
            except Exception:
                self.counters["ai_failures"] = self.counters.get("ai_failures", 0) + 1
            self._last_ai[i] = now

    def _publish_membrane(self, fields: dict) -> None:
        self._mem_seq += 1
        try:
            msg = wire.MembraneState(
                fleet=self.cfg.fleet, seq=self._mem_seq, t_ns=time.time_ns(), **fields
            )
            self._pub_mem.put(wire.encode(msg))
            self.counters["membrane_sent"] += 1
        except Exception:
            self.counters["membrane_failures"] = self.counters.get("membrane_failures", 0) + 1

    def close(self) -> None:
        for d in [self._sub, self._pub_mem, *self._pub_ai]:
            if d is not None:
                try:
                    d.undeclare()
                except Exception:
                    pass
        self._pub_ai = []
        self._sub = self._pub_mem = None
