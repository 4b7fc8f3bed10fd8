"""The control law of one set: feedforward, feedback, thermal observer, output stage.

- :mod:`~actuator_agent.control.feedforward`: the inverse model as feedforward;
- :mod:`~actuator_agent.control.pid`: PI / PI-P3 / PID with anti-windup;
- :mod:`~actuator_agent.control.observer`: the wire-temperature observer (thesis eq. 2.1);
- :mod:`~actuator_agent.control.output_stage`: the safety clamp, the last stage before the DAQ;
- :mod:`~actuator_agent.control.controller`: ``u = u_ff * g + u_fb`` through the output stage.

Nothing here touches hardware or the network.
"""
