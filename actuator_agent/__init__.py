"""One agent per SMA actuator set: identified hysteresis model, FF + FB loop, lifecycle, safety."""

__version__ = "0.1.0"
