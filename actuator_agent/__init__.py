"""One agent per SMA actuator set: identified hysteresis model, FF + FB loop, lifecycle, safety.

Subpackages, bottom to top (each imports only those before it, and :mod:`contract`):
``hysteresis`` (operators and filters), ``model`` (the set model and its identification),
``control`` (the control law and the output stage), ``daq`` (backends), ``runtime`` (config,
lifecycle, loop, zenoh node), ``lab`` (offline thesis tools, the only part that uses
:mod:`sim`) and ``cli`` (``sma-agent``). :mod:`actuator_agent.clock` is the injected clock.
"""

__version__ = "0.1.0"
