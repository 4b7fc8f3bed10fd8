"""``sma-supervisor run PLAN`` and the one-off commands: status, set, arm, disarm, estop, identify.

Which fleet: ``--fleet FLEET.toml`` (default: the bundled supervisor/fleets/sim20.toml) gives
the fleet name, the set ids and the zenoh endpoints; ``--connect`` overrides the endpoints.

Liveliness: ``run`` holds the supervisor token (agents go to 0 V within 1.5 s when it goes).
One-off commands do not hold it by default, so they never disturb a running supervisor
(``launch`` or ``run``); agents refuse ``arm`` while no supervisor token exists.
"""

from __future__ import annotations

import contextlib
import functools
import json
import sys
import time
from pathlib import Path

import click

from contract.cli import fail, zenoh_reason
from supervisor.fleet_config import FleetConfig, load_fleet
from supervisor.tomlfile import ConfigFileError

DEFAULT_FLEET = Path(__file__).resolve().parent / "fleets" / "sim20.toml"


def fleet_options(fn):
    """--fleet FILE and --connect EP, shared by every command here."""

    @click.option(
        "--fleet",
        "fleet_file",
        type=click.Path(dir_okay=False),
        default=None,
        help=f"Fleet file (default: {DEFAULT_FLEET.name}, the simulated 20-set fleet).",
    )
    @click.option(
        "--connect",
        "connect",
        multiple=True,
        help="Zenoh endpoint(s), overriding the fleet file's.",
    )
    @functools.wraps(fn)
    def wrapper(*a, fleet_file=None, connect=(), **kw):
        try:
            fleet = load_fleet(fleet_file or DEFAULT_FLEET)
        except ConfigFileError as e:
            if kw.get("as_json"):  # --json: errors as JSON too
                click.echo(json.dumps({"fleet": None, "error": str(e)}))
                raise SystemExit(2) from None
            fail(str(e))
        if connect:
            fleet.zenoh.connect = list(connect)
        warning = fleet.zenoh.insecure_warning(fleet.fleet)
        if warning:
            click.echo(warning, err=True)
        return fn(*a, fleet=fleet, **kw)

    return wrapper


def _client(
    fleet: FleetConfig,
    *,
    token: bool,
    ids: list[int] | None = None,
    as_json: bool = False,
    router_session=None,
):
    """A client on the fleet; on failure a one-line error (a JSON object with ``as_json``).
    ``router_session``: the router hosted in this process (the hosts' setpoint batches leave
    from it, see :class:`SupervisorClient`)."""
    from supervisor.client import SupervisorClient

    try:
        c = SupervisorClient(
            fleet.fleet,
            ids if ids is not None else fleet.set_ids,
            fleet.zenoh.settings(user="supervisor" if fleet.zenoh.user else None),
            hold_token=token,
            lost_after_s=fleet.supervisor.lost_after_s,
            announce_changes=token,
            hosts={h: [x.id for x in m] for h, m in fleet.hosts().items()},
            router_session=router_session,
        )
    except Exception as e:
        why = f"cannot join the fleet's zenoh network at {fleet.zenoh.connect}: {zenoh_reason(e)}"
        if as_json:
            click.echo(json.dumps({"fleet": fleet.fleet, "error": why}))
            raise SystemExit(1) from None
        fail(why, code=1)
        raise
    if not token:
        _act_for_running_supervisor(c)
    return c


def _act_for_running_supervisor(c) -> None:
    """A one-off command without a token of its own speaks for the running supervisor
    session (its instance id, found from its token): agents follow only that session."""
    from supervisor.client import live_supervisor_ids

    try:
        found = live_supervisor_ids(c.session, c.fleet, timeout_s=1.0)
    except Exception:
        found = []
    if len(found) == 1:
        c.supervisor_id = found[0]
    elif len(found) > 1:
        click.echo(
            f"warning: {len(found)} supervisor sessions hold tokens ({', '.join(found)}): "
            "commands go unbound and the agents may refuse them",
            err=True,
        )


