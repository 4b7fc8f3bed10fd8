"""``sma-sim fleet``: serve 20 simulated sets and the membrane over zenoh in real time."""

from __future__ import annotations

import json
import signal
import threading
import time

import click

from contract.cli import fail, security_options

#: zenoh's own wait before a DROP message is dropped (us): the fleet's plant loop publishes
#: DaqAi with DROP and must not stall behind a full queue (contract/session.py)
ZENOH_DROP_WAIT_US = 1000


#: zenoh's shared-memory transport off in the plant process: on by default, it maps and
#: fills a pool (16 MB by zenoh's default) for the messages over its size threshold (here
#: only the membrane's ~1 Hz state and sensor frames, which loopback TCP carries as well),
#: all of it counted in this process's memory (bench/NOTES.md)
ZENOH_NO_SHM = {"transport/shared_memory/enabled": False}

#: how long ``sma-sim fleet`` waits for its membrane worker to build the film
WORKER_READY_TIMEOUT_S = 120.0


def numba_without_scipy_linalg() -> None:
    """Import numba with scipy.linalg hidden, in the plant process only.

    At import numba probes for scipy's BLAS by importing scipy.linalg (tens of MB,
    bench/NOTES.md); the plant kernels (sim.fleet, sim.plant_kernel) call no BLAS or LAPACK
    routine. The probe's answer only picks how a kernel's ``np.inner``/``np.vdot`` is built
    (a plain loop without BLAS), which the plant kernels do not use; ``np.dot`` or
    ``np.linalg`` in a kernel still import scipy.linalg when that kernel is compiled, since
    it is importable again after the probe. Nothing happens when numba or scipy.linalg is
    already loaded.
    """
    import sys

    if "numba" in sys.modules or "scipy.linalg" in sys.modules:
        return
    sys.modules["scipy.linalg"] = None  # type: ignore[assignment]  # "import halted"
    try:
        import numba.np.arraymath  # noqa: F401  its BLAS probe runs here, once
    finally:
        del sys.modules["scipy.linalg"]


