"""``sma-supervisor security``: create a fleet's credentials/ACL/certificates, host a secured
router that logs every denied attempt, and show who may do what."""

from __future__ import annotations

import json
import re
import signal
import threading
import time
from pathlib import Path

import click

from contract.cli import fail
from supervisor.security import (
    RouterAudit,
    SecurityError,
    acl_rules,
    ensure_bundle,
    fleet_identities,
    identity,
    init_security,
    load_bundle,
    router_settings,
)


def parse_set_spec(spec: str) -> list[int]:
    """``"0-19,25"`` -> [0..19, 25]; raises click.BadParameter on anything else."""
    out: list[int] = []
    for part in spec.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if m is None:
            raise click.BadParameter(f"{part!r}: use ids and ranges like 0-19,25")
        lo = int(m.group(1))
        hi = int(m.group(2)) if m.group(2) else lo
        if hi < lo or hi > 999:
            raise click.BadParameter(f"{part!r}: range must be increasing and within 0..999")
        out.extend(range(lo, hi + 1))
    return sorted(set(out))


@click.group()
def security() -> None:
    """Zenoh authentication, access control and (optional) mTLS for a fleet.

    Every process gets its own identity (supervisor, agent-<id>, recorder, fleet-sim) and
    connects as a zenoh client of one router that authenticates it and enforces the ACL:
    only the supervisor may put setpoints and commands; each agent only its own telemetry.
    See docs/security.md for the threat model.
    """


@security.command("init")
@click.argument("fleet_or_name")
@click.option(
    "--out", "out_dir", required=True, type=click.Path(file_okay=False), help="Bundle dir."
)
@click.option("--sets", "sets_spec", help="Set ids when FLEET_OR_NAME is a name, e.g. 0-19.")
@click.option("--tls", is_flag=True, help="Also make a test CA and one certificate per identity.")
@click.option(
    "--host",
    "hosts",
    multiple=True,
    help="Address the router certificate is valid for (repeatable; default 127.0.0.1, localhost).",
)
@click.option("--force", is_flag=True, help="Overwrite an existing bundle in --out.")
@click.option("--json", "as_json", is_flag=True, help="Print what was written as JSON.")
def init_cmd(
    fleet_or_name: str,
    out_dir: str,
    sets_spec: str | None,
    tls: bool,
    hosts: tuple[str, ...],
    force: bool,
    as_json: bool,
) -> None:
    """Create passwords, the router's user dictionary and ACL (and with --tls certificates).

    FLEET_OR_NAME is a fleet file (fleet name and set ids are read from it) or a bare fleet
    name with --sets. Writes security.json, users.txt, acl.json, secrets/<identity>.pwd
    (mode 0600) and tls/ (ca.pem, router.pem, <identity>.pem/.key). For a test setup: the CA
    key stays next to the certificates.
    """
    p = Path(fleet_or_name)
    if p.suffix == ".toml" or p.exists():
        from supervisor.fleet_config import load_fleet
        from supervisor.tomlfile import ConfigFileError

        try:
            # the file may not name its bundle yet: init is how one makes it
            fc = load_fleet(p, undecided_ok=True)
        except ConfigFileError as e:
            fail(str(e))
        fleet, ids = fc.fleet, fc.set_ids
        # one identity per host process (sma-supervisor launch runs one host per device)
        host_sets = {h: [s.id for s in m] for h, m in fc.hosts().items()}
        if sets_spec:
            ids = parse_set_spec(sets_spec)
            host_sets = {h: [i for i in v if i in set(ids)] for h, v in host_sets.items()}
            host_sets = {h: v for h, v in host_sets.items() if v}
    else:
        if not sets_spec:
            fail("give --sets (e.g. --sets 0-19) with a bare fleet name, or a fleet file")
        fleet, ids = fleet_or_name, parse_set_spec(sets_spec)
        host_sets = {}
    existed = (Path(out_dir) / "security.json").exists()
    try:
        if force or not existed:
            b = init_security(
                fleet,
                ids,
                out_dir,
                tls=tls,
                hosts=hosts or ("127.0.0.1", "localhost"),
                force=force,
                host_sets=host_sets,
            )
            existed = False
        else:  # idempotent: the bundle already there, if it is this fleet's
            b = ensure_bundle(fleet, ids, out_dir, tls=tls, host_sets=host_sets)
            if tls and b.tls_dir is None:
                fail(f"{b.root}: the existing bundle has no TLS files: pass --force to regenerate")
    except (SecurityError, ValueError) as e:
        fail(str(e))
    info = {
        "fleet": b.fleet,
        "sets": b.set_ids,
        "dir": str(b.root),
        "identities": b.identities,
        "dictionary_file": str(b.dictionary_file),
        "acl_file": str(b.acl_file),
        "tls_dir": str(b.tls_dir) if b.tls_dir else None,
        "created": not existed,
    }
    if as_json:
        click.echo(json.dumps(info))
    else:
        click.echo(
            ("existing (unchanged) " if existed else "")
            + f"security bundle for fleet {b.fleet!r} ({len(b.set_ids)} sets, "
            f"{len(b.identities)} identities) in {b.root}"
            + (" with a test CA and certificates" if tls else "")
        )
        click.echo(f"router: sma-supervisor security router {b.root} --listen tcp/127.0.0.1:7447")


