"""DAQ backends of one SMA set behind one small interface (see :mod:`actuator_agent.daq.base`)."""

from actuator_agent.daq.base import (
    BACKENDS,
    DaqBackend,
    DaqConfig,
    DaqError,
    DaqReading,
    clamp_voltage,
)
from actuator_agent.daq.registry import FACTORIES, make_backend

__all__ = [
    "BACKENDS",
    "FACTORIES",
    "DaqBackend",
    "DaqConfig",
    "DaqError",
    "DaqReading",
    "clamp_voltage",
    "make_backend",
]
