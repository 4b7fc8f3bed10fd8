"""Access control: generated credentials and ACL, enforced by a real zenoh router.

The matrix tests run a router in process and real client sessions over loopback; the
spoofing test runs the secured router and a real ``sma-agent run`` as processes and checks
that the agent's voltage never moves while spoofers try, then that the legitimate supervisor
can move it (so the test can fail), and that every attempt shows up in the router's log.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import time
from pathlib import Path

import pytest
import zenoh
from click.testing import CliRunner
from conftest import free_port, wait_for

from contract import wire
from contract.session import ZenohSettings, make_config
from supervisor.security import (
    AclLogParser,
    SecurityError,
    access_control,
    classify_log_line,
    client_settings,
    fleet_identities,
    identity,
    init_security,
    load_bundle,
    router_settings,
)

FLEET = "sec"
HAS_OPENSSL = shutil.which("openssl") is not None


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    return init_security(FLEET, [0, 1, 2], tmp_path_factory.mktemp("sec") / "b")


@pytest.fixture(scope="module")
def tls_bundle(tmp_path_factory):
    if not HAS_OPENSSL:
        pytest.skip("openssl command not found: cannot make test certificates")
    return init_security(FLEET, [0, 1], tmp_path_factory.mktemp("sectls") / "b", tls=True)


def _open(settings: ZenohSettings) -> zenoh.Session:
    return zenoh.open(make_config(settings))


# --------------------------------------------------------------------------- generation


def test_identities_and_acl_shape():
    ids = [i.name for i in fleet_identities([2, 0, 1])]
    assert ids == ["supervisor", "agent-0", "agent-1", "agent-2", "recorder", "fleet-sim"]
    acl = access_control(FLEET, [0, 1])
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert len(acl["policies"]) == 5
    rule_ids = [r["id"] for r in acl["rules"]]
    assert len(rule_ids) == len(set(rule_ids))
    # agent-1's rules never name another set's keys; only the supervisor may put setpoints
    a1 = [r for r in acl["rules"] if r["id"].startswith("agent-1-")]
    for r in a1:
        for k in r["key_exprs"]:
            if r["id"] != "agent-1-decl-out":
                assert "/set/0/" not in k and "/set/*/" not in k, (r["id"], k)
    putters = {
        r["id"].split("-put-in")[0]
        for r in acl["rules"]
        if "put" in r["messages"] and r["flows"] == ["ingress"]
        and any(k.endswith("/setpoint") or k.endswith("/cmd") for k in r["key_exprs"])
    }  # fmt: skip
    assert putters == {"supervisor"}


@pytest.mark.parametrize("bad", ["agent-x", "admin", "agent-1000", "", 3, "agent--1"])
def test_bad_identity_rejected(bad):
    with pytest.raises(SecurityError):
        identity(bad)


@pytest.mark.parametrize("ids", [[], [-1], [1000], [True]])
def test_bad_set_ids_rejected(ids):
    with pytest.raises(SecurityError):
        fleet_identities(ids)


def test_bad_fleet_rejected(tmp_path):
    with pytest.raises(ValueError, match="invalid fleet name"):
        init_security("bad/fleet", [0], tmp_path / "x")


def test_bundle_files(bundle, tmp_path):
    b = load_bundle(bundle.root)
    assert b.identities == bundle.identities and b.set_ids == [0, 1, 2]
    lines = b.dictionary_file.read_text().split()
    assert len(lines) == len(b.identities)
    pw = {ln.split(":", 1)[0]: ln.split(":", 1)[1] for ln in lines}
    assert pw["agent-1"] == b.password("agent-1") and len(set(pw.values())) == len(pw)
    for f in [b.dictionary_file, *b.secrets_dir.iterdir()]:
        assert stat.S_IMODE(os.stat(f).st_mode) == 0o600, f
    with pytest.raises(SecurityError, match="exists"):
        init_security(FLEET, [0], bundle.root)
    (tmp_path / "security.json").write_text('{"schema": "other"}')
    with pytest.raises(SecurityError, match="schema"):
        load_bundle(tmp_path)
    with pytest.raises(SecurityError, match="not found"):
        load_bundle(tmp_path / "nothing")
    with pytest.raises(SecurityError, match="not in the bundle"):
        client_settings(b, "agent-7", ["tcp/127.0.0.1:1"])


Z = "643bafdf0e1afc611aa4986d1b7f16e2"
AC = "TRACE  rx-1 ThreadId(09) zenoh::net::routing::interceptor::access_control: "


def test_log_lines_classified():
    deny = (
        f"\x1b[2m2026\x1b[0m {AC}{Z} on Interface(lo)+Username(agent-1)+Transport(Tcp)+{Z} "
        "is unauthorized to Put (ingress) on sma/sec/set/0/setpoint"
    )
    r = classify_log_line(deny)
    assert (r.kind, r.who, r.what, r.key) == ("denied", "agent-1", "Put", "sma/sec/set/0/setpoint")
    r = classify_log_line(
        "DEBUG acc-0 ...accept: UsrPwd extension - Recv OpenSyn. Invalid password."
    )
    assert (r.kind, r.what) == ("auth_failed", "wrong password")
    assert (
        classify_log_line(f"{AC}{Z} on Username(x) is authorized to Put (ingress) on a/b") is None
    )


def test_cache_fill_is_not_traffic():
    """zenoh traces every message kind when it first caches a key: those are not attempts;
    the decision after the block (and cached decisions naming only the id) are."""
    p = AclLogParser()
    lines = [f"{AC}ACL (ingress): caching permissions for `sma/sec/set/0/cmd` ..."]
    for kind in ("Query", "Reply", "Put", "Delete", "Declare/Undeclare Queryable"):
        lines.append(
            f"{AC}{Z} on Username(agent-1) is unauthorized to {kind} (ingress) on sma/sec/set/0/cmd"
        )
    lines.append(
        f"{AC}{Z} on Username(agent-1) is unauthorized to Put (ingress) on sma/sec/set/0/cmd"
    )
    lines.append(
        f"{AC}Using cached result: {Z} is unauthorized to Put (ingress) on sma/sec/set/0/cmd"
    )
    recs = [r for r in map(p.feed, lines) if r is not None]
    assert [(r.kind, r.who, r.what) for r in recs] == [("denied", "agent-1", "Put")] * 2


# --------------------------------------------------------------------------- enforcement


class Net:
    """A secured router in process plus client sessions under chosen identities."""

    def __init__(self, b, proto: str = "tcp") -> None:
        self.b = b
        self.ep = f"{proto}/127.0.0.1:{free_port()}"
        self.router = _open(router_settings(b, [self.ep]))
        self.sessions: list[zenoh.Session] = []

    def client(self, name: str, **override) -> zenoh.Session:
        s = client_settings(self.b, name, [self.ep])
        for k, v in override.items():
            setattr(s, k, v)
        z = _open(s)
        self.sessions.append(z)
        return z

    def close(self) -> None:
        for s in self.sessions:
            s.close()
        self.router.close()


@pytest.fixture
def net(bundle):
    n = Net(bundle)
    try:
        yield n
    finally:
        n.close()


def test_acl_matrix(net):
    """Who may put what: delivered to a legitimate receiver only when the ACL allows it."""
    got: list[tuple[str, bytes]] = []
    a0 = net.client("agent-0")
    subs = [
        a0.declare_subscriber(f"sma/{FLEET}/set/0/{k}", lambda s: got.append(("a0", s)))
        for k in ("setpoint", "cmd", "daq/ai")
    ]
    sup = net.client("supervisor")
    subs.append(sup.declare_subscriber(wire.all_keys(FLEET), lambda s: got.append(("sup", s))))
    a1 = net.client("agent-1")
    rec = net.client("recorder")
    sim = net.client("fleet-sim")
    time.sleep(0.3)
    attempts = [
        # (who, session, key, allowed)
        ("supervisor", sup, wire.setpoint_key(FLEET, 0), True),
        ("supervisor", sup, wire.cmd_key(FLEET, 0), True),
        ("fleet-sim", sim, wire.daq_ai_key(FLEET, 0), True),
        ("agent-1", a1, wire.state_key(FLEET, 1), True),
        ("agent-1", a1, wire.setpoint_key(FLEET, 0), False),
        ("agent-1", a1, wire.cmd_key(FLEET, 0), False),
        ("agent-1", a1, wire.state_key(FLEET, 0), False),
        ("agent-1", a1, wire.daq_ai_key(FLEET, 0), False),
        ("recorder", rec, wire.setpoint_key(FLEET, 0), False),
        ("recorder", rec, wire.cmd_key(FLEET, 0), False),
        ("fleet-sim", sim, wire.setpoint_key(FLEET, 0), False),
        ("fleet-sim", sim, wire.cmd_key(FLEET, 0), False),
        ("agent-1", a1, wire.supervisor_event_key(FLEET), False),
    ]
    for who, s, key, _ in attempts:
        s.put(key, f"{who}|{key}".encode())
    wait_for(lambda: sum(1 for _, s in got if s.payload.to_bytes().startswith(b"agent-1")), 5,
             "agent-1's own state at the supervisor")  # fmt: skip
    time.sleep(0.3)  # anything still in flight would arrive now
    seen = {s.payload.to_bytes().decode() for _, s in got}
    for who, _, key, allowed in attempts:
        assert (f"{who}|{key}" in seen) is allowed, (who, key, allowed)
    assert len(subs) == 4


def test_spoofed_liveliness_and_model_denied(net):
    """agent-1 cannot impersonate the supervisor's token nor answer for set 0's model."""
    a0 = net.client("agent-0")
    sup = net.client("supervisor")
    a1 = net.client("agent-1")
    keep = [  # zenoh undeclares what is dropped: hold the references
        a1.liveliness().declare_token(wire.supervisor_alive_key(FLEET)),
        a1.liveliness().declare_token(wire.agent_alive_key(FLEET, 0)),
        a1.declare_queryable(wire.model_key(FLEET, 0), lambda q: q.reply(q.key_expr, b"forged")),
        a1.liveliness().declare_token(wire.agent_alive_key(FLEET, 1)),  # its own: allowed
    ]
    wait_for(
        lambda: [r for r in sup.liveliness().get(f"sma/{FLEET}/alive/**", timeout=1)],
        5,
        "agent-1's own token at the supervisor",
    )
    toks = {str(r.ok.key_expr) for r in sup.liveliness().get(f"sma/{FLEET}/alive/**", timeout=1)}
    assert toks == {wire.agent_alive_key(FLEET, 1)}
    sup_tok = list(a0.liveliness().get(wire.supervisor_alive_key(FLEET), timeout=1))
    assert sup_tok == []
    replies = list(sup.get(wire.model_key(FLEET, 0), timeout=1.0))
    assert not any(r.ok is not None and r.ok.payload.to_bytes() == b"forged" for r in replies)
    del keep


@pytest.mark.parametrize(
    "user,password", [("supervisor", "wrong"), ("agent-9", "x"), (None, None), ("agent-0", "")]
)
def test_wrong_credentials_refused(net, user, password):
    s = ZenohSettings(mode="client", connect=[net.ep], user=user, password=password)
    with pytest.raises(zenoh.ZError):
        _open(s).close()


def test_peer_without_credentials_gets_nothing_through(net):
    """A peer session opens even when its connect fails (zenoh peers tolerate that), but
    the router refuses its link, so nothing it publishes reaches an agent."""
    got = []
    a0 = net.client("agent-0")
    sub = a0.declare_subscriber(wire.setpoint_key(FLEET, 0), lambda s: got.append(s))
    with _open(ZenohSettings(mode="peer", connect=[net.ep])) as p:
        time.sleep(0.3)
        assert list(p.info.routers_zid()) == [] and list(p.info.peers_zid()) == []
        p.put(wire.setpoint_key(FLEET, 0), b"peer")
        time.sleep(0.3)
    assert got == []
    sub.undeclare()


@pytest.mark.skipif(not HAS_OPENSSL, reason="openssl command not found")
def test_mtls(tls_bundle):
    n = Net(tls_bundle, proto="tls")
    try:
        got = []
        a0 = n.client("agent-0")
        sub = a0.declare_subscriber(
            wire.setpoint_key(FLEET, 0), lambda s: got.append(s.payload.to_bytes())
        )
        sup = n.client("supervisor")
        # no client certificate: refused at the TLS handshake
        with pytest.raises(zenoh.ZError):
            n.client("supervisor", cert=None, key=None)
        # supervisor's password with agent-1's certificate: connects, but no ACL subject
        # matches both, so nothing it sends gets through
        mixed = n.client(
            "supervisor",
            cert=str(tls_bundle.tls_dir / "agent-1.pem"),
            key=str(tls_bundle.tls_dir / "agent-1.key"),
        )
        time.sleep(0.3)
        mixed.put(wire.setpoint_key(FLEET, 0), b"mixed")
        sup.put(wire.setpoint_key(FLEET, 0), b"legit")
        wait_for(lambda: b"legit" in got, 5, "the legitimate setpoint over mTLS")
        time.sleep(0.3)
        assert got == [b"legit"]
        sub.undeclare()
        # plain tcp to a tls endpoint does not connect
        with pytest.raises(zenoh.ZError):
            _open(client_settings(tls_bundle, "supervisor", [n.ep.replace("tls/", "tcp/")]))
    finally:
        n.close()


# --------------------------------------------------------------------------- CLI


def test_cli_init_and_show(tmp_path):
    from supervisor.cli_security import security

    r = CliRunner()
    out = r.invoke(
        security, ["init", "cli", "--sets", "0-3,7", "--out", str(tmp_path / "b"), "--json"]
    )
    assert out.exit_code == 0, out.output
    info = json.loads(out.output)
    assert info["sets"] == [0, 1, 2, 3, 7] and "agent-7" in info["identities"]
    # idempotent: the bundle already there serves these sets, so it is kept unchanged
    pw = (tmp_path / "b" / "secrets" / "supervisor.pwd").read_text()
    again = r.invoke(security, ["init", "cli", "--sets", "0", "--out", str(tmp_path / "b")])
    assert again.exit_code == 0 and "existing (unchanged)" in again.output, again.output
    assert (tmp_path / "b" / "secrets" / "supervisor.pwd").read_text() == pw
    # a bundle that does not cover the sets (or another fleet) is an error naming both
    more = r.invoke(security, ["init", "cli", "--sets", "0-9", "--out", str(tmp_path / "b")])
    assert more.exit_code != 0 and "regenerate" in more.output and "Traceback" not in more.output
    bad = r.invoke(security, ["init", "cli", "--sets", "3-1", "--out", str(tmp_path / "c")])
    assert bad.exit_code != 0 and "range" in bad.output
    nos = r.invoke(security, ["init", "cli", "--out", str(tmp_path / "d")])
    assert nos.exit_code != 0 and "--sets" in nos.output
    show = r.invoke(security, ["show", str(tmp_path / "b"), "--json"])
    assert show.exit_code == 0 and json.loads(show.output)["default_permission"] == "deny"


def test_cli_init_from_fleet_file(tmp_path):
    from supervisor.cli_security import security

    fleet = tmp_path / "f.toml"
    fleet.write_text('fleet = "ff"\n[[set]]\nid = 4\n[[set]]\nid = 9\n')
    out = CliRunner().invoke(security, ["init", str(fleet), "--out", str(tmp_path / "b"), "--json"])
    assert out.exit_code == 0, out.output
    assert json.loads(out.output)["sets"] == [4, 9]
    broken = tmp_path / "g.toml"
    broken.write_text('fleet = "bad name"\n[[set]]\nid = 1\n')
    out = CliRunner().invoke(security, ["init", str(broken), "--out", str(tmp_path / "c")])
    assert out.exit_code != 0 and "g.toml" in out.output and "Traceback" not in out.output


# --------------------------------------------------------------------------- real agent


def _agent_file(tmp: Path, b, ep: str) -> Path:
    p = tmp / "agent0.toml"
    p.write_text(
        f'fleet = "{FLEET}"\nset_id = 0\ncontroller = "pi"\n'
        f'[daq]\nbackend = "sim"\n'
        f'[zenoh]\nmode = "client"\nconnect = ["{ep}"]\nuser = "agent-0"\n'
        f'password = "{b.password("agent-0")}"\n'
    )
    return p


def _secured_router(procs, bundle, tmp_path, ep: str):
    """``sma-supervisor security router`` on ``ep`` with its audit file, once it listens."""
    audit = tmp_path / "audit.jsonl"
    router = procs.start(
        "sma-supervisor", "security", "router", str(bundle.root), "--listen", ep,
        "--audit-file", str(audit), name="router",
    )  # fmt: skip
    wait_for(lambda: "listening" in procs.log(router), 30, "secured router up")
    return router, audit


@pytest.mark.slow
@pytest.mark.processes
def test_spoofers_cannot_move_a_real_agent(bundle, procs, tmp_path):
    from supervisor.client import SupervisorClient

    ep = f"tcp/127.0.0.1:{free_port()}"
    router, audit = _secured_router(procs, bundle, tmp_path, ep)
    agent = procs.start("sma-agent", "run", "--config", str(_agent_file(tmp_path, bundle, ep)),
                        name="agent")  # fmt: skip
    states: list[wire.State] = []
    acks: list[wire.Event] = []
    with SupervisorClient(FLEET, [0], client_settings(bundle, "supervisor", [ep])) as sup:
        sub_state = sup.session.declare_subscriber(
            wire.state_key(FLEET, 0),
            lambda s: states.append(wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())),
        )
        sub_event = sup.session.declare_subscriber(
            wire.event_key(FLEET, 0),
            lambda s: acks.append(wire.decode_for_key(str(s.key_expr), s.payload.to_bytes())),
        )
        wait_for(lambda: len(states) > 20, 60, f"agent state ({procs.log(agent)[-500:]})")

        # spoofers: valid identities without the right, wrong password, no credentials
        spoof_seq = 10**15

        def spoof_msgs(seq):
            return [
                (wire.cmd_key(FLEET, 0), wire.Command(fleet=FLEET, set_id=0, seq=seq,
                 t_ns=time.time_ns(), cmd="arm")),
                (wire.setpoint_key(FLEET, 0), wire.Setpoint(fleet=FLEET, set_id=0, seq=seq,
                 t_ns=time.time_ns(), tension_n=10.0)),
            ]  # fmt: skip

        for name in ("agent-1", "recorder", "fleet-sim"):
            with _open(client_settings(bundle, name, [ep])) as z:
                for k in range(20):
                    for key, msg in spoof_msgs(spoof_seq + k):
                        z.put(key, wire.encode(msg))
                    time.sleep(0.05)
            spoof_seq += 100
        for user, pw in (("supervisor", "guess"), (None, None)):
            with pytest.raises(zenoh.ZError):
                _open(ZenohSettings(mode="client", connect=[ep], user=user, password=pw))
        n0 = len(states)
        time.sleep(1.0)
        after = states[n0 - 20 :]
        assert len(states) > n0 + 20
        assert all(s.voltage_v == 0.0 and s.mode != "active" for s in after), after[-1]
        assert not any(e.kind in ("ack", "nack") for e in acks), acks

        # the legitimate supervisor can arm and move it: the check above could fail
        seq = sup.command(0, "arm")
        wait_for(lambda: any(e.kind == "ack" and e.detail.get("seq") == seq for e in acks), 10,
                 "ack of the supervisor's arm")  # fmt: skip
        t_end = time.monotonic() + 10
        while time.monotonic() < t_end and not (states and states[-1].voltage_v > 0.5):
            sup.send_setpoint(0, 8.0)
            time.sleep(0.05)
        assert states[-1].voltage_v > 0.5 and states[-1].mode == "active"
        sup.command(0, "disarm")
        time.sleep(0.3)
        sub_state.undeclare()
        sub_event.undeclare()
    procs.stop(agent)
    procs.stop(router)
    log = procs.log(router)
    assert "DENIED Put on sma/sec/set/0/cmd from agent-1" in log, log[-2000:]
    assert "DENIED Put on sma/sec/set/0/setpoint from recorder" in log
    assert "DENIED Put on sma/sec/set/0/setpoint from fleet-sim" in log
    assert "AUTH_FAILED wrong password" in log and "AUTH_FAILED no credentials" in log
    summary = json.loads(log[log.rindex('{"security_audit"') :].splitlines()[0])["security_audit"]
    assert summary["denied:agent-1"] >= 40 and summary["auth_failed"] >= 2
    rec = [json.loads(x) for x in audit.read_text().splitlines()]
    assert any(r["who"] == "agent-1" and r["key"].endswith("/set/0/cmd") for r in rec)


def test_init_on_a_fleet_file_that_names_its_bundle_is_idempotent(tmp_path):
    """Issue 16: `security init` failed on a fleet file that already names its bundle. Now
    the bundle is generated on first use (loading the fleet) and init keeps it."""
    from click.testing import CliRunner

    from supervisor.cli_security import security
    from supervisor.fleet_config import load_fleet

    ff = tmp_path / "fleet.toml"
    ff.write_text(
        'fleet = "named"\n[zenoh]\nconnect = ["tcp/127.0.0.1:7447"]\nsecurity = "sec"\n'
        + "".join(f"[[set]]\nid = {i}\n" for i in range(3))
    )
    r = CliRunner()
    for _ in range(2):
        out = r.invoke(security, ["init", str(ff), "--out", str(tmp_path / "sec"), "--json"])
        assert out.exit_code == 0, out.output
    b = load_fleet(ff).zenoh.bundle()
    assert b.set_ids == [0, 1, 2] and "agent-2" in b.identities
    assert (b.secrets_dir / "agent-2.pwd").stat().st_mode & 0o777 == 0o600


def test_auth_failure_audit_names_user_and_address():
    """Issue 16: audit lines for authentication failures said `from ?`. The handshake trace
    of the same accept thread names the remote address and carries the usrpwd user."""
    from supervisor.security import AclLogParser

    user = b"supervisor"
    ext = [0x42, 0x2C, len(user), *user, 0x20, *range(32)]
    hexes = ", ".join(f"{b:x}" for b in ext)
    opensyn = (
        "2026-12-18T12:58:59.8Z TRACE acc-0 ThreadId(05) zenoh_transport::unicast::"
        "establishment::accept: Establishment Accept OpenSyn: tcp/127.0.0.1:7447 => "
        "tcp/127.0.0.1:43018. Received: TransportMessage { body: OpenSyn(OpenSyn { ext_auth: "
        f'Some(ZExtZBuf {{ Id: 3, Mandatory: false, Encoding: "ZBuf", Value: ZBuf {{ slices: '
        f"[[{hexes}]] }} }}) }}) }}\n"
    )
    fail = (
        "2026-12-18T12:58:59.9Z DEBUG acc-0 ThreadId(05) zenoh_transport::unicast::"
        "establishment::accept: UsrPwd extension - Recv OpenSyn. Invalid password. at x.rs:1\n"
    )
    p = AclLogParser()
    assert p.feed(opensyn) is None
    rec = p.feed(fail)
    assert rec is not None and rec.kind == "auth_failed" and rec.what == "wrong password"
    assert rec.who == "supervisor at tcp/127.0.0.1:43018"
    # without a handshake line first (another thread), it still reports, naming nobody
    assert AclLogParser().feed(fail).who == "?"


# two lines of a real secured router's log (zenoh 1.10, AUDIT_LOG_FILTER): the accept trace's
# new link, which names the session id and the link's remote address (dst; src is the
# router's own endpoint), then an ACL denial that names only the session id and the user
_NEWLINK = (
    "2026-12-18T13:37:20.307809Z DEBUG acc-0 ThreadId(05) zenoh_transport::unicast::"
    "establishment::accept: New transport link accepted from e091b47fe1d81a2f49bb1a417251f13d"
    " to b6ed9cbdef0afff0fb964fddd2d21a41: TransportLinkUnicast { link: Link { src: "
    "tcp/127.0.0.1:57953, dst: tcp/127.0.0.1:51588, mtu: 49152, is_reliable: true, "
    "is_streamed: true }, config: TransportLinkUnicastConfig { direction: Inbound, batch: "
    "BatchConfig { mtu: 49152, is_streamed: true, is_compression: false }, priorities: None, "
    "reliability: None } } \n"
)
_DENIAL = (
    "2026-12-18T13:37:20.608960Z TRACE  rx-0 ThreadId(08) zenoh::net::routing::interceptor::"
    "access_control: e091b47fe1d81a2f49bb1a417251f13d on Interface(lo)+Username(agent-1)+"
    "Transport(Tcp)+e091b47fe1d81a2f49bb1a417251f13d is unauthorized to Put (ingress) on "
    "sma/cap/set/0/cmd\n"
)


def test_denial_names_user_and_address_from_the_link_line():
    """Issue 16: an ACL denial named the user, not the address. The denial's session id is
    the one of the accept trace's new-link line, which names the remote address."""
    p = AclLogParser()
    assert p.feed(_NEWLINK) is None
    rec = p.feed(_DENIAL)
    assert (rec.kind, rec.who, rec.key) == ("denied", "agent-1", "sma/cap/set/0/cmd")
    assert rec.addr == "tcp/127.0.0.1:51588"  # the client's side, not the router's :57953
    # a denial whose link was not seen still reports the user, with no address
    assert AclLogParser().feed(_DENIAL).addr == ""
    # another session's link does not lend it its address
    other = _NEWLINK.replace("e091b47fe1d81a2f49bb1a417251f13d", "ab" * 16)
    p = AclLogParser()
    p.feed(other)
    assert p.feed(_DENIAL).addr == ""


