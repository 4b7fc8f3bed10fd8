"""``sma-supervisor router`` (a zenoh router in Python) and ``launch FLEET.toml`` (the agents)."""

from __future__ import annotations

import contextlib
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import click

from contract.cli import fail
from contract.session import ZenohSettings, make_config
from supervisor.fleet_config import FleetConfig, load_fleet
from supervisor.tomlfile import ConfigFileError


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT/SIGTERM (restores the previous handlers on exit)."""
    stop = threading.Event()
    old = {}

    def handler(signum, frame):
        stop.set()

    for s in (signal.SIGINT, signal.SIGTERM):
        try:
            old[s] = signal.signal(s, handler)
        except ValueError:  # not the main thread
            pass
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def hosted_router(listen: list[str], extra: dict | None = None, tls: ZenohSettings | None = None):
    """A zenoh router session in this process (no zenohd needed); ``extra`` adds config keys
    (authentication, ACL), ``tls`` supplies root_ca/cert/key."""
    import zenoh

    zs = ZenohSettings(mode="router", connect=[], listen=list(listen), extra=dict(extra or {}))
    if tls is not None:
        zs.root_ca, zs.cert, zs.key = tls.root_ca, tls.cert, tls.key
    cfg = make_config(zs)
    with zenoh.open(cfg) as s:
        yield s


def load_fleet_or_fail(path: str) -> FleetConfig:
    try:
        return load_fleet(path)
    except ConfigFileError as e:
        fail(str(e))
        raise


@click.command()
@click.option(
    "--listen",
    "listen",
    multiple=True,
    default=None,
    help="Endpoint to listen on (repeatable). Default: the fleet file's first "
    "connect endpoint, else tcp/127.0.0.1:7447.",
)
@click.option(
    "--fleet",
    "fleet_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="Take the endpoint from this fleet file's [zenoh] connect list.",
)
@click.option(
    "--security",
    "security_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="A bundle from `sma-supervisor security init`: authenticate every session and "
    "apply the fleet's ACL (default: the fleet file's [zenoh] security). For the denial "
    "audit use `sma-supervisor security router`.",
)
def router(listen: tuple[str, ...], fleet_file: str | None, security_dir: str | None) -> None:
    """Host a zenoh router in this Python process until Ctrl-C (no zenohd needed).

    Multicast scouting is off; agents, supervisor and recorder connect to the endpoint.
    """
    eps = list(listen)
    fleet_cfg = load_fleet_or_fail(fleet_file) if fleet_file else None
    if not eps and fleet_cfg is not None:
        eps = list(fleet_cfg.zenoh.connect[:1])
    eps = eps or ["tcp/127.0.0.1:7447"]
    if security_dir is None and fleet_cfg is not None and fleet_cfg.zenoh.security:
        security_dir = str(fleet_cfg.zenoh.security)
    try:
        if security_dir is not None:
            from supervisor.security import SecurityError, load_bundle, router_settings

            try:
                rs = router_settings(load_bundle(security_dir), eps)
            except SecurityError as e:
                fail(str(e))
            ctx = hosted_router(eps, extra=rs.extra, tls=rs)
        else:
            ctx = hosted_router(eps)
        s = ctx.__enter__()
    except Exception as e:
        fail(f"cannot start the router on {', '.join(eps)}: {e}")
    try:
        click.echo(
            f"zenoh router {s.info.zid()} listening on {', '.join(eps)}"
            + (f" (secured by {security_dir})" if security_dir else "")
            + " (Ctrl-C stops)",
            err=True,
        )
        with stop_on_signals() as stop:
            while not stop.wait(0.5):
                pass
    finally:
        ctx.__exit__(None, None, None)
    click.echo("router stopped", err=True)


@click.command()
@click.argument("fleet_file", type=click.Path(dir_okay=False))
@click.option("--connect", "connect", multiple=True, help="Override the fleet's endpoints.")
@click.option(
    "--run-dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Where agent files and logs go (default: out/launch/<fleet>-<time>).",
)
@click.option("--sets", "set_list", default=None, help="Only these set ids, e.g. 0,3,5.")
@click.option(
    "--router/--no-router",
    "with_router",
    default=False,
    help="Also host a router on the fleet's first connect endpoint.",
)
@click.option(
    "--token/--no-token",
    "hold_token",
    default=False,
    help="Also hold a supervisor liveliness token of its own (off: the launcher is not a "
    "supervisor; a second token would only confuse which session the agents follow).",
)
@click.option("--ready-timeout-s", type=float, default=90.0, show_default=True)
@click.option("--live/--no-live", default=True, help="Show the live fleet table.")
@click.option(
    "--per-set",
    is_flag=True,
    help="One agent process per set instead of one host per device (single-channel setups).",
)
def launch(
    fleet_file: str,
    connect: tuple[str, ...],
    run_dir: str | None,
    set_list: str | None,
    with_router: bool,
    hold_token: bool,
    ready_timeout_s: float,
    live: bool,
    per_set: bool,
) -> None:
    """Start one host process per DAQ device of FLEET_FILE (every set of the device in it);
    restart crashed ones; Ctrl-C stops all.

    Waits for every agent's liveliness token, then watches: a lost agent is reported within
    1.5 s and a crashed one restarted with exponential backoff up to the fleet's limit. On
    Ctrl-C every agent is disarmed (0 V), then stopped by PID.
    """
    from supervisor.client import SupervisorClient
    from supervisor.fleet_view import render_table
    from supervisor.launcher import Launcher

    fleet = load_fleet_or_fail(fleet_file)
    warning = fleet.zenoh.insecure_warning(fleet.fleet)
    if warning:
        click.echo(warning, err=True)
    eps = list(connect) or fleet.zenoh.connect
    ids = fleet.set_ids
    if set_list:
        try:
            ids = [int(x) for x in set_list.split(",") if x.strip()]
        except ValueError:
            fail(f"--sets {set_list!r}: give comma-separated set ids")
        unknown = sorted(set(ids) - set(fleet.set_ids))
        if unknown:
            fail(f"--sets: sets {unknown} are not in {fleet_file}")
    missing = [
        str(fleet.set_by_id(i).model)
        for i in ids
        if fleet.set_by_id(i).model is not None and not fleet.set_by_id(i).model.exists()
    ]
    if missing:
        fail(
            f"{fleet_file}: model files missing: {', '.join(missing[:3])}"
            f"{' ...' if len(missing) > 3 else ''} (identify the sets or run the demo first)"
        )
    rd = (
        Path(run_dir)
        if run_dir
        else Path("out/launch") / f"{fleet.fleet}-{time.strftime('%Y%m%d-%H%M%S')}"
    )
    with contextlib.ExitStack() as stack:
        if with_router:
            stack.enter_context(hosted_router(eps[:1]))
        client = stack.enter_context(
            SupervisorClient(
                fleet.fleet,
                ids,
                fleet.zenoh.settings(user="supervisor" if fleet.zenoh.user else None, connect=eps),
                hold_token=hold_token,
                lost_after_s=fleet.supervisor.lost_after_s,
            )
        )

        def on_event(kind: str, message: str, level: str, detail: dict) -> None:
            client.event(kind, message, level=level, detail=detail)
            click.echo(f"[launcher] {message}", err=True)

        client.add_change_listener(
            lambda ch: click.echo(f"[fleet] set {ch.set_id} {ch.kind}: {ch.reason}", err=True)
        )
        launcher = Launcher(
            fleet, rd, connect=eps, set_ids=ids, on_event=on_event, hosts=not per_set
        )
        with stop_on_signals() as stop:
            try:
                launcher.start()
                click.echo(
                    f"launched {len(ids)} agents in {len(launcher.procs)} processes; "
                    f"logs in {rd}/logs",
                    err=True,
                )
                deadline = time.monotonic() + ready_timeout_s
                while not stop.is_set() and time.monotonic() < deadline:
                    if not client.view.wait_live(ids, 0.5):
                        break
                missing_ids = client.view.wait_live(ids, 0.0)
                if missing_ids and not stop.is_set():
                    click.echo(
                        f"warning: no liveliness from sets {missing_ids} after "
                        f"{ready_timeout_s:g} s (see {rd}/logs)",
                        err=True,
                    )
                elif not stop.is_set():
                    click.echo(f"all {len(ids)} agents live", err=True)
                _watch(client, stop, live, render_table)
            finally:
                shutdown_fleet(client, launcher, ids)


def _watch(client, stop: threading.Event, live: bool, render_table) -> None:
    if live:
        from rich.live import Live

        with Live(render_table(client.view), refresh_per_second=4, transient=False) as lv:
            while not stop.wait(0.25):
                lv.update(render_table(client.view))
    else:
        stop.wait()


def shutdown_fleet(client, launcher, ids: list[int], disarm_timeout_s: float = 1.5) -> dict:
    """Disarm every agent (0 V; acks awaited briefly), then stop the processes by PID."""
    acks = client.command_wait(ids, "disarm", timeout_s=disarm_timeout_s)
    n_ack = sum(1 for e in acks.values() if e is not None)
    client.event(
        "shutdown", f"disarmed {n_ack}/{len(ids)} agents; stopping them", detail={"acked": n_ack}
    )
    codes = launcher.stop()
    click.echo(
        f"disarmed {n_ack}/{len(ids)} agents (0 V), stopped "
        f"{sum(1 for c in codes.values() if c is not None)} processes",
        err=True,
    )
    return codes
