"""Receiver process for the setpoint fan-out benchmark: one per simulated agent.

Subscribes to its set's setpoint key exactly like an agent (client session to the router,
the same zenoh runtime threads),
stamps each arrival with ``time.time_ns()`` and, when told to stop (a file appears), writes
``seq,t_ns,rx_ns`` lines to its output file. An optional last argument is a JSON object of extra
zenoh config keys (the bench's lowlatency switch), applied like ``ZenohSettings.extra``.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import zenoh

from actuator_agent.runtime.config import use_lean_zenoh_runtime
from contract import wire
from contract.session import ZenohSettings, make_config


def main(
    endpoint: str, fleet: str, set_id: int, out: str, stop_file: str, extra: dict | None = None
) -> None:
    rows: list[tuple[int, int, int]] = []
    lock = threading.Lock()

    def on_sample(s: zenoh.Sample) -> None:
        rx = time.time_ns()
        msg = wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())
        with lock:
            rows.append((msg.seq, msg.t_ns, rx))

    use_lean_zenoh_runtime()  # as sma-agent run does
    settings = ZenohSettings(mode="client", connect=[endpoint], extra=dict(extra or {}))
    with zenoh.open(make_config(settings)) as session:
        sub = session.declare_subscriber(wire.setpoint_key(fleet, set_id), on_sample)
        token = session.liveliness().declare_token(wire.agent_alive_key(fleet, set_id))
        while not Path(stop_file).exists():
            time.sleep(0.05)
        token.undeclare()
        sub.undeclare()
    with lock:
        Path(out).write_text("".join(f"{a},{b},{c}\n" for a, b, c in rows))


if __name__ == "__main__":
    extra = json.loads(sys.argv[6]) if len(sys.argv) > 6 else None
    main(sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5], extra)
