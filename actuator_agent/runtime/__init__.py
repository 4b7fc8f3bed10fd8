"""The running agent: configuration, lifecycle, the read -> update -> write loop, the zenoh node.

- :mod:`~actuator_agent.runtime.config`: agent configuration (dataclasses + TOML);
- :mod:`~actuator_agent.runtime.lifecycle`: modes and allowed transitions;
- :mod:`~actuator_agent.runtime.loop`: one set's fixed-rate loop on an injected clock;
- :mod:`~actuator_agent.runtime.node`: the zenoh side (inputs, commands, watchdog, telemetry);
- :mod:`~actuator_agent.runtime.channel_identify`: identification on the live channel;
- :mod:`~actuator_agent.runtime.warmup`: numba kernels compiled before any loop runs.
"""

from actuator_agent._lazy import lazy_exports

_EXPORTS = {
    "AgentConfig": "config",
    "ConfigError": "config",
    "IdentifyConfig": "config",
    "WatchdogConfig": "config",
    "load_agent_config": "config",
    "Lifecycle": "lifecycle",
    "Mode": "lifecycle",
    "Failure": "lifecycle",
    "Transition": "lifecycle",
    "ControlLoop": "loop",
    "ControllerLike": "loop",
    "LoopConfig": "loop",
    "LoopStats": "loop",
    "TickRecord": "loop",
    "AgentNode": "node",
    "build_controller": "node",
    "default_gains": "node",
    "DecayingSineExperiment": "channel_identify",
    "fit_and_store": "channel_identify",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
