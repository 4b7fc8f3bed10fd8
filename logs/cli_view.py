"""``sma-logs view | live``: a recording or the running fleet in rerun."""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

import click

from contract.cli import fail, security_options, zenoh_options


def _sink_options(f):
    f = click.option(
        "--save",
        "save",
        type=click.Path(dir_okay=False, path_type=Path),
        help="Write an .rrd file (headless).",
    )(f)
    f = click.option(
        "--web", is_flag=True, help="Serve the web viewer (prints its URL; Ctrl-C to stop)."
    )(f)
    f = click.option("--spawn", is_flag=True, help="Spawn the native rerun viewer.")(f)
    f = click.option(
        "--web-port", type=int, default=9090, show_default=True, help="HTTP port of the web viewer."
    )(f)
    f = click.option(
        "--grpc-port",
        type=int,
        default=9876,
        show_default=True,
        help="gRPC port the web viewer reads from.",
    )(f)
    f = click.option("--open-browser/--no-open-browser", default=False, show_default=True)(f)
    return f


def _open_sinks(rec, bp, save, web, spawn, web_port, grpc_port, open_browser) -> str | None:
    """Attach the chosen sinks to ``rec``; returns the web viewer URL if serving."""
    import rerun as rr

    url = None
    if sum(bool(x) for x in (save, web, spawn)) > 1:
        fail("choose one of --save, --web, --spawn")
    if save:
        Path(save).parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(save), default_blueprint=bp)
    elif web:
        grpc_url = rec.serve_grpc(grpc_port=grpc_port, default_blueprint=bp)
        rr.serve_web_viewer(web_port=web_port, open_browser=open_browser, connect_to=grpc_url)
        url = f"http://127.0.0.1:{web_port}/?url={grpc_url}"
    elif spawn:
        rec.spawn(default_blueprint=bp)
    return url


def _wait_for_ctrl_c(url: str) -> None:
    click.echo(f"web viewer: {url}  (Ctrl-C to stop)", err=True)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *a: stop.set())
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    while not stop.wait(0.2):
        pass


@click.command()
@click.argument("path", type=click.Path(dir_okay=False, path_type=Path))
@_sink_options
def view(path: Path, save, web, spawn, web_port, grpc_port, open_browser) -> None:
    """Convert a recording to rerun: per set setpoint vs tension, voltage with its FF and FB
    parts and the hysteresis loop; the fleet's tensions and errors, the membrane stress and
    wrinkle maps and the event log. Without a sink option it writes PATH with suffix .rrd.
    """
    import rerun as rr

    from logs import columns, reader
    from logs import rerun_convert as rc
    from logs.reader import RecordingError

    t0 = time.perf_counter()
    try:
        reader.check_file(path)
    except RecordingError as e:
        fail(str(e))
    if not (save or web or spawn):
        save = path.with_suffix(".rrd")
    chans = reader.summary_channels(path)
    state_ids = sorted(
        {sid for c in (chans or {}).values() if (sid := _state_set_id(c)) is not None}
    )
    rec = rr.RecordingStream("sma-logs", recording_id=path.stem)
    if state_ids:
        # a closed file lists its channels in the summary: open the sink with the blueprint
        # first, then stream the State rows to rerun while the rest of the file is parsed
        membrane = any(c.msg_type == "membrane_state" and not c.raw for c in chans.values())
        # the loop's input (the membrane sensor) was recorded: the loop may have run
        sensed = any(c.msg_type == "membrane_sense" and not c.raw for c in chans.values())
        bp = rc.blueprint(state_ids, membrane, _worst(path), flatness=sensed)
        url = _open_sinks(rec, bp, save, web, spawn, web_port, grpc_port, open_browser)
        rc.send_series_styles(rec, state_ids)
        stream = rc.StateStream(rec)

        def on_rows(tab: columns.Table) -> None:
            if tab.msg_type == "state" and tab.set_id is not None:
                stream.add(tab.set_id, rc.state_columns(tab))

        try:
            loaded = columns.load(
                path, types=VIEW_TYPES, on_rows=on_rows, fields={"state": rc.STATE_FIELDS}
            )
        except RecordingError as e:
            rec.disconnect()
            if save:
                Path(save).unlink(missing_ok=True)
            fail(str(e))
        counts = {"state_samples": stream.finish(), **rc.convert_low_rate(loaded, rec)}
        n_sets = len(state_ids)
        t1 = None
    else:  # no summary (or no State channel): load everything, then convert
        try:
            loaded = columns.load(path, types=VIEW_TYPES)
        except RecordingError as e:
            fail(str(e))
        states = loaded.set_tables("state")
        if not states and not loaded.by_type("membrane_state"):
            fail(f"{path}: no State or MembraneState messages to plot")
        t1 = time.perf_counter()
        bp = rc.blueprint(
            sorted(states),
            bool(loaded.by_type("membrane_state")),
            rc.worst_sets(loaded),
            flatness=rc.flatness_ran(loaded),
        )
        url = _open_sinks(rec, bp, save, web, spawn, web_port, grpc_port, open_browser)
        counts = rc.convert(loaded, rec)
        n_sets = len(states)
    rec.flush()
    t2 = time.perf_counter()
    if loaded.invalid:
        click.echo(f"warning: {loaded.invalid} invalid messages skipped", err=True)
    if t1 is None:
        timing = f"read and convert {t2 - t0:.2f} s, streamed"
    else:
        timing = f"read {t1 - t0:.2f} s, convert {t2 - t1:.2f} s"
    click.echo(
        f"{path}: {counts['state_samples']} samples of {n_sets} sets, "
        f"{counts['membrane']} membrane states, {counts['events']} events "
        f"({timing})" + (f" -> {save}" if save else ""),
        err=True,
    )
    if url:
        _wait_for_ctrl_c(url)
    rec.disconnect()


