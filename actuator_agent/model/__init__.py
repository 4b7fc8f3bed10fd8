"""The identified model of one set and its identification (thesis sec. 2.3).

- :mod:`~actuator_agent.model.records`: open-loop records (CSV) for identification;
- :mod:`~actuator_agent.model.set_model`: the model file (input filter + hysteresis + offset);
- :mod:`~actuator_agent.model.identify`: initial values, then bounded least squares.

The hysteresis operators themselves are in :mod:`actuator_agent.hysteresis`.
"""