def _targets(fleet: FleetConfig, set_id: int | None, all_: bool, default_all: bool) -> list[int]:
    if set_id is not None and all_:
        fail("give --set-id N or --all, not both")
    if set_id is not None:
        if set_id not in fleet.set_ids:
            fail(
                f"set {set_id} is not in fleet {fleet.fleet!r} (sets {fleet.set_ids[0]}.."
                f"{fleet.set_ids[-1]})"
            )
        return [set_id]
    if all_ or default_all:
        return fleet.set_ids
    fail("give --set-id N or --all")
    return []


# ---------------------------------------------------------------------------------- run


@click.command()
@click.argument("plan_file", type=click.Path(dir_okay=False))
@fleet_options
@click.option(
    "--policy",
    type=click.Choice(["hold", "continue", "abort"]),
    default=None,
    help="A lost or faulted set: the others hold (default), continue, or abort.",
)
@click.option("--hold-timeout-s", type=float, default=None, help="Abort after holding this long.")
@click.option(
    "--launch/--no-launch",
    "do_launch",
    default=False,
    help="Also start the fleet's agents (and stop them at the end).",
)
@click.option(
    "--router/--no-router",
    "with_router",
    default=False,
    help="Also host a zenoh router on the first endpoint.",
)
@click.option("--arm/--no-arm", default=True, help="Arm every set at the start.")
@click.option("--disarm-at-end/--keep-armed", default=True, show_default=True)
@click.option("--live/--no-live", default=None, help="Live table (default: on a terminal).")
@click.option(
    "--flatness-feedback",
    "feedback",
    is_flag=True,
    help="Run every flatness phase as flatness-feedback: the planner is not told the "
    "disturbance; the supervisor estimates it from the membrane sensor and re-plans.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the outcome as JSON.")
def run(
    plan_file: str,
    fleet: FleetConfig,
    policy: str | None,
    hold_timeout_s: float | None,
    do_launch: bool,
    with_router: bool,
    arm: bool,
    disarm_at_end: bool,
    live: bool | None,
    feedback: bool,
    as_json: bool,
) -> None:
    """Stream PLAN_FILE's setpoints to the fleet with a progress bar and a live table.

    Exit code: 0 the plan completed with every set tracking, 3 it completed but some set was
    down at the end, 1 it was aborted (policy, hold timeout, Ctrl-C), 2 bad input.
    """
    from supervisor.cli_fleet import hosted_router, stop_on_signals
    from supervisor.plan import load_plan

    try:
        plan = load_plan(plan_file, n_sets=len(fleet.sets))
    except ConfigFileError as e:
        fail(str(e))
    if fleet.set_ids != list(range(plan.n_sets)):
        fail(f"the plan addresses sets 0..{plan.n_sets - 1}; the fleet has {fleet.set_ids}")
    if feedback:
        from supervisor.flatness_live import feedback_plan

        plan = feedback_plan(plan)
    live = sys.stderr.isatty() if live is None else live
    with contextlib.ExitStack() as stack, stop_on_signals() as stop:
        rs = None
        if with_router:
            rs = stack.enter_context(hosted_router(fleet.zenoh.connect[:1]))
        client = stack.enter_context(_client(fleet, token=True, router_session=rs))
        launcher = None
        if do_launch:
            from supervisor.launcher import Launcher

            rd = Path("out/run") / f"{fleet.fleet}-{time.strftime('%Y%m%d-%H%M%S')}"
            launcher = Launcher(
                fleet,
                rd,
                on_event=lambda k, m, lv, d: client.event(k, m, level=lv, detail=d),
                hosts=True,
            )
            stack.callback(launcher.stop)
            launcher.start()
        result = run_plan(
            plan,
            client,
            fleet,
            policy=policy,
            hold_timeout_s=hold_timeout_s,
            arm=arm,
            disarm_at_end=disarm_at_end,
            live=live,
            stop=stop,
        )
    print_result(result, as_json)
    sys.exit(result.exit_code)


def stall_after_s(fleet: FleetConfig) -> float:
    """The shortest loop gap after which some set of the fleet went safe for want of a fresh
    setpoint: its agent's ``setpoint_timeout_s`` (the agents' default where a set gives none)."""
    from actuator_agent.runtime.config import WatchdogConfig

    default = WatchdogConfig().setpoint_timeout_s
    return min(
        (float(s.limits.get("setpoint_timeout_s", default)) for s in fleet.sets), default=default
    )


