"""``sma-logs record | recover | info``: write, repair and summarise MCAP recordings."""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path

import click

from contract.cli import fail, security_options, zenoh_options
from logs.reader import RecordingError, Summary, summarize
from logs.recorder import RecorderConfig


@click.command()
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="MCAP file to write (with --split-*: FILE_000.mcap, FILE_001.mcap, ...).",
)
@click.option("--fleet", default="demo", show_default=True, help="Fleet name.")
@click.option(
    "--keys",
    "keys",
    multiple=True,
    help="Key expression(s) to record (repeatable); default sma/<fleet>/**.",
)
@zenoh_options(listen=True)
@security_options("recorder")
@click.option("--split-size", "split_size_mb", type=float, help="Start a new file every MB.")
@click.option(
    "--split-duration", "split_duration_s", type=float, help="Start a new file every S seconds."
)
@click.option("--duration", "duration_s", type=float, help="Stop after S seconds.")
@click.option(
    "--config",
    "fleet_config",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Fleet config (TOML) to attach.",
)
@click.option(
    "--plan",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Plan (TOML) to attach.",
)
@click.option(
    "--attach",
    multiple=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Any other file to attach (repeatable), e.g. model files.",
)
@click.option("--no-models", is_flag=True, help="Do not query the agents' model queryables.")
@click.option(
    "--flush-period",
    "flush_period_s",
    type=float,
    default=0.5,
    show_default=True,
    help="Flush the open chunk at least this often (crash loses at most this much).",
)
@click.option(
    "--rx",
    "rx_mode",
    type=click.Choice(["fifo", "backpressure", "callback"]),
    default="fifo",
    show_default=True,
    hidden=True,
    help="Receive through zenoh channel handlers (default; telemetry in a ring), the same "
    "with telemetry in a FIFO that holds BLOCK publishers back (benchmarks of the writer's "
    "capacity), or a Python callback (for comparison).",
)
@click.option(
    "--rx-capacity",
    type=click.IntRange(min=1),
    default=RecorderConfig.rx_capacity,
    show_default=True,
    help="Telemetry samples held for the writer when it falls behind (a ring: beyond it the "
    "oldest go, counted as sequence gaps); about 0.8 kB of memory each while held.",
)
@click.option(
    "--status-file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Rewrite this JSON file every flush with the writer's lag and the losses.",
)
def record(
    output,
    fleet,
    keys,
    mode,
    connect,
    listen,
    security_dir,
    identity_name,
    split_size_mb,
    split_duration_s,
    duration_s,
    fleet_config,
    plan,
    attach,
    no_models,
    flush_period_s,
    rx_mode,
    rx_capacity,
    status_file,
) -> None:
    """Record every message of the fleet to MCAP until SIGINT/SIGTERM (or --duration).

    One channel per key with the message type's JSON Schema; log_time is the receive time,
    publish_time the sender's t_ns. The fleet config, plan and each set's model go into the
    file as attachments, so one file is a self-contained experiment.
    """
    from contract.session import open_session
    from logs.recorder import Recorder

    atts = [p for p in (fleet_config, plan) if p is not None] + list(attach)
    cfg = RecorderConfig(
        output=output,
        fleet=fleet,
        keys=list(keys),
        split_size_mb=split_size_mb,
        split_duration_s=split_duration_s,
        attachments=atts,
        query_models=not no_models,
        flush_period_s=flush_period_s,
        status_file=status_file,
        rx_capacity=rx_capacity,
        telemetry_backpressure=rx_mode == "backpressure",
    )
    try:
        rec = Recorder(cfg)
        from contract.credentials import tool_settings

        settings = tool_settings(
            security_dir,
            identity_name,
            fleet=fleet,
            mode=mode,
            connect=connect,
            listen=listen,
            warn=lambda m: click.echo(m, err=True),
        )
        settings.validate()
        if security_dir:
            cfg.set_ids = list(_bundle_set_ids(security_dir))
    except (ValueError, OSError) as e:
        fail(str(e))
    stop = threading.Event()

    def on_signal(signum, frame):
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        rec.start()
    except OSError as e:
        fail(f"{output}: cannot write: {e}")
    try:
        with open_session(settings=settings) as session:
            if rx_mode != "callback":
                subs = rec.subscribe(session)
            else:
                subs = [session.declare_subscriber(k, rec.on_sample) for k in cfg.key_exprs()]
            click.echo(f"recording {' '.join(cfg.key_exprs())} -> {output}", err=True)
            if cfg.query_models:
                threading.Thread(target=rec.watch_models, args=(session, stop), daemon=True).start()
            t_end = None if duration_s is None else time.monotonic() + duration_s
            while not stop.is_set():
                if t_end is not None and time.monotonic() >= t_end:
                    break
                stop.wait(0.1)
            for s in subs:
                s.undeclare()
    except Exception as e:
        rec.stop()
        fail(f"zenoh: {e}")
    stats = rec.stop()
    click.echo(
        f"recorded {stats.written} messages ({stats.invalid} invalid, {stats.unknown_key} "
        f"unknown keys, {stats.models} models) -> {', '.join(stats.files)}; writer lag max "
        f"{stats.max_lag_s:.2f} s, {stats.lag_over_warn_s:.1f} s over {cfg.warn_lag_s:g} s; "
        f"missing by sequence {stats.seq_gaps or 0} ({stats.decimated} DAQ samples skipped)",
        err=True,
    )


