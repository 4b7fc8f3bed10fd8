"""``sma-agent identify`` and ``sma-agent models compare``: fit set models to CSV records.

``identify`` fits one model type (initial parameters from the data's shape, then bounded
least squares jointly with the input filter's time constant, see actuator_agent.model.identify),
writes the model file with its provenance and prints the fit and validation NRMSE (RMS
error / output span). ``models compare`` fits every model type with both inputs on the same
records: the thesis' section 2.4 comparison, plus the cost per sample.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import sys
from pathlib import Path
from typing import Any

import click

from contract.cli import fail

KIND_CHOICES = ("maxwell", "preisach", "prandtl-ishlinskii")
INPUT_CHOICES = ("voltage", "temperature")


class _Greedy(click.Option):
    """A ``multiple`` option that also takes the following non-option words:
    ``--validate a.csv b.csv`` is the same as ``--validate a.csv --validate b.csv``."""

    def add_to_parser(self, parser: Any, ctx: click.Context) -> Any:
        ret = super().add_to_parser(parser, ctx)
        for name in self.opts:
            opt = parser._long_opt.get(name) or parser._short_opt.get(name)
            if opt is None:
                continue
            prev = opt.process

            def process(value: Any, state: Any, prev: Any = prev) -> None:
                prev(value, state)
                while state.rargs and not state.rargs[0].startswith("-"):
                    prev(state.rargs.pop(0), state)

            opt.process = process
        return ret


def _load(paths: tuple[str, ...], what: str) -> list:
    from actuator_agent.model.records import RecordError, load_record

    out = []
    for p in paths:
        try:
            out.append(load_record(p))
        except RecordError as e:
            fail(f"{what} record: {e}")
    return out


#: the focus mask ``sma-agent compare`` identifies with (ExperimentConfig.ident_focus)
DEFAULT_FOCUS = (0.05, 0.95)


def _fit(
    records: list,
    kind: str,
    input_kind: str,
    quiet: bool,
    focus: tuple[float, float] | None = None,
    thermal_input: str = "linear",
    observer=None,
):
    from actuator_agent.model.identify import IdentifyError, IdentifyOptions, identify

    opts = IdentifyOptions(quiet=quiet, focus=focus, thermal_input=thermal_input, observer=observer)
    try:
        return identify(records, kind, input_kind, opts)
    except IdentifyError as e:
        fail(f"identify {kind} ({input_kind} input): {e}")
    except ValueError as e:  # a record the model cannot use (e.g. degenerate shape)
        fail(f"identify {kind} ({input_kind} input): {e}")
    raise AssertionError  # unreachable (fail exits)


def _thermal(records: list, plant_file: str) -> Any:
    """The set's thermal model from the records and the datasheet in ``plant_file``; a clear
    error (and no model file) when the records do not span the transformation."""
    from actuator_agent.model.thermal_identify import (
        ThermalDatasheet,
        ThermalIdentifyError,
        identify_thermal,
    )
    from sim.plant_params import PlantParams, PlantParamsError

    try:
        sheet = ThermalDatasheet.from_plant(PlantParams.from_toml(plant_file))
    except PlantParamsError as e:
        fail(str(e))
    periods = {round(r.period_s, 9) for r in records}
    if len(periods) != 1:
        fail(f"thermal identification needs one sample period, got {sorted(periods)}")
    try:
        return identify_thermal(
            [(r.voltage_v, r.tension_n) for r in records], records[0].period_s, sheet
        )
    except ThermalIdentifyError as e:
        fail(f"{e}: the set cannot be identified from these records (no model written)")
    raise AssertionError  # unreachable


def _validation(model: Any, records: list) -> list[dict[str, Any]]:
    from actuator_agent.model.identify import validate

    return [
        {"file": r.source, "nrmse": v}
        for r, v in zip(records, validate(model, records), strict=True)
    ]


def _finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


#: ``--thermal-input`` of ``identify`` and ``compare`` (the choices are
#: ``model.identify.THERMAL_INPUTS``; not imported here, that module loads scipy)
thermal_input_option = click.option(
    "--thermal-input",
    type=click.Choice(["linear", "observer"]),
    default="linear",
    show_default=True,
    help="Temperature input: the hysteresis fit's own linear filter, or the set's identified "
    "thermal model (the observer's) with a lag fitted on top (README, Plant family; "
    "identify: needs --plant).",
)


@click.command(context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("data", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option(
    "--model",
    "kind",
    type=click.Choice(KIND_CHOICES),
    default="maxwell",
    show_default=True,
    help="Hysteresis operator to fit (the default of sma-agent compare).",
)
@click.option(
    "--input",
    "input_kind",
    type=click.Choice(INPUT_CHOICES),
    default="temperature",
    show_default=True,
    help="Operator input: the lagged voltage (thesis) or the estimated wire temperature "
    "(the default of sma-agent compare).",
)
@click.option(
    "--focus",
    nargs=2,
    type=click.FloatRange(0.0, 1.0),
    default=DEFAULT_FOCUS,
    show_default=True,
    help="Fit only samples whose tension lies within these fractions of the records' span "
    "(dead band, saturation and sag masked), as sma-agent compare identifies.",
)
@click.option("--no-focus", is_flag=True, help="Weigh every sample (no focus mask).")
@click.option(
    "--plant",
    "plant_file",
    type=click.Path(dir_okay=False),
    default=None,
    help="The set's datasheet as a plant TOML (wire, alloy transformation temperatures, "
    "ambient): also identify the set's thermal model for the observer (sma.model/2 "
    "'thermal_model'); without it the model file has none and the agent says so.",
)
@click.option(
    "--out",
    "out",
    type=click.Path(dir_okay=False, writable=True),
    required=True,
    help="Model file to write (JSON, schema sma.model/3).",
)
@thermal_input_option
@click.option(
    "--validate",
    "validate_paths",
    cls=_Greedy,
    multiple=True,
    type=click.Path(dir_okay=False),
    help="Records to validate on (not fitted): one or more files.",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
def identify(
    data: tuple[str, ...],
    kind: str,
    input_kind: str,
    out: str,
    validate_paths: tuple[str, ...],
    as_json: bool,
    quiet: bool,
    focus: tuple[float, float],
    no_focus: bool,
    plant_file: str | None,
    thermal_input: str,
) -> None:
    """Fit a hysteresis model (+ lag or thermal filter) to CSV records DATA.

    Each record has columns t_s,voltage_v,tension_n (optional temperature_c), one
    open-loop experiment sampled uniformly (decaying sines identify best). The model file
    records its provenance: the data files, the date and the fit metrics.
    """
    if not no_focus and not focus[0] < focus[1]:
        fail(f"--focus needs LO < HI, got {focus[0]:g} {focus[1]:g}")
    records = _load(data, "fit")
    val = _load(validate_paths, "validation")
    thermal = _thermal(records, plant_file) if plant_file else None
    if thermal_input == "observer" and thermal is None:
        fail("--thermal-input observer needs the set's thermal model: give --plant FILE")
    res = _fit(
        records,
        kind,
        input_kind,
        quiet or as_json,
        None if no_focus else tuple(focus),
        thermal_input,
        None if thermal is None else thermal.params,
    )
    if thermal is not None:
        res.model.thermal_model = thermal.to_dict()
    validation = _validation(res.model, val)
    res.model.provenance = {
        "tool": "sma-agent identify",
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "files": [str(Path(p)) for p in data],
        "validation_files": [str(Path(p)) for p in validate_paths],
        "metrics": {
            "fit_nrmse": res.fit_nrmse,
            "record_nrmse": res.record_nrmse,
            "validation": validation,
            "seconds": res.seconds,
        },
    }
    try:
        res.model.save(out)
    except (OSError, ValueError) as e:
        fail(f"cannot write model file {out}: {e}")
    summary = {
        "model": kind,
        "input": input_kind,
        "out": str(out),
        "fit_nrmse": res.fit_nrmse,
        "fit_records": [
            {"file": r.source, "nrmse": v} for r, v in zip(records, res.record_nrmse, strict=True)
        ],
        "validation": validation,
        "seconds": res.seconds,
        "evaluations": res.nfev,
    }
    if as_json:
        click.echo(json.dumps(summary))
        return
    click.echo(f"{kind} ({input_kind} input) -> {out}")
    click.echo(f"  fit NRMSE        {100 * res.fit_nrmse:7.2f} %  ({len(records)} record(s))")
    for v in validation:
        click.echo(f"  validation NRMSE {100 * v['nrmse']:7.2f} %  {v['file']}")
    click.echo(f"  {res.seconds:.2f} s, {res.nfev} model evaluations")


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def models() -> None:
    """Model tools."""


@models.command("compare")
@click.argument("data", nargs=-1, required=True, type=click.Path(dir_okay=False))
@click.option(
    "--validate",
    "validate_paths",
    cls=_Greedy,
    multiple=True,
    type=click.Path(dir_okay=False),
    help="Records to validate on (not fitted): one or more files.",
)
@click.option(
    "--model",
    "kinds",
    type=click.Choice(KIND_CHOICES),
    multiple=True,
    help="Only these model types (default: all).",
)
@click.option(
    "--input",
    "inputs",
    type=click.Choice(INPUT_CHOICES),
    multiple=True,
    help="Only these inputs (default: both).",
)
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a table.")
@click.option("--quiet", "-q", is_flag=True, help="No progress bars.")
def compare(
    data: tuple[str, ...],
    validate_paths: tuple[str, ...],
    kinds: tuple[str, ...],
    inputs: tuple[str, ...],
    as_json: bool,
    quiet: bool,
) -> None:
    """Fit every model type with both inputs on DATA; print fit and validation NRMSE, us/sample.

    The thesis' section 2.4 comparison (Preisach vs Maxwell), with the Prandtl-Ishlinskii
    model and the temperature input beside them. Validation NRMSE is the mean over the
    --validate records (each one is in the JSON output).
    """
    from actuator_agent.model.identify import us_per_sample

    records = _load(data, "fit")
    val = _load(validate_paths, "validation")
    rows = []
    for input_kind in inputs or INPUT_CHOICES:
        for kind in kinds or KIND_CHOICES:
            if not as_json and not quiet:
                click.echo(f"fitting {kind} ({input_kind} input) ...", err=True)
            res = _fit(records, kind, input_kind, quiet or as_json or not sys.stderr.isatty())
            validation = _validation(res.model, val)
            mean_val = sum(v["nrmse"] for v in validation) / len(validation) if validation else None
            rows.append(
                {
                    "model": kind,
                    "input": input_kind,
                    "fit_nrmse": res.fit_nrmse,
                    "validation": validation,
                    "validation_nrmse": mean_val,
                    "us_per_sample": us_per_sample(res.model),
                    "seconds": res.seconds,
                    "lag_tau_s": res.model.lag_tau_s,
                    "thermal_tau_s": None if res.model.thermal is None else res.model.thermal.tau_s,
                }
            )
    key = "validation_nrmse" if val else "fit_nrmse"
    best = min(rows, key=lambda r: r[key])
    if as_json:
        click.echo(
            json.dumps(
                {
                    "results": rows,
                    "best": {"model": best["model"], "input": best["input"], key: best[key]},
                }
            )
        )
        return
    click.echo(
        f"{'model':<20} {'input':<12} {'fit NRMSE':>10} {'val NRMSE':>10} {'us/sample':>10} {'fit s':>7}"
    )
    for r in rows:
        v = "-" if r["validation_nrmse"] is None else f"{100 * r['validation_nrmse']:.2f} %"
        click.echo(
            f"{r['model']:<20} {r['input']:<12} {100 * r['fit_nrmse']:>8.2f} % {v:>10} "
            f"{r['us_per_sample']:>10.3f} {r['seconds']:>7.2f}"
        )
    click.echo(
        f"best ({'validation' if val else 'fit'}): {best['model']} with {best['input']} input"
    )
