"""``sma-logs report | export``: numbers and CSVs from a recording."""

from __future__ import annotations

import json
from pathlib import Path

import click

from contract.cli import fail


def _load(path: Path):
    from logs import columns
    from logs.reader import RecordingError

    try:
        return columns.load(path)
    except RecordingError as e:
        fail(str(e))


def _f(v, fmt: str = "{:.3f}") -> str:
    return "-" if v is None else fmt.format(v)


@click.command()
@click.argument("path", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON.")
@click.option(
    "--png",
    "png_dir",
    type=click.Path(file_okay=False, path_type=Path),
    help="Write plots (one per set, fleet RMS, wrinkled fraction) into DIR.",
)
@click.option(
    "--step-min",
    "step_min_n",
    type=float,
    default=0.5,
    show_default=True,
    help="A setpoint movement of at least this many N in total can be a step.",
)
@click.option(
    "--settle-pct",
    type=float,
    default=5.0,
    show_default=True,
    help="Settling band in % of the step.",
)
@click.option(
    "--merge-gap",
    "merge_gap_s",
    type=click.FloatRange(min=0.0),
    default=0.3,
    show_default=True,
    help="Setpoint changes held less than this many s apart are one movement (slewed steps "
    "arrive as several jumps at the plan rate).",
)
@click.option(
    "--max-rise",
    "step_max_rise_s",
    type=click.FloatRange(min=0.0),
    default=3.0,
    show_default=True,
    help="A monotonic movement lasting longer than this many s is a ramp, not a step.",
)
def report(
    path: Path,
    as_json: bool,
    png_dir: Path | None,
    step_min_n: float,
    settle_pct: float,
    merge_gap_s: float,
    step_max_rise_s: float,
) -> None:
    """Per set: RMS error (thesis eq. 3.5) per plan phase, overshoot and settling time of steps,
    time in safe/fault, missed deadlines, rejected inputs; fleet summary and wrinkled-fraction
    history. A step is a monotonic setpoint movement (slewed jumps less than --merge-gap apart
    merged) of at least --step-min N within --max-rise s, begun while the set was active;
    settling is timed from its start, overshoot is against the whole step. Ramps and sines are
    not steps.
    """
    from logs.report import ReportConfig, build, write_pngs

    loaded = _load(path)
    cfg = ReportConfig(
        step_min_n=step_min_n,
        settle_pct=settle_pct,
        merge_gap_s=merge_gap_s,
        step_max_rise_s=step_max_rise_s,
    )
    try:
        rep = build(loaded, cfg)
    except ValueError as e:
        fail(str(e))
    if png_dir is not None:
        rep["png"] = [str(p) for p in write_pngs(loaded, rep, png_dir)]
    if as_json:
        click.echo(json.dumps(rep, indent=2))
        return
    import shutil

    from rich.console import Console
    from rich.table import Table

    # the per-set table has 14 columns: give it room when the output is a pipe or a log file
    con = Console(width=max(shutil.get_terminal_size((160, 40)).columns, 160))
    fl = rep["fleet"]
    con.print(
        f"[bold]{path}[/]: {fl['n_sets']} sets, {fl['duration_s']:.1f} s, mean RMS error "
        f"{_f(fl['mean_rms_error_n'])} N, max overshoot {_f(fl['max_overshoot_pct'], '{:.1f}')} %"
    )
    con.print(f"[dim]{rep['rms_definition']}[/]")
    for n in rep.get("phase_notes", []):
        con.print(f"[yellow]note:[/] {n}")
    lost = rep.get("events_lost", {})
    if lost:
        col = "red" if lost.get("supervisor_events") or lost.get("agent_events") else "green"
        con.print(
            f"[{col}]lost (sequence gaps): {lost.get('supervisor_events', 0)} supervisor events, "
            f"{lost.get('agent_events', 0)} agent events[/]; {lost.get('state', 0)} State"
        )
    t = Table(
        "phase",
        "from",
        "t0 s",
        "duration s",
        "mean RMS N",
        "worst RMS N",
        "worst set",
        "missed deadlines",
        title="Fleet per phase",
    )
    for p in fl["phases"]:
        t.add_row(
            p["phase"],
            p.get("source", "event"),
            f"{p['t0_s']:.1f}",
            f"{p['duration_s']:.1f}",
            _f(p["mean_rms_error_n"]),
            _f(p["worst_rms_error_n"]),
            str(p["worst_set"]),
            str(p.get("missed_deadlines", "-")),
        )
    con.print(t)
    names = [p["phase"] for p in fl["phases"] if p["index"] >= 0]  # RMS only inside the plan
    t = Table(
        "set",
        *[f"RMS {n}" for n in names],
        "steps",
        "max OS %",
        "max settle s",
        "safe s",
        "fault s",
        "missed",
        "rejected",
        title="Per set",
    )
    for s in rep["sets"].values():
        os_ = max((x["overshoot_pct"] for x in s["steps"]), default=None)
        st = [x["settling_time_s"] for x in s["steps"]]
        settle = None if not st else (None if None in st else max(st))
        t.add_row(
            str(s["set_id"]),
            *[_f(p["rms_error_n"]) for p in s["phases"] if p["index"] >= 0],
            str(len(s["steps"])),
            _f(os_, "{:.1f}"),
            ("never" if st and settle is None else _f(settle, "{:.2f}")),
            f"{s['time_safe_s']:.2f}",
            f"{s['time_fault_s']:.2f}",
            str(s["missed_deadlines"]),
            str(s["rejected_inputs"] + s["rejected_events"]),
        )
    con.print(t)
    wr = fl["wrinkles"]
    if wr:
        con.print(
            f"wrinkled fraction: mean {wr['mean']:.3f}, max {wr['max']:.3f}, final "
            f"{wr['final']:.3f} ({wr['samples']} membrane states)"
        )
    _print_flatness_feedback(con, fl.get("flatness_feedback"))
    if fl["invalid_messages"]:
        con.print(f"[yellow]{fl['invalid_messages']} invalid messages were skipped[/]")
    if fl.get("plant_refused_outputs"):
        con.print(
            f"[yellow]the simulated plant refused {fl['plant_refused_outputs']} output "
            "command(s) (not from the sets' own hosts or agents: see its sim/event channel)[/]"
        )
    for p in rep.get("png", []):
        con.print(f"wrote {p}")


def _print_flatness_feedback(con, ff: dict | None) -> None:
    """The flatness loop's CV series against the oracle (logs.report.flatness_feedback_series)."""
    if not ff:
        return
    acts = ", ".join(f"{k} {v}" for k, v in sorted(ff["decisions"].items()))
    con.print(f"flatness feedback: decisions {acts or '-'}")
    for t, cv, ocv, r in ff["series"]:
        con.print(
            f"  t {t:7.1f} s: interior CV {100 * cv:.2f} %, oracle {100 * ocv:.2f} %, ratio {r:.2f}"
        )


@click.command()
@click.argument("path", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--csv",
    "csv_dir",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Directory for set_NN.csv files.",
)
def export(path: Path, csv_dir: Path) -> None:
    """Write one CSV per set (t_s, t_ns, setpoint_n, tension_n, error_n, voltage_v, u_ff_v,
    u_fb_v, temperature_c, mode, ...) for people who want their own tools.
    """
    from logs.report import export_csv

    loaded = _load(path)
    try:
        paths = export_csv(loaded, csv_dir)
    except (ValueError, OSError) as e:
        fail(str(e))
    click.echo(f"wrote {len(paths)} CSV files to {csv_dir}")
