"""Access control for a fleet: zenoh user/password identities, router ACL rules, optional mTLS.

One identity per process role: ``supervisor``, ``agent-<id>`` per set, ``recorder`` and
``fleet-sim``. The router authenticates every session with ``transport/auth/usrpwd`` (a
dictionary file) and filters every message with ``access_control`` (default deny):

- ``supervisor`` may put setpoints, commands and supervisor events, hold its liveliness token,
  subscribe to the whole fleet and query models;
- ``agent-<id>`` may put only its own state, event and daq/ao, reply on its own model key, hold
  only its own liveliness token, and receive only its own setpoint, cmd and daq/ai;
- ``recorder`` may only subscribe (and query models, a read);
- ``fleet-sim`` (the simulated hardware) may put daq/ai, membrane/state, membrane/sense and
  its own events (sim/event: refused output commands) and receive daq/ao.

Every session must be a zenoh *client* of the router: peers would open direct links to each
other that no router ACL filters (see docs/security.md). :func:`init_security` writes the
bundle a test setup needs; :func:`router_settings` / :func:`client_settings` turn it into
:class:`~contract.session.ZenohSettings`. What a fleet process needs to *join* under its
identity (identities, reading a bundle, client settings) is in :mod:`contract.credentials`
(sim and logs use it too) and re-exported here.
"""

from __future__ import annotations

import json
import os
import re
import secrets
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from contract import wire
from contract.credentials import (  # noqa: F401  (re-exported: the supervisor's security API)
    BUNDLE_SCHEMA,
    INSECURE_WARNING,
    ROLES,
    Identity,
    SecurityBundle,
    SecurityError,
    agent_identity,
    client_settings,
    fleet_identities,
    host_identities,
    host_identity,
    identity,
    insecure_warning,
    load_bundle,
    tool_settings,
)
from contract.session import ZenohSettings

# zenoh 1.10 ACL message kinds (config key access_control/rules/*/messages)
DECLARATIONS = (
    "declare_subscriber",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)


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
                    wire.all_host_setpoint_keys(fleet),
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
    elif ident.role == "host":
        # the union of its sets' agent rules, plus its device's batched DAQ keys and its
        # batched setpoints: a host may publish only its own sets' keys
        host = ident.name[len("host-") :]
        for i in ident.set_ids:
            rules += [
                {**r, "id": f"{n}-{r['id']}"}
                for r in acl_rules(fleet, Identity(agent_identity(i), "agent", i))
                if not r["id"].endswith("-decl-out")
            ]
        rules += [
            _rule(f"{n}-dev-put-in", "ingress", ["put"], [wire.device_ao_key(fleet, host)]),
            _rule(
                f"{n}-dev-sub-in",
                "ingress",
                ["declare_subscriber"],
                [wire.device_ai_key(fleet, host), wire.host_setpoints_key(fleet, host)],
            ),
            _rule(
                f"{n}-dev-data-out",
                "egress",
                ["put"],
                [wire.device_ai_key(fleet, host), wire.host_setpoints_key(fleet, host)],
            ),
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
                    f"{wire.fleet_prefix(fleet)}/device/*/daq/ai",
                    wire.membrane_state_key(fleet),
                    wire.membrane_sense_key(fleet),
                    wire.sim_event_key(fleet),
                ],
            ),
            _rule(
                f"{n}-sub-in",
                "ingress",
                ["declare_subscriber"],
                [wire.all_daq_ao_keys(fleet), wire.all_device_ao_keys(fleet)],
            ),
            _rule(
                f"{n}-data-out",
                "egress",
                ["put"],
                [wire.all_daq_ao_keys(fleet), wire.all_device_ao_keys(fleet)],
            ),
        ]
    else:  # pragma: no cover - Identity is only built by this module
        raise SecurityError(f"unknown role {ident.role!r}")
    return rules


def access_control(
    fleet: str,
    set_ids: Iterable[int],
    *,
    tls: bool = False,
    hosts: Mapping[str, Iterable[int]] | None = None,
) -> dict[str, Any]:
    """The router's ``access_control`` config: default deny, one policy per identity.

    With ``tls`` a subject must match both the username and the certificate common name.
    """
    wire.check_fleet(fleet)
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for ident in [*fleet_identities(set_ids), *host_identities(hosts)]:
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
    host_sets: Mapping[str, Iterable[int]] | None = None,
) -> SecurityBundle:
    """Create passwords, the router's dictionary and ACL, and (``tls``) a CA + certificates.

    ``hosts`` go into the router certificate's subject alternative names (the addresses
    clients connect to). Refuses to overwrite an existing bundle unless ``force``.
    """
    wire.check_fleet(fleet)
    ids = sorted(set(set_ids))
    host_sets = {h: sorted(int(i) for i in v) for h, v in (host_sets or {}).items()}
    for h, v in host_sets.items():
        if not set(v) <= set(ids):
            raise SecurityError(f"host {h}: sets {sorted(set(v) - set(ids))} are not in the fleet")
    idents = [*fleet_identities(ids), *host_identities(host_sets)]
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
    acl = access_control(fleet, ids, tls=tls, hosts=host_sets)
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
                "host_sets": host_sets,
                "tls": tls,
                "hosts": list(hosts) if tls else [],
            },
            indent=2,
        )
        + "\n",
        encoding="utf-8",
    )
    return bundle