@click.command()
@click.option("--fleet", "fleet_name", required=True, help="Fleet name (keys sma/<fleet>/...).")
@click.option("--sets", "n_sets", type=int, default=20, show_default=True, help="Number of sets.")
@click.option("--connect", multiple=True, help="Zenoh endpoint(s) to connect to.")
@click.option("--listen", multiple=True, help="Zenoh endpoint(s) to listen on.")
@click.option("--plant", "plant_file", type=click.Path(dir_okay=False), help="Plant TOML.")
@click.option("--seed", type=int, default=0, show_default=True, help="Spread/noise seed.")
@click.option(
    "--membrane-hz",
    type=float,
    default=1.0,
    show_default=True,
    help="MembraneState rate (0: no membrane worker).",
)
@click.option(
    "--membrane-nice",
    type=click.IntRange(0, 19),
    default=None,
    help="Niceness added to the membrane worker process, below the plants and the agents "
    "(default: FleetServerConfig.membrane_nice).",
)
@click.option("--mesh-div", type=int, default=None, help="Membrane mesh cells per side.")
@click.option(
    "--ai-rate-hz",
    type=float,
    default=10.0,
    show_default=True,
    help="Minimum AI rate per set (AI also answers every AO).",
)
@click.option(
    "--ao-timeout-s",
    type=float,
    default=0.5,
    show_default=True,
    help="A set with no AO for this long is put to 0 V (simulated hardware watchdog).",
)
@click.option(
    "--disturbance",
    default=None,
    help="Film disturbance: hot-spot | quadratic | dead-set:N (join with +). It moves the "
    "clamps (coupled tensions) and enters the membrane metrics.",
)
@click.option(
    "--disturbance-schedule",
    "schedule",
    default=None,
    help="Disturbances that change in time (sim.disturbance): a .toml schedule file or "
    "'kind,key=value,...;...', e.g. 'moving-hot-spot,delta_t_k=25,center_m=-0.2:0,"
    "velocity_m_per_s=0.00083:0'. Not with --disturbance.",
)
@click.option(
    "--sensor/--no-sensor",
    default=True,
    show_default=True,
    help="Publish membrane sensor frames (strains, wrinkle map) on sma/<fleet>/membrane/sense.",
)
@click.option("--sensor-noise", type=float, default=2.0, show_default=True, help="Microstrain.")
@click.option("--sensor-latency-s", type=float, default=0.3, show_default=True)
@click.option("--sensor-drop", type=float, default=0.0, show_default=True, help="Drop probability.")
@click.option("--duration-s", type=float, default=None, help="Stop after this long.")
@click.option(
    "--plant-change",
    "plant_changes",
    multiple=True,
    help="At simulated time t_s change every set's plant, e.g. 't_s=60,ambient_c=40' or "
    "'t_s=120,environment=forced-air' (repeat for a schedule).",
)
@click.option(
    "--kernels",
    type=click.Choice(["auto", "aot", "numba"]),
    default="auto",
    show_default=True,
    help="The plants' compiled loop: aot = the ahead-of-time build (sma-sim build-kernels; "
    "no numba in this process), numba = just in time, auto = aot when built, else numba.",
)
@security_options("fleet-sim")
@click.option("--json", "as_json", is_flag=True, help="Print the exit counters as JSON.")
def fleet(
    fleet_name,
    n_sets,
    connect,
    listen,
    plant_file,
    seed,
    membrane_hz,
    membrane_nice,
    mesh_div,
    ai_rate_hz,
    ao_timeout_s,
    disturbance,
    schedule,
    sensor,
    sensor_noise,
    sensor_latency_s,
    sensor_drop,
    duration_s,
    plant_changes,
    kernels,
    as_json,
    security_dir,
    identity_name,
) -> None:
    """Run the simulated plants + membrane in real time and serve their DAQ channels.

    Agents started with `sma-agent run --daq zenoh-sim` drive these sets as if they were
    hardware. Multicast scouting is off: give explicit loopback endpoints, e.g.
    `sma-sim fleet --fleet demo --connect tcp/127.0.0.1:7447`.
    """
    from sim.fleet_server import FleetServer, FleetServerConfig, MembraneWorker

    cfg = FleetServerConfig(
        fleet=fleet_name,
        n_sets=n_sets,
        ai_rate_hz=ai_rate_hz,
        ao_timeout_s=ao_timeout_s,
        membrane_hz=membrane_hz,
        mesh_div=mesh_div,
        **({} if membrane_nice is None else {"membrane_nice": membrane_nice}),
    )
    try:
        cfg.validate()
    except ValueError as e:
        fail(str(e))
    if not connect and not listen:
        fail("give --connect ENDPOINT and/or --listen ENDPOINT (multicast discovery is off)")
    params = None
    if plant_file:
        from sim.plant_params import PlantParams

        try:
            params = PlantParams.from_toml(plant_file)
        except (OSError, ValueError) as e:
            fail(f"plant file {plant_file}: {e}")
    try:
        changes = [parse_plant_change(c) for c in plant_changes]
    except ValueError as e:
        fail(str(e))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: stop.set())
    signal.signal(signal.SIGINT, lambda *a: stop.set())

    if n_sets % 4 and membrane_hz > 0:
        fail(
            f"--sets {n_sets}: the film holds 'n per edge' sets, use a multiple of 4 "
            "(or --membrane-hz 0 for uncoupled sets)"
        )
    kernel, kernel_name = _plant_kernel(kernels)
    from sim.fleet import SimFleet
    from sim.membrane import MembraneConfig, parse_disturbance

    if disturbance is not None:
        try:
            parse_disturbance(disturbance, n_sets)
        except ValueError as e:
            fail(f"--disturbance {disturbance!r}: {e}")
        if n_sets % 4:
            fail(f"--disturbance needs the membrane: --sets {n_sets} is not a multiple of 4")
    sched_kw, sensor_kw = _film_options(
        n_sets, disturbance, schedule, sensor, sensor_noise, sensor_latency_s, sensor_drop, seed
    )
    sensor_kw = dict(sensor_kw, fleet=fleet_name) if sensor_kw is not None else None
    worker = (
        MembraneWorker(
            n_sets,
            mesh_div,
            nice=cfg.membrane_nice,
            disturbance=disturbance,
            schedule=sched_kw,
            sensor=sensor_kw,
        )
        if membrane_hz > 0
        else None
    )

    import numpy as np

    # the worker builds the film anyway: its boundary stiffness (and a static disturbance's
    # thermal displacement) couple the plants here, so this process never builds a second one
    film = worker.wait_ready(WORKER_READY_TIMEOUT_S) if worker is not None else {}
    if worker is not None and not film:
        worker.close()
        fail("the membrane worker did not start (see its error above)", code=1)
    if n_sets % 4:
        membrane = False
    else:
        kw = {"sets_per_edge": n_sets // 4}
        if mesh_div is not None:
            kw["mesh_div"] = mesh_div
        membrane = MembraneConfig(**kw)
    try:
        if film:
            sim_fleet = SimFleet(
                n_sets=n_sets,
                params=params,
                seed=seed,
                boundary_stiffness_n_per_m=np.asarray(film["boundary_stiffness"]),
                kernel=kernel,
            )
        else:
            sim_fleet = SimFleet(
                n_sets=n_sets, params=params, seed=seed, membrane=membrane, kernel=kernel
            )
        if disturbance is not None:
            sim_fleet.set_disturbance(disturbance)
            if film.get("u_th") is not None:
                sim_fleet.set_thermal_displacement(np.asarray(film["u_th"]))
        if changes:
            sim_fleet.schedule_changes(changes)
    except (ValueError, TypeError) as e:
        if worker is not None:
            worker.close()
        fail(f"cannot build the simulated fleet: {e}")

    from contract.session import ZenohSettings, open_session

    # listening only: be the router the agents connect to; otherwise a client of a router
    mode = "router" if listen and not connect else "client"
    # the plant loop publishes DaqAi with DROP: never wait 50 ms for a full queue there
    if security_dir:  # a client of the secured router as fleet-sim (daq/ao only from agents)
        from contract.credentials import SecurityError, tool_settings

        try:
            settings = tool_settings(
                security_dir, identity_name, fleet=fleet_name, mode="client", connect=connect
            )
        except (SecurityError, OSError) as e:
            fail(str(e))
        settings.drop_wait_us = ZENOH_DROP_WAIT_US
        settings.extra.update(ZENOH_NO_SHM)
    else:
        from contract.credentials import insecure_warning

        click.echo(insecure_warning(fleet_name), err=True)
        settings = ZenohSettings(
            mode=mode,
            connect=list(connect),
            listen=list(listen),
            drop_wait_us=ZENOH_DROP_WAIT_US,
            extra=dict(ZENOH_NO_SHM),
        )
    try:
        session = open_session(settings=settings)
    except Exception as e:
        if worker is not None:
            worker.close()
        fail(f"cannot open zenoh session ({list(connect) or list(listen)}): {e}", code=1)
    t0 = time.monotonic()
    from contract.ao_auth import AoKeyError

    with session:
        try:
            server = FleetServer(cfg, session, sim_fleet)
        except AoKeyError as e:
            if worker is not None:
                worker.close()
            fail(str(e))
        click.echo(
            f"sim fleet {fleet_name}: daq/ao accepted only with the key {server.ao_key_path}",
            err=True,
        )
        try:
            server.start(worker)
            extra = f" (disturbance {disturbance})" if disturbance else ""
            click.echo(f"sim fleet {fleet_name}: {n_sets} sets served{extra}", err=True)
            if duration_s:
                timer = threading.Timer(duration_s, stop.set)
                timer.daemon = True
                timer.start()
            server.run(stop)
        finally:
            server.close()
            if worker is not None:
                worker.close()
    c = dict(server.counters, seconds=round(time.monotonic() - t0, 3), kernels=kernel_name)
    c.update(server.fleet.wire_temperature_record())
    if as_json:
        click.echo(json.dumps(c))
    else:
        click.echo(f"sim fleet {fleet_name} stopped: {c}", err=True)


def _plant_kernel(choice: str):
    """The plants' loop for ``--kernels``: (callable or None for the JIT default, its name).

    The ahead-of-time build is loaded before any kernel module, and the simulator's kernel
    engine is then plain Python (sim._jit), so numba is never imported in this process."""
    if choice in ("auto", "aot"):
        from sim import fleet_aot

        try:
            run = fleet_aot.load()
        except (ImportError, OSError) as e:  # a damaged or unreadable build
            if choice == "aot":
                fail(f"--kernels aot: cannot load {fleet_aot.module_path()}: {e}")
            run = None
        if run is not None:
            from sim import _jit

            if _jit.built_with() is None:  # (in a test's process they may be built already)
                _jit.use_engine("python")
            return run, "aot"
        if choice == "aot":
            fail(
                f"--kernels aot: not built for this source ({fleet_aot.module_path()}); "
                "run `sma-sim build-kernels`"
            )
        click.echo(
            "sim fleet: plant loop compiled just in time (numba and LLVM loaded in this "
            "process); `sma-sim build-kernels` builds the ahead-of-time loop",
            err=True,
        )
    numba_without_scipy_linalg()
    return None, "numba"


@click.command("build-kernels")
@click.option("--force", is_flag=True, help="Rebuild even if a build for this source exists.")
def build_kernels(force: bool) -> None:
    """Compile the fleet's plant loop (sim.fleet_kernel.fleet_run) ahead of time into the
    cache ($SMA_AOT_DIR or ~/.cache/sma/aot), so `sma-sim fleet` runs its plants without
    numba and LLVM. Idempotent: an existing build for this source and machine is kept."""
    from sim import fleet_aot

    t0 = time.monotonic()
    path = fleet_aot.module_path()
    existed = path.is_file() and not force
    try:
        path = fleet_aot.build(force=force)
    except Exception as e:  # no C compiler, numba.pycc missing: the JIT path still works
        fail(f"ahead-of-time build failed: {e!r}", code=1)
    how = "already built" if existed else f"built in {time.monotonic() - t0:.1f} s"
    click.echo(f"plant loop {how}: {path}")


def parse_plant_change(text: str) -> tuple[float, dict]:
    """``'t_s=60,ambient_c=40'`` -> ``(60.0, {'ambient_c': 40.0})``; ValueError naming the part."""
    fields: dict = {}
    t_s = None
    for part in str(text).split(","):
        key, eq, val = part.strip().partition("=")
        if not eq or not key:
            raise ValueError(f"--plant-change {text!r}: {part!r} is not key=value")
        if key == "environment":
            fields[key] = val
            continue
        try:
            num = float(val)
        except ValueError:
            raise ValueError(f"--plant-change {text!r}: {key}={val!r} is not a number") from None
        if key == "t_s":
            t_s = num
        else:
            fields[key] = num
    if t_s is None or not t_s >= 0 or not fields:
        raise ValueError(f"--plant-change {text!r}: needs t_s=<s >= 0> and at least one field")
    return t_s, fields


def _film_options(n_sets, disturbance, schedule, sensor, noise, latency_s, drop, seed):
    """Checked --disturbance-schedule and sensor options: (schedule spec, SensorConfig kw)."""
    if schedule is not None:
        from sim.disturbance import parse_schedule_spec

        if disturbance is not None:
            fail("give --disturbance or --disturbance-schedule, not both")
        if n_sets % 4:
            fail(f"--disturbance-schedule needs the membrane: --sets {n_sets} is not 4 n")
        try:
            parse_schedule_spec(schedule, n_sets)
        except ValueError as e:
            fail(f"--disturbance-schedule {schedule!r}: {e}")
    if not sensor or n_sets % 4:
        return schedule, None
    from sim.membrane_sensor import SensorConfig

    kw = dict(strain_noise=noise, latency_s=latency_s, drop_probability=drop, seed=seed)
    try:
        SensorConfig(**kw).validate()
    except (ValueError, TypeError) as e:
        fail(f"sensor options: {e}")
    return schedule, kw
