"""Test-only supervisor process: holds the supervisor token, streams one set's setpoint at
10 Hz and arms it (retrying until acked). The agent process tests SIGKILL it.

Usage: python tests/agent_test_supervisor.py ENDPOINT FLEET SET_ID TENSION_N
"""

from __future__ import annotations

import sys
import threading
import time

from actuator_agent import wire
from actuator_agent.zsession import open_session


def main() -> None:
    ep, fleet, sid, tension = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
    acked = threading.Event()
    arm_seqs: set[int] = set()

    def on_event(s):
        ev = wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())
        if ev.kind == "ack" and ev.detail.get("cmd") == "arm" and ev.detail.get("seq") in arm_seqs:
            acked.set()

    with open_session([ep], mode="client") as s:
        s.declare_subscriber(wire.event_key(fleet, sid), on_event)
        token = s.liveliness().declare_token(wire.supervisor_alive_key(fleet))
        pub_sp = s.declare_publisher(wire.setpoint_key(fleet, sid))
        pub_cmd = s.declare_publisher(wire.cmd_key(fleet, sid))
        seq = time.time_ns() // 1000
        next_arm = time.monotonic() + 0.5
        print("supervisor ready", flush=True)
        while True:
            seq += 1
            pub_sp.put(
                wire.encode(
                    wire.Setpoint(
                        fleet=fleet, set_id=sid, seq=seq, t_ns=time.time_ns(), tension_n=tension
                    )
                )
            )
            if not acked.is_set() and time.monotonic() >= next_arm:
                seq += 1
                arm_seqs.add(seq)
                pub_cmd.put(
                    wire.encode(
                        wire.Command(
                            fleet=fleet, set_id=sid, seq=seq, t_ns=time.time_ns(), cmd="arm"
                        )
                    )
                )
                next_arm = time.monotonic() + 1.0
            if acked.is_set() and not getattr(main, "said", False):
                print("armed", flush=True)
                main.said = True
            time.sleep(0.1)
        token.undeclare()


if __name__ == "__main__":
    main()
