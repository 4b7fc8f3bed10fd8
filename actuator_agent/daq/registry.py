"""Backend names -> DAQ backend classes: the one place that builds a backend from a config.

``make_backend(config)`` builds the backend named by ``config.backend`` (not opened yet). The
base module only names the backends (:data:`~actuator_agent.daq.base.BACKENDS`, what a config
may say); it never imports them. Each factory imports its module when it is called, so
nidaqmx is loaded only when that backend is used.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from actuator_agent.clock import Clock
from actuator_agent.daq.base import BACKENDS, DaqBackend, DaqConfig

Factory = Callable[[DaqConfig, Clock | None, Any], DaqBackend]


def _sim(config: DaqConfig, clock: Clock | None, session: Any) -> DaqBackend:
    from actuator_agent.daq.sim import SimDaq

    return SimDaq(config, clock=clock)


def _zenoh_sim(config: DaqConfig, clock: Clock | None, session: Any) -> DaqBackend:
    if session is None:
        raise ValueError("the zenoh-sim DAQ backend needs a zenoh session")
    from actuator_agent.daq.zenoh_sim import ZenohSimDaq

    return ZenohSimDaq(config, session=session, clock=clock)


def _nidaqmx(config: DaqConfig, clock: Clock | None, session: Any) -> DaqBackend:
    from actuator_agent.daq.nidaqmx_backend import NidaqmxDaq

    return NidaqmxDaq(config, clock=clock)


FACTORIES: dict[str, Factory] = {"sim": _sim, "zenoh-sim": _zenoh_sim, "nidaqmx": _nidaqmx}
if set(FACTORIES) != set(BACKENDS):  # a name a config may give without a factory, or back
    raise ImportError(f"daq registry {sorted(FACTORIES)} does not match BACKENDS {BACKENDS}")


def make_backend(
    config: DaqConfig, *, clock: Clock | None = None, session: Any = None
) -> DaqBackend:
    """Build the backend named by ``config.backend`` (not opened yet).

    ``clock`` drives the in-process plant (sim); ``session`` is the zenoh session the
    zenoh-sim backend publishes on.
    """
    config.validate()
    return FACTORIES[config.backend](config, clock, session)
