"""Network-namespace test hosts: create/destroy them, and two tiny programs run inside them.

``python tests/netns_helpers.py router --listen EP [--connect EP]`` hosts a zenoh router;
``python tests/netns_helpers.py observe --fleet F --connect EP`` prints one JSON line per
State / liveliness change (monotonic time, which namespaces share), so a test in the root
namespace can read what a host saw even while that host's link is cut.

Addresses live in 10.201.0.0/16 inside the namespaces only; nothing is routed outside.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


class NetnsUnavailable(RuntimeError):
    """Namespaces cannot be made here (not root, no ``ip``, or the kernel refuses)."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20, check=check)


class Hosts:
    """A hub namespace (supervisor + router) and N host namespaces, each on its own veth
    link ``10.201.<k>.1`` (hub side) <-> ``10.201.<k>.2`` (host side)."""

    def __init__(self, tag: str, n_hosts: int) -> None:
        if shutil.which("ip") is None:
            raise NetnsUnavailable("the `ip` command (iproute2) is not installed")
        import os

        if os.geteuid() != 0:
            raise NetnsUnavailable("network namespaces need root")
        self.tag = tag
        self.hub = f"sma-{tag}-hub"
        self.hosts = [f"sma-{tag}-h{k}" for k in range(1, n_hosts + 1)]
        self.created: list[str] = []
        try:
            for ns in [self.hub, *self.hosts]:
                r = _ip("netns", "add", ns, check=False)
                if r.returncode != 0:
                    raise NetnsUnavailable(f"ip netns add {ns}: {r.stderr.strip()}")
                self.created.append(ns)
                _ip("-n", ns, "link", "set", "lo", "up")
            for k, ns in enumerate(self.hosts, start=1):
                a, b = f"v{tag[:6]}{k}a", f"v{tag[:6]}{k}b"
                _ip("link", "add", a, "netns", self.hub, "type", "veth", "peer", "name", b,
                    "netns", ns)  # fmt: skip
                _ip("-n", self.hub, "addr", "add", f"10.201.{k}.1/24", "dev", a)
                _ip("-n", ns, "addr", "add", f"10.201.{k}.2/24", "dev", b)
                _ip("-n", self.hub, "link", "set", a, "up")
                _ip("-n", ns, "link", "set", b, "up")
        except Exception:
            self.destroy()
            raise

    def hub_addr(self, k: int) -> str:
        return f"10.201.{k}.1"

    def link(self, k: int, up: bool) -> None:
        """Cut (or restore) host ``k``'s only link, from its side."""
        _ip("-n", self.hosts[k - 1], "link", "set", f"v{self.tag[:6]}{k}b", "up" if up else "down")

    def exec_argv(self, ns: str, *argv: str) -> list[str]:
        return ["ip", "netns", "exec", ns, *argv]

    def destroy(self) -> None:
        for ns in reversed(self.created):
            _ip("netns", "del", ns, check=False)
        self.created.clear()


# A blocked link (reliable + CongestionControl.BLOCK towards a host whose link is cut) stalls
# the router's other traffic until zenoh closes it: 5 s by default. Measured here: with the
# default, cutting one host froze the other host's setpoints and states; 0.5 s bounds it.
BLOCK_WAIT_BEFORE_CLOSE_US = 500_000


def _router(listen: list[str], connect: list[str]) -> None:
    import zenoh

    from contract.session import ZenohSettings, make_config

    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    import os

    extra = {}
    wbc = int(os.environ.get("SMA_BLOCK_WAIT_BEFORE_CLOSE_US", BLOCK_WAIT_BEFORE_CLOSE_US))
    if wbc > 0:
        extra["transport/link/tx/queue/congestion_control/block/wait_before_close"] = wbc
    cfg = make_config(ZenohSettings(mode="router", connect=connect, listen=listen, extra=extra))
    with zenoh.open(cfg):
        print(f"router listening on {listen} connected to {connect}", flush=True)
        while not stop.wait(0.2):
            pass


def _observe(fleet: str, connect: list[str]) -> None:
    import zenoh

    from contract import wire
    from contract.session import ZenohSettings, make_config

    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    lock = threading.Lock()

    def out(d: dict) -> None:
        with lock:
            print(json.dumps(d), flush=True)

    def on_state(s) -> None:
        try:
            st = wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())
        except ValueError:
            return
        out({"t": time.monotonic(), "set": st.set_id, "v": st.voltage_v, "mode": st.mode,
             "sp_seq": st.setpoint_seq})  # fmt: skip

    def on_alive(s) -> None:
        k = wire.parse_key(str(s.key_expr))
        out({"t": time.monotonic(), "alive": k.set_id if k.set_id is not None else "supervisor",
             "up": s.kind == zenoh.SampleKind.PUT})  # fmt: skip

    p = wire.fleet_prefix(fleet)
    with zenoh.open(make_config(ZenohSettings(mode="client", connect=connect))) as z:
        subs = [
            z.declare_subscriber(f"{p}/set/*/state", on_state),
            z.liveliness().declare_subscriber(f"{p}/alive/**", on_alive, history=True),
        ]
        print(json.dumps({"t": time.monotonic(), "ready": True}), flush=True)
        while not stop.wait(0.2):
            pass
        for x in subs:
            x.undeclare()


def read_jsonl(path: Path) -> list[dict]:
    out = []
    for line in Path(path).read_text(errors="replace").splitlines():
        if line.startswith("{"):
            try:
                out.append(json.loads(line))
            except ValueError:
                pass
    return out


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("what", choices=["router", "observe"])
    ap.add_argument("--listen", action="append", default=[])
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--fleet", default="nn")
    a = ap.parse_args()
    if a.what == "router":
        _router(a.listen, a.connect)
    else:
        _observe(a.fleet, a.connect)
