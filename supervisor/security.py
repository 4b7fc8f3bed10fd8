"""Access control for a fleet: zenoh user/password identities, router ACL rules, optional mTLS.

One identity per process role: ``supervisor``, ``agent-<id>`` per set, ``recorder`` and
``fleet-sim``. The router authenticates every session with ``transport/auth/usrpwd`` (a
dictionary file) and filters every message with ``access_control`` (default deny):

- ``supervisor`` may put setpoints, commands and supervisor events, hold its liveliness token,
  subscribe to the whole fleet and query models;
- ``agent-<id>`` may put only its own state, event and daq/ao, reply on its own model key, hold
  only its own liveliness token, and receive only its own setpoint, cmd and daq/ai;
- ``recorder`` may only subscribe (and query models, a read);
- ``fleet-sim`` (the simulated hardware) may put daq/ai, membrane/state and membrane/sense and
  receive daq/ao.

Every session must be a zenoh *client* of the router: peers would open direct links to each
other that no router ACL filters (see docs/security.md). :func:`init_security` writes the
bundle a test setup needs; :func:`router_settings` / :func:`client_settings` turn it into
:class:`~contract.session.ZenohSettings`.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import subprocess
import tempfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from contract import wire
from contract.errors import SmaError
from contract.session import ZenohSettings

BUNDLE_SCHEMA = "sma.security/1"
ROLES = ("supervisor", "agent", "recorder", "fleet-sim")
_IDENT_RE = re.compile(r"^(supervisor|recorder|fleet-sim|agent-(\d{1,3}))$")

# zenoh 1.10 ACL message kinds (config key access_control/rules/*/messages)
DECLARATIONS = (
    "declare_subscriber",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)


class SecurityError(SmaError, ValueError):
    """A bad identity, fleet, or security bundle; the message names the file or value."""


@dataclass(frozen=True)
class Identity:
    """One zenoh user of the fleet: its name (the zenoh username and certificate CN)."""

    name: str
    role: str
    set_id: int | None = None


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
    return Identity(name, name)


def agent_identity(set_id: int) -> str:
    return f"agent-{set_id}"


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


# --------------------------------------------------------------------------- ACL


def _rule(rid: str, flow: str, messages: Sequence[str], keys: Sequence[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "permission": "allow",
        "flows": [flow],
        "messages": list(messages),
        "key_exprs": list(keys),
    }


def _watcher_rules(n: str, fleet: str) -> list[dict[str, Any]]:
    """What a process that watches the whole fleet (the supervisor, the recorder) may do:
    subscribe to everything under the fleet prefix, follow every liveliness token,
    query the models, and receive every put and reply."""
    everything = [wire.all_keys(fleet)]
    return [
        _rule(f"{n}-sub-in", "ingress", ["declare_subscriber"], everything),
        _rule(
            f"{n}-live-in",
            "ingress",
            ["declare_liveliness_subscriber", "liveliness_query"],
            [wire.all_alive_keys(fleet)],
        ),
        _rule(f"{n}-query-in", "ingress", ["query"], [wire.all_model_keys(fleet)]),
        _rule(f"{n}-data-out", "egress", ["put", "reply"], everything),
    ]


def acl_rules(fleet: str, ident: Identity) -> list[dict[str, Any]]:
    """The allow rules of one identity (ingress = what it may send, egress = may receive)."""
    n = ident.name
    everything = [wire.all_keys(fleet)]
    # declarations are routing metadata: every member may learn them (write-side filtering
    # in clients needs to see remote subscribers), none may send them beyond its rights
    rules = [_rule(f"{n}-decl-out", "egress", DECLARATIONS, everything)]
    if ident.role == "supervisor":
        rules += [
            _rule(
                f"{n}-put-in",
                "ingress",
                ["put"],
                [
                    wire.all_setpoint_keys(fleet),
                    wire.all_cmd_keys(fleet),
                    wire.supervisor_event_key(fleet),
                ],
            ),
            _rule(
                f"{n}-token-in",
                "ingress",
                ["liveliness_token"],
                [wire.supervisor_alive_key(fleet), f"{wire.supervisor_alive_key(fleet)}/*"],
            ),
            *_watcher_rules(n, fleet),
        ]
    elif ident.role == "agent":
        i = ident.set_id
        assert i is not None
        rules += [
            _rule(
                f"{n}-put-in",
                "ingress",
                ["put"],
                [wire.state_key(fleet, i), wire.event_key(fleet, i), wire.daq_ao_key(fleet, i)],
            ),
            _rule(
                f"{n}-token-in", "ingress", ["liveliness_token"], [wire.agent_alive_key(fleet, i)]
            ),
            _rule(
                f"{n}-model-in",
                "ingress",
                ["declare_queryable", "reply"],
                [wire.model_key(fleet, i)],
            ),
            _rule(
                f"{n}-sub-in",
                "ingress",
                ["declare_subscriber"],
                [wire.setpoint_key(fleet, i), wire.cmd_key(fleet, i), wire.daq_ai_key(fleet, i)],
            ),
            _rule(
                f"{n}-live-in",
                "ingress",
                ["declare_liveliness_subscriber", "liveliness_query"],
                [wire.supervisor_alive_key(fleet), wire.supervisor_alive_any(fleet)],
            ),
            _rule(
                f"{n}-data-out",
                "egress",
                ["put"],
                [wire.setpoint_key(fleet, i), wire.cmd_key(fleet, i), wire.daq_ai_key(fleet, i)],
            ),
            _rule(f"{n}-query-out", "egress", ["query"], [wire.model_key(fleet, i)]),
        ]
    elif ident.role == "recorder":
        rules += _watcher_rules(n, fleet)
    elif ident.role == "fleet-sim":
        rules += [
            _rule(
                f"{n}-put-in",
                "ingress",
                ["put"],
                [
                    wire.all_daq_ai_keys(fleet),
                    wire.membrane_state_key(fleet),
                    wire.membrane_sense_key(fleet),
                ],
            ),
            _rule(f"{n}-sub-in", "ingress", ["declare_subscriber"], [wire.all_daq_ao_keys(fleet)]),
            _rule(f"{n}-data-out", "egress", ["put"], [wire.all_daq_ao_keys(fleet)]),
        ]
    else:  # pragma: no cover - Identity is only built by this module
        raise SecurityError(f"unknown role {ident.role!r}")
    return rules


def access_control(fleet: str, set_ids: Iterable[int], *, tls: bool = False) -> dict[str, Any]:
    """The router's ``access_control`` config: default deny, one policy per identity.

    With ``tls`` a subject must match both the username and the certificate common name.
    """
    wire.check_fleet(fleet)
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for ident in fleet_identities(set_ids):
        r = acl_rules(fleet, ident)
        rules += r
        subj: dict[str, Any] = {"id": f"subj-{ident.name}", "usernames": [ident.name]}
        if tls:
            subj["cert_common_names"] = [ident.name]
        subjects.append(subj)
        policies.append(
            {
                "id": f"policy-{ident.name}",
                "rules": [x["id"] for x in r],
                "subjects": [subj["id"]],
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# --------------------------------------------------------------------------- the bundle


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


def _write_private(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)


def init_security(
    fleet: str,
    set_ids: Iterable[int],
    out_dir: str | Path,
    *,
    tls: bool = False,
    hosts: Sequence[str] = ("127.0.0.1", "localhost"),
    force: bool = False,
    days: int = 30,
) -> SecurityBundle:
    """Create passwords, the router's dictionary and ACL, and (``tls``) a CA + certificates.

    ``hosts`` go into the router certificate's subject alternative names (the addresses
    clients connect to). Refuses to overwrite an existing bundle unless ``force``.
    """
    wire.check_fleet(fleet)
    ids = sorted(set(set_ids))
    idents = fleet_identities(ids)
    root = Path(out_dir).resolve()
    manifest = root / "security.json"
    if manifest.exists() and not force:
        raise SecurityError(f"{manifest} exists: remove it or pass --force to regenerate")
    root.mkdir(parents=True, exist_ok=True)
    secrets_dir = root / "secrets"
    lines = []
    for ident in idents:
        pw = secrets.token_urlsafe(24)
        _write_private(secrets_dir / f"{ident.name}.pwd", pw + "\n")
        lines.append(f"{ident.name}:{pw}")
    dictionary = root / "users.txt"
    _write_private(dictionary, "\n".join(lines) + "\n")
    acl = access_control(fleet, ids, tls=tls)
    acl_file = root / "acl.json"
    acl_file.write_text(json.dumps(acl, indent=2) + "\n", encoding="utf-8")
    tls_dir = None
    if tls:
        tls_dir = root / "tls"
        make_certificates(tls_dir, [i.name for i in idents], hosts=hosts, days=days)
    bundle = SecurityBundle(
        root=root,
        fleet=fleet,
        set_ids=ids,
        dictionary_file=dictionary,
        acl_file=acl_file,
        secrets_dir=secrets_dir,
        tls_dir=tls_dir,
        identities=[i.name for i in idents],
    )
    manifest.write_text(
        json.dumps(
            {
                "schema": BUNDLE_SCHEMA,
                "fleet": fleet,
                "set_ids": ids,
                "identities": bundle.identities,
                "tls": tls,
                "hosts": list(hosts) if tls else [],
            },
            indent=2,
        )
        + "\n",
        encoding="utf-8",
    )
    return bundle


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


def ensure_bundle(
    fleet: str, set_ids: Iterable[int], out_dir: str | Path, *, tls: bool = False
) -> SecurityBundle:
    """The bundle in ``out_dir``, created on first use (idempotent): an existing bundle for
    the same fleet and sets is returned unchanged; one for another fleet or other sets is an
    error naming both (regenerate it with ``security init --force``)."""
    root = Path(out_dir).resolve()
    ids = sorted(set(set_ids))
    if not (root / "security.json").exists():
        return init_security(fleet, ids, root, tls=tls)
    b = load_bundle(root)
    if b.fleet != fleet or not set(ids) <= set(b.set_ids):
        raise SecurityError(
            f"{root}: bundle is for fleet {b.fleet!r} sets {b.set_ids}, not {fleet!r} sets "
            f"{ids} (regenerate with `sma-supervisor security init --force`)"
        )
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


def router_settings(
    bundle: SecurityBundle, listen: Sequence[str], *, lease_ms: int = 1000
) -> ZenohSettings:
    """Settings of the fleet's router: dictionary authentication plus the ACL (and mTLS)."""
    acl = json.loads(bundle.acl_file.read_text(encoding="utf-8"))
    s = ZenohSettings(
        mode="router",
        connect=[],
        listen=list(listen),
        lease_ms=lease_ms,
        extra={
            "transport/auth/usrpwd/dictionary_file": str(bundle.dictionary_file),
            "access_control": acl,
        },
    )
    if bundle.tls_dir is not None:
        s.root_ca = str(bundle.root_ca)
        s.cert, s.key = (str(p) for p in bundle.cert("router"))  # type: ignore[misc]
    return s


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


