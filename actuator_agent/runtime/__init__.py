"""The running agent: configuration, lifecycle, the read -> update -> write loop, the zenoh node.

- :mod:`~actuator_agent.runtime.config`: agent configuration (dataclasses + TOML);
- :mod:`~actuator_agent.runtime.lifecycle`: modes and allowed transitions;
- :mod:`~actuator_agent.runtime.loop`: one set's fixed-rate loop on an injected clock;
- :mod:`~actuator_agent.runtime.node`: the zenoh side (inputs, commands, watchdog, telemetry);
- :mod:`~actuator_agent.runtime.channel_identify`: identification on the live channel;
- :mod:`~actuator_agent.runtime.warmup`: numba kernels compiled before any loop runs.
"""