def run_plan(
    plan,
    client,
    fleet: FleetConfig,
    *,
    policy=None,
    hold_timeout_s=None,
    arm=True,
    disarm_at_end=True,
    live=False,
    stop=None,
    log=None,
    on_runner=None,
    status_line=None,
):
    """Run a plan with the fleet's policy; a rich progress bar and table when ``live``
    (``status_line()``, if given, adds a line under it: the recorder's lag in the demo)."""
    from supervisor.runner import PlanRunner

    solver = None
    if any(ph.kind == "flatness" for ph in plan.phases):
        try:
            from supervisor.flatness_adapter import plan_solver

            solver = plan_solver()
        except ImportError as e:
            click.echo(
                f"warning: no flatness planner ({e}); flatness phases cannot be computed", err=True
            )
    messages: list[str] = []
    log = log or (lambda m: messages.append(m) if live else click.echo(m, err=True))
    runner = PlanRunner(
        plan,
        client,
        policy=policy or fleet.supervisor.policy,
        hold_timeout_s=hold_timeout_s or fleet.supervisor.hold_timeout_s,
        stall_s=stall_after_s(fleet),
        flatness_solver=solver,
        arm=arm,
        disarm_at_end=disarm_at_end,
        log=log,
    )
    if on_runner is not None:
        on_runner(runner)
    if not live:
        return runner.run(stop)
    from rich.console import Group
    from rich.live import Live
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
    from rich.text import Text

    from supervisor.fleet_view import render_table

    prog = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.completed:>6.1f}/{task.total:.0f} s"),
        TimeRemainingColumn(),
    )
    task = prog.add_task(plan.name, total=plan.duration_s)

    def frame():
        ph = plan.phases[max(runner.phase_index, 0)]
        head = Text(
            f"phase {ph.index} {ph.name} ({ph.kind})"
            + ("  HOLDING" if runner.holding else "")
            + (f"  down: {sorted(runner.down)}" if runner.down else "")
        )
        sp = {i: float(runner.setpoints_n[i]) for i in runner.set_ids}
        tail = Text("\n".join(messages[-6:]), style="dim")
        parts = [prog, head, render_table(client.view, setpoints_n=sp)]
        if status_line is not None:
            line = status_line()
            parts.append(Text(line, style="bold yellow" if line.startswith("WARNING") else ""))
        return Group(*parts, tail)

    last = [0.0]
    with Live(frame(), refresh_per_second=4, transient=False) as lv:

        def on_tick(r):
            prog.update(task, completed=r.plan_t_s)
            now = time.monotonic()
            if now - last[0] >= 0.25:
                last[0] = now
                lv.update(frame())

        runner.on_tick = on_tick
        res = runner.run(stop)
        prog.update(task, completed=res.plan_t_s)
        lv.update(frame())
    return res


def print_result(res, as_json: bool) -> None:
    rows = {
        sid: {"rms_n": s.rms_n, "max_abs_n": s.max_abs_n, "samples": s.n}
        for sid, s in res.stats.items()
    }
    if as_json:
        click.echo(
            json.dumps(
                {
                    "completed": res.completed,
                    "exit_code": res.exit_code,
                    "reason": res.reason,
                    "plan_t_s": res.plan_t_s,
                    "wall_s": res.wall_s,
                    "held_s": res.held_s,
                    "down_at_end": res.down_at_end,
                    "recomputes": res.recomputes,
                    "late_ticks": res.late_ticks,
                    "sets": rows,
                },
                default=lambda x: None if x != x else x,
            )
        )
        return
    click.echo(
        f"plan {'completed' if res.completed else 'NOT completed'}: {res.reason} "
        f"(plan time {res.plan_t_s:.1f} s, wall {res.wall_s:.1f} s, held "
        f"{res.held_s:.1f} s)",
        err=True,
    )
    from logs.tracking import RMS_DEFINITION

    click.echo(f"({RMS_DEFINITION}; the same function as `sma-logs report`)", err=True)
    click.echo("set  rms error N  max |error| N  samples", err=True)
    for sid, r in rows.items():
        click.echo(
            f"{sid:>3}  {r['rms_n']:>11.3f}  {r['max_abs_n']:>13.3f}  {r['samples']:>7}", err=True
        )


# ---------------------------------------------------------------------------------- one-offs