def ensure_bundle(
    fleet: str,
    set_ids: Iterable[int],
    out_dir: str | Path,
    *,
    tls: bool = False,
    host_sets: Mapping[str, Iterable[int]] | None = None,
) -> SecurityBundle:
    """The bundle in ``out_dir``, created on first use (idempotent): an existing bundle for
    the same fleet that covers these sets and hosts is returned unchanged; one for another
    fleet, other sets or without one of the hosts is an error naming both (regenerate it
    with ``security init --force``)."""
    root = Path(out_dir).resolve()
    ids = sorted(set(set_ids))
    if not (root / "security.json").exists():
        return init_security(fleet, ids, root, tls=tls, host_sets=host_sets)
    b = load_bundle(root)
    want_hosts = {host_identity(h) for h in (host_sets or {})}
    missing = sorted(want_hosts - set(b.identities))
    if b.fleet != fleet or not set(ids) <= set(b.set_ids) or missing:
        raise SecurityError(
            f"{root}: bundle is for fleet {b.fleet!r} sets {b.set_ids}, not {fleet!r} sets "
            f"{ids}{' with hosts ' + ', '.join(missing) if missing else ''} (regenerate "
            "with `sma-supervisor security init --force`)"
        )
    return b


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


# accept=trace: the handshake lines (a few per connection, not per message) name the
# remote address and carry the user name of the usrpwd extension, so an authentication
# failure can say who tried and from where
AUDIT_LOG_FILTER = (
    "warn,zenoh::net::routing::interceptor::access_control=trace,"
    "zenoh_transport::unicast::establishment::accept=trace"
)
AUTH_LOG_FILTER = "warn,zenoh_transport::unicast::establishment::accept=trace"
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
_QUIET = ("access_control", "New transport link", "establishment::accept")
_OPENSYN_RE = re.compile(r"Establishment Accept OpenSyn: \S+ => (?P<addr>\S+?)\.? Received")
# "New transport link accepted from <remote zid> to <router zid>: TransportLinkUnicast { link:
# Link { src: <router endpoint>, dst: <remote address>, ..." (the router's side is src)
_NEWLINK_RE = re.compile(
    r"New transport link accepted from (?P<zid>[0-9a-f]{8,32}) to \S+ .*?"
    r"\bdst: (?P<addr>[^,\s]+)"
)
_HEX_RE = re.compile(r"ext_auth: Some\(ZExtZBuf \{[^}]*slices: \[\[(?P<hex>[0-9a-f, ]+)\]")


def _usrpwd_user(line: str) -> str | None:
    """The user name inside a logged usrpwd OpenSyn extension (a length-prefixed string
    followed by the 32-byte HMAC), or None."""
    m = _HEX_RE.search(line)
    if m is None:
        return None
    try:
        b = bytes(int(x, 16) for x in m.group("hex").replace(" ", "").split(",") if x)
    except ValueError:
        return None
    for i in range(len(b) - 1):
        n = b[i]
        name = b[i + 1 : i + 1 + n]
        if 1 <= n <= 64 and len(name) == n and i + 1 + n < len(b) and b[i + 1 + n] == 32:
            try:
                text = name.decode("ascii")
            except UnicodeDecodeError:
                continue
            if re.fullmatch(r"[A-Za-z0-9_.@-]+", text):
                return text
    return None


@dataclass
class AuditRecord:
    """One security-relevant line of the router log, classified."""

    kind: str  # "denied" (ingress ACL), "filtered" (egress ACL), "auth_failed"
    who: str
    what: str
    key: str = ""
    addr: str = ""  # the remote address of the session's link ("" when not seen)


