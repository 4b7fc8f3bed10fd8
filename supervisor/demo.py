"""``sma-supervisor demo`` (``make demo``): the whole simulated 20-set membrane, one command.

Steps: models (cached, else identified on the same simulated plants), an in-process zenoh
router, ``sma-sim fleet`` (20 plants + membrane), the recorder (``sma-logs record``), 20
agents (``sma-agent run --daq zenoh-sim``), then the bundled plan
(supervisor/plans/demo.toml: uniform, step, a sine on some sets, the flatness plan against a
hot spot) during which one agent is killed (SIGKILL) and restarted by the launcher. At the
end: every agent disarmed and stopped, the recording closed, converted to rerun
(``sma-logs view --save``) and reported (``sma-logs report``). Every child is stopped by PID
and checked gone before the demo returns; children also get SIGTERM if the demo dies.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import click

from contract.cli import fail
from contract.net import loopback_endpoint

if TYPE_CHECKING:
    from supervisor.client import SupervisorClient
    from supervisor.fleet_config import FleetConfig
    from supervisor.launcher import Launcher
    from supervisor.plan import FlatnessSolver, Plan
    from supervisor.runner import _Recompute

REPO = Path(__file__).resolve().parent.parent
PLAN = Path(__file__).resolve().parent / "plans" / "demo.toml"
FLEET = Path(__file__).resolve().parent / "fleets" / "sim20.toml"
BIN = Path(sys.executable).parent


def _exe(name: str) -> str:
    p = BIN / name
    return str(p) if p.exists() else name


def _wait_log(path: Path, needle: str, timeout_s: float, proc: subprocess.Popen) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and needle in path.read_text(errors="replace"):
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.1)
    return False


def _spawn_until(
    argv: list[str],
    log: Path,
    needle: str,
    timeout_s: float,
    children: list[subprocess.Popen],
) -> subprocess.Popen:
    """Start ``argv`` (output to ``log``) and wait until ``needle`` shows in its log. The process
    goes into ``children`` before it is waited for, so it is stopped on any failure."""
    from supervisor.launcher import spawn_process

    proc = spawn_process(argv, log)
    children.append(proc)
    if not _wait_log(log, needle, timeout_s, proc):
        fail(f"{Path(argv[0]).name} {argv[1]} did not start; see {log}", code=1)
    return proc


def _prefetch_flatness(
    plan: Plan, kill_set: int, solve: FlatnessSolver, killed: tuple[int, ...] = ()
) -> list[_Recompute]:
    """Start the flatness setpoint computations in the background (cached in .cache/flatness/):
    each flatness phase's own and the contingency without the sets the demo will kill
    (``killed``: every set of the killed set's host; default the set alone)."""
    from supervisor.runner import _Recompute

    prefetch = []
    for ph in plan.phases:
        if ph.kind != "flatness":
            continue
        lost = killed or (kill_set,)
        for dead in {ph.dead_sets(), tuple(sorted({*ph.dead_sets(), *lost}))}:
            if kill_set < 0 and dead != ph.dead_sets():
                continue
            job = _Recompute(
                solve,
                (
                    plan.n_sets,
                    ph.disturbance,
                    dead,
                    plan.flatness_limits(ph),
                    ph.params.get("mean_tension_n"),
                ),
                None,
                ph.name,
                ph.index,
            )
            job.start()
            prefetch.append(job)
    return prefetch


def _prepare_models(
    fleet: FleetConfig,
    seed: int,
    model_kind: str | None,
    model_input: str | None,
    say: Callable[[str], None],
) -> None:
    """Identify (or take from .cache/models/) one model per simulated set; point the fleet at it."""
    from supervisor.demo_models import ensure_models

    n = len(fleet.sets)
    say(f"models for {n} simulated sets (cache: .cache/models/)")
    try:
        paths, fitted = ensure_models(
            n,
            seed,
            model_kind=model_kind,
            input_kind=model_input,
            progress=lambda i, p, e, s: say(
                f"  set {i}: identified, fit NRMSE {100 * e:.1f} % ({s:.1f} s)"
            ),
        )
    except Exception as e:
        fail(f"identifying the simulated sets failed: {e!r}", code=1)
    say(f"models ready ({fitted} identified now, {n - fitted} from the cache) in {paths[0].parent}")
    for s, p in zip(fleet.sets, paths, strict=True):
        s.model = p


def _start_sim(
    fleet: FleetConfig,
    plan: Plan,
    ep: str,
    seed: int,
    out: Path,
    children: list[subprocess.Popen],
    say: Callable[[str], None],
    schedule: Path | None = None,
) -> None:
    """Start ``sma-sim fleet`` (a peer with its own listen endpoint, see the report on modes).

    With a ``schedule`` (the demo's flatness-feedback phase) the film follows that file
    instead: the same hot spot, set moving when that phase starts (supervisor.flatness_demo).

    The film gets the flatness phase's disturbance (the hot spot) for the whole run, so the
    uniform phases show what it does and the flatness phase what the plan undoes.
    """
    n = len(fleet.sets)
    sim_log = out / "logs" / "sim_fleet.log"
    flat_ph = next((ph for ph in plan.phases if ph.kind == "flatness"), None)
    film = flat_ph.disturbance if flat_ph is not None and flat_ph.disturbance else None
    dist_args = ["--disturbance", film] if film and film != "none" else []
    if schedule is not None:
        dist_args, film = ["--disturbance-schedule", str(schedule)], f"{film} (schedule)"
    sim = _spawn_until(
        [
            _exe("sma-sim"),
            "fleet",
            "--fleet",
            fleet.fleet,
            "--sets",
            str(n),
            "--connect",
            ep,
            "--listen",
            loopback_endpoint(),
            "--seed",
            str(seed),
            *dist_args,
            *_security_args(fleet),
        ],
        sim_log,
        "served",
        60,
        children,
    )
    say(
        f"sma-sim fleet: {n} plants + membrane (pid {sim.pid})"
        + (f", film disturbance {film}" if dist_args else "")
    )


def _security_args(fleet: FleetConfig) -> list[str]:
    """``--security DIR`` for a child tool when the fleet has a security bundle."""
    return ["--security", str(fleet.zenoh.security)] if fleet.zenoh.security else []


def _router_extra(fleet: FleetConfig, ep: str, say: Callable[[str], None]) -> dict | None:
    """The hosted router's authentication + ACL config (secured fleet), and the console line
    naming the bundle; an unsecured fleet gets the insecure warning instead."""
    if fleet.zenoh.security is None:
        say(fleet.zenoh.insecure_warning(fleet.fleet) or "")
        return None
    from supervisor.security import router_settings

    b = fleet.zenoh.bundle()
    say(
        f"secured fleet: per-identity credentials and ACL from {b.root} "
        f"({len(b.identities)} identities, passwords mode 0600)"
    )
    return router_settings(b, [ep]).extra


def _start_recorder(
    fleet: FleetConfig,
    ep: str,
    mcap: Path,
    plan_file: str,
    out: Path,
    children: list[subprocess.Popen],
    say: Callable[[str], None],
) -> None:
    """Start ``sma-logs record`` into ``mcap``."""
    rec_log = out / "logs" / "recorder.log"
    rec = _spawn_until(
        [
            _exe("sma-logs"),
            "record",
            "-o",
            str(mcap),
            "--fleet",
            fleet.fleet,
            "--connect",
            ep,
            "--listen",
            loopback_endpoint(),
            "--plan",
            str(plan_file),
            "--config",
            str(FLEET),
            "--status-file",
            str(out / "logs" / "recorder_status.json"),
            *_security_args(fleet),
        ],
        rec_log,
        "recording",
        30,
        children,
    )
    say(f"recorder -> {mcap} (pid {rec.pid})")


def _start_agents(
    fleet: FleetConfig,
    client: SupervisorClient,
    ep: str,
    out: Path,
    stack: contextlib.ExitStack,
    say: Callable[[str], None],
) -> Launcher:
    """Prewarm the numba cache, start every agent and wait until all are live."""
    from supervisor.launcher import Launcher

    n = len(fleet.sets)
    launcher = Launcher(
        fleet,
        out / "launch",
        connect=[ep],
        on_event=lambda k, m, lv, d: (client.event(k, m, level=lv, detail=d), say(m)),
        hosts=True,  # one host process per DAQ device
    )
    stack.callback(launcher.stop)
    try:
        launcher.prewarm()
    except (RuntimeError, subprocess.TimeoutExpired) as e:
        fail(str(e), code=1)
    say("numba kernels compiled/cached (sma-agent warmup)")
    launcher.start(stagger_s=0.25)
    say(f"{n} agents starting in {len(launcher.procs)} hosts (logs in {out / 'launch' / 'logs'})")
    missing = client.view.wait_live(fleet.set_ids, 120.0)
    if missing:
        fail(f"agents {missing} did not come up; see {out / 'launch' / 'logs'}", code=1)
    say(f"all {n} agents live")
    return launcher


def _start_killer(
    plan: Plan,
    kill_set: int,
    at_s: float,
    stop: threading.Event,
    launcher: Launcher,
    client: SupervisorClient,
    say: Callable[[str], None],
) -> dict:
    """Fault injection: a thread that kills agent ``kill_set`` ``at_s`` (plan seconds) into the
    flatness phase. Returns the dict the runner is put into (key ``"r"``) once it exists."""
    runner_ref: dict = {}
    flat = next((ph for ph in plan.phases if ph.kind == "flatness"), None)
    if kill_set < 0 or flat is None:
        return runner_ref

    def killer() -> None:
        while not stop.is_set():
            r = runner_ref.get("r")
            if r is not None and r.plan_t_s >= flat.t0_s + at_s:
                pid = launcher.kill(kill_set)
                say(
                    f"FAULT INJECTION: killed the process of set {kill_set} (pid {pid}) at plan time "
                    f"{r.plan_t_s:.1f} s"
                )
                client.event(
                    "fault_injection",
                    f"demo killed agent {kill_set}",
                    level="warning",
                    detail={"set_id": kill_set, "pid": pid},
                )
                return
            time.sleep(0.05)

    threading.Thread(target=killer, daemon=True).start()
    return runner_ref


def _await_flatness(
    plan: Plan,
    prefetch: list[_Recompute],
    solve: FlatnessSolver,
    stop: threading.Event,
    say: Callable[[str], None],
) -> None:
    """Wait for the background flatness computations and resolve the plan from their cache."""
    for job in prefetch:
        while not job.done() and not stop.is_set():
            time.sleep(0.2)
        say(f"flatness {job.phase!r} without sets {list(job.args[2])}: ready ({job.seconds:.1f} s)")
    if plan.unresolved_flatness():
        plan.resolve_flatness(solve)  # from the cache just filled


def _moving_series(plan, ph, truth, mover, client, out: Path, say) -> None:
    """The moving phase's interior CV against the oracle's every 10 s: printed, saved as
    JSON and published as a ``flatness_oracle`` supervisor event (recorded, drawn by the
    rerun view)."""
    import json

    from supervisor import flatness_demo

    lim = plan.flatness_limits(ph)
    say("flatness-moving: computing the oracle every 10 s (planner told the true hot spot) ...")
    from supervisor.flatness_feedback import single_thread_blas

    with single_thread_blas():  # the hosts still run: leave them the other core
        rows = flatness_demo.oracle_series(
            truth, mover["t0_epoch_s"], lim.tension_min_n, lim.tension_max_n,
            ph.params.get("mean_tension_n"),
        )  # fmt: skip
    (out / "flatness_moving.json").write_text(json.dumps(rows, indent=1))
    for r in rows:
        say(
            f"  t {r['t_s']:6.1f} s: interior CV {100 * r['cv']:.2f} %, oracle "
            f"{100 * r['oracle_cv']:.2f} %, ratio {r['ratio']:.2f}"
        )
    if rows:
        client.event(
            "flatness_oracle",
            f"flatness-moving: interior CV vs oracle, {len(rows)} samples, worst ratio "
            f"{max(r['ratio'] for r in rows):.2f}",
            detail={
                "t_ns": [r["t_ns"] for r in rows],
                "cv": [round(r["cv"], 6) for r in rows],
                "oracle_cv": [round(r["oracle_cv"], 6) for r in rows],
            },
        )


def _convert_and_report(mcap: Path, rrd: Path, out: Path, say: Callable[[str], None]) -> None:
    """Convert the recording to rerun (``sma-logs view --save``) and print ``sma-logs report``."""
    view_log = out / "logs" / "view.log"
    say("converting the recording to rerun ...")
    v = subprocess.run(
        [_exe("sma-logs"), "view", str(mcap), "--save", str(rrd)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    view_log.write_text(v.stdout + v.stderr)
    if v.returncode != 0:
        say(f"sma-logs view failed (rc {v.returncode}); see {view_log}")
    r = subprocess.run(
        [_exe("sma-logs"), "report", str(mcap)], capture_output=True, text=True, timeout=600
    )
    click.echo(r.stdout)
    if r.returncode != 0:
        say(f"sma-logs report failed (rc {r.returncode}): {r.stderr.strip()[-500:]}")


def _watch_recorder_lag(path: Path | None, stop, say: Callable[[str], None]) -> None:
    """Say when the recorder starts lagging more than 1 s, and when it caught up again."""
    from supervisor.console import lag_text, recorder_status

    def watch() -> None:
        lagging = False
        while not stop.wait(1.0):
            st = recorder_status(path)
            if st is None:
                continue
            now = float(st.get("lag_s", 0.0)) > float(st.get("warn_lag_s", 1.0))
            if now != lagging:
                say(lag_text(st) if now else f"recorder caught up: {lag_text(st)}")
                lagging = now

    threading.Thread(target=watch, name="recorder-lag", daemon=True).start()


def _print_outputs(mcap: Path, rrd: Path, out: Path, left: list[int]) -> None:
    """Say where the results went and which processes (if any) were left behind."""
    click.echo(f"recording (MCAP): {mcap if mcap.exists() else '(none)'}")
    click.echo(
        f"rerun file (.rrd): {rrd if rrd.exists() else '(none)'}"
        + (f"   view it: rerun {rrd}" if rrd.exists() else "")
    )
    click.echo(f"logs: {out / 'logs'} and {out / 'launch' / 'logs'}")
    click.echo(f"processes left behind: {len(left)}" + (f" {left}" if left else ""))


@click.command()
@click.option(
    "--duration-scale",
    type=float,
    default=1.0,
    show_default=True,
    help="Scale every phase duration (the bundled plan is about two minutes).",
)
@click.option("--short", is_flag=True, help="A quick run: --duration-scale 0.3.")
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Output folder (default out/demo/<time>).",
)
@click.option(
    "--plan",
    "plan_file",
    type=click.Path(dir_okay=False),
    default=str(PLAN),
    show_default=False,
    help="Plan to run (default: the bundled demo plan).",
)
@click.option(
    "--kill-set",
    type=int,
    default=7,
    show_default=True,
    help="The agent killed (SIGKILL) during the flatness phase; -1: none.",
)
@click.option(
    "--kill-after-s",
    type=float,
    default=6.0,
    show_default=True,
    help="Seconds into the flatness phase (scaled) when it is killed.",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Plant spread seed.")
@click.option("--record/--no-record", default=True, show_default=True)
@click.option("--live/--no-live", default=None, help="Live table (default: on a terminal).")
@click.option("--model-kind", default=None, help="maxwell (default), preisach, ...")
@click.option("--model-input", default=None, help="voltage (default) or temperature.")
def demo(
    duration_scale: float,
    short: bool,
    out_dir: str | None,
    plan_file: str,
    kill_set: int,
    kill_after_s: float,
    seed: int,
    record: bool,
    live: bool | None,
    model_kind: str | None,
    model_input: str | None,
) -> None:
    """Run the simulated 20-set membrane end to end and print where the results went."""
    from supervisor.cli_fleet import hosted_router, stop_on_signals
    from supervisor.cli_run import print_result, run_plan
    from supervisor.client import SupervisorClient
    from supervisor.console import BurstFolder, lag_text, recorder_status, summary_lines
    from supervisor.flatness_adapter import MembraneSolver
    from supervisor.fleet_config import load_fleet
    from supervisor.launcher import stop_process
    from supervisor.plan import load_plan, scaled
    from supervisor.tomlfile import ConfigFileError

    t_demo = time.monotonic()
    scale = 0.3 if short else duration_scale
    live = sys.stderr.isatty() if live is None else live
    out = Path(out_dir) if out_dir else REPO / "out" / "demo" / time.strftime("%Y%m%d-%H%M%S")
    out.mkdir(parents=True, exist_ok=True)
    try:
        fleet = load_fleet(FLEET)
        plan = scaled(load_plan(plan_file, n_sets=len(fleet.sets)), scale)
    except (ConfigFileError, ValueError) as e:
        fail(str(e))
    n = len(fleet.sets)
    if kill_set >= n:
        fail(f"--kill-set {kill_set}: the fleet has sets 0..{n - 1}")

    def say(msg: str) -> None:
        click.echo(f"[demo {time.monotonic() - t_demo:6.1f} s] {msg}", err=True)

    # 0. flatness phases, computed in the background while the rest starts
    solve = MembraneSolver()
    # killing a set kills its host: every set of that host is lost together
    killed = tuple(s.id for s in fleet.hosts()[fleet.host_of(kill_set)]) if kill_set >= 0 else ()
    prefetch = _prefetch_flatness(plan, kill_set, solve, killed)
    if prefetch:
        say(
            f"flatness setpoints: {len(prefetch)} computations started in the background "
            "(cached in .cache/flatness/)"
        )
    # 0b. the untold, moving disturbance of a flatness-feedback phase: the film's schedule
    # file, and the loop's model built in the background (unit and basis fields, disk cache)
    fb_phase = next((ph for ph in plan.phases if ph.kind == "flatness-feedback"), None)
    sched_path = None
    if fb_phase is not None:
        from supervisor import flatness_demo

        sched_path = flatness_demo.write_static(out / "disturbance.toml")
        # a niced process fills the disk cache: building the basis fields in this process would
        # hold the GIL the setpoint stream needs; the runner's loop then only loads them
        flatness_demo.prebuild_model(out / "logs" / "flatness_model.log")
    # 1. models
    _prepare_models(fleet, seed, model_kind, model_input, say)

    ep = loopback_endpoint()
    fleet.zenoh.connect = [ep]
    children: list[subprocess.Popen] = []
    mcap = out / "demo.mcap"
    rrd = out / "demo.rrd"
    result = None
    with contextlib.ExitStack() as stack, stop_on_signals() as stop:
        # 2. router
        router = stack.enter_context(hosted_router([ep], _router_extra(fleet, ep, say)))
        say(f"zenoh router on {ep} (in this process)")

        def stop_children() -> None:
            for p in reversed(children):
                stop_process(p, timeout_s=10.0, sig=2)  # SIGINT: recorder closes its file

        stack.callback(stop_children)
        # 3. simulated fleet
        _start_sim(fleet, plan, ep, seed, out, children, say, sched_path)
        # 4. recorder
        if record:
            _start_recorder(fleet, ep, mcap, plan_file, out, children, say)
        # 5. supervisor + agents
        client = stack.enter_context(
            SupervisorClient(
                fleet.fleet,
                fleet.set_ids,
                fleet.zenoh.settings(),
                hold_token=True,
                lost_after_s=fleet.supervisor.lost_after_s,
                hosts={h: [x.id for x in m] for h, m in fleet.hosts().items()},
                router_session=router,  # the hosts' batches leave from the router's session
            )
        )
        launcher = _start_agents(fleet, client, ep, out, stack, say)
        # 6. fault injection: kill one agent during the flatness phase
        runner_ref = _start_killer(
            plan, kill_set, kill_after_s * scale, stop, launcher, client, say
        )
        truth = mover = None
        if fb_phase is not None:
            truth = flatness_demo.TruthLog(client.session, fleet.fleet)
            stack.callback(truth.close)
            mover = flatness_demo.start_mover(plan, runner_ref, sched_path, stop, say, truth)
        # 7. the plan
        _await_flatness(plan, prefetch, solve, stop, say)
        say(f"plan {plan.name!r}: {len(plan.phases)} phases, {plan.duration_s:.0f} s")

        fold = BurstFolder(say)  # one line per burst of sets down / back / holds
        status_file = out / "logs" / "recorder_status.json" if record else None
        if not live and record:
            _watch_recorder_lag(status_file, stop, say)
        result = run_plan(
            plan,
            client,
            fleet,
            live=live,
            stop=stop,
            log=None if live else fold,
            on_runner=lambda r: runner_ref.__setitem__("r", r),
            status_line=(lambda: lag_text(recorder_status(status_file))) if record else None,
        )
        fold.flush()
        say(f"plan ended: {result.reason}")
        if mover and "t0_epoch_s" in mover:
            _moving_series(plan, fb_phase, truth, mover, client, out, say)
        lr = launcher.proc_of(kill_set) if kill_set >= 0 else None
        if lr is not None:
            say(f"{lr.label}: {lr.restarts} restart(s), exits {lr.exits}")
        codes = launcher.stop()
        say(f"agents stopped: exit codes {sorted(set(codes.values()), key=str)}")
    # everything above is closed: the router, the client, the children
    left = [p.pid for p in children if p.poll() is None]
    left += [ap.pid for ap in launcher.procs.values() if ap.running()]
    if result is not None:
        print_result(result, as_json=False)
    if record and mcap.exists():
        _convert_and_report(mcap, rrd, out, say)
    _print_outputs(mcap, rrd, out, left)
    restarts = {sid: ap.restarts for sid, ap in launcher.procs.items()}
    status = recorder_status(out / "logs" / "recorder_status.json") if record else None
    for line in summary_lines(result, restarts, mcap, rrd, out, status):
        click.echo(line)
    if left:
        sys.exit(1)
    sys.exit(result.exit_code if result is not None else 1)
