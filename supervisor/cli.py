"""``sma-supervisor``: launch agents, run setpoint plans, watch the fleet, run the demo."""

from __future__ import annotations

import click

from contract.cli import LazyGroup

COMMANDS = {
    "router": ("supervisor.cli_fleet:router", "Host a zenoh router in Python (no zenohd needed)."),
    "launch": (
        "supervisor.cli_fleet:launch",
        "Start one agent process per channel of a fleet file.",
    ),
    "plan": ("supervisor.cli_plan:plan", "Setpoint plans: validate, show, flatness."),
    "run": ("supervisor.cli_run:run", "Run a setpoint plan on the fleet with a live table."),
    "status": ("supervisor.cli_run:status", "Show every set's state once."),
    "set": ("supervisor.cli_run:set_tension", "Send one tension setpoint to one set."),
    "arm": ("supervisor.cli_run:arm", "Arm one set or all (closed loop)."),
    "disarm": ("supervisor.cli_run:disarm", "Disarm one set or all (0 V, reading)."),
    "estop": ("supervisor.cli_run:estop", "Emergency stop: safe state, 0 V."),
    "reset": (
        "supervisor.cli_reset:reset",
        "Clear a latched estop/fault (refused while its cause persists).",
    ),
    "identify": (
        "supervisor.cli_run:identify",
        "Run identification on one set (or all, one at a time).",
    ),
    "demo": ("supervisor.demo:demo", "The simulated 20-set membrane demo (make demo)."),
    "security": (
        "supervisor.cli_security:security",
        "Credentials, ACL and certificates for a fleet.",
    ),
}


@click.group(cls=LazyGroup, lazy=COMMANDS, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="sma-membrane")
def main() -> None:
    """Operate the SMA membrane fleet: launch, plan, run, watch."""


if __name__ == "__main__":
    main()