# --------------------------------------------------------------------------- certificates


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise SecurityError("--tls needs the openssl command (not found on PATH)")
    r = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True, timeout=60)
    if r.returncode != 0:
        raise SecurityError(f"openssl {args[0]} failed: {r.stderr.strip()[:500]}")


def make_certificates(
    out_dir: Path, names: Sequence[str], *, hosts: Sequence[str], days: int = 30
) -> None:
    """A test CA (``ca.pem``) and one certificate per name plus ``router`` (CN = the name).

    The router certificate carries ``hosts`` as subject alternative names. Uses the
    ``openssl`` command line (EC P-256 keys); keys are written with mode 0600.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    _openssl(
        "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
        "-keyout", "ca.key", "-out", "ca.pem", "-days", str(days), "-subj", "/CN=sma-test-ca",
        "-addext", "basicConstraints=critical,CA:TRUE",
        "-addext", "keyUsage=critical,keyCertSign,cRLSign",
        cwd=out_dir,
    )  # fmt: skip
    os.chmod(out_dir / "ca.key", 0o600)
    for name in ["router", *names]:
        san = ["DNS:" + name]
        for h in hosts if name == "router" else ():
            san.append(("IP:" if re.match(r"^[0-9.]+$|:", h) else "DNS:") + h)
        with tempfile.NamedTemporaryFile("w", suffix=".ext", dir=out_dir, delete=False) as ext:
            ext.write(
                "basicConstraints=CA:FALSE\n"
                "keyUsage=critical,digitalSignature,keyEncipherment\n"
                "extendedKeyUsage=serverAuth,clientAuth\n"
                f"subjectAltName={','.join(san)}\n"
            )
        try:
            _openssl(
                "req", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes",
                "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}",
                cwd=out_dir,
            )  # fmt: skip
            _openssl(
                "x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
                "-CAcreateserial", "-out", f"{name}.pem", "-days", str(days),
                "-extfile", ext.name,
                cwd=out_dir,
            )  # fmt: skip
        finally:
            Path(ext.name).unlink(missing_ok=True)
            (out_dir / f"{name}.csr").unlink(missing_ok=True)
        os.chmod(out_dir / f"{name}.key", 0o600)


# --------------------------------------------------------------------------- audit


AUDIT_LOG_FILTER = (
    "warn,zenoh::net::routing::interceptor::access_control=trace,"
    "zenoh_transport::unicast::establishment::accept=debug"
)
AUTH_LOG_FILTER = "warn,zenoh_transport::unicast::establishment::accept=debug"
_ANSI_RE = re.compile(r"\x1b\[[0-9;]*m")
_DECISION_RE = re.compile(
    r"(?:Using cached result: )?(?P<zid>[0-9a-f]{8,32})\b.*? is (?P<un>un)?authorized to "
    r"(?P<msg>.+?) \((?P<flow>ingress|egress)\) on (?P<key>\S+)"
)
_CACHING_RE = re.compile(r"caching permissions for `(?P<key>[^`]*)`")
_THREAD_RE = re.compile(r"ThreadId\((\d+)\)")
_WHO_RE = re.compile(r"(?:Username|CertCommonName)\(([^)]*)\)")
_AUTH_FAIL = (
    ("Invalid password", "wrong password"),
    ("Invalid user", "unknown user"),
    ("Expected extension", "no credentials"),
    ("peer sent no certificates", "no client certificate"),
    ("CertificateRequired", "no client certificate"),
    ("BadCertificate", "bad client certificate"),
    ("UnknownIssuer", "certificate from an unknown CA"),
)
_QUIET = ("access_control", "New transport link")


@dataclass
class AuditRecord:
    """One security-relevant line of the router log, classified."""

    kind: str  # "denied" (ingress ACL), "filtered" (egress ACL), "auth_failed"
    who: str
    what: str
    key: str = ""


class AclLogParser:
    """Turns zenoh's access-control trace into real decisions.

    When zenoh first sees a key expression it evaluates (and traces) every message kind for
    it, right after a ``caching permissions for `key``` line on the same thread; those lines
    are not traffic and are skipped. Cached decisions name only the session id, so the
    username seen earlier for that id is remembered.
    """

    def __init__(self) -> None:
        self._who: dict[str, str] = {}
        self._block: dict[str, tuple[str, set[tuple[str, str]]]] = {}

    def feed(self, line: str) -> AuditRecord | None:
        line = _ANSI_RE.sub("", line)
        if "access_control" not in line:
            for needle, why in _AUTH_FAIL:
                if needle in line:
                    return AuditRecord("auth_failed", "?", why)
            return None
        t = _THREAD_RE.search(line)
        thread = t.group(1) if t else "?"
        c = _CACHING_RE.search(line)
        if c is not None:
            self._block[thread] = (c.group("key"), set())
            return None
        m = _DECISION_RE.search(line)
        if m is None:
            return None
        zid = m.group("zid")
        w = _WHO_RE.search(line)
        if w is not None:
            self._who[zid] = w.group(1)
        blk = self._block.get(thread)
        kind = (m.group("msg"), m.group("flow"))
        if blk is not None:
            cached = "Using cached result" in line
            if not cached and m.group("key") == blk[0] and kind not in blk[1]:
                blk[1].add(kind)
                return None  # the cache being filled, not a message
            del self._block[thread]
        if not m.group("un"):
            return None
        return AuditRecord(
            "denied" if m.group("flow") == "ingress" else "filtered",
            self._who.get(zid, zid),
            m.group("msg"),
            m.group("key"),
        )


def classify_log_line(line: str) -> AuditRecord | None:
    """Classify one zenoh log line on its own (no caching context): see AclLogParser."""
    return AclLogParser().feed(line)


class RouterAudit:
    """Captures this process's zenoh log (zenoh-python logs to fd 1) and counts security
    events; other log lines pass through to the original stdout.

    Call :meth:`start` before the router session opens. With ``acl_trace`` every ACL decision
    is traced by zenoh (a few us per message: opt-in); authentication failures are always
    seen. Denials are written as JSON lines to ``audit_file`` (if given), the first of each
    kind is echoed to stderr, and :attr:`counts` keeps the totals.
    """

    def __init__(self, *, acl_trace: bool = True, audit_file: Path | None = None) -> None:
        import collections
        import threading

        self.acl_trace = acl_trace
        self.audit_file = audit_file
        self.counts: collections.Counter = collections.Counter()
        self._seen: set[tuple[str, str, str, str]] = set()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._orig_fd: int | None = None

    def start(self) -> None:
        import sys
        import threading

        import zenoh

        sys.stdout.flush()
        r, w = os.pipe()
        self._orig_fd = os.dup(1)
        os.dup2(w, 1)
        os.close(w)
        self._thread = threading.Thread(target=self._pump, args=(r,), daemon=True)
        self._thread.start()
        os.environ.pop("RUST_LOG", None)
        zenoh.init_log_from_env_or(AUDIT_LOG_FILTER if self.acl_trace else AUTH_LOG_FILTER)

    def _out(self, text: str, fd: int | None = None) -> None:
        assert self._orig_fd is not None
        try:
            os.write(self._orig_fd if fd is None else fd, text.encode(errors="replace"))
        except OSError:
            pass

    def _pump(self, fd: int) -> None:
        audit = open(self.audit_file, "a", encoding="utf-8") if self.audit_file else None  # noqa: SIM115
        try:
            with os.fdopen(fd, "r", encoding="utf-8", errors="replace") as f:
                parser = AclLogParser()
                for line in f:
                    rec = parser.feed(line)
                    if rec is None:
                        if not any(q in line for q in _QUIET):
                            self._out(line)
                        continue
                    k = (rec.kind, rec.who, rec.what, rec.key)
                    with self._lock:
                        self.counts[rec.kind] += 1
                        self.counts[f"{rec.kind}:{rec.who}"] += 1
                        first = k not in self._seen
                        self._seen.add(k)
                    if audit is not None and rec.kind != "filtered":
                        audit.write(json.dumps({"t_ns": _now_ns(), **rec.__dict__}) + "\n")
                        audit.flush()
                    if first and rec.kind != "filtered":
                        self._out(
                            f"security: {rec.kind.upper()} {rec.what}"
                            f"{' on ' + rec.key if rec.key else ''} from {rec.who}\n",
                            2,
                        )
        finally:
            if audit is not None:
                audit.close()

    def summary(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)


def _now_ns() -> int:
    import time

    return time.time_ns()
