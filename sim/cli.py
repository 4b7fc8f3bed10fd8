"""``sma-sim``: the physics that stands in for the hardware (SMA sets, membrane, fleet)."""

from __future__ import annotations

import click

from contract.cli import LazyGroup

COMMANDS = {
    "plant-params": ("sim.cli_plant:plant_params", "Print the default SMA-set parameters as TOML."),
    "characterize": (
        "sim.cli_plant:characterize",
        "Measure t90, t10, lag, dead band, loop areas of a plant.",
    ),
    "openloop": (
        "sim.cli_plant:openloop",
        "Run one set open loop and write t_s,voltage_v,tension_n CSV.",
    ),
    "membrane": (
        "sim.cli_membrane:membrane",
        "Solve the membrane for given tensions: wrinkles, CV, picture.",
    ),
    "fleet": ("sim.cli_fleet:fleet", "Serve 20 simulated sets + membrane over zenoh in real time."),
    "build-kernels": (
        "sim.cli_fleet:build_kernels",
        "Compile the fleet's plant loop ahead of time (sma-sim fleet then runs without numba).",
    ),
}


@click.group(cls=LazyGroup, lazy=COMMANDS, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="sma-membrane")
def main() -> None:
    """Simulated SMA actuator sets and membrane, for tests, benchmarks and the demo."""


if __name__ == "__main__":
    main()
