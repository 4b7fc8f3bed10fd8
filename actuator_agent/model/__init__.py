"""The identified model of one set and its identification (thesis sec. 2.3).

- :mod:`~actuator_agent.model.records`: open-loop records (CSV) for identification;
- :mod:`~actuator_agent.model.set_model`: the model file (input filter + hysteresis + offset);
- :mod:`~actuator_agent.model.identify`: initial values, then bounded least squares.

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
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
