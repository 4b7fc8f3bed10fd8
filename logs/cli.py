"""``sma-logs``: record fleet traffic to MCAP, recover, replay, view in rerun, report."""

from __future__ import annotations

import click

from contract.cli import LazyGroup

COMMANDS = {
    "record": ("logs.cli_record:record", "Record all fleet traffic to MCAP (zstd, crash safe)."),
    "recover": (
        "logs.cli_record:recover",
        "Rebuild a readable MCAP from a truncated (crashed) one.",
    ),
    "info": (
        "logs.cli_record:info",
        "Summarise an MCAP: channels, counts, time range, closed cleanly.",
    ),
    "replay": (
        "logs.cli_replay:replay",
        "Republish a recording to zenoh with its original timing.",
    ),
    "view": (
        "logs.cli_view:view",
        "Convert a recording to rerun (.rrd, web viewer or spawned viewer).",
    ),
    "live": ("logs.cli_view:live", "Stream the running fleet to rerun."),
    "report": (
        "logs.cli_report:report",
        "Per-set RMS per plan phase, overshoot, settling, faults.",
    ),
    "export": ("logs.cli_report:export", "Export one CSV per set."),
}


@click.group(cls=LazyGroup, lazy=COMMANDS, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="sma-membrane")
def main() -> None:
    """Recordings of the fleet: MCAP files, replay, rerun views and reports."""


if __name__ == "__main__":
    main()
