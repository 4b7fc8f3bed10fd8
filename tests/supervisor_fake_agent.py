"""A minimal in-process agent on a real zenoh session, for fast supervisor tests.

It speaks the real wire contract (token, setpoints, commands with ack events, State at
50 Hz) with first-order tension dynamics, and can be 'killed' (token and state gone) and
'restarted' (back inactive), 'hung' (token stays, state stops) or 'tripped' (safe with a
fault, optionally refusing to arm, like a DAQ fault that does not clear).
"""

from __future__ import annotations

import threading
import time

import zenoh

from contract import wire
from contract.session import ZenohSettings, make_config


class FakeAgent:
    def __init__(self, endpoint: str, fleet: str, set_id: int, tau_s: float = 0.2) -> None:
        self.fleet, self.set_id, self.tau_s = fleet, set_id, tau_s
        self.session = zenoh.open(make_config(ZenohSettings(mode="client", connect=[endpoint])))
        self.mode = "inactive"
        self.setpoint_n = 0.0
        self.tension_n = 0.0
        self.setpoint_seqs: list[int] = []
        self.commands: list[str] = []
        self._seq = 0
        self._lock = threading.Lock()
        self._alive = False
        self._hung = False
        self._stuck = False  # tripped and refusing to arm
        self.faults: tuple[str, ...] = ()
        self._stop = threading.Event()
        self._token = None
        self._pub_state = self.session.declare_publisher(wire.state_key(fleet, set_id))
        self._pub_event = self.session.declare_publisher(wire.event_key(fleet, set_id))
        self._subs = [
            self.session.declare_subscriber(wire.setpoint_key(fleet, set_id), self._on_sp),
            self.session.declare_subscriber(wire.cmd_key(fleet, set_id), self._on_cmd),
        ]
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self.start()
        self._thread.start()

    def start(self) -> None:
        with self._lock:
            self.mode = "inactive"
            self._alive = True
            self._hung = False
            self._token = self.session.liveliness().declare_token(
                wire.agent_alive_key(self.fleet, self.set_id)
            )

    def kill(self) -> None:
        with self._lock:
            self._alive = False
            if self._token is not None:
                self._token.undeclare()
                self._token = None

    def hang(self) -> None:
        self._hung = True

    def trip(self, fault: str = "daq_stale", stuck: bool = False) -> None:
        """Go safe with ``fault``; ``stuck``: refuse to arm until :meth:`clear`."""
        with self._lock:
            self.mode, self.faults, self._stuck = "safe", (fault,), stuck

    def clear(self) -> None:
        with self._lock:
            self.faults, self._stuck = (), False

    def _on_sp(self, sample: zenoh.Sample) -> None:
        msg = wire.decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
        with self._lock:
            if not self._alive:
                return
            self.setpoint_n = msg.tension_n
            self.setpoint_seqs.append(msg.seq)

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        msg = wire.decode_for_key(str(sample.key_expr), sample.payload.to_bytes())
        with self._lock:
            if not self._alive or self._hung:
                return
            self.commands.append(msg.cmd)
            kind = "ack"
            if msg.cmd == "arm" and self._stuck:
                kind = "nack"  # like a real agent whose DAQ fault has not cleared
            elif msg.cmd == "arm":
                self.mode = "active"
                self.faults = ()
            elif msg.cmd in ("disarm",):
                self.mode = "inactive"
            elif msg.cmd == "estop":
                self.mode = "safe"
            self._seq += 1
            ev = wire.Event(
                fleet=self.fleet,
                set_id=self.set_id,
                seq=self._seq,
                t_ns=time.time_ns(),
                kind=kind,
                message=msg.cmd,
                detail={"cmd": msg.cmd, "seq": msg.seq, "mode": self.mode},
            )
        self._pub_event.put(wire.encode(ev))

    def _loop(self) -> None:
        dt = 0.02
        while not self._stop.wait(dt):
            with self._lock:
                if not self._alive or self._hung:
                    continue
                target = self.setpoint_n if self.mode == "active" else 0.0
                self.tension_n += (target - self.tension_n) * min(1.0, dt / self.tau_s)
                self._seq += 1
                st = wire.State(
                    fleet=self.fleet,
                    set_id=self.set_id,
                    seq=self._seq,
                    t_ns=time.time_ns(),
                    mode=self.mode,
                    setpoint_n=max(0.0, self.setpoint_n),
                    tension_n=self.tension_n,
                    voltage_v=3.0 if self.mode == "active" else 0.0,
                    faults=list(self.faults),
                )
            self._pub_state.put(wire.encode(st))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.kill()
        for s in self._subs:
            s.undeclare()
        self.session.close()
