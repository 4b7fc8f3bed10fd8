"""Authenticated output commands for the simulated plant: the simulated wiring's key.

On hardware an analog output is a local DAQ task: no network message reaches it. In the
simulator the output crosses zenoh (``daq/ao``), so without this check any session on the
router could drive a simulated wire past its damage temperature. Each fleet therefore has a
secret key in a local file (:func:`key_path`, mode 0600 in a 0700 directory, created on first
use by whichever process needs it first: ``sma-sim fleet``, a host or an agent). The owner of
the channels tags every :class:`~contract.messages.DaqAo` / ``DaqAoBatch`` with an
HMAC-SHA256 (``mac``, hex) over the message's fields; ``sma-sim fleet`` applies an output
only with a valid tag whose ``t_ns`` is fresh and later than the last one it accepted from
that device (or set), so a recorded command cannot be replayed.

The tag covers a canonical packing of the fields, not the JSON bytes: the receiver checks the
values it will apply, whatever the encoder's spacing or field order. Both ends read the same
file; ``$SMA_SIM_KEY_DIR`` moves the directory (the test suite uses a temporary one). Processes
on other machines (or network namespaces without a shared file system) need a copy of the
file. The key stands in for the cable, not for identities: the router's ACL is what stops a
host from driving another host's device (docs/security.md).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import secrets
import stat
import struct
from collections.abc import Sequence
from pathlib import Path

from contract.keys import check_fleet

ENV_DIR = "SMA_SIM_KEY_DIR"
KEY_BYTES = 32
MAC_HEX_LEN = 64  # hex digits of an HMAC-SHA256
#: how far a command's t_ns may lie from the simulator's epoch clock (a command older than
#: this is refused as stale: the simulated watchdog has long put its set to 0 V)
FRESH_PAST_NS = 2_000_000_000
FRESH_FUTURE_NS = 500_000_000

_DOMAIN_AO = b"sma.daq_ao/1\0"
_DOMAIN_BATCH = b"sma.daq_ao_batch/1\0"


class AoKeyError(RuntimeError):
    """The fleet's key file cannot be made or read safely (path and reason in the message)."""


def key_dir() -> Path:
    """The directory of the fleet keys: ``$SMA_SIM_KEY_DIR`` or ``~/.cache/sma/sim-keys``."""
    env = os.environ.get(ENV_DIR)
    return Path(env) if env else Path.home() / ".cache" / "sma" / "sim-keys"


def key_path(fleet: str) -> Path:
    """The key file of ``fleet`` (``<key_dir>/<fleet>.key``)."""
    return key_dir() / f"{check_fleet(fleet)}.key"


def _read(path: Path) -> bytes:
    st = path.stat()
    if not stat.S_ISREG(st.st_mode):
        raise AoKeyError(f"{path}: not a regular file (delete it to make a new key)")
    if st.st_uid != os.geteuid():
        raise AoKeyError(f"{path}: owned by uid {st.st_uid}, not this user")
    if st.st_mode & 0o077:
        raise AoKeyError(f"{path}: mode {st.st_mode & 0o777:o}, must be 0600 (chmod 600 it)")
    try:
        key = bytes.fromhex(path.read_bytes().decode("ascii").strip())
    except ValueError:  # not ASCII, or not hex (UnicodeDecodeError is a ValueError)
        key = b""
    if len(key) != KEY_BYTES:
        raise AoKeyError(f"{path}: not a {KEY_BYTES}-byte hex key (delete it to make a new one)")
    return key


def load_or_create(fleet: str) -> tuple[bytes, Path]:
    """The fleet's key and its file, creating both on first use (0700 dir, 0600 file).

    Creation is atomic (a complete temporary file linked into place): two processes that
    start together end up with the same key."""
    try:
        path = key_path(fleet)
    except (ValueError, RuntimeError) as e:  # a bad fleet name; no home directory
        raise AoKeyError(f"fleet {fleet!r} output key: {e}") from e
    try:
        path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        if path.parent.stat().st_uid != os.geteuid():
            raise AoKeyError(f"{path.parent}: owned by another user")
        try:
            return _read(path), path
        except FileNotFoundError:
            pass
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}")
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        try:
            os.write(fd, (secrets.token_hex(KEY_BYTES) + "\n").encode())
            os.fsync(fd)
        finally:
            os.close(fd)
        try:
            os.link(tmp, path)
        except FileExistsError:
            pass  # another process made it first: use theirs
        finally:
            tmp.unlink(missing_ok=True)
        return _read(path), path
    except OSError as e:
        raise AoKeyError(f"fleet {fleet!r} output key {path}: {e}") from e


