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
- an AO message is applied only with the fleet key's tag (:mod:`contract.ao_auth`: HMAC over
  its fields, t_ns fresh and later than the last accepted from that device or set): on
  hardware the output is a local task, here it crosses the network, and no other session may
  heat a wire. A refused command is counted by reason (``ao_refused_<reason>``) and reported
  as a ``rejected`` Event on ``sim/event`` (the first at once, then at most one per set per
  second with the count since the last), which the recorder stores;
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
  worker's wrinkle solve (the MembraneState metrics);
- or a disturbance schedule that changes in time (:mod:`sim.disturbance`: moving hot spot,
  eclipse, lost authority): the worker evaluates it at the simulated time of each solve and
  returns the clamps' thermal displacement for the coupling. Lost authority acts on the film
  (the solve and the sensor see ``a T``), not on the sets' mutual tension coupling;
- with a membrane sensor (:mod:`sim.membrane_sensor`) the worker also samples a sensor frame
  from each solve, published on ``sma/<fleet>/membrane/sense`` after the sensor's latency
  (so at the membrane worker's rate, about 1 Hz). The truth (MembraneState) stays on its own
  key for scoring and viewing.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from contract import ao_auth, batch, wire

#: at most one rejected-output Event per set per this many seconds (a forged stream is
#: reported with its count, not echoed message by message)
REJECT_EVENT_EVERY_S = 1.0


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
    # the worker's niceness increment: lowest, so a waking host or plant loop always runs
    # before it (figures in bench/NOTES.md); it takes what the control processes leave
    membrane_nice: int = 19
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


class MembraneWorker:
    """The membrane worker process (:mod:`sim.membrane_worker`); ``submit`` never blocks.

    A plain subprocess on a socket pair, not a ``multiprocessing`` spawn: no resource
    tracker process and no re-import of this process's modules (bench/NOTES.md)."""

    def __init__(
        self,
        n_sets: int,
        mesh_div: int | None,
        nice: int = FleetServerConfig.membrane_nice,
        disturbance: str | None = None,
        schedule: str | None = None,
        sensor: dict | None = None,
    ) -> None:
        ours, theirs = socket.socketpair()
        self.conn = Connection(ours.detach())
        self.has_sensor = sensor is not None
        self.sensor_latency_s = float((sensor or {}).get("latency_s", 0.0))
        fd = theirs.fileno()
        # the worker imports this process's sim package, not one in its working directory
        # (-P: no current directory on sys.path)
        root = str(Path(__file__).resolve().parent.parent)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        try:
            self.proc = subprocess.Popen(
                [sys.executable, "-P", "-m", "sim.membrane_worker", str(fd)],
                pass_fds=(fd,),
                stdin=subprocess.DEVNULL,
                env=env,
            )
        finally:
            theirs.close()
        self.conn.send(
            dict(
                n_sets=n_sets,
                mesh_div=mesh_div,
                nice=nice,
                disturbance=disturbance,
                schedule=schedule,
                sensor=sensor,
            )
        )
        self.busy = True  # until "ready"
        self.ready = False
        self.ready_info: dict = {}  # the ready message: the film's boundary stiffness, u_th
        self.errors = 0
        self._t_submit = 0.0
        self.last_solve_s = 0.0  # wall time of the last solve (submit -> result)

    def alive(self) -> bool:
        return self.proc.poll() is None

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
            self.ready, self.ready_info = True, msg
            return None
        if "error" in msg:
            self.errors += 1
            return None
        return msg

    def wait_ready(self, timeout_s: float) -> dict:
        """Block until the worker has built the film; its ready message (``{}`` if it did not
        come in time or the worker died)."""
        deadline = time.monotonic() + timeout_s
        while not self.ready and self.alive():
            left = deadline - time.monotonic()
            if left <= 0 or not self.conn.poll(min(left, 0.5)):
                if left <= 0:
                    break
                continue
            self.poll()
        return self.ready_info

    def submit(self, tensions_n: np.ndarray, t_s: float = 0.0) -> bool:
        """Solve for ``tensions_n`` at simulated time ``t_s`` (for a schedule), sampled now."""
        if self.busy or not self.alive():
            return False
        self.conn.send(
            {"tensions": [float(x) for x in tensions_n], "t_s": t_s, "t_ns": time.time_ns()}
        )
        self._t_submit = time.monotonic()
        self.busy = True
        return True

    def close(self) -> None:
        try:
            self.conn.send(None)
        except (OSError, ValueError):
            pass
        try:
            self.proc.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=2.0)
        self.conn.close()


