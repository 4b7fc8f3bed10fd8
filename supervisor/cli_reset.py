"""``sma-supervisor reset --set-id N | --all``: clear a latched safe or fault state.

The operator sees why first: each set's mode and current faults are printed before the
reset is sent, and the agent's answer names what latched it (``latched_by``). The agent
refuses while the cause persists (a reading that still reports a plant or sensor fault, a
wire estimate still hot) and says which; the command then exits 1.
"""

from __future__ import annotations

import json
import sys

import click

from supervisor.cli_run import _client, _targets, fleet_options


@click.command("reset")
@fleet_options
@click.option("--set-id", type=int, default=None)
@click.option("--all", "all_", is_flag=True, help="Every set of the fleet.")
@click.option("--timeout-s", type=float, default=2.0, show_default=True)
@click.option("--json", "as_json", is_flag=True)
def reset(fleet, set_id: int | None, all_: bool, timeout_s: float, as_json: bool) -> None:
    """Clear the latch of one set or all (estop, fault); refused while its cause persists."""
    ids = _targets(fleet, set_id, all_, default_all=False)
    rows = []
    with _client(fleet, token=True, ids=ids) as c:
        c.view.wait_live(ids, min(timeout_s, 1.5))
        before = {sid: c.view.status(sid) for sid in ids}
        if not as_json:
            for sid, st in before.items():
                faults = ", ".join(st.faults) or "none"
                click.echo(f"set {sid}: mode {st.mode}, current faults: {faults}")
        acks = c.command_wait(ids, "reset", timeout_s=timeout_s)
    bad = 0
    for sid, ev in acks.items():
        row = {"set_id": sid, "mode_before": before[sid].mode, "faults": list(before[sid].faults)}
        if ev is None:
            bad += 1
            row.update(result="no answer", message="")
        else:
            bad += ev.kind != "ack"
            row.update(
                result=ev.kind,
                message=ev.message,
                latched_by=ev.detail.get("latched_by", ""),
                latched_message=ev.detail.get("latched_message", ""),
                blockers=ev.detail.get("blockers", []),
                mode=ev.detail.get("mode"),
            )
        rows.append(row)
    if as_json:
        click.echo(json.dumps({"cmd": "reset", "sets": rows}))
    else:
        for r in rows:
            why = (
                f" (latched by {r['latched_by']}: {r['latched_message']})"
                if r.get("latched_by")
                else ""
            )
            click.echo(f"set {r['set_id']}: reset {r['result']}{why}: {r['message']}")
    sys.exit(1 if bad else 0)