@click.command()
@fleet_options
@click.option(
    "--wait-s",
    type=float,
    default=1.5,
    show_default=True,
    help="How long to listen for tokens and states.",
)
@click.option("--json", "as_json", is_flag=True)
def status(fleet: FleetConfig, wait_s: float, as_json: bool) -> None:
    """Show every set's link, mode, setpoint, tension, voltage and faults once."""
    from rich.console import Console

    from supervisor.fleet_view import render_table

    with _client(fleet, token=False, as_json=as_json) as c:
        c.view.wait_live(fleet.set_ids, wait_s)
        time.sleep(0.2)
        sts = c.view.statuses()
        if as_json:
            out = []
            for st in sts:
                s = st.state
                out.append(
                    {
                        "set_id": st.set_id,
                        "link": st.link,
                        "mode": st.mode,
                        "state_age_s": st.state_age_s,
                        "setpoint_n": s.setpoint_n if s else None,
                        "tension_n": s.tension_n if s else None,
                        "voltage_v": s.voltage_v if s else None,
                        "temperature_c": s.temperature_c if s else None,
                        "faults": list(st.faults),
                        "missed_deadlines": s.missed_deadlines if s else None,
                    }
                )
            click.echo(json.dumps({"fleet": fleet.fleet, "sets": out}))
        else:
            Console(stderr=False).print(render_table(c.view))
    live = sum(1 for st in sts if st.link == "live")
    if not as_json:
        click.echo(f"{live}/{len(sts)} sets live")
    sys.exit(0 if live == len(sts) else 1)


@click.command("set")
@fleet_options
@click.option("--set-id", type=int, required=True)
@click.option("--tension-n", type=float, required=True, help="Setpoint (N).")
@click.option(
    "--hold-s",
    type=float,
    default=0.0,
    show_default=True,
    help="Keep streaming it this long at 10 Hz (holding the supervisor token); 0 sends it once.",
)
def set_tension(fleet: FleetConfig, set_id: int, tension_n: float, hold_s: float) -> None:
    """Send one tension setpoint to one set.

    An armed agent goes to 0 V when setpoints stop for its timeout (1 s by default), so a
    single setpoint is useful only beside a running supervisor; --hold-s streams it.
    """
    import math

    from contract import wire

    ids = _targets(fleet, set_id, False, False)
    s = fleet.set_by_id(set_id)
    lo, hi = s.tension_range_n
    if not math.isfinite(tension_n) or not lo <= tension_n <= min(hi, wire.MAX_TENSION_N):
        fail(f"--tension-n {tension_n}: outside set {set_id}'s limits {lo:g}..{hi:g} N")
    with _client(fleet, token=hold_s > 0, ids=ids) as c:
        seq = c.send_setpoint(set_id, tension_n)
        t_end = time.monotonic() + hold_s
        while time.monotonic() < t_end:
            time.sleep(0.1)
            seq = c.send_setpoint(set_id, tension_n)
        time.sleep(0.1)
    click.echo(f"set {set_id}: setpoint {tension_n:g} N sent (seq {seq})")


def _one_off(
    cmd: str,
    fleet: FleetConfig,
    set_id: int | None,
    all_: bool,
    timeout_s: float,
    token: bool,
    as_json: bool,
) -> None:
    ids = _targets(fleet, set_id, all_, default_all=False)
    with _client(fleet, token=token, ids=ids) as c:
        c.view.wait_live(ids, min(timeout_s, 1.5))
        acks = c.command_wait(ids, cmd, timeout_s=timeout_s)
    bad = 0
    rows = []
    for sid, ev in acks.items():
        if ev is None:
            bad += 1
            rows.append({"set_id": sid, "result": "no answer", "message": ""})
        else:
            bad += ev.kind != "ack"
            rows.append(
                {
                    "set_id": sid,
                    "result": ev.kind,
                    "message": ev.message,
                    "mode": ev.detail.get("mode"),
                }
            )
    if as_json:
        click.echo(json.dumps({"cmd": cmd, "sets": rows}))
    else:
        for r in rows:
            click.echo(
                f"set {r['set_id']}: {cmd} {r['result']}"
                + (f": {r['message']}" if r["message"] else "")
            )
    sys.exit(1 if bad else 0)


