"""Joining a secured fleet: identities, the security bundle a process reads, its zenoh settings.

What every fleet process needs to connect under its own identity (the agents, the simulated
fleet, the recorder and the viewers as much as the supervisor), so it lives in the contract:
:func:`identity` parses an identity name, :func:`load_bundle` reads a bundle written by
``sma-supervisor security init``, :func:`client_settings` / :func:`tool_settings` turn it into
:class:`~contract.session.ZenohSettings`. Writing bundles, the router's ACL and certificates
stay in :mod:`supervisor.security`.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from contract import wire
from contract.errors import SmaError
from contract.session import ZenohSettings

BUNDLE_SCHEMA = "sma.security/1"
ROLES = ("supervisor", "agent", "recorder", "fleet-sim")
_IDENT_RE = re.compile(
    r"^(supervisor|recorder|fleet-sim|agent-(\d{1,3})|host-([A-Za-z0-9_-]{1,64}))$"
)


class SecurityError(SmaError, ValueError):
    """A bad identity, fleet, or security bundle; the message names the file or value."""


@dataclass(frozen=True)
class Identity:
    """One zenoh user of the fleet: its name (the zenoh username and certificate CN)."""

    name: str
    role: str
    set_id: int | None = None
    set_ids: tuple[int, ...] = ()  # a host identity: every set its process runs


def identity(name: str) -> Identity:
    """Parse an identity name (``supervisor``, ``recorder``, ``fleet-sim``, ``agent-<id>``)."""
    m = _IDENT_RE.match(name) if isinstance(name, str) else None
    if m is None:
        raise SecurityError(
            f"unknown identity {name!r}: use supervisor, recorder, fleet-sim or agent-<id>"
        )
    if m.group(2) is not None:
        sid = int(m.group(2))
        if sid > wire.MAX_SET_ID:
            raise SecurityError(f"identity {name!r}: set id above {wire.MAX_SET_ID}")
        return Identity(name, "agent", sid)
    if m.group(3) is not None:
        return Identity(name, "host")
    return Identity(name, name)


def agent_identity(set_id: int) -> str:
    return f"agent-{set_id}"


def host_identity(host: str) -> str:
    """The zenoh identity of a host process (``sma-agent host --name <host>``)."""
    return f"host-{host}"


def host_identities(hosts: Mapping[str, Iterable[int]] | None) -> list[Identity]:
    """One identity per host, carrying the sets it may speak for."""
    out = []
    for h, ids in sorted((hosts or {}).items()):
        ident = identity(host_identity(h))
        out.append(Identity(ident.name, "host", None, tuple(sorted(int(i) for i in ids))))
    return out


def fleet_identities(set_ids: Iterable[int]) -> list[Identity]:
    """Every identity of a fleet with these sets, supervisor first."""
    ids = sorted(set(set_ids))
    for i in ids:
        if isinstance(i, bool) or not isinstance(i, int) or not 0 <= i <= wire.MAX_SET_ID:
            raise SecurityError(f"invalid set id {i!r}: an integer 0..{wire.MAX_SET_ID}")
    if not ids:
        raise SecurityError("a fleet needs at least one set id")
    return [
        Identity("supervisor", "supervisor"),
        *(Identity(agent_identity(i), "agent", i) for i in ids),
        Identity("recorder", "recorder"),
        Identity("fleet-sim", "fleet-sim"),
    ]


@dataclass
class SecurityBundle:
    """The files ``security init`` wrote: paths are absolute."""

    root: Path
    fleet: str
    set_ids: list[int]
    dictionary_file: Path
    acl_file: Path
    secrets_dir: Path
    tls_dir: Path | None = None
    identities: list[str] = field(default_factory=list)

    def password_file(self, name: str) -> Path:
        identity(name)
        return self.secrets_dir / f"{name}.pwd"

    def password(self, name: str) -> str:
        p = self.password_file(name)
        try:
            return p.read_text(encoding="utf-8").strip()
        except OSError as e:
            raise SecurityError(f"{p}: cannot read the password of {name!r}: {e}") from None

    def cert(self, name: str) -> tuple[Path, Path] | None:
        if self.tls_dir is None:
            return None
        return self.tls_dir / f"{name}.pem", self.tls_dir / f"{name}.key"

    @property
    def root_ca(self) -> Path | None:
        return None if self.tls_dir is None else self.tls_dir / "ca.pem"


def load_bundle(path: str | Path) -> SecurityBundle:
    """Read a bundle directory written by :func:`init_security`; errors name the file."""
    root = Path(path).resolve()
    manifest = root / "security.json"
    try:
        d = json.loads(manifest.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SecurityError(f"{manifest}: not found (run `sma-supervisor security init`)") from None
    except (OSError, ValueError) as e:
        raise SecurityError(f"{manifest}: unreadable: {e}") from None
    if not isinstance(d, dict) or d.get("schema") != BUNDLE_SCHEMA:
        raise SecurityError(f"{manifest}: schema must be {BUNDLE_SCHEMA!r}")
    try:
        fleet = wire.check_fleet(d["fleet"])
        ids = [int(i) for i in d["set_ids"]]
        fleet_identities(ids)
    except (KeyError, TypeError, ValueError) as e:
        raise SecurityError(f"{manifest}: bad fleet or set_ids: {e}") from None
    b = SecurityBundle(
        root=root,
        fleet=fleet,
        set_ids=ids,
        dictionary_file=root / "users.txt",
        acl_file=root / "acl.json",
        secrets_dir=root / "secrets",
        tls_dir=(root / "tls") if d.get("tls") else None,
        identities=[str(x) for x in d.get("identities", [])],
    )
    for f in (b.dictionary_file, b.acl_file):
        if not f.exists():
            raise SecurityError(f"{f}: missing from the security bundle")
    return b


INSECURE_WARNING = (
    "WARNING: INSECURE fleet {fleet!r}: no authentication and no access control; any "
    "process that reaches the router can command the sets (see docs/security.md)"
)


def insecure_warning(fleet: str, on_purpose: bool = False) -> str:
    """The line every process started on an unsecured fleet prints."""
    msg = INSECURE_WARNING.format(fleet=fleet)
    return msg + (" [insecure = true: on purpose]" if on_purpose else "")


def tool_settings(
    security_dir: str | None,
    identity_name: str,
    *,
    fleet: str | None,
    mode: str,
    connect: Sequence[str],
    listen: Sequence[str] = (),
    warn: Any = None,
) -> ZenohSettings:
    """A fleet tool's zenoh settings: with ``security_dir`` (a bundle) a client under
    ``identity_name``, else plain settings, and ``warn`` (e.g. ``click.echo``) is given the
    insecure warning."""
    if security_dir:
        b = load_bundle(security_dir)
        if fleet is not None and b.fleet != fleet:
            raise SecurityError(f"{b.root}: bundle is for fleet {b.fleet!r}, not {fleet!r}")
        return client_settings(b, identity_name, connect)
    if warn is not None:
        warn(insecure_warning(fleet or "?"))
    return ZenohSettings(mode=mode, connect=list(connect), listen=list(listen))


def client_settings(
    bundle: SecurityBundle, name: str, connect: Sequence[str], *, lease_ms: int = 1000
) -> ZenohSettings:
    """Settings of one fleet process (always a client of the router) under identity ``name``."""
    identity(name)
    if name not in bundle.identities:
        raise SecurityError(f"identity {name!r} is not in the bundle {bundle.root}")
    s = ZenohSettings(
        mode="client",
        connect=list(connect),
        lease_ms=lease_ms,
        user=name,
        password=bundle.password(name),
    )
    c = bundle.cert(name)
    if c is not None:
        s.root_ca = str(bundle.root_ca)
        s.cert, s.key = str(c[0]), str(c[1])
    return s