class AclLogParser:
    """Turns zenoh's access-control trace into real decisions.

    When zenoh first sees a key expression it evaluates (and traces) every message kind for
    it, right after a ``caching permissions for `key``` line on the same thread; those lines
    are not traffic and are skipped. Cached decisions name only the session id, so the
    username seen earlier for that id is remembered. A decision names the session id, and
    the accept trace's ``New transport link accepted from <id>`` line names the link's remote
    address for that id, so a denial names the user and the address.
    """

    def __init__(self) -> None:
        self._who: dict[str, str] = {}
        self._block: dict[str, tuple[str, set[tuple[str, str]]]] = {}
        self._hello: dict[str, str] = {}  # thread -> "user at address" of its handshake
        self._addr: dict[str, str] = {}  # session id -> remote address of its latest link

    def feed(self, line: str) -> AuditRecord | None:
        line = _ANSI_RE.sub("", line)
        t = _THREAD_RE.search(line)
        thread = t.group(1) if t else "?"
        if "access_control" not in line:
            n = _NEWLINK_RE.search(line)
            if n is not None:
                self._addr[n.group("zid")] = n.group("addr")
                return None
            o = _OPENSYN_RE.search(line)
            if o is not None:
                self._hello[thread] = f"{_usrpwd_user(line) or '(no user)'} at {o.group('addr')}"
                return None
            for needle, why in _AUTH_FAIL:
                if needle in line:
                    who = self._hello.pop(thread, "?")
                    addr = who.split(" at ", 1)[1] if " at " in who else ""
                    return AuditRecord("auth_failed", who, why, addr=addr)
            return None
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
            self._addr.get(zid, ""),
        )


def classify_log_line(line: str) -> AuditRecord | None:
    """Classify one zenoh log line on its own (no caching context): see AclLogParser."""
    return AclLogParser().feed(line)


AUDIT_REPEAT_S = 1.0  # repeated denials: one line with their count per this many seconds


class RouterAudit:
    """Captures this process's zenoh log (zenoh-python logs to fd 1) and counts security
    events; other log lines pass through to the original stdout.

    Call :meth:`start` before the router session opens. With ``acl_trace`` every ACL decision
    is traced by zenoh (a few us per message: opt-in); authentication failures are always
    seen. Denials are written as JSON lines to ``audit_file`` (if given: the first of each
    kind, identity, key and address at once, its repeats as one line with their ``count``
    every ``AUDIT_REPEAT_S``), the first of each kind is echoed to stderr, and
    :attr:`counts` keeps the totals.
    """

    def __init__(self, *, acl_trace: bool = True, audit_file: Path | None = None) -> None:
        import collections
        import threading

        self.acl_trace = acl_trace
        self.audit_file = audit_file
        self.counts: collections.Counter = collections.Counter()
        self._seen: set[tuple[str, str, str, str, str]] = set()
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
        # repeats of a denial already written (same kind, identity, action, key, address) are
        # counted and written as one line with their count at most every AUDIT_REPEAT_S: one
        # JSON line and flush per denied message cost the router about half a core at 10 kHz
        pending: dict[tuple[str, str, str, str, str], list] = {}
        done = threading.Event()

        def write_pending() -> None:
            with self._lock:
                items = list(pending.values())
                pending.clear()
            if items and audit is not None:
                for rec, n in items:
                    audit.write(json.dumps({"t_ns": _now_ns(), **rec.__dict__, "count": n}) + "\n")
                audit.flush()

        def repeat_writer() -> None:
            while not done.wait(AUDIT_REPEAT_S):
                write_pending()

        if audit is not None:
            threading.Thread(target=repeat_writer, daemon=True).start()
        try:
            with os.fdopen(fd, "r", encoding="utf-8", errors="replace") as f:
                parser = AclLogParser()
                for line in f:
                    rec = parser.feed(line)
                    if rec is None:
                        if not any(q in line for q in _QUIET):
                            self._out(line)
                        continue
                    k = (rec.kind, rec.who, rec.what, rec.key, rec.addr)
                    with self._lock:
                        self.counts[rec.kind] += 1
                        self.counts[f"{rec.kind}:{rec.who}"] += 1
                        first = k not in self._seen
                        self._seen.add(k)
                        if not first and audit is not None and rec.kind != "filtered":
                            p = pending.get(k)
                            if p is None:
                                pending[k] = [rec, 1]
                            else:
                                p[1] += 1
                    if first and audit is not None and rec.kind != "filtered":
                        audit.write(
                            json.dumps({"t_ns": _now_ns(), **rec.__dict__, "count": 1}) + "\n"
                        )
                        audit.flush()
                    if first and rec.kind != "filtered":
                        at = f" at {rec.addr}" if rec.addr and rec.kind != "auth_failed" else ""
                        self._out(
                            f"security: {rec.kind.upper()} {rec.what}"
                            f"{' on ' + rec.key if rec.key else ''} from {rec.who}{at}\n",
                            2,
                        )
        finally:
            done.set()
            if audit is not None:
                write_pending()
                audit.close()

    def summary(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)


def _now_ns() -> int:
    import time

    return time.time_ns()