VIEW_TYPES = ("state", "membrane_state", "event", "supervisor_event")
WORST_MAX_BYTES = 200e6  # above this the focus view is left out (it needs a first pass)


def _worst(path: Path) -> list[int]:
    """The worst sets for the focus view: a first, light pass over the State rows (skipped
    for files over WORST_MAX_BYTES, whose streaming must not read them twice)."""
    from logs import columns
    from logs import rerun_convert as rc
    from logs.reader import RecordingError

    if path.stat().st_size > WORST_MAX_BYTES:
        return []
    try:
        loaded = columns.load(
            path,
            types=("state", "supervisor_event", "setpoint"),
            fields={"state": ("t_ns", "setpoint_n", "tension_n", "mode")},
        )
    except RecordingError:
        return []
    return rc.worst_sets(loaded)


def _state_set_id(c) -> int | None:
    """Set id of a State channel of ours (None for other channels)."""
    from contract import wire

    if c.msg_type != "state" or c.raw:
        return None
    try:
        return wire.parse_key(c.topic).set_id
    except ValueError:
        return None


@click.command()
@click.option("--fleet", default="demo", show_default=True)
@zenoh_options()
@click.option("--duration", "duration_s", type=float, help="Stop after S seconds.")
@click.option(
    "--period", "period_s", type=float, default=0.1, show_default=True, help="Batch period (s)."
)
@click.option(
    "--sets", type=int, default=20, show_default=True, help="Set ids 0..N-1 in the blueprint."
)
@_sink_options
@security_options("recorder")
def live(
    fleet,
    mode,
    connect,
    security_dir,
    identity_name,
    duration_s,
    period_s,
    sets,
    save,
    web,
    spawn,
    web_port,
    grpc_port,
    open_browser,
) -> None:
    """Stream the running fleet to rerun, batched every --period; viewer failures are counted,
    never passed on to the fleet. Stops on Ctrl-C/SIGTERM or after --duration.
    """
    import rerun as rr

    from contract import wire
    from contract.session import open_session
    from logs import rerun_convert as rc
    from logs.live import run_live

    try:
        wire.check_fleet(fleet)
        from contract.credentials import tool_settings

        settings = tool_settings(
            security_dir,
            identity_name,
            fleet=fleet,
            mode=mode,
            connect=connect,
            warn=lambda m: click.echo(m, err=True),
        )
        settings.validate()
    except ValueError as e:
        fail(str(e))
    if not (save or web or spawn):
        fail("choose a sink: --save OUT.rrd, --web or --spawn")
    rec = rr.RecordingStream("sma-logs-live", recording_id=f"live-{fleet}")
    url = _open_sinks(
        rec, rc.blueprint(range(sets)), save, web, spawn, web_port, grpc_port, open_browser
    )
    if url:
        click.echo(f"web viewer: {url}", err=True)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *a: stop.set())
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    try:
        with open_session(settings=settings) as session:
            click.echo(f"streaming {wire.all_keys(fleet)} to rerun", err=True)
            st = run_live(session, fleet, rec, stop, duration_s, period_s)
    except Exception as e:
        fail(f"zenoh: {e}")
    try:
        rec.flush()
        rec.disconnect()
    except Exception as e:
        st.viewer_errors += 1
        st.last_error = str(e)
    click.echo(
        f"live: {st.received} received, {st.invalid} invalid, {st.samples_sent} samples "
        f"in {st.batches} batches, {st.viewer_errors} viewer errors"
        + (f" (last: {st.last_error})" if st.last_error else ""),
        err=True,
    )
