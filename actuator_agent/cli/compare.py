"""``sma-agent compare`` (the thesis' Table 3.1 on the simulated set) and ``sma-agent tune``."""

from __future__ import annotations

import json
import math
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import click

from actuator_agent.cli.identify import thermal_input_option
from contract.cli import fail, json_null

#: the gates the FF rows are also run with (``--compare-gates``), beside the chosen one
ALT_GATES = ("fade", "hard", "band", "ramp", "off")


def _load_plant(path: str | None) -> Any:
    from sim.plant_params import PlantParams, PlantParamsError

    if path is None:
        return PlantParams()
    try:
        return PlantParams.from_toml(path)
    except PlantParamsError as e:
        fail(str(e))


@contextmanager
def _progress(enabled: bool):
    """A rich progress bar on stderr; yields a ``(stage, done, total)`` callback."""
    if not enabled:
        yield None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    prog = Progress(
        TextColumn("{task.description:<14}"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        transient=True,
    )
    tasks: dict[str, Any] = {}

    def cb(stage: str, done: int, total: int) -> None:
        if stage not in tasks:
            tasks[stage] = prog.add_task(stage, total=total)
        prog.update(tasks[stage], completed=done, total=total)

    with prog:
        yield cb


@click.command("compare")
@click.option(
    "--plant",
    "plant_file",
    type=click.Path(dir_okay=False),
    help="Plant TOML (default: built-in set).",
)
@click.option(
    "--model",
    "model_kind",
    type=click.Choice(["maxwell", "preisach", "prandtl-ishlinskii"]),
    default="maxwell",
    show_default=True,
    help="Hysteresis model identified for the feedforward (default: the one that tracks best, "
    "measured).",
)
@click.option(
    "--input",
    "input_kind",
    type=click.Choice(["voltage", "temperature"]),
    default="temperature",
    show_default=True,
    help="Model input: lagged voltage (thesis) or estimated wire temperature (eq. 2.1).",
)
@thermal_input_option
@click.option(
    "--model-file",
    type=click.Path(dir_okay=False),
    help="Use this model file instead of identifying one.",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Noise seed.")
@click.option(
    "--gate",
    type=click.Choice(["fade", "hard", "band", "ramp", "off"]),
    default=None,
    help="Feedforward gate. fade = while the setpoint moves, full FF below setpoint - 3 sigma, "
    "none above setpoint + 1 sigma, linear between; on a held setpoint full up to + 3 sigma, "
    "none from + 6 sigma (sigma = gauge noise in N); hard = thesis (off while tension >= "
    "setpoint); band = off above setpoint + band until back at the setpoint; ramp = faded "
    "from the setpoint to a band above; off = always on. [default: fade: the only gate tried "
    "that meets every Table 3.1 target on the default plant (FF+PI-P3 -84/-81/-78/-66 % at "
    "1/15..1/50 Hz, 1.11x the floor at 1/10 Hz), with 0.85-1.12 V chatter on the sines vs "
    "1.7 V for hard (which misses 1/50 Hz: -49 %) and std(u) <= 0.1 V on holds vs 1.4-1.5 V]",
)
@click.option(
    "--gate-band-n",
    type=click.FloatRange(min=1e-6, max=100.0),
    default=None,
    help="Band of the band/ramp gates (N). [default: 2x the gauge noise in N, 0.02 N]",
)
@click.option(
    "--fade-width-n",
    type=click.FloatRange(min=1e-6, max=100.0),
    default=None,
    help="Width of the fade gate, moving setpoint (N). [default: 4x the gauge noise in N, 0.04 N]",
)
@click.option(
    "--fade-off-n",
    type=click.FloatRange(min=0.0, max=100.0),
    default=None,
    help="Tension above a moving setpoint where the fade gate is fully off (N; <= width). "
    "[default: 1x the gauge noise in N, 0.01 N]",
)
@click.option(
    "--no-gate",
    is_flag=True,
    help="Same as --gate off (keep the feedforward on above the setpoint).",
)
@click.option(
    "--compare-gates/--no-compare-gates",
    default=True,
    show_default=True,
    help="Also run the FF rows with the other gates (printed below the table, in --report).",
)
@click.option(
    "--json", "as_json", is_flag=True, help="Print {rms_n, nrmse, tension_span_n, gains} as JSON."
)
@click.option(
    "--report",
    type=click.Path(dir_okay=False),
    help="Also write the full result (step metrics, tuning, timings) as JSON.",
)
def compare(
    plant_file: str | None,
    model_kind: str,
    input_kind: str,
    thermal_input: str,
    model_file: str | None,
    seed: int,
    gate: str | None,
    gate_band_n: float | None,
    fade_width_n: float | None,
    fade_off_n: float | None,
    no_gate: bool,
    compare_gates: bool,
    as_json: bool,
    report: str | None,
) -> None:
    """Reproduce the thesis' Table 3.1 on the in-process simulated set, in simulated time.

    Identifies the model from an open-loop 1/15 Hz run, tunes PI and PI-P3 for feedback alone
    under a command-noise bound (std of u <= 0.1 V), then runs ff, pi, ff+pi, pi-p3, ff+pi-p3
    and the bang-bang floor on sines at 1/10 ... 1/50 Hz (true Hz) and on a step. Prints the
    RMS error (thesis eq. 3.5, true tension, N) per controller and signal, then the NRMSE,
    the FF rows again with the other gates, the command chatter (RMS of u minus its 0.5 s
    moving mean) of every row and the step metrics. Default: Maxwell on the estimated wire
    temperature with the fade gate (both best by measurement; see --gate).
    """
    from actuator_agent.lab.experiment import (
        ExperimentConfig,
        SetNotIdentifiable,
        format_table,
        gauge_noise_n,
        run_experiment,
    )

    plant = _load_plant(plant_file)
    model = None
    if model_file is not None:
        from actuator_agent.model.set_model import ModelFileError, SetModel

        try:
            model = SetModel.load(model_file)
        except ModelFileError as e:
            fail(str(e))
        model_kind, input_kind = model.kind, model.input_kind
    if no_gate and gate not in (None, "off"):
        fail(f"--no-gate contradicts --gate {gate}")
    gate = "off" if no_gate else (gate or ExperimentConfig.ff_gate)
    sigma = gauge_noise_n(plant)
    width = fade_width_n if fade_width_n is not None else 4.0 * sigma
    off = fade_off_n if fade_off_n is not None else min(sigma, width)
    if off > width:
        fail(f"--fade-off-n {off:g} must not exceed the fade width {width:g} N")
    cfg = ExperimentConfig(
        plant=plant,
        model_kind=model_kind,
        input_kind=input_kind,
        thermal_input=thermal_input,
        seed=seed,
        ff_gate=gate,
        ff_gate_band_n=gate_band_n,
        ff_fade_width_n=width,
        ff_fade_off_n=off,
        alt_gates=ALT_GATES if compare_gates else (),
    )
    try:
        with _progress(sys.stderr.isatty()) as cb:
            res = run_experiment(cfg, progress=cb, model=model)
    except SetNotIdentifiable as e:
        if as_json:
            click.echo(json.dumps({"trackable": {"ok": False, "reason": str(e)}}, indent=2))
        fail(f"this set cannot be identified or tracked: {e}")
    if report:
        Path(report).write_text(json.dumps(json_null(res.report()), indent=2) + "\n")
    if as_json:
        click.echo(json.dumps(json_null(res.to_json()), indent=2))
        return
    click.echo(
        f"model {res.model.get('kind')} ({res.model.get('input_kind')} input), fit NRMSE "
        f"{res.model.get('fit_nrmse', float('nan')):.3f}; reference {res.lo_n:.2f}..{res.hi_n:.2f} N "
        f"(span {res.tension_span_n:.2f} N)"
    )
    tr = res.extra.get("trackable", {})
    if not tr.get("ok", True):
        if tr.get("feedback_tracks"):
            n50 = 100.0 * tr["pi_p3_nrmse"]["0.02"]
            click.echo(
                f"NO FEEDFORWARD (feedback rows only; PI-P3 alone tracks, NRMSE {n50:.2f} % at "
                f"1/50 Hz): {tr.get('reason')}"
            )
        else:
            click.echo(f"NOT TRACKABLE (feedback rows only, no feedforward): {tr.get('reason')}")
    click.echo("\nRMS error (N), true tension:")
    click.echo(format_table(res, "rms_n"))
    click.echo("\nNRMSE (RMS / span):")
    click.echo(format_table(res, "nrmse"))
    gates = res.extra.get("gates", {})
    if gates:
        click.echo(f"\nRMS error (N) of the FF rows with other gates (table above: {gate}):")
        head = ["controller", "1/10 Hz", "1/15 Hz", "1/20 Hz", "1/25 Hz", "1/50 Hz", "step"]
        click.echo("  ".join(f"{h:>14}" for h in head))
        for g, rows in gates.items():
            for row, cols in rows.items():
                cells = [f"{row + '[' + g + ']':>14}"] + [f"{v:>14.3e}" for v in cols.values()]
                click.echo("  ".join(cells))
    ch = res.extra.get("chatter_v", {})
    if ch:
        click.echo("\ncommand chatter (V, RMS of u minus its 0.5 s moving average):")
        head = ["controller", "1/10 Hz", "1/15 Hz", "1/20 Hz", "1/25 Hz", "1/50 Hz", "step"]
        click.echo("  ".join(f"{h:>14}" for h in head))
        for row, cols in ch.items():
            click.echo("  ".join([f"{row:>14}"] + [f"{v:>14.3f}" for v in cols.values()]))
    hs, hr = res.extra.get("hold_std_u_v", {}), res.extra.get("hold_rms_n", {})
    if hs:
        click.echo(
            "\nconstant-setpoint holds at 25/50/75 % of the range (last 15 s of 30 s): "
            "std of u (V) and RMS error (mN)"
        )
        for row, d in hs.items():
            cells = " ".join(f"{v:6.3f}" for v in d.values())
            errs = " ".join(f"{1000 * v:5.1f}" for v in hr[row].values())
            click.echo(f"  {row:>14}: std(u) {cells} V   rms {errs} mN")
    rows = res.extra.get("rows", {})
    if rows:
        click.echo(
            "\nper row over every run (sines, step, holds): peak command (V), true wire peak "
            "(C), observer error RMS / max (C), samples over the damage limit, derate / cut / "
            "ff_singular ticks"
        )
        for row, d in rows.items():
            click.echo(
                f"  {row:>18}: {d['max_command_v']:5.2f} V  {d['max_wire_temperature_c']:6.1f} C  "
                f"{d['observer_error_c_rms']:5.1f} / {d['observer_error_c_max']:5.1f} C  "
                f"over {d['over_temperature_samples']}  derate {d['derate_ticks']} cut "
                f"{d['cut_ticks']} singular {d['ff_singular_ticks']}"
            )
    click.echo("\nstep: overshoot up/down (%), settling up/down (s, 2 % band)")
    for row, m in res.step.items():
        click.echo(
            f"  {row:>9}: {m['overshoot_up_pct']:6.2f} / {m['overshoot_down_pct']:6.2f} %   "
            f"{m['settling_up_s']:6.2f} / {m['settling_down_s']:6.2f} s"
        )
    click.echo("\ngains:")
    for k, g in res.gains.items():
        click.echo(f"  {k}: " + ", ".join(f"{n}={v:.4g}" for n, v in g.items()))
    click.echo(f"\n({res.timings_s['total']:.1f} s wall)")


@click.command("tune")
@click.option(
    "--plant",
    "plant_file",
    type=click.Path(dir_okay=False),
    help="Plant TOML (default: built-in set).",
)
@click.option(
    "--kind",
    "kinds",
    type=click.Choice(["pi", "pi-p3", "pid", "pid-p3"]),
    multiple=True,
    help="Feedback law(s) to tune (default: pi and pi-p3).",
)
@click.option(
    "--noise-bound-v",
    type=float,
    default=0.1,
    show_default=True,
    help="Max steady-state std of the command (V).",
)
@click.option(
    "--no-noise-bound", is_flag=True, help="Tune without the bound (shows the relay optimum)."
)
@click.option(
    "--max-evals",
    type=click.IntRange(5, 1000),
    default=40,
    show_default=True,
    help="Simulations per law.",
)
@click.option("--seed", type=int, default=0, show_default=True, help="Noise seed.")
@click.option("--json", "as_json", is_flag=True, help="Print the tuned gains and figures as JSON.")
def tune(
    plant_file: str | None,
    kinds: tuple[str, ...],
    noise_bound_v: float,
    no_noise_bound: bool,
    max_evals: int,
    seed: int,
    as_json: bool,
) -> None:
    """Tune feedback gains for FEEDBACK ALONE on the simulated set.

    Minimises RMS(step) + RMS(1/15 Hz sine) over the reference range of the thesis
    experiment, subject to the steady-state std of the command <= the noise bound at 25, 50
    and 75 % of the range (gauge noise included). See actuator_agent/lab/tuning.py.
    """
    from actuator_agent.lab.experiment import ExperimentConfig, identification_run, reference_range
    from actuator_agent.lab.tuning import TuningConfig, tune_all

    if not no_noise_bound and not (math.isfinite(noise_bound_v) and noise_bound_v > 0):
        fail(f"--noise-bound-v must be > 0, got {noise_bound_v!r}")
    plant = _load_plant(plant_file)
    ecfg = ExperimentConfig(plant=plant, seed=seed)
    lo, hi = reference_range(identification_run(ecfg), ecfg.range_frac)
    tcfg = TuningConfig(
        lo_n=lo,
        hi_n=hi,
        plant=plant,
        seed=seed,
        noise_bound_v=None if no_noise_bound else noise_bound_v,
        max_evals=max_evals,
    )
    with _progress(sys.stderr.isatty()) as cb:
        try:
            res = tune_all(
                tcfg,
                kinds or ("pi", "pi-p3"),
                progress=(lambda k, d, t: cb(f"tune {k}", d, t)) if cb else None,
            )
        except RuntimeError as e:
            fail(str(e))
    out = {
        "lo_n": lo,
        "hi_n": hi,
        "noise_bound_v": tcfg.noise_bound_v,
        "gains": {k: r.gains for k, r in res.items()},
        "figures": {k: {**r.best.to_dict(), "evaluations": r.evaluations} for k, r in res.items()},
    }
    if as_json:
        click.echo(json.dumps(json_null(out), indent=2))
        return
    bound = "none" if tcfg.noise_bound_v is None else f"{tcfg.noise_bound_v:g} V"
    click.echo(f"reference {lo:.2f}..{hi:.2f} N, noise bound {bound}")
    for k, r in res.items():
        b = r.best
        click.echo(
            f"{k:>7}: "
            + ", ".join(f"{n}={v:.4g}" for n, v in b.gains.items())
            + f"   RMS step {b.rms_step_n:.4f} N, sine {b.rms_sine_n:.4f} N, "
            f"std u {b.noise_std_v:.4f} V ({r.evaluations} runs)"
        )
