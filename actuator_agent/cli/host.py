"""``sma-agent host``: every set of one DAQ device in one process (runtime/host.py).

The sets come from agent files (``--config`` once per set, as ``sma-supervisor launch``
writes them) or from one fleet file with ``--set-id`` once per set. The zenoh settings (the
host's identity when the fleet is secured) are the first file's. The way out always writes
0 V on every channel, closes the device and the session.
"""

from __future__ import annotations

import json
import signal
import threading
import time

import click

from actuator_agent.cli.run import (
    _load_model_or_fail,
    _low_latency_process,
    _realtime,
    _warm_up_or_fail,
    warn_if_insecure,
)
from actuator_agent.runtime.config import (
    AgentConfig,
    ConfigError,
    load_agent_config,
    use_bundle_identity,
)
from contract.cli import fail

#: ``--kernels auto`` interprets the kernels up to this many set ticks per second (sets x
#: rate): an interpreted tick with a model costs a few times a compiled one (bench/NOTES.md),
#: so 20 sets at 100 Hz take a few % of a core; beyond it numba pays for its memory.
PYTHON_KERNELS_MAX_TICKS_PER_S = 2000.0


def choose_kernels(choice: str, cfgs: list[AgentConfig]) -> str:
    """The kernel engine for a host of ``cfgs`` (``--kernels``), set for this process.

    ``auto``: ``SMA_KERNELS`` when set; else numba for the sim backend (its in-process plants
    are numba kernels anyway) or above :data:`PYTHON_KERNELS_MAX_TICKS_PER_S`, python below.
    """
    import os

    from actuator_agent import _jit

    if choice == "auto":
        env = os.environ.get(_jit.ENV, "").strip().lower()
        if env:
            choice = env
        elif cfgs[0].daq.backend == "sim":
            choice = "numba"
        else:
            ticks = sum(c.rate_hz for c in cfgs)
            choice = "python" if ticks <= PYTHON_KERNELS_MAX_TICKS_PER_S else "numba"
    try:
        _jit.use_engine(choice)
    except (ValueError, RuntimeError) as e:
        fail(str(e))
    return choice


def _configs(config_files: tuple[str, ...], set_ids: tuple[int, ...]) -> list[AgentConfig]:
    try:
        if len(config_files) == 1 and set_ids:
            return [load_agent_config(config_files[0], set_id=i) for i in set_ids]
        if set_ids:
            fail("give --set-id only with a single fleet file (--config FLEET.toml)")
        return [load_agent_config(f) for f in config_files]
    except ConfigError as e:
        fail(str(e))
    raise AssertionError("unreachable")


@click.command()
@click.option("--name", required=True, help="Host name (the device group, e.g. Dev1).")
@click.option(
    "--config",
    "config_files",
    multiple=True,
    required=True,
    type=click.Path(dir_okay=False),
    help="Agent file of one set (repeat), or one fleet file with --set-id.",
)
@click.option("--set-id", "set_ids", type=int, multiple=True, help="With a fleet file: a set.")
@click.option("--connect", multiple=True, help="Zenoh endpoint(s), overrides the files'.")
@click.option("--duration-s", type=float, help="Stop after this long (tests, benchmarks).")
@click.option("--realtime", is_flag=True, help="SCHED_FIFO for the cycle thread (as `run`).")
@click.option("--json", "as_json", is_flag=True, help="Print the exit summary as JSON.")
@click.option(
    "--kernels",
    type=click.Choice(("auto", "numba", "python")),
    default="auto",
    show_default=True,
    help="Kernel engine: numba, or the same kernels interpreted (no numba/scipy loaded); "
    "auto: python unless the sim backend or the tick rate needs numba (SMA_KERNELS wins).",
)
def host(name, config_files, set_ids, connect, duration_s, realtime, as_json, kernels) -> None:
    """Run every set of one DAQ device: one read, every set's control step, one write.

    Example: sma-agent host --name Dev1 --config fleet.toml --set-id 0 --set-id 1
    """
    t_start = time.monotonic()
    cfgs = _configs(config_files, set_ids)
    for c in cfgs:
        if c.security_dir is not None:  # a secured fleet file: the host's own identity
            from contract.credentials import host_identity

            try:
                use_bundle_identity(c, host_identity(name), config_files[0])
            except ConfigError as e:
                fail(str(e))
    warn_if_insecure(cfgs[0])
    if connect:
        for c in cfgs:
            c.zenoh.connect = list(connect)
    if realtime:
        for c in cfgs:
            c.realtime = True
    from actuator_agent.runtime.host import check_host_configs

    try:
        check_host_configs(name, cfgs)
    except (ConfigError, ValueError) as e:
        fail(str(e))
    stop = threading.Event()
    looping = threading.Event()

    def _stop(signum, frame):
        stop.set()
        if not looping.is_set():
            raise SystemExit(0)

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)

    engine = choose_kernels(kernels, cfgs)
    if engine == "numba":
        _warm_up_or_fail(cfgs[0].daq.backend == "sim")
    models = [_load_model_or_fail(c.model, f"set {c.set_id}: ") for c in cfgs]

    from actuator_agent.clock import WallClock
    from actuator_agent.daq.base import DaqError
    from actuator_agent.daq.claim import claim_devices
    from actuator_agent.runtime.config import use_lean_zenoh_runtime
    from actuator_agent.runtime.host import Host
    from contract.session import open_session

    try:
        claim = claim_devices(cfgs, who=f"host {name}")
    except DaqError as e:
        fail(str(e), code=1)
    use_lean_zenoh_runtime()
    rate = cfgs[0].rate_hz
    clock = WallClock(spin_ns=200_000 if rate >= 300 else 0)
    try:
        session = open_session(settings=cfgs[0].zenoh)
    except Exception as e:
        claim.close()  # an error exit releases the devices (the CLI may run in-process)
        fail(f"host {name}: cannot open zenoh session on {cfgs[0].zenoh.connect}: {e}", code=1)
    rt = "off"
    with session, claim:
        try:
            h = Host(name, cfgs, session, clock, models=models)
        except (DaqError, ValueError) as e:
            fail(f"host {name}: {e}", code=1)
        try:
            h.prime()
            try:
                h.start()
            except DaqError as e:
                fail(f"host {name}: {e}", code=1)
            click.echo(
                f"host {name} ready in {time.monotonic() - t_start:.2f} s: sets "
                f"{', '.join(str(c.set_id) for c in cfgs)} (daq {cfgs[0].daq.backend}, "
                f"{rate:g} Hz, {engine} kernels)",
                err=True,
            )
            _low_latency_process()
            if cfgs[0].realtime:
                why = _realtime(cfgs[0])
                rt = "fifo" if why is None else "refused"
                if why is not None:
                    for n in h.nodes:
                        n.emit("info", f"realtime scheduling not applied: {why}", "warning", {})
            if duration_s:
                timer = threading.Timer(duration_s, stop.set)
                timer.daemon = True
                timer.start()
            looping.set()
            h.run(stop)
        finally:
            h.close()
        summary = {**h.summary(), "realtime": rt, "kernels": engine}
    if as_json:
        click.echo(json.dumps(summary))
    else:
        j = summary["jitter_us"]
        click.echo(
            f"host {name} stopped at 0 V: {summary['cycles']} cycles, "
            f"{summary['missed_deadlines']} missed deadlines, jitter p50 {j['p50']:.0f} us "
            f"p99 {j['p99']:.0f} us, {summary['crashes']} set crashes",
            err=True,
        )
