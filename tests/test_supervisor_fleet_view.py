"""FleetView: lost/found from liveliness tokens and state age, the rich table."""

from __future__ import annotations

from conftest import wait_for
from rich.console import Console
from supervisor_fake_agent import FakeAgent

from contract.session import ZenohSettings
from supervisor.client import SupervisorClient
from supervisor.fleet_view import render_table


def test_lost_by_token_and_by_silence_then_found(zenoh_router: str) -> None:
    agents = [FakeAgent(zenoh_router, "fv", i) for i in range(2)]
    changes = []
    with SupervisorClient(
        "fv", range(3), ZenohSettings(mode="client", connect=[zenoh_router]), hold_token=False
    ) as c:
        c.add_change_listener(changes.append)
        try:
            assert c.view.wait_live([0, 1], 5.0) == []
            assert c.view.status(2).link == "waiting"  # never seen: not "lost"
            agents[0].kill()
            wait_for(lambda: 0 in c.view.lost_sets(), 1.5, "killed agent reported")
            assert "token" in c.view.status(0).lost_reason
            agents[1].hang()  # token stays, no more state
            wait_for(lambda: 1 in c.view.lost_sets(), 1.5, "hung agent reported")
            assert "no state" in c.view.status(1).lost_reason
            agents[0].start()
            wait_for(lambda: 0 in c.view.live_sets(), 3, "agent found again")
            seq = [(ch.set_id, ch.kind) for ch in changes]
            assert sorted(seq[:2]) == [(0, "found"), (1, "found")]
            assert seq[2:] == [(0, "lost"), (1, "lost"), (0, "found")]
            console = Console(record=True, width=160)
            console.print(render_table(c.view))
            out = console.export_text()
            assert "live" in out and "lost" in out and "waiting" in out
            assert c.view.status(0).found_count == 2 and c.view.status(0).lost_count == 1
        finally:
            for a in agents:
                a.close()