class FleetServer:
    """Serve a :class:`sim.fleet.SimFleet` on a zenoh session in real time (module doc)."""

    def __init__(
        self,
        cfg: FleetServerConfig,
        session: zenoh.Session,
        fleet: Any,
        ao_key: bytes | None = None,
    ) -> None:
        """``ao_key``: the fleet's output key (default: :func:`contract.ao_auth.load_or_create`)."""
        cfg.validate()
        self.cfg = cfg
        if ao_key is None:
            ao_key, self.ao_key_path = ao_auth.load_or_create(cfg.fleet)
        else:
            self.ao_key_path = None
        self._verify = ao_auth.AoVerifier(ao_key, cfg.fleet)
        self._verify_lock = threading.Lock()  # zenoh may run the two AO callbacks at once
        # refused output commands per set not yet reported: [count, last reason, last key,
        # max V asked, {reason: count}]
        self._refused: dict[int, list] = {}
        self._refused_total: dict[int, int] = {}
        self._refused_last_event: dict[int, float] = {}
        self._pub_event = None
        self._event_seq = 0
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
            "ao_refused": 0,
            "sim_events": 0,
        }
        self._pub_ai: list[Any] = []
        self._pub_mem = None
        self._sub = None
        self._mem_seq = 0
        self.worker: MembraneWorker | None = None
        # host devices (batched): device -> its set ids, as its last DaqAoBatch listed them
        self._devices: dict[str, tuple[int, ...]] = {}
        self._dev_pending: set[str] = set()
        self._dev_last_ai: dict[str, float] = {}
        self._dev_seq: dict[str, int] = {}
        self._dev_pub: dict[str, Any] = {}
        self._in_device = np.zeros(n, dtype=bool)  # served by a device batch, not per set
        self._sub_dev = None
        self._pub_sense = None
        self._sense_due: list[tuple[float, bytes]] = []  # (monotonic delivery time, payload)
        self._t0 = time.monotonic()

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
        self._sub = s.declare_subscriber(wire.all_daq_ao_keys(f), self._on_ao)
        self._sub_dev = s.declare_subscriber(wire.all_device_ao_keys(f), self._on_ao_batch)
        self._pub_event = s.declare_publisher(wire.sim_event_key(f))
        self.worker = worker
        if worker is not None and worker.has_sensor:
            self._pub_sense = s.declare_publisher(wire.membrane_sense_key(f))
        self._t0 = time.monotonic()

    def _on_ao_batch(self, sample: zenoh.Sample) -> None:
        """One host's AO for every channel of its device (contract.batch.DaqAoBatch)."""
        try:
            msg = batch.decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
            ids = tuple(msg.set_ids)
            if ids and max(ids) >= self.cfg.n_sets:
                raise ValueError(f"set {max(ids)} is not served")
        except Exception:
            self.counters["ao_invalid"] += 1
            return
        with self._verify_lock:
            why = self._verify.check_batch(msg, time.time_ns())
        if why is not None:
            self._refuse(ids, str(sample.key_expr), why, max(msg.voltage_v, default=0.0))
            return
        now = time.monotonic()
        self._note_ao_age(msg.t_ns)
        idx = np.asarray(ids, dtype=np.intp)
        with self._lock:
            self.voltages_v[idx] = msg.voltage_v
            self._ao_rx[idx] = now
            self._expired[idx] = False
            self._in_device[idx] = True
            self._devices[msg.device] = ids
            self._dev_pending.add(msg.device)
        self.counters["ao_ok"] += len(ids)
        self.counters["ao_batches"] = self.counters.get("ao_batches", 0) + 1

    def _on_ao(self, sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
            sid = msg.set_id
            if sid >= self.cfg.n_sets:
                raise ValueError(f"set {sid} is not served")
        except Exception:
            self.counters["ao_invalid"] += 1
            return
        with self._verify_lock:
            why = self._verify.check_ao(msg, time.time_ns())
        if why is not None:
            self._refuse((sid,), str(sample.key_expr), why, msg.voltage_v)
            return
        now = time.monotonic()
        self._note_ao_age(msg.t_ns)
        with self._lock:
            self.voltages_v[sid] = msg.voltage_v
            self._ao_rx[sid] = now
            self._pending[sid] = True
            self._expired[sid] = False
        self.counters["ao_ok"] += 1

    def _note_ao_age(self, t_ns: int) -> None:
        """The oldest accepted command's age at arrival (write stamp to here), ms: the time
        the simulated wire held the previous voltage longer than its writer knows (on NI
        hardware a write takes effect at once)."""
        age_ms = (time.time_ns() - int(t_ns)) / 1e6
        if age_ms > self.counters.get("ao_age_ms_max", 0.0):
            self.counters["ao_age_ms_max"] = round(age_ms, 3)
        if age_ms > 100.0:
            self.counters["ao_over_100ms"] = self.counters.get("ao_over_100ms", 0) + 1

    def _refuse(self, ids: tuple[int, ...], key: str, why: str, volts_max: float) -> None:
        """Count a refused output command; its Event goes out from the plant loop."""
        reason = why.split(" ", 1)[0]
        c = self.counters
        with self._lock:  # two zenoh callback threads may refuse at once
            c["ao_refused"] += 1
            c[f"ao_refused_{reason}"] = c.get(f"ao_refused_{reason}", 0) + 1
            for sid in ids:
                r = self._refused.setdefault(sid, [0, why, key, 0.0, {}])
                r[0] += 1
                r[1], r[2] = why, key
                r[3] = max(r[3], float(volts_max))
                r[4][reason] = r[4].get(reason, 0) + 1

    def _publish_refusals(self, now: float) -> None:
        """One rejected Event per set with refusals, at most every REJECT_EVENT_EVERY_S."""
        with self._lock:
            due = {
                sid: r
                for sid, r in self._refused.items()
                if now - self._refused_last_event.get(sid, -math.inf) >= REJECT_EVENT_EVERY_S
            }
            for sid in due:
                del self._refused[sid]
        for sid, (n, why, key, vmax, reasons) in due.items():
            self._refused_last_event[sid] = now
            total = self._refused_total.get(sid, 0) + n
            self._refused_total[sid] = total
            self._event_seq += 1
            try:
                ev = wire.Event(
                    fleet=self.cfg.fleet,
                    set_id=sid,
                    seq=self._event_seq,
                    t_ns=time.time_ns(),
                    kind="rejected",
                    level="warning",
                    message=f"simulated plant refused {n} output command(s) for set {sid}: {why}",
                    detail={
                        "source": "fleet-sim",
                        "key": key,
                        "reason": why,
                        "reasons": reasons,
                        "refused": n,
                        "refused_total": total,
                        "voltage_v_max": vmax,
                    },
                )
                self._pub_event.put(wire.encode(ev))
                self.counters["sim_events"] += 1
            except Exception:
                self.counters["sim_event_failures"] = self.counters.get("sim_event_failures", 0) + 1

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
                in_dev = self._in_device.copy()
                dev_due = [
                    (d, ids)
                    for d, ids in self._devices.items()
                    if d in self._dev_pending
                    or now - self._dev_last_ai.get(d, -math.inf) >= ai_every
                ]
                self._dev_pending.clear()
            dt = now - last
            last = now
            if dt > 0:
                self.fleet.advance(volts, min(dt, 0.5))
            self.counters["passes"] += 1
            due = (pending | (now - self._last_ai >= ai_every)) & ~in_dev
            if due.any():
                self._publish_ai(np.flatnonzero(due), now)
            if dev_due:
                self._publish_device_ai(dev_due, now)
            if self.worker is not None:
                res = self.worker.poll()
                if res is not None:
                    self._take_extras(res, now)
                    self._publish_membrane(res)
                    idle_s = self.worker.last_solve_s * (1.0 / cfg.membrane_max_duty - 1.0)
                    next_mem = max(next_mem, now + idle_s)
                if (
                    now >= next_mem
                    and self.worker.ready
                    and not self.worker.busy
                    and self.worker.submit(np.asarray(self.fleet.tensions_n), now - self._t0)
                ):
                    next_mem = now + mem_every
            if self._sense_due and self._sense_due[0][0] <= now:
                self._publish_sense(now)
            if self._refused and self._pub_event is not None:
                self._publish_refusals(now)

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

    def _publish_device_ai(self, due: list[tuple[str, tuple[int, ...]]], now: float) -> None:
        """One DaqAiBatch per device: every channel of that device in one message."""
        g = np.clip(np.asarray(self.fleet.gauge_v()), -100.0, 100.0)
        tens = np.clip(np.asarray(self.fleet.tensions_n), -1e6, 1e6)
        temps = np.clip(np.asarray(self.fleet.temperatures_c), -300.0, 5000.0)
        t_ns = time.time_ns()
        for dev, ids in due:
            idx = list(ids)
            seq = self._dev_seq.get(dev, 0) + 1
            self._dev_seq[dev] = seq
            try:
                pub = self._dev_pub.get(dev)
                if pub is None:
                    pub = self.session.declare_publisher(
                        batch.device_ai_key(self.cfg.fleet, dev),
                        congestion_control=zenoh.CongestionControl.DROP,
                    )
                    self._dev_pub[dev] = pub
                msg = batch.DaqAiBatch(
                    fleet=self.cfg.fleet,
                    device=dev,
                    seq=seq,
                    t_ns=t_ns,
                    set_ids=idx,
                    gauge_v=g[idx].tolist(),
                    true_tension_n=tens[idx].tolist(),
                    true_temperature_c=temps[idx].tolist(),
                    faults=[sorted(self.fleet.faults(i)) for i in idx],
                )
                pub.put(batch.encode(msg))
                self.counters["ai_sent"] += len(idx)
                self.counters["ai_batches"] = self.counters.get("ai_batches", 0) + 1
            except Exception:
                self.counters["ai_failures"] = self.counters.get("ai_failures", 0) + 1
            self._dev_last_ai[dev] = now

    def _take_extras(self, res: dict, now: float) -> None:
        """The worker's schedule and sensor outputs: the clamps' thermal displacement goes to
        the plant coupling, the sensor frame is queued for its latency."""
        u_th = res.pop("_u_th", None)
        if u_th is not None and hasattr(self.fleet, "set_thermal_displacement"):
            self.fleet.set_thermal_displacement(np.asarray(u_th, dtype=float))
        payload = res.pop("_sense", None)
        if payload is not None and self._pub_sense is not None:
            # the frame was sampled when the solve was submitted (about one solve ago)
            lat = self.worker.sensor_latency_s if self.worker is not None else 0.0
            self._sense_due.append((now + max(0.0, lat - self.worker.last_solve_s), payload))

    def _publish_sense(self, now: float) -> None:
        while self._sense_due and self._sense_due[0][0] <= now:
            _, payload = self._sense_due.pop(0)
            try:
                self._pub_sense.put(payload)
                self.counters["sense_sent"] = self.counters.get("sense_sent", 0) + 1
            except Exception:
                self.counters["sense_failures"] = self.counters.get("sense_failures", 0) + 1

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
        for d in [
            self._sub,
            self._sub_dev,
            self._pub_event,
            self._pub_mem,
            self._pub_sense,
            *self._pub_ai,
            *self._dev_pub.values(),
        ]:
            if d is not None:
                try:
                    d.undeclare()
                except Exception:
                    pass
        self._pub_ai = []
        self._dev_pub = {}
        self._sub = self._sub_dev = self._pub_mem = None
        self._sub = self._pub_mem = self._pub_sense = None
