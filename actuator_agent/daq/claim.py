"""Exclusive claims on NI devices across processes, so a second process is refused at start.

NI-DAQmx lets one task at a time use a multiplexed device's AI (error -50103 for the second).
A process that opens a device's channels first takes an exclusive ``flock`` on
``<lock dir>/<device>.lock`` and writes who it is (pid, fleet, sets) into it. A second process
that wants the same device is refused before it touches the driver, with a message that names
the device, the sets already on it and its own: run them in one ``sma-agent host``.

Only the nidaqmx backend claims (the simulated devices belong to no driver). The lock dir is
``$SMA_DAQ_LOCK_DIR`` or ``/tmp/sma-daq-locks``; a lock dies with its process.
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path
from typing import Any

from actuator_agent.daq.base import DaqError
from actuator_agent.daq.multi import chassis_of, device_of


def lock_dir() -> Path:
    return Path(os.environ.get("SMA_DAQ_LOCK_DIR", "/tmp/sma-daq-locks"))


def devices_of(daq_cfgs: list[Any]) -> list[str]:
    """Every device group (cDAQ chassis or device) the channels use, sorted."""
    out = set()
    for c in daq_cfgs:
        for ch in (c.ao_channel, c.ai_channel):
            out.add(chassis_of(device_of(ch)))
    return sorted(out)


class DeviceClaim:
    """Held flocks on some devices; release on close (or process exit)."""

    def __init__(self, files: list[Any]) -> None:
        self.files = files

    def close(self) -> None:
        for f in self.files:
            try:
                f.close()
            except OSError:
                pass
        self.files = []

    def __enter__(self) -> DeviceClaim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def claim_devices(cfgs: list[Any], who: str) -> DeviceClaim:
    """Claim every device of these agent configs (nidaqmx only); DaqError names the holder."""
    hw = [c for c in cfgs if c.daq.backend == "nidaqmx"]
    if not hw:
        return DeviceClaim([])
    mine = sorted(c.set_id for c in hw)
    fleet = hw[0].fleet
    d = lock_dir()
    d.mkdir(parents=True, exist_ok=True)
    held: list[Any] = []
    for dev in devices_of([c.daq for c in hw]):
        f = open(d / f"{dev}.lock", "a+")  # noqa: SIM115 - held for the process's life
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.seek(0)
            try:
                holder = json.loads(f.read() or "{}")
            except ValueError:
                holder = {}
            f.close()
            for h in held:
                h.close()
            raise DaqError(
                f"device {dev} is already used by {holder.get('who', 'another process')} "
                f"(pid {holder.get('pid', '?')}, fleet {holder.get('fleet', '?')}, sets "
                f"{holder.get('sets', '?')}); {who} (sets {mine}) cannot share its AI task "
                "(NI-DAQmx: one AI task per device): run every set of the device in one "
                "`sma-agent host`",
                fatal=True,
            ) from None
        f.seek(0)
        f.truncate()
        f.write(json.dumps({"pid": os.getpid(), "who": who, "fleet": fleet, "sets": mine}))
        f.flush()
        held.append(f)
    return DeviceClaim(held)
