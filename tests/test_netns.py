"""More than one machine: hosts made of network namespaces joined by veth links.

hub: the main router, the supervisor (``sma-supervisor run --arm``) and an observer;
h1, h2: a local router (connected to the hub's), two agents each and a local observer.
Setpoints flow hub -> h1/h2; then h1's link is cut: its agents reach 0 V (seen by h1's own
observer), the supervisor reports them lost; the link returns and they rejoin. The
namespaces are deleted even when the test fails; without root or ``ip`` the test skips.
"""

from __future__ import annotations

import os
import sys
import time

import pytest
from conftest import BIN, REPO, free_port
from fleet_helpers import wait, write_fleet, write_plan
from netns_helpers import Hosts, NetnsUnavailable, read_jsonl

pytestmark = [pytest.mark.slow, pytest.mark.processes, pytest.mark.netns]
FLEET = "nn"
HOST_SETS = {1: [0, 1], 2: [2, 3]}
PY = sys.executable
HELPER = str(REPO / "tests" / "netns_helpers.py")


@pytest.fixture
def hosts():
    try:
        h = Hosts(f"t{os.getpid() % 100000}", 2)
    except NetnsUnavailable as e:
        pytest.skip(f"network namespaces unavailable: {e}")
    try:
        yield h
    finally:
        h.destroy()


@pytest.mark.parametrize("layout", ["agents", "hosts"])
def test_two_agent_hosts_link_cut_and_rejoin(hosts, procs, tmp_path, layout):
    """``agents``: one ``sma-agent run`` per set; ``hosts``: one ``sma-agent host`` per
    machine running both of its sets (batched setpoints from the supervisor)."""
    port = free_port()
    hub_eps = [f"tcp/{hosts.hub_addr(k)}:{port}" for k in HOST_SETS]
    ids = [i for v in HOST_SETS.values() for i in v]
    host_of = {i: f"h{k}" for k, v in HOST_SETS.items() for i in v}
    ff = write_fleet(tmp_path / "fleet.toml", FLEET, ids, hub_eps[:1], host_of=host_of)
    plan = write_plan(tmp_path / "plan.toml", len(ids))
    ns = hosts.exec_argv
    listen = [x for e in hub_eps for x in ("--listen", e)]
    hub_router = procs.start(*ns(hosts.hub, PY, HELPER, "router", *listen), name="hub-router")
    wait(lambda: "listening" in procs.log(hub_router), 30, "hub router up")
    local = f"tcp/127.0.0.1:{free_port()}"
    obs = {}
    for k, sets in HOST_SETS.items():
        h = hosts.hosts[k - 1]
        r = procs.start(*ns(h, PY, HELPER, "router", "--listen", local, "--connect",
                            hub_eps[k - 1]), name=f"h{k}-router")  # fmt: skip
        wait(lambda r=r: "listening" in procs.log(r), 30, f"h{k} router up")
        obs[k] = procs.start(*ns(h, PY, HELPER, "observe", "--fleet", FLEET, "--connect", local),
                             name=f"h{k}-observer")  # fmt: skip
        if layout == "hosts":
            sid_args = [x for i in sets for x in ("--set-id", str(i))]
            procs.start(*ns(h, str(BIN / "sma-agent"), "host", "--name", f"h{k}", "--config",
                            str(ff), *sid_args, "--connect", local), name=f"host{k}")  # fmt: skip
        for i in sets if layout == "agents" else ():
            procs.start(*ns(h, str(BIN / "sma-agent"), "run", "--config", str(ff), "--set-id",
                            str(i), "--connect", local), name=f"agent{i}")  # fmt: skip
    hub_obs = procs.start(*ns(hosts.hub, PY, HELPER, "observe", "--fleet", FLEET, "--connect",
                              hub_eps[0]), name="hub-observer")  # fmt: skip
    sup = procs.start(*ns(hosts.hub, str(BIN / "sma-supervisor"), "run", str(plan), "--fleet",
                          str(ff), "--arm", "--no-live", "--keep-armed"), name="supervisor")  # fmt: skip

    def states(p, since=0.0):
        return [d for d in read_jsonl(p.log_path) if "set" in d and d["t"] >= since]

    def tracking(p, sets, since=0.0):
        last = {}
        for d in states(p, since):
            last[d["set"]] = d
        return all(i in last and last[i]["mode"] == "active" and last[i]["v"] > 0.5 for i in sets)

    # setpoints flow from the hub to both hosts: every set tracks, seen at the hub
    wait(lambda: tracking(hub_obs, ids), 120, f"all sets tracking ({procs.log(sup)[-600:]})")
    n_sup = len(procs.log(sup))
    t_cut = time.monotonic()
    hosts.link(1, up=False)

    # h1's own observer sees its agents at 0 V
    def zero_after(p, sid, t0):
        for d in states(p, t0):
            if d["set"] == sid and d["v"] == 0.0:
                return d["t"] - t0
        return None

    wait(lambda: all(zero_after(obs[1], i, t_cut) is not None for i in HOST_SETS[1]), 10,
         "h1's agents at 0 V")  # fmt: skip
    zero_s = {i: round(zero_after(obs[1], i, t_cut), 3) for i in HOST_SETS[1]}
    # ...and stay there while cut
    time.sleep(1.0)
    for i in HOST_SETS[1]:
        after = [d for d in states(obs[1], t_cut + zero_s[i]) if d["set"] == i]
        assert after and all(d["v"] == 0.0 for d in after), (i, after[-3:])
    # the supervisor reports them lost; h2 keeps tracking
    wait(lambda: all(f"set {i} lost" in procs.log(sup)[n_sup:] for i in HOST_SETS[1]), 10,
         "the supervisor reporting h1's sets lost")  # fmt: skip
    lost_s = {}
    for d in read_jsonl(hub_obs.log_path):
        if d.get("alive") in HOST_SETS[1] and d["up"] is False and d["t"] >= t_cut:
            lost_s.setdefault(d["alive"], round(d["t"] - t_cut, 3))
    assert tracking(hub_obs, HOST_SETS[2], since=time.monotonic() - 0.5)
    # the link returns: they rejoin (the supervisor re-arms them by its policy)
    t_up = time.monotonic()
    hosts.link(1, up=True)
    wait(lambda: tracking(hub_obs, ids, since=t_up), 60, "h1's sets tracking again")
    rejoin_s = round(time.monotonic() - t_up, 2)
    print(
        f"NETNS ({layout}) link cut: zero_v_s={zero_s} hub_token_lost_s={lost_s} rejoin_s={rejoin_s}"
    )
    assert max(zero_s.values()) < 1.5, zero_s
    for p in procs.procs:
        assert "Traceback" not in procs.log(p), procs.log(p)[-1500:]
