"""The identified model of one set and its identification (thesis sec. 2.3).

- :mod:`~actuator_agent.model.records`: open-loop records (CSV) for identification;
- :mod:`~actuator_agent.model.set_model`: the model file (input filter + hysteresis + offset);
- :mod:`~actuator_agent.model.identify`: initial values, then bounded least squares;
- :mod:`~actuator_agent.model.wire_thermal`: the wire's heat balance (thesis eq. 2.1), the
  observer that the output stage runs and that thermal identification fits;
- :mod:`~actuator_agent.model.thermal_identify`: the set's thermal parameters from its records;
- :mod:`~actuator_agent.model.excitation`: the probe that places the identification signal.

The hysteresis operators themselves are in :mod:`actuator_agent.hysteresis`.
"""

from actuator_agent._lazy import lazy_exports

_EXPORTS = {
    "Record": "records",
    "RecordError": "records",
    "load_record": "records",
    "load_records": "records",
    "SetModel": "set_model",
    "ModelFileError": "set_model",
    "IdentifyError": "identify",
    "IdentifyOptions": "identify",
    "IdentifyResult": "identify",
    "validate": "identify",
    "nrmse": "identify",
    "ObserverParams": "wire_thermal",
    "WireTemperatureObserver": "wire_thermal",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