@security.command("router")
@click.argument("bundle_dir", type=click.Path(file_okay=False, exists=True))
@click.option("--listen", multiple=True, help="Endpoint(s), e.g. tcp/127.0.0.1:7447 or tls/...")
@click.option(
    "--audit/--no-audit",
    default=True,
    show_default=True,
    help="Trace every ACL decision to log denied attempts (a few us per message).",
)
@click.option("--audit-file", type=click.Path(dir_okay=False), help="Denials as JSON lines.")
@click.option("--duration-s", type=float, help="Stop after this long (tests).")
def router_cmd(
    bundle_dir: str, listen: tuple[str, ...], audit: bool, audit_file: str | None,
    duration_s: float | None,
) -> None:  # fmt: skip
    """Host the fleet's zenoh router with authentication and the ACL until Ctrl-C.

    Wrong passwords, unknown users, missing certificates and every message the ACL denies
    are reported on stderr (first of each kind) and counted; the totals print at exit.
    """
    import zenoh

    from contract.session import make_config

    try:
        b = load_bundle(bundle_dir)
    except SecurityError as e:
        fail(str(e))
    eps = list(listen) or ["tcp/127.0.0.1:7447"]
    if b.tls_dir is None and any(e.startswith("tls/") for e in eps):
        fail(f"{b.root} has no certificates: run `security init ... --tls` for tls/ endpoints")
    aud = RouterAudit(acl_trace=audit, audit_file=Path(audit_file) if audit_file else None)
    aud.start()
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    try:
        session = zenoh.open(make_config(router_settings(b, eps)))
    except Exception as e:
        fail(f"cannot start the secured router on {', '.join(eps)}: {e}")
    with session:
        click.echo(
            f"secured router for fleet {b.fleet!r} listening on {', '.join(eps)} "
            f"({len(b.identities)} identities, default deny)",
            err=True,
        )
        t_end = time.monotonic() + duration_s if duration_s else None
        while not stop.wait(0.2):
            if t_end is not None and time.monotonic() > t_end:
                break
    time.sleep(0.1)
    click.echo(json.dumps({"security_audit": aud.summary()}), err=True)


@security.command("show")
@click.argument("bundle_dir", type=click.Path(file_okay=False, exists=True))
@click.option("--json", "as_json", is_flag=True, help="The full ACL as JSON.")
def show_cmd(bundle_dir: str, as_json: bool) -> None:
    """Print every identity and what the router lets it send (ingress) and receive (egress)."""
    try:
        b = load_bundle(bundle_dir)
    except SecurityError as e:
        fail(str(e))
    if as_json:
        click.echo(b.acl_file.read_text(encoding="utf-8"))
        return
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"fleet {b.fleet}: access control (default deny)")
    for c in ("identity", "may send", "may receive"):
        t.add_column(c)
    for ident in fleet_identities(b.set_ids):
        rules = acl_rules(b.fleet, identity(ident.name))
        send = [f"{'/'.join(r['messages'])} {', '.join(r['key_exprs'])}" for r in rules
                if r["flows"] == ["ingress"]]  # fmt: skip
        recv = [f"{'/'.join(r['messages'])} {', '.join(r['key_exprs'])}" for r in rules
                if r["flows"] == ["egress"] and "-decl-" not in r["id"]]  # fmt: skip
        t.add_row(ident.name, "\n".join(send), "\n".join(recv))
    Console().print(t)