def _pack_batch(
    fleet: str, device: str, seq: int, t_ns: int, set_ids: Sequence[int], volts: Sequence[float]
) -> bytes:
    n = len(set_ids)
    return b"".join(
        (
            _DOMAIN_BATCH,
            fleet.encode(),
            b"\0",
            device.encode(),
            b"\0",
            struct.pack(f"<qqI{n}H{len(volts)}d", seq, t_ns, n, *set_ids, *volts),
        )
    )


def _pack_ao(fleet: str, set_id: int, seq: int, t_ns: int, voltage_v: float) -> bytes:
    return _DOMAIN_AO + fleet.encode() + b"\0" + struct.pack("<Hqqd", set_id, seq, t_ns, voltage_v)


def _tag(key: bytes, data: bytes) -> str:
    return hmac.digest(key, data, hashlib.sha256).hex()


def batch_mac(
    key: bytes,
    fleet: str,
    device: str,
    seq: int,
    t_ns: int,
    set_ids: Sequence[int],
    volts: Sequence[float],
) -> str:
    """The tag of one DaqAoBatch (hex)."""
    return _tag(key, _pack_batch(fleet, device, seq, t_ns, set_ids, volts))


def ao_mac(key: bytes, fleet: str, set_id: int, seq: int, t_ns: int, voltage_v: float) -> str:
    """The tag of one DaqAo of ``fleet`` (hex)."""
    return _tag(key, _pack_ao(fleet, set_id, seq, t_ns, voltage_v))


class AoVerifier:
    """The simulator's check of each output command: tag, freshness and order per sender.

    ``check_*`` returns None for a command to apply, else the reason it is refused. The
    order is kept per device (batches) and per set (one-set commands); a sender that
    restarts stamps later epoch times, so it is accepted again without a handshake."""

    def __init__(self, key: bytes, fleet: str) -> None:
        if len(key) != KEY_BYTES:
            raise ValueError(f"output key must be {KEY_BYTES} bytes, got {len(key)}")
        self._key = key
        self.fleet = check_fleet(fleet)
        self._last: dict[tuple[str, object], int] = {}

    def _order(self, slot: tuple[str, object], t_ns: int, now_ns: int) -> str | None:
        if t_ns < now_ns - FRESH_PAST_NS:
            return f"stale (t_ns {(now_ns - t_ns) / 1e9:.1f} s old)"
        if t_ns > now_ns + FRESH_FUTURE_NS:
            return f"future (t_ns {(t_ns - now_ns) / 1e9:.1f} s ahead)"
        if t_ns <= self._last.get(slot, -1):
            return "replayed (t_ns not after the last accepted command)"
        self._last[slot] = t_ns
        return None

    def check_batch(self, msg, now_ns: int) -> str | None:
        """Verify a decoded DaqAoBatch (its fleet was checked against its key)."""
        mac = msg.mac
        if not mac:
            return "unauthenticated (no mac)"
        want = batch_mac(
            self._key, msg.fleet, msg.device, msg.seq, msg.t_ns, msg.set_ids, msg.voltage_v
        )
        if not hmac.compare_digest(want, mac):
            return "bad_mac (the tag does not match the fields)"
        return self._order(("device", msg.device), msg.t_ns, now_ns)

    def check_ao(self, msg, now_ns: int) -> str | None:
        """Verify a decoded DaqAo (its set id was checked against its key)."""
        mac = msg.mac
        if not mac:
            return "unauthenticated (no mac)"
        want = ao_mac(self._key, self.fleet, msg.set_id, msg.seq, msg.t_ns, msg.voltage_v)
        if not hmac.compare_digest(want, mac):
            return "bad_mac (the tag does not match the fields)"
        return self._order(("set", msg.set_id), msg.t_ns, now_ns)