@click.command()
@click.argument("input_path", metavar="IN", type=click.Path(dir_okay=False, path_type=Path))
@click.argument("output_path", metavar="OUT", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--force", is_flag=True, help="Overwrite OUT if it exists.")
def recover(input_path: Path, output_path: Path, force: bool) -> None:
    """Rebuild a readable, indexed MCAP from a truncated one (every complete chunk is kept)."""
    from logs.repair import rewrite

    if output_path.exists() and not force:
        fail(f"{output_path}: exists (use --force to overwrite)")
    if output_path.resolve() == input_path.resolve():
        fail("IN and OUT must be different files")
    try:
        s, n = rewrite(input_path, output_path)
    except RecordingError as e:
        fail(str(e))
    state = "was closed cleanly" if s.closed_cleanly else f"was truncated ({s.problem})"
    click.echo(
        f"{input_path} {state}: recovered {n} messages on {len(s.channels)} channels, "
        f"{len(s.attachments)} attachments -> {output_path}"
    )


def info_dict(s: Summary) -> dict:
    """The summary as plain data (for --json and tests)."""
    chans = []
    for c in sorted(s.channels.values(), key=lambda c: c.topic):
        chans.append(
            {
                "id": c.id,
                "topic": c.topic,
                "schema": c.schema_name,
                "msg_type": c.msg_type,
                "raw": c.metadata.get("sma.raw"),
                "count": c.count,
                "first_log_ns": c.first_log_ns,
                "last_log_ns": c.last_log_ns,
            }
        )
    start, end = s.start_ns, s.end_ns
    return {
        "path": str(s.path),
        "size_bytes": s.size_bytes,
        "closed_cleanly": s.closed_cleanly,
        "truncated": s.truncated,
        "problem": s.problem,
        "library": s.library,
        "messages": s.message_count,
        "chunks": s.chunk_count,
        "channels": chans,
        "start_ns": start,
        "end_ns": end,
        "duration_s": None if start is None else (end - start) / 1e9,
        "attachments": [
            {"name": a.name, "media_type": a.media_type, "bytes": len(a.data)}
            for a in s.attachments
        ],
        "metadata": sorted(s.metadata),
        "recorder": s.recorder_stats(),
    }


@click.command()
@click.argument("path", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def info(path: Path, as_json: bool) -> None:
    """Channels, message counts, time range, attachments, and whether it was closed cleanly.

    Exit status 0 for a clean file, 3 for a truncated one (still summarised), 2 for bad input.
    """
    try:
        s = summarize(path)
    except RecordingError as e:
        fail(str(e))
    d = info_dict(s)
    if as_json:
        click.echo(json.dumps(d, indent=2))
    else:
        from rich.console import Console
        from rich.table import Table

        con = Console()
        dur = "-" if d["duration_s"] is None else f"{d['duration_s']:.3f} s"
        con.print(
            f"[bold]{path}[/]  {s.size_bytes / 1e6:.2f} MB, {s.message_count} messages, "
            f"{s.chunk_count} chunks, {dur}"
        )
        if s.closed_cleanly:
            con.print("closed cleanly: [green]yes[/]")
        else:
            con.print(
                f"closed cleanly: [red]no[/] ({s.problem}); "
                f"`sma-logs recover {path} OUT.mcap` rebuilds it"
            )
        t = Table("topic", "schema", "count", "duration s")
        for c in d["channels"]:
            span = (c["last_log_ns"] - c["first_log_ns"]) / 1e9 if c["count"] else 0.0
            t.add_row(
                c["topic"], c["schema"] or f"(raw: {c['raw']})", str(c["count"]), f"{span:.3f}"
            )
        con.print(t)
        for a in d["attachments"]:
            con.print(f"attachment {a['name']} ({a['media_type']}, {a['bytes']} B)")
        if d["recorder"]:
            r = d["recorder"]
            con.print(
                f"recorder: {r.get('written')} written, {r.get('invalid')} invalid, "
                f"{r.get('unknown_key')} unknown keys"
            )
            if "max_lag_s" in r:
                warn = (r.get("lag_over_warn_s") or 0) > 0
                con.print(
                    f"{'[yellow]' if warn else ''}writer lag: max {r['max_lag_s']:.2f} s, "
                    f"{r.get('lag_over_warn_s', 0):.1f} s over 1 s{'[/]' if warn else ''}; "
                    f"missing by sequence: {r.get('seq_gaps') or 'none'}; "
                    f"DAQ samples skipped while lagging: {r.get('decimated', 0)}"
                )
    if s.truncated:
        sys.exit(3)


def _bundle_set_ids(security_dir: str) -> list[int]:
    """The set ids a security bundle was made for (the recorder queries their models)."""
    from contract.credentials import load_bundle

    return load_bundle(security_dir).set_ids
