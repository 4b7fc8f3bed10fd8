"""DAQ backends of one SMA set behind one small interface.

- :mod:`~actuator_agent.daq.base`: the interface, its config, readings and sensor checks;
- :mod:`~actuator_agent.daq.registry`: backend name -> factory (``make_backend``);
- :mod:`~actuator_agent.daq.sim`, :mod:`~actuator_agent.daq.zenoh_sim`,
  :mod:`~actuator_agent.daq.nidaqmx_backend`: the backends (imported only when built).
"""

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
