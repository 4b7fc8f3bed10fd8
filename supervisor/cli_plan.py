"""``sma-supervisor plan validate|show|flatness``: check, plot and compute setpoint plans."""

from __future__ import annotations

import json
from pathlib import Path

import click
import numpy as np

from contract.cli import fail
from supervisor.plan import Plan, load_plan, plan_summary
from supervisor.tomlfile import ConfigFileError


def _load(path: str, n_sets: int | None = None) -> Plan:
    try:
        return load_plan(path, n_sets=n_sets)
    except ConfigFileError as e:
        fail(str(e))
        raise  # unreachable


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
def plan() -> None:
    """Setpoint plans (TOML): validate them, plot them, compute flatness plans."""


@plan.command()
@click.argument("plan_file", type=click.Path(dir_okay=False))
@click.option("--sets", "n_sets", type=int, default=None, help="Fail unless the plan has N sets.")
@click.option(
    "--resolve/--no-resolve",
    default=False,
    help="Also compute unresolved flatness phases with the membrane model and check limits.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the phase table as JSON.")
def validate(plan_file: str, n_sets: int | None, resolve: bool, as_json: bool) -> None:
    """Check a plan: NaN, out-of-limit tensions, unknown sets, bad durations, unknown keys.

    Errors name the file, line, phase and key; the exit code is 2 for an invalid plan.
    """
    p = _load(plan_file, n_sets)
    if resolve and p.unresolved_flatness():
        from supervisor.flatness_adapter import plan_solver

        try:
            p.resolve_flatness(plan_solver())
        except (ValueError, ImportError) as e:
            fail(f"{plan_file}: flatness phase: {e}")
    rows = plan_summary(p)
    if as_json:
        click.echo(
            json.dumps(
                {
                    "plan": p.name,
                    "duration_s": p.duration_s,
                    "sets": p.n_sets,
                    "rate_hz": p.rate_hz,
                    "phases": rows,
                },
                indent=2,
            )
        )
        return
    click.echo(
        f"{plan_file}: ok: plan {p.name!r}, {len(p.phases)} phases, {p.duration_s:g} s, "
        f"{p.n_sets} sets at {p.rate_hz:g} Hz"
    )
    _print_rows(rows)


def _print_rows(rows: list[dict]) -> None:
    for r in rows:
        sets = r["sets"] if r["sets"] == "all" else ",".join(map(str, r["sets"]))
        note = "" if r["resolved"] else "  (computed when the plan runs)"
        click.echo(
            f"  [{r['index']}] {r['name']:<20} {r['kind']:<13} t={r['t0_s']:>7.1f} s "
            f"dur={r['duration_s']:>6.1f} s  sets={sets:<12} {r['min_n']:.2f}..{r['max_n']:.2f} N"
            f"{note}"
        )


@plan.command()
@click.argument("plan_file", type=click.Path(dir_okay=False))
@click.option(
    "--png",
    "png",
    type=click.Path(dir_okay=False),
    default=None,
    help="Write a plot of every set's setpoint over time to this PNG.",
)
@click.option("--rate-hz", type=float, default=None, help="Sample rate of the plot/CSV.")
@click.option(
    "--csv",
    "csv_out",
    type=click.Path(dir_okay=False),
    default=None,
    help="Also write the sampled setpoints (t_s, set_0..) as CSV.",
)
@click.option(
    "--resolve/--no-resolve",
    default=True,
    help="Compute flatness phases with the membrane model (else they hold).",
)
def show(
    plan_file: str, png: str | None, rate_hz: float | None, csv_out: str | None, resolve: bool
) -> None:
    """Print the phase table and, with --png, plot every set's setpoint over time."""
    p = _load(plan_file)
    if resolve and p.unresolved_flatness():
        try:
            from supervisor.flatness_adapter import plan_solver

            p.resolve_flatness(plan_solver())
        except (ImportError, ValueError) as e:
            click.echo(f"note: flatness phases hold their setpoints in this view ({e})", err=True)
    click.echo(f"plan {p.name!r}: {len(p.phases)} phases, {p.duration_s:g} s, {p.n_sets} sets")
    _print_rows(plan_summary(p))
    t, sp = p.sample(rate_hz)
    if csv_out:
        header = "t_s," + ",".join(f"set_{i}" for i in range(p.n_sets))
        np.savetxt(
            csv_out, np.column_stack([t, sp]), delimiter=",", header=header, comments="", fmt="%.6g"
        )
        click.echo(f"wrote {csv_out}")
    if png:
        plot_plan(p, t, sp, Path(png))
        click.echo(f"wrote {png}")


def plot_plan(p: Plan, t: np.ndarray, sp: np.ndarray, out: Path) -> None:
    """Every set's setpoint over time (matplotlib Agg), phases shaded and labelled."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(11, 5), dpi=110)
    cmap = plt.get_cmap("viridis", max(p.n_sets, 2))
    for i in range(p.n_sets):
        ax.plot(t, sp[:, i], lw=1.0, color=cmap(i), label=f"set {i}" if p.n_sets <= 20 else None)
    for ph in p.phases:
        if ph.index % 2:
            ax.axvspan(ph.t0_s, ph.t1_s, color="0.93", zorder=0)
        ax.text(
            ph.t0_s + 0.5,
            p.limits.tension_max_n,
            ph.name,
            fontsize=7,
            va="top",
            rotation=90 if ph.duration_s < 0.08 * p.duration_s else 0,
        )
    ax.axhline(p.limits.tension_min_n, color="r", lw=0.6, ls="--")
    ax.axhline(p.limits.tension_max_n, color="r", lw=0.6, ls="--")
    ax.set_xlabel("plan time (s)")
    ax.set_ylabel("setpoint tension (N)")
    ax.set_title(f"plan {p.name!r}: {p.n_sets} sets, {p.duration_s:g} s")
    ax.set_xlim(0, p.duration_s)
    if p.n_sets <= 20:
        ax.legend(ncol=10, fontsize=6, loc="lower center", bbox_to_anchor=(0.5, -0.32))
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)


@plan.command()
@click.option(
    "--disturbance",
    default="hot-spot",
    show_default=True,
    help="none, hot-spot, quadratic or dead-set:N.",
)
@click.option(
    "--out", "out", type=click.Path(dir_okay=False), required=True, help="Plan TOML to write."
)
@click.option("--sets", "n_sets", type=int, default=20, show_default=True)
@click.option("--duration-s", type=float, default=30.0, show_default=True)
@click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON.")
def flatness(disturbance: str, out: str, n_sets: int, duration_s: float, as_json: bool) -> None:
    """Compute the setpoints that keep the film taut and uniform, and write them as a plan.

    Uses the membrane model (supervisor.flatness): superposition of precomputed fields to
    screen candidates, then the full wrinkle iteration to confirm.
    """
    try:
        from supervisor.flatness_adapter import write_flatness_plan
    except ImportError as e:
        fail(f"the flatness planner is not available: {e}")
    try:
        info = write_flatness_plan(disturbance, Path(out), n_sets=n_sets, duration_s=duration_s)
    except ValueError as e:
        fail(str(e))
    # the written plan must pass our own validation
    _load(out)
    if as_json:
        click.echo(json.dumps(info, indent=2, default=float))
    else:
        click.echo(f"wrote {out}")
        for k, v in info.items():
            if isinstance(v, (int, float, str)):
                click.echo(f"  {k}: {v}")
