"""``sma-agent run`` (one agent on its DAQ channel) and ``sma-agent warmup`` (numba cache).

``run`` loads the config (``--config`` agent or fleet file, then flags on top), warms the
kernels (never on the control path), opens the zenoh session and the DAQ at 0 V, declares
the agent's keys and liveliness token, and runs the loop until SIGINT/SIGTERM; the way out
always writes 0 V, closes the channel and the session.
"""

from __future__ import annotations

import ctypes
import gc
import json
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import click

from actuator_agent.daq.base import BACKENDS
from actuator_agent.runtime.config import (
    CONTROLLER_KINDS,
    AgentConfig,
    ConfigError,
    load_agent_config,
    resolve_hard_limits,
)
from contract.cli import fail, zenoh_reason

# what `run` warms before its loop (identification kernels warm in `sma-agent warmup`)
RUN_WARMUP = (
    ("actuator_agent.model.set_model", "warmup"),
    ("actuator_agent.control.feedforward", "warmup"),
    ("actuator_agent.control.controller", "warmup"),
)


def _warm_up_or_fail(sim: bool) -> None:
    """Warm the control-path kernels (and the simulator's when ``sim``) before the loop
    starts; a failed warm-up ends the command (shared by ``run`` and ``host``)."""
    from actuator_agent.runtime.warmup import warmup

    rows = warmup(RUN_WARMUP + ((("sim.plant", None),) if sim else ()))
    errors = [r for r in rows if r["status"].startswith("error")]
    if errors:
        fail(f"kernel warm-up failed: {errors[0]['module']}: {errors[0]['status']}", code=1)


def _load_model_or_fail(path: str | None, prefix: str) -> Any:
    """The SetModel at ``path`` (None when no path is given); an unreadable or invalid file
    ends the command with ``prefix`` before its message (shared by ``run`` and ``host``)."""
    if not path:
        return None
    from actuator_agent.model.set_model import SetModel

    try:
        return SetModel.load(path)
    except (OSError, ValueError) as e:
        fail(f"{prefix}model file {path}: {e}")


