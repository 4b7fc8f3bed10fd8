"""``sma-sim membrane``: solve the film for given set tensions and print its wrinkle metrics."""

from __future__ import annotations

import json

import click
import numpy as np

from contract.cli import fail


@click.command("membrane")
@click.option(
    "--tensions-n",
    "tensions",
    required=True,
    metavar="uniform:T|FILE",
    help="Set tensions in N: 'uniform:6', or a file with 20 numbers (lines, spaces or commas).",
)
@click.option(
    "--disturbance",
    default="none",
    show_default=True,
    metavar="SPEC",
    help="none | hot-spot | quadratic | linear | dead-set:N[,M]; join a field and dead sets "
    "with '+', e.g. hot-spot+dead-set:3.",
)
@click.option("--mesh-div", type=int, default=100, show_default=True, help="Cells per side.")
@click.option("--linear", is_flag=True, help="Skip the wrinkle iteration (all-taut model).")
@click.option("--json", "as_json", is_flag=True, help="Print the metrics as JSON.")
@click.option(
    "--png", "png_out", type=click.Path(dir_okay=False), help="Save stress + wrinkle map."
)
def membrane(
    tensions: str, disturbance: str, mesh_div: int, linear: bool, as_json: bool, png_out: str | None
) -> None:
    """Solve the 0.5 m polyimide film held by 20 SMA sets (5 per edge) for the given tensions.

    Plane-stress finite elements with tension-field wrinkling (taut / wrinkled / slack).
    Prints the interior (central 80 % of the side) wrinkled fraction and tension CV, the
    edge-band and total wrinkled fractions, and whether the wrinkle iteration converged.
    """
    from sim.membrane import Membrane, MembraneConfig, parse_disturbance, parse_tensions

    try:
        cfg = MembraneConfig(mesh_div=mesh_div)
        t = parse_tensions(tensions, cfg.n_sets)
        dist = parse_disturbance(disturbance, cfg.n_sets)
    except ValueError as e:
        fail(str(e))
    mem = Membrane(cfg)
    res = mem.solve(t, dist, linear=linear)
    m = res.metrics()
    m["dof"] = mem.n_dof
    if png_out:
        try:
            mem.png(res, png_out)
        except OSError as e:
            fail(f"cannot write {png_out}: {e}")
        m["png"] = png_out
    if as_json:
        click.echo(json.dumps(m))
        return
    click.echo(f"disturbance                 {m['disturbance']}")
    click.echo(f"tensions_n                  {np.round(res.tensions_n, 3).tolist()}")
    click.echo(f"interior_wrinkled_fraction  {m['interior_wrinkled_fraction']:.4f}")
    click.echo(f"interior_tension_cv         {m['interior_tension_cv']:.4f}")
    click.echo(f"edge_wrinkled_fraction      {m['edge_wrinkled_fraction']:.4f}")
    click.echo(f"wrinkled_fraction           {m['wrinkled_fraction']:.4f}")
    click.echo(f"converged                   {m['converged']} ({m['passes']} passes)")
    click.echo(f"mean_boundary_stress_pa     {m['mean_boundary_stress_pa']:.4g}")
    click.echo(f"seconds                     {m['seconds']:.2f} ({m['dof']} DOF)")
    if png_out:
        click.echo(f"picture                     {png_out}")
