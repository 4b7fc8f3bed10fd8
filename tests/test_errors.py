"""One error root: every error class the project raises on purpose derives from SmaError, and
the hysteresis model dicts are checked by one function that says the same thing the same way."""

from __future__ import annotations

import pytest

from actuator_agent.daq.base import DaqError
from actuator_agent.hysteresis.base import ModelDictError
from actuator_agent.hysteresis.maxwell import MaxwellModel
from actuator_agent.hysteresis.prandtl_ishlinskii import PrandtlIshlinskiiModel
from actuator_agent.hysteresis.preisach import PreisachModel
from actuator_agent.hysteresis.registry import operator_from_dict
from actuator_agent.hysteresis.thermal import ThermalParams
from actuator_agent.model.identify import IdentifyError
from actuator_agent.model.records import RecordError
from actuator_agent.model.set_model import ModelFileError
from actuator_agent.runtime.config import ConfigError
from contract.errors import SmaError
from contract.wire import WireError
from logs.reader import RecordingError
from sim.plant_params import PlantParamsError
from sim.signals import SignalError
from supervisor.security import SecurityError
from supervisor.tomlfile import ConfigFileError

VALUE_ERRORS = [
    WireError,
    ConfigFileError,
    SecurityError,
    SignalError,
    PlantParamsError,
    RecordError,
    ModelFileError,
    IdentifyError,
    ConfigError,
    ModelDictError,
]


@pytest.mark.parametrize("cls", VALUE_ERRORS, ids=lambda c: c.__name__)
def test_value_errors_share_the_root_and_stay_value_errors(cls):
    assert issubclass(cls, SmaError)
    assert issubclass(cls, ValueError)  # existing ``except ValueError`` still catches them


def test_other_errors_share_the_root():
    assert issubclass(RecordingError, SmaError)
    assert issubclass(DaqError, SmaError) and issubclass(DaqError, RuntimeError)


def _models():
    return [
        MaxwellModel([1.0, 2.0], [1.0, 2.0], [0.5, 0.5], [-0.5, -0.5]),
        PrandtlIshlinskiiModel([0.0, 0.5], [1.0, 0.5]),
        PreisachModel(u_min=0.0, u_max=7.0, levels=8),
    ]


@pytest.mark.parametrize("model", _models(), ids=lambda m: m.KIND)
def test_from_dict_errors_say_the_same_thing_for_every_kind(model):
    cls, kind = type(model), model.KIND
    d = model.to_dict()
    assert cls.from_dict(d).to_dict() == d
    with pytest.raises(ModelDictError, match=rf"^{kind}: kind must be '{kind}', got 'other'$"):
        cls.from_dict({**d, "kind": "other"})
    with pytest.raises(
        ModelDictError, match=rf"^{kind}: unsupported schema_version 99 \(this code reads 1\)$"
    ):
        cls.from_dict({**d, "schema_version": 99})
    key = {"maxwell": "k_dec", "prandtl-ishlinskii": "weights", "preisach": "eta"}[kind]
    with pytest.raises(ModelDictError, match=rf"^{kind}: missing key '{key}'$"):
        cls.from_dict({k: v for k, v in d.items() if k != key})
    with pytest.raises(ModelDictError, match=rf"^{kind}: expected an object, got list$"):
        cls.from_dict([])  # type: ignore[arg-type]
    with pytest.raises(ModelDictError, match=rf"^{kind}: missing key '{key}'$"):
        operator_from_dict({k: v for k, v in d.items() if k != key})


def test_thermal_and_registry_errors_use_the_same_wording():
    with pytest.raises(ModelDictError, match=r"^thermal: missing key 'ambient_c'$"):
        ThermalParams.from_dict({"tau_s": 1.0, "gain_c_per_v2": 2.0})
    with pytest.raises(ModelDictError, match=r"^operator: missing key 'kind'$"):
        operator_from_dict({})
    with pytest.raises(ModelDictError, match=r"^operator: unknown kind 'nope'"):
        operator_from_dict({"kind": "nope"})
