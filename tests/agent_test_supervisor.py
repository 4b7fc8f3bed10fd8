"""Test-only supervisor process: holds the supervisor token, streams one set's setpoint at
10 Hz and arms it, re-arming (at most once a second) whenever the agent's state is not
active, as a supervisor's re-arm policy would after a retryable fault (on a heavily loaded
test host a stalled simulator makes the agent go safe on stale readings). The agent process
tests SIGKILL or SIGSTOP it.

Usage: python tests/agent_test_supervisor.py ENDPOINT FLEET SET_ID TENSION_N
"""

from __future__ import annotations

import sys
import threading
import time

from contract import wire
from contract.session import open_session


def main() -> None:
    ep, fleet, sid, tension = sys.argv[1], sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
    acked = threading.Event()
    arm_seqs: set[int] = set()

    mode = {"now": ""}

    def on_event(s):
        ev = wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())
        if ev.kind == "ack" and ev.detail.get("cmd") == "arm" and ev.detail.get("seq") in arm_seqs:
            acked.set()

    def on_state(s):
        mode["now"] = wire.decode_for_key(str(s.key_expr), s.payload.to_bytes()).mode

    with open_session([ep], mode="client") as s:
        s.declare_subscriber(wire.event_key(fleet, sid), on_event)
        s.declare_subscriber(wire.state_key(fleet, sid), on_state)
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
            want_arm = not acked.is_set() or mode["now"] in ("inactive", "safe")
            if want_arm and time.monotonic() >= next_arm:
                if acked.is_set():
                    print(f"re-arming (agent {mode['now']})", flush=True)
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
