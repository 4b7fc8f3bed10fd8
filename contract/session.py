"""Zenoh session configuration shared by every process: loopback-safe defaults, no multicast.

Why the defaults (DESIGN.md section 4; the measurements behind them are in bench/NOTES.md):
multicast scouting stays off; ``scouting/delay`` 0 avoids a wait on open; a 1000 ms lease
detects a hung peer in about a second. The data-priority transmit queue holds
:data:`DATA_TX_QUEUE_BATCHES` batches instead of zenoh's 2 (batches are allocated lazily, at
most 1 MB per link): with 2, a process starved of CPU for a few tens of ms on a busy 2-core
host overflows it and DROP-congestion messages are lost. A DROP message may wait up to
:data:`DROP_WAIT_US` for room in a full queue instead of zenoh's 1 ms, which made the
recording of a loaded soak lossless. The agents' loops never wait on a DROP publication
(State leaves from a publishing thread), and a hung subscriber is dropped by its 1 s lease;
tests/test_faults_recorder.py checks that a SIGSTOPped recorder leaves the agents' control
alone. The simulated fleet, which publishes DaqAi with DROP from its plant loop, keeps
zenoh's 1 ms (``drop_wait_us``): the stand-in hardware must not stall behind a slow
subscriber.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field

import zenoh

from contract.net import DEFAULT_ENDPOINT, free_port  # noqa: F401  (re-exported)

#: transmit queue depth (batches) for the data priority, see the module doc
DATA_TX_QUEUE_BATCHES = 16
#: how long a DROP message waits for room in a full transmit queue before it is dropped (us;
#: zenoh's default is 1000), see the module doc
DROP_WAIT_US = 50_000


@dataclass
class ZenohSettings:
    """How a process joins the fleet's zenoh network."""

    mode: str = "client"  # client | peer | router
    connect: list[str] = field(default_factory=lambda: [DEFAULT_ENDPOINT])
    listen: list[str] = field(default_factory=list)
    lease_ms: int = 1000
    # how long a link may stay blocked (BLOCK congestion control) before it is closed;
    # None: 500 ms for routers, 5000 ms (zenoh's default) otherwise
    block_close_ms: int | None = None
    user: str | None = None
    password: str | None = None
    # TLS (optional): paths to PEM files
    root_ca: str | None = None
    cert: str | None = None
    key: str | None = None
    extra: dict[str, object] = field(default_factory=dict)  # raw json5 path -> value
    # how long a DROP put waits for room in a full transmit queue (us), see DROP_WAIT_US
    drop_wait_us: int = DROP_WAIT_US

    def validate(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"zenoh mode must be peer, client or router, got {self.mode!r}")
        for ep in [*self.connect, *self.listen]:
            if not isinstance(ep, str) or "/" not in ep:
                raise ValueError(f"zenoh endpoint {ep!r} must look like tcp/127.0.0.1:7447")
        if self.lease_ms < 100:
            raise ValueError(f"lease_ms {self.lease_ms} is too small (>= 100)")
        if not 0 < self.drop_wait_us <= 1_000_000:
            raise ValueError(f"drop_wait_us {self.drop_wait_us} must be in (0, 1e6] us")


def make_config(settings: ZenohSettings | None = None, **overrides: object) -> zenoh.Config:
    """Build a zenoh.Config from settings; multicast scouting is always off."""
    s = settings or ZenohSettings()
    for k, v in overrides.items():
        setattr(s, k, v)
    s.validate()
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(s.mode))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/delay", "0")
    c.insert_json5("transport/link/tx/lease", str(int(s.lease_ms)))
    c.insert_json5("transport/link/tx/queue/size/data", str(DATA_TX_QUEUE_BATCHES))
    c.insert_json5(
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop", str(s.drop_wait_us)
    )
    close_ms = (
        s.block_close_ms if s.block_close_ms is not None else (500 if s.mode == "router" else 5000)
    )
    c.insert_json5(
        "transport/link/tx/queue/congestion_control/block/wait_before_close",
        str(int(close_ms) * 1000),
    )
    c.insert_json5("connect/endpoints", json.dumps(list(s.connect)))
    c.insert_json5("listen/endpoints", json.dumps(list(s.listen)))
    if s.user is not None:
        c.insert_json5("transport/auth/usrpwd/user", json.dumps(s.user))
        c.insert_json5("transport/auth/usrpwd/password", json.dumps(s.password or ""))
    if s.root_ca:
        c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(s.root_ca))
    if s.cert and s.key:
        c.insert_json5("transport/link/tls/connect_certificate", json.dumps(s.cert))
        c.insert_json5("transport/link/tls/connect_private_key", json.dumps(s.key))
        c.insert_json5("transport/link/tls/listen_certificate", json.dumps(s.cert))
        c.insert_json5("transport/link/tls/listen_private_key", json.dumps(s.key))
        c.insert_json5("transport/link/tls/enable_mtls", "true")
    for path, value in s.extra.items():
        c.insert_json5(path, json.dumps(value))
    return c


def open_session(
    connect: Sequence[str] | None = None,
    *,
    mode: str = "client",
    listen: Sequence[str] | None = None,
    settings: ZenohSettings | None = None,
) -> zenoh.Session:
    """Open a session (use as a context manager so it is always closed)."""
    s = settings or ZenohSettings(mode=mode)
    if connect is not None:
        s.connect = list(connect)
    if listen is not None:
        s.listen = list(listen)
    if settings is None:
        s.mode = mode
    return zenoh.open(make_config(s))


def open_router(listen: Sequence[str]) -> zenoh.Session:
    """A zenoh router in this process listening on ``listen`` (tests, benches, the demo: no
    zenohd needed); use as a context manager."""
    return open_session([], mode="router", listen=listen)
