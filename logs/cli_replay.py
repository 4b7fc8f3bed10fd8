"""``sma-logs replay``: republish a recording to zenoh with its original timing."""

from __future__ import annotations

import signal
import threading
from pathlib import Path

import click

from contract.cli import fail, security_options, zenoh_options


@click.command()
@click.argument("path", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--rate",
    type=float,
    default=1.0,
    show_default=True,
    help="Speed factor: 4 plays four times faster.",
)
@click.option("--start", "start_s", type=float, help="Start S seconds into the recording.")
@click.option("--end", "end_s", type=float, help="Stop S seconds into the recording.")
@click.option("--keys", multiple=True, help="Only keys intersecting these expressions.")
@click.option("--loop", is_flag=True, help="Start over at the end (until Ctrl-C).")
@click.option(
    "--prefix",
    help="Replace the leading sma/<fleet> of every key, e.g. sma/replay "
    "(then the messages' fleet field becomes 'replay' too).",
)
@click.option(
    "--allow-commands",
    is_flag=True,
    help="Also republish setpoint, cmd and daq/{ao,ai} keys (DANGEROUS next to a "
    "live fleet: they drive actuators). Off by default.",
)
@zenoh_options()
@security_options("recorder")
def replay(
    path,
    rate,
    start_s,
    end_s,
    keys,
    loop,
    prefix,
    allow_commands,
    mode,
    connect,
    security_dir,
    identity_name,
) -> None:
    """Republish PATH's messages at their recorded pace so status views and the live viewer can
    watch a recording as if it were live. Command keys are skipped unless --allow-commands.
    """
    import zenoh

    from contract.session import open_session
    from logs.reader import RecordingError, iter_messages
    from logs.replay import ReplayConfig
    from logs.replay import replay as run

    cfg = ReplayConfig(
        rate=rate,
        start_s=start_s,
        end_s=end_s,
        keys=list(keys),
        loop=loop,
        prefix=prefix,
        allow_commands=allow_commands,
    )
    try:
        cfg.validate()
        for k in keys:
            zenoh.KeyExpr(k)
        from contract.credentials import tool_settings

        settings = tool_settings(
            security_dir,
            identity_name,
            fleet=None,
            mode=mode,
            connect=connect,
        )
        settings.validate()
    except Exception as e:
        fail(str(e))
    try:
        msgs = list(iter_messages(path))
    except RecordingError as e:
        fail(str(e))
    if not security_dir:
        from contract.credentials import insecure_warning

        click.echo(insecure_warning(_fleet_of(msgs)), err=True)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *a: stop.set())
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    with open_session(settings=settings) as session:
        pubs: dict[str, zenoh.Publisher] = {}

        def put(key: str, payload: bytes) -> None:
            p = pubs.get(key)
            if p is None:
                p = pubs[key] = session.declare_publisher(
                    key, congestion_control=zenoh.CongestionControl.BLOCK
                )
            p.put(payload)

        click.echo(f"replaying {path} at rate {rate}", err=True)
        st = run(msgs, put, cfg, stop.is_set)
        stop.wait(0.3)  # let the last samples leave before the session closes
    click.echo(
        f"replayed {st.published} messages in {st.elapsed_s:.2f} s ({st.loops} loops, "
        f"{st.blocked_commands} command messages withheld, max lag "
        f"{st.max_lag_s * 1e3:.1f} ms)",
        err=True,
    )


def _fleet_of(msgs) -> str:
    """The fleet name of a recording's first sma/<fleet>/... topic ("?" if none)."""
    for m in msgs:
        parts = m.topic.split("/")
        if len(parts) > 1 and parts[0] == "sma":
            return parts[1]
    return "?"