def _lifecycle_command(cmd: str, doc: str):
    @click.command(cmd, help=doc)
    @fleet_options
    @click.option("--set-id", type=int, default=None)
    @click.option("--all", "all_", is_flag=True, help="Every set of the fleet.")
    @click.option(
        "--timeout-s",
        type=float,
        default=2.0,
        show_default=True,
        help="How long to wait for the acknowledgements.",
    )
    @click.option(
        "--token/--no-token",
        default=False,
        help="Hold the supervisor token meanwhile (agents go safe when it goes).",
    )
    @click.option("--json", "as_json", is_flag=True)
    def command(fleet, set_id, all_, timeout_s, token, as_json):
        _one_off(cmd, fleet, set_id, all_, timeout_s, token, as_json)

    return command


arm = _lifecycle_command(
    "arm", "Arm one set or all (closed loop on its setpoint). Needs a running supervisor."
)
disarm = _lifecycle_command("disarm", "Disarm one set or all: 0 V, still reading.")
estop = _lifecycle_command("estop", "Emergency stop one set or all: 0 V, latched until reset.")


@click.command()
@fleet_options
@click.option("--set-id", type=int, default=None)
@click.option("--all", "all_", is_flag=True, help="Every set, one after the other.")
@click.option(
    "--parallel",
    is_flag=True,
    help="All at once (the sets couple through the membrane: the models suffer).",
)
@click.option("--duration-s", type=float, default=None, help="Experiment length (agent default).")
@click.option("--model", "model_kind", default=None, help="maxwell, preisach, ...")
@click.option(
    "--apply",
    is_flag=True,
    help="Run the new model once it passes validation on the set's recent data "
    "(default: store it only; `apply_model` later).",
)
@click.option(
    "--timeout-s",
    type=float,
    default=None,
    help="Give up on a set after this long (default: duration + 120 s).",
)
def identify(
    fleet: FleetConfig,
    set_id: int | None,
    all_: bool,
    parallel: bool,
    duration_s: float | None,
    model_kind: str | None,
    apply: bool,
    timeout_s: float | None,
) -> None:
    """Identify one set's model (or all, one at a time): decaying-sine run, then the fit.

    One set at a time by default because the sets are coupled through the membrane: a
    neighbour moving during the experiment would be fitted as hysteresis. Holds the
    supervisor token meanwhile.
    """
    ids = _targets(fleet, set_id, all_, default_all=False)
    args = {}
    if duration_s is not None:
        args["duration_s"] = duration_s
    if model_kind is not None:
        args["model"] = model_kind
    if apply:
        args["apply"] = True
    failures = 0
    with _client(fleet, token=True, ids=ids) as c:
        c.view.wait_live(ids, 5.0)
        batches = [ids] if parallel else [[i] for i in ids]
        for batch in batches:
            t_mono = time.monotonic_ns()
            acks = c.command_wait(batch, "identify", args, timeout_s=3.0)
            running = []
            for sid, ev in acks.items():
                if ev is None or ev.kind != "ack":
                    failures += 1
                    click.echo(
                        f"set {sid}: identify refused: {ev.message if ev else 'no answer'}",
                        err=True,
                    )
                else:
                    running.append(sid)
                    click.echo(f"set {sid}: {ev.message}", err=True)
            limit = timeout_s or (
                (
                    duration_s
                    or float(
                        next((e.detail.get("duration_s", 150.0) for e in acks.values() if e), 150.0)
                    )
                )
                + 120.0
            )
            deadline = time.monotonic() + limit
            while running and time.monotonic() < deadline:
                time.sleep(0.5)
                for sid in list(running):
                    for ev in c.view.events_since(sid, t_mono):
                        if ev.kind == "info" and "model_file" in ev.detail:
                            click.echo(f"set {sid}: {ev.message} -> {ev.detail['model_file']}")
                            running.remove(sid)
                            break
                        if ev.kind == "fault" or "aborted" in ev.message:
                            click.echo(f"set {sid}: identification failed: {ev.message}", err=True)
                            failures += 1
                            running.remove(sid)
                            break
            for sid in running:
                failures += 1
                click.echo(f"set {sid}: no result after {limit:g} s", err=True)
    sys.exit(1 if failures else 0)
