"""``sma-sim plant-params | characterize | openloop``: one simulated SMA set from the shell."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click
import numpy as np

from contract.cli import fail, json_null
from sim.plant_params import PlantParams, PlantParamsError
from sim.signals import SignalError, custom_from_csv, decaying_sine, sine, step, time_axis


def _load_params(plant: str | None, spread_seed: int | None = None) -> PlantParams:
    try:
        params = PlantParams.from_toml(plant) if plant else PlantParams()
        if spread_seed is not None:
            params = params.with_spread(spread_seed)
    except PlantParamsError as e:
        fail(str(e))
    return params


@click.command("plant-params")
def plant_params() -> None:
    """Print the default SMA-set parameters as TOML (unit and source on every line).

    Save the output, edit it, and pass it with --plant FILE to the other commands.
    """
    click.echo(PlantParams().to_toml(), nl=False)


@click.command("characterize")
@click.option("--plant", type=str, default=None, help="Plant TOML file (default: built-in).")
@click.option("--spread-seed", type=int, default=None, help="Apply +-5 % manufacturing spread.")
@click.option("--seed", type=int, default=0, show_default=True, help="Gauge-noise seed.")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
def characterize(plant: str | None, spread_seed: int | None, seed: int, as_json: bool) -> None:
    """Measure t90, t10, lag, dead band, loop areas and limits of a simulated set.

    Runs the thesis' open-loop experiments (7 V step, 0-6 V sines at 1/10..1/50 Hz,
    constant voltages) in simulated time and measures through the noisy gauge.
    """
    from sim.characterize import characterize as run_characterize

    params = _load_params(plant, spread_seed)
    result = run_characterize(params, seed=seed).to_dict()
    if as_json:
        # a figure the plant never reaches (a wire that never cools) is NaN: JSON null
        click.echo(json.dumps(json_null(result), indent=2, allow_nan=False))
        return
    for key, value in result.items():
        if isinstance(value, dict):
            click.echo(f"{key}:")
            for k, v in value.items():
                click.echo(f"  {k:>6} Hz  {v:.3f}")
        elif isinstance(value, bool):
            click.echo(f"{key:<18} {value}")
        else:
            click.echo(f"{key:<18} {value:.3f}")


@click.command("openloop")
@click.option(
    "--signal",
    "signal",
    type=click.Choice(["sine", "decaying-sine", "step", "custom"]),
    required=True,
    help="Input: 3 sin(2 pi f t - pi/2) + 3 (true Hz), its decaying version, a step, or a CSV.",
)
@click.option("--freq-hz", type=float, default=None, help="Frequency in true Hz (sine signals).")
@click.option("--cycles", type=int, default=None, help="Periods to run (sine: 3, decaying: 10).")
@click.option("--decay-s", type=float, default=None, help="Envelope time constant (decaying).")
@click.option("--amplitude-v", type=float, default=3.0, show_default=True)
@click.option("--offset-v", type=float, default=3.0, show_default=True)
@click.option("--step-v", type=float, default=7.0, show_default=True, help="Step level.")
@click.option("--step-at-s", type=float, default=1.0, show_default=True, help="Step time.")
@click.option("--duration-s", type=float, default=None, help="Step run length (default 40 s).")
@click.option("--input", "input_csv", type=str, default=None, help="CSV t_s,voltage_v (custom).")
@click.option("--plant", type=str, default=None, help="Plant TOML file (default: built-in).")
@click.option("--spread-seed", type=int, default=None, help="Apply +-5 % manufacturing spread.")
@click.option("--seed", type=int, default=0, show_default=True, help="Gauge-noise seed.")
@click.option("--period-s", type=float, default=0.01, show_default=True, help="Sample period.")
@click.option("--with-truth", is_flag=True, help="Add a true_tension_n column.")
@click.option("--out", type=str, required=True, help="Output CSV.")
def openloop(
    signal: str,
    freq_hz: float | None,
    cycles: int | None,
    decay_s: float | None,
    amplitude_v: float,
    offset_v: float,
    step_v: float,
    step_at_s: float,
    duration_s: float | None,
    input_csv: str | None,
    plant: str | None,
    spread_seed: int | None,
    seed: int,
    period_s: float,
    with_truth: bool,
    out: str,
) -> None:
    """Run one set open loop in simulated time; write t_s,voltage_v,tension_n,temperature_c.

    tension_n is what the agent would measure (gauge noise, ADC, calibration). These records
    feed `sma-agent identify`.
    """
    from sim.plant import run_openloop

    params = _load_params(plant, spread_seed)
    if not (math.isfinite(period_s) and 0.0 < period_s <= 1.0):
        fail(f"--period-s must be in (0, 1] s, got {period_s}")
    if cycles is not None and cycles < 1:
        fail(f"--cycles must be >= 1, got {cycles}")
    try:
        if signal in ("sine", "decaying-sine"):
            if freq_hz is None:
                fail(f"--signal {signal} needs --freq-hz")
            n_cycles = cycles if cycles is not None else (3 if signal == "sine" else 10)
            if freq_hz <= 0 or not math.isfinite(freq_hz):
                raise SignalError(f"--freq-hz must be > 0, got {freq_hz}")
            t = time_axis(n_cycles / freq_hz, period_s)
            if signal == "sine":
                u = sine(freq_hz, t, amplitude_v=amplitude_v, offset_v=offset_v)
            else:
                tau = decay_s if decay_s is not None else n_cycles / freq_hz / 3.0
                u = decaying_sine(
                    freq_hz, t, decay_s=tau, amplitude_v=amplitude_v, offset_v=offset_v
                )
        elif signal == "step":
            t = time_axis(duration_s if duration_s is not None else 40.0, period_s)
            u = step(t, at_s=step_at_s, from_v=0.0, to_v=step_v)
        else:
            if not input_csv:
                fail("--signal custom needs --input FILE.csv (columns t_s,voltage_v)")
            t, u = custom_from_csv(input_csv, period_s)
    except SignalError as e:
        fail(str(e))
    r = run_openloop(u, period_s, params, seed=seed)
    cols = ["t_s", "voltage_v", "tension_n", "temperature_c"]
    if with_truth:
        cols.append("true_tension_n")
    data = np.column_stack([r[c] for c in cols])
    try:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        np.savetxt(out, data, delimiter=",", header=",".join(cols), comments="", fmt="%.6f")
    except OSError as e:
        fail(f"{out}: cannot write: {e.strerror}")
    click.echo(f"wrote {out}: {len(u)} samples, {len(u) * period_s:.1f} s simulated", err=True)