def _low_latency_process() -> None:
    """Best effort: 1 us timer slack (Linux) and a frozen GC heap, for lower tick jitter."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(29, 1000, 0, 0, 0)  # PR_SET_TIMERSLACK, ns
    except (OSError, AttributeError):
        pass
    gc.collect()
    gc.freeze()


REALTIME_PRIORITY = 10  # SCHED_FIFO priority of the loop thread (1..99; low, leaves room)


def _realtime(cfg: AgentConfig) -> str | None:
    """SCHED_FIFO for the calling (loop) thread, and one priority below it for the process's
    other threads (zenoh's, the telemetry publishers): they take the GIL for their callbacks,
    and one preempted by an unrelated process while holding it would stall the loop thread
    behind it (priority inversion). Returns None when applied, else why not (the agent then
    runs with normal scheduling: slower to wake under load, never unsafe)."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY))
        if os.environ.get("SMA_RT_LOOP_ONLY") != "1":
            me = threading.get_native_id()
            for tid in os.listdir("/proc/self/task"):
                if int(tid) != me:
                    try:
                        os.sched_setscheduler(
                            int(tid), os.SCHED_FIFO, os.sched_param(REALTIME_PRIORITY - 1)
                        )
                    except ProcessLookupError:
                        pass  # the thread ended meanwhile
    except (PermissionError, OSError, AttributeError) as e:
        why = f"{type(e).__name__}: {e}"
        click.echo(
            f"agent {cfg.fleet}/{cfg.set_id}: realtime scheduling not applied ({why}); "
            "running with normal scheduling (grant CAP_SYS_NICE or an rtprio limit)",
            err=True,
        )
        return why
    return None


def _nidaqmx_missing() -> str | None:
    """Why the NI-DAQmx backend cannot work here (package or driver missing), else None."""
    try:
        import nidaqmx.system
    except ImportError as e:
        return f"the nidaqmx Python package is not importable ({e})"
    try:
        nidaqmx.system.System.local().driver_version  # noqa: B018 - raises without a driver
    except Exception as e:  # DaqNotFoundError and friends
        return f"{type(e).__name__}: {e}"
    return None


@click.command()
@click.option("--fleet", help="Fleet name (key prefix sma/<fleet>/...).")
@click.option("--set-id", type=int, help="Which SMA set this agent drives (0..999).")
@click.option("--daq", type=click.Choice(BACKENDS), help="DAQ backend.")
@click.option("--ao", help="NI analog output channel to the converter, e.g. Dev1/ao0.")
@click.option("--ai", help="NI analog input channel from the gauge amplifier, e.g. Dev1/ai0.")
@click.option("--model", "model_file", type=click.Path(dir_okay=False), help="Model file (JSON).")
@click.option("--controller", type=click.Choice(CONTROLLER_KINDS), help="Control law.")
@click.option("--rate-hz", type=float, help="Loop rate (default 100, up to 1000).")
@click.option("--connect", multiple=True, help="Zenoh endpoint(s), e.g. tcp/127.0.0.1:7447.")
@click.option("--listen", multiple=True, help="Zenoh endpoint(s) to listen on (optional).")
@click.option(
    "--config", "config_file", type=click.Path(dir_okay=False), help="Agent or fleet TOML."
)
@click.option("--plant", "plant_file", type=click.Path(dir_okay=False), help="sim: plant TOML.")
@click.option("--seed", type=int, help="sim: plant noise seed.")
@click.option("--model-dir", help="Where `identify` stores new models (default ./models).")
@click.option("--state-every", type=int, help="Publish State every N ticks (default 1).")
@click.option("--duration-s", type=float, help="Stop after this long (tests, benchmarks).")
@click.option(
    "--realtime",
    is_flag=True,
    help="Run the loop with SCHED_FIFO priority 10 (needs CAP_SYS_NICE or an rtprio limit; "
    "without it: a warning event and normal scheduling). Also `realtime = true` in the config.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the exit summary as JSON.")
def run(**kw) -> None:
    """Run one agent: read -> update -> write on its DAQ channel, commanded over zenoh.

    Example: sma-agent run --fleet demo --set-id 3 --daq zenoh-sim --connect tcp/127.0.0.1:7447
    """
    t_start = time.monotonic()
    cfg = _config_from(kw)
    warn_if_insecure(cfg)
    stop = threading.Event()
    looping = threading.Event()

    def _stop(signum, frame):
        stop.set()
        if not looping.is_set():  # still starting: nothing is energised, leave right away
            raise SystemExit(0)

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)

    _warm_up_or_fail(cfg.daq.backend == "sim")
    model = _load_model_or_fail(cfg.model, "")

    from actuator_agent.clock import WallClock
    from actuator_agent.daq.base import DaqError
    from actuator_agent.daq.claim import claim_devices
    from actuator_agent.daq.registry import make_backend
    from actuator_agent.runtime.config import use_lean_zenoh_runtime
    from actuator_agent.runtime.node import AgentNode
    from contract.session import open_session

    claim = claim_devices([], who="")  # nothing to hold unless the set is on NI hardware
    if cfg.daq.backend == "nidaqmx":  # config, device, driver before zenoh: what a newcomer needs
        try:
            make_backend(cfg.daq, clock=WallClock())  # no side effect: nidaqmx loads on open
        except (DaqError, ValueError) as e:
            fail(f"set {cfg.set_id}: {e}", code=1)
        try:  # nidaqmx: refused at start when another process holds the device
            claim = claim_devices([cfg], who=f"agent {cfg.set_id}")
        except DaqError as e:
            fail(f"set {cfg.set_id}: {e}", code=1)
        why = _nidaqmx_missing()
        if why is not None:
            claim.close()  # an error exit releases the device (the CLI may run in-process)
            d = cfg.daq
            fail(
                f"set {cfg.set_id}: NI-DAQmx driver not found for set {cfg.set_id} (ao "
                f"{d.ao_channel}, ai {d.ai_channel}): {why}; install NI-DAQmx "
                "(https://www.ni.com/en/support/downloads/drivers/download.ni-daq-mx.html) or "
                "use --daq sim / --daq zenoh-sim",
                code=1,
            )
    use_lean_zenoh_runtime()  # before the first session: one zenoh worker thread
    spin_ns = 200_000 if cfg.rate_hz >= 300 else 0
    clock = WallClock(spin_ns=spin_ns)
    try:
        session = open_session(settings=cfg.zenoh)
    except Exception as e:
        claim.close()
        fail(
            f"cannot open a zenoh session on {', '.join(cfg.zenoh.connect)}: {zenoh_reason(e)} "
            "(is the fleet's router running?)",
            code=1,
        )
    with session, claim:
        try:
            daq = make_backend(cfg.daq, clock=clock, session=session)
            node = AgentNode(cfg, session, daq, clock, model=model, model_path=cfg.model)
        except (DaqError, ValueError) as e:
            fail(f"set {cfg.set_id}: {e}", code=1)
        realtime = "off"
        try:
            node.prime()
            try:
                node.start()
            except DaqError as e:
                fail(f"set {cfg.set_id}: {e}", code=1)
            ready_s = time.monotonic() - t_start
            click.echo(
                f"agent {cfg.fleet}/{cfg.set_id} ready in {ready_s:.2f} s "
                f"(daq {cfg.daq.backend}, {cfg.rate_hz:g} Hz)",
                err=True,
            )
            _low_latency_process()
            if cfg.realtime:
                why = _realtime(cfg)
                realtime = "fifo" if why is None else "refused"
                if why is not None:
                    node.emit(
                        "info",
                        f"realtime scheduling not applied: {why}; normal scheduling",
                        "warning",
                        {"realtime": "refused"},
                    )
            if kw.get("duration_s"):
                timer = threading.Timer(kw["duration_s"], stop.set)
                timer.daemon = True
                timer.start()
            looping.set()
            node.run(stop)
        finally:
            node.close()
        st = node.loop.stats
        summary = {
            "fleet": cfg.fleet,
            "set_id": cfg.set_id,
            "ticks": st.ticks,
            "missed_deadlines": st.missed_deadlines,
            "jitter_us": st.jitter_us(),
            "rejected_inputs": node.rejected_inputs,
            "telemetry_failures": st.telemetry_failures,
            "state_published": node.state_published,
            "state_dropped": node.state_dropped,
            "final_mode": node.loop.mode.value,
            "final_voltage_v": daq.last_voltage_v,
            "realtime": realtime,
        }
    if kw.get("as_json"):
        click.echo(json.dumps(summary))
    else:
        j = summary["jitter_us"]
        click.echo(
            f"agent {cfg.fleet}/{cfg.set_id} stopped at 0 V: {st.ticks} ticks, "
            f"{st.missed_deadlines} missed deadlines, jitter p50 {j['p50']:.0f} us "
            f"p99 {j['p99']:.0f} us, {node.rejected_inputs} rejected inputs",
            err=True,
        )