@pytest.mark.processes
def test_real_router_audit_names_the_denied_client_address(bundle, procs, tmp_path):
    """A real secured router (`sma-supervisor security router --audit-file`): agent-1 puts on
    set 0's cmd key; the audit line and the JSON record name agent-1 and the client's own
    TCP address (read from this process's socket table)."""
    import psutil

    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router, audit = _secured_router(procs, bundle, tmp_path, ep)
    with zenoh.open(make_config(client_settings(bundle, "agent-1", [ep]))) as s:
        mine = {
            f"tcp/{c.laddr.ip}:{c.laddr.port}"
            for c in psutil.Process().net_connections("tcp")
            if c.raddr and c.raddr.port == port
        }
        assert mine, "no TCP connection of this process to the router"
        key = wire.cmd_key(FLEET, 0)
        for _ in range(5):
            s.put(key, b"forged")
            time.sleep(0.05)
        wait_for(lambda: audit.exists() and audit.read_text().strip(), 10, "an audit record")
    procs.stop(router)
    rec = [json.loads(x) for x in audit.read_text().splitlines()]
    hits = [r for r in rec if r["kind"] == "denied" and r["key"] == key]
    assert hits and all(r["who"] == "agent-1" for r in hits), rec
    assert {r["addr"] for r in hits} <= mine and all(r["addr"] for r in hits), (hits, mine)
    addr = hits[0]["addr"]
    assert f"DENIED Put on {key} from agent-1 at {addr}" in procs.log(router)
