"""The control law of one set: feedforward, feedback, output stage.

- :mod:`~actuator_agent.control.feedforward`: the inverse model as feedforward;
- :mod:`~actuator_agent.control.pid`: PI / PI-P3 / PID with anti-windup;
- :mod:`~actuator_agent.control.output_stage`: the safety clamp, the last stage before the DAQ,
  with the wire-temperature observer of :mod:`actuator_agent.model.wire_thermal`;
- :mod:`~actuator_agent.control.controller`: ``u = u_ff * g + u_fb`` through the output stage.

Nothing here touches hardware or the network.
"""

from actuator_agent._lazy import lazy_exports

_EXPORTS = {
    "Controller": "controller",
    "ControllerConfig": "controller",
    "ControlOutput": "controller",
    "DEFAULT_GAINS": "controller",
    "KINDS": "controller",
    "fade_gate_for_noise": "controller",
    "kind_feedback": "controller",
    "kind_uses_ff": "controller",
    "Feedforward": "feedforward",
    "OutputLimits": "output_stage",
    "OutputStage": "output_stage",
    "ThermalState": "output_stage",
    "HARD_MAX_V": "output_stage",
    "Pid": "pid",
    "PidGains": "pid",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