def warn_if_insecure(cfg: AgentConfig) -> None:
    """The insecure warning every process on an unauthenticated session prints (stderr)."""
    if not cfg.zenoh.user:
        from contract.credentials import insecure_warning

        click.echo(insecure_warning(cfg.fleet, on_purpose=cfg.insecure), err=True)


def _config_from(kw: dict) -> AgentConfig:
    try:
        if kw.get("config_file"):
            cfg = load_agent_config(
                kw["config_file"], set_id=kw.get("set_id"), fleet=kw.get("fleet")
            )
        else:
            if kw.get("fleet") is None or kw.get("set_id") is None or kw.get("daq") is None:
                fail("--fleet, --set-id and --daq are required (or give --config FILE)")
            cfg = AgentConfig(fleet=kw["fleet"], set_id=kw["set_id"])
        if kw.get("daq"):
            cfg.daq.backend = kw["daq"]
        if kw.get("ao"):
            cfg.daq.ao_channel = kw["ao"]
        if kw.get("ai"):
            cfg.daq.ai_channel = kw["ai"]
        if kw.get("model_file"):
            cfg.model = kw["model_file"]
        if kw.get("controller"):
            cfg.controller = kw["controller"]
        if kw.get("rate_hz") is not None:
            cfg.rate_hz = kw["rate_hz"]
            cfg.daq.rate_hz = kw["rate_hz"]
        if kw.get("connect"):
            cfg.zenoh.connect = list(kw["connect"])
        if kw.get("listen"):
            cfg.zenoh.listen = list(kw["listen"])
        if kw.get("plant_file"):
            cfg.daq.plant_file = kw["plant_file"]
        if kw.get("seed") is not None:
            cfg.daq.seed = kw["seed"]
        if kw.get("model_dir"):
            cfg.model_dir = str(Path(kw["model_dir"]).resolve())  # as typed, from the cwd
        if kw.get("state_every") is not None:
            cfg.state_every = kw["state_every"]
        if kw.get("realtime"):
            cfg.realtime = True
        if cfg.hard is None:
            resolve_hard_limits(cfg, kw.get("config_file"))
        cfg.validate("command line" if not kw.get("config_file") else kw["config_file"])
    except ConfigError as e:
        fail(str(e))
    return cfg


@click.command()
@click.option("--json", "as_json", is_flag=True, help="Print per-module results as JSON.")
def warmup(as_json: bool) -> None:
    """Compile every numba kernel into the on-disk cache (idempotent; run once per install).

    Agents warm what they use before their loop starts; running this first makes 20 agents
    that start together load from the cache instead of compiling.
    """
    from actuator_agent.runtime.warmup import warmup as do_warmup

    t0 = time.perf_counter()
    rows = do_warmup()
    total = time.perf_counter() - t0
    if as_json:
        click.echo(json.dumps({"modules": rows, "seconds": round(total, 3)}))
    else:
        for r in rows:
            click.echo(f"{r['module']:<46} {r['status']:<12} {r['seconds']:.2f} s")
        click.echo(f"warm-up done in {total:.2f} s")
    if any(r["status"].startswith("error") for r in rows):
        sys.exit(1)
