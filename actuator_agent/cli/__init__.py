"""``sma-agent``: identify hysteresis models, run one agent on a DAQ channel, reproduce the thesis."""

from __future__ import annotations

import click

from contract.cli import LazyGroup

COMMANDS = {
    "identify": (
        "actuator_agent.cli.identify:identify",
        "Fit a hysteresis model (+ lag) to CSV/MCAP records.",
    ),
    "models": (
        "actuator_agent.cli.identify:models",
        "Model tools: compare every model type on the same records.",
    ),
    "run": (
        "actuator_agent.cli.run:run",
        "Run one agent on its DAQ channel (nidaqmx, sim, zenoh-sim).",
    ),
    "host": (
        "actuator_agent.cli.host:host",
        "Run every set of one DAQ device in one process (one read, one write per cycle).",
    ),
    "compare": (
        "actuator_agent.cli.compare:compare",
        "Reproduce the thesis' Table 3.1 on the simulated set.",
    ),
    "tune": (
        "actuator_agent.cli.compare:tune",
        "Tune feedback gains on the simulated set under a noise bound.",
    ),
    "warmup": (
        "actuator_agent.cli.run:warmup",
        "Compile and cache every numba kernel (done once per install).",
    ),
}


@click.group(cls=LazyGroup, lazy=COMMANDS, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="sma-membrane")
def main() -> None:
    """One agent per SMA actuator set: its identified model, FF + FB loop and safety limits."""


if __name__ == "__main__":
    main()
