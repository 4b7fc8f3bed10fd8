"""Loopback endpoints: the fleet router's default endpoint and free local ports.

Kept apart from :mod:`contract.session` so that the CLI plumbing, the demo and the tests can
use them without loading zenoh.
"""

from __future__ import annotations

import socket

__all__ = ["DEFAULT_ENDPOINT", "free_port", "loopback_endpoint"]

#: where a process looks for the fleet's router unless told otherwise
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (the OS picks it; it may be taken again
    by the time it is used, which is the caller's race to accept)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loopback_endpoint() -> str:
    """A fresh ``tcp/127.0.0.1:<free port>`` zenoh endpoint."""
    return f"tcp/127.0.0.1:{free_port()}"
