"""Hysteresis operators (Maxwell slip, Preisach, Prandtl-Ishlinskii), their inverses and kernels.

- :mod:`~actuator_agent.hysteresis.base`: the operator interface and the model-dict checks;
- :mod:`~actuator_agent.hysteresis.maxwell` (+ ``maxwell_inverse``, ``maxwell_kernels``): the
  modified Maxwell slip model and its Fig. 3.6 inverse;
- :mod:`~actuator_agent.hysteresis.preisach` (+ ``preisach_kernels``): Preisach with the DAT
  weight;
- :mod:`~actuator_agent.hysteresis.prandtl_ishlinskii`: play operators and their exact inverse;
- :mod:`~actuator_agent.hysteresis.lag` and :mod:`~actuator_agent.hysteresis.thermal`: the
  input filters (first-order lag, wire temperature);
- :mod:`~actuator_agent.hysteresis.registry`: model kind -> operator class and inverse.

numba kernels sit beside plain-Python references; nothing is compiled at import.
"""

from actuator_agent._lazy import lazy_exports

_EXPORTS = {
    "HysteresisOperator": "base",
    "InverseResult": "base",
    "ModelDictError": "base",
    "MODEL_SCHEMA_VERSION": "base",
    "MaxwellModel": "maxwell",
    "MaxwellInverse": "maxwell_inverse",
    "PreisachModel": "preisach",
    "PreisachInverse": "preisach",
    "PrandtlIshlinskiiModel": "prandtl_ishlinskii",
    "PrandtlIshlinskiiInverse": "prandtl_ishlinskii",
    "ThermalParams": "thermal",
    "ThermalFilter": "thermal",
    "LagPair": "lag",
    "operator_from_dict": "registry",
    "inverse_for": "registry",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
