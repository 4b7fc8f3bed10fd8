"""Message.clamped inlines FieldSpec.clamp for the per-tick State: both must agree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from contract import wire
from contract.messages import field_specs

ODD = [0.0, -0.0, -1.0, 2.5, 1e300, -1e300, math.nan, math.inf, -math.inf, 3, 10**6, True,
       "x", None, np.float64(2.5), np.float64(math.nan), np.int64(4)]  # fmt: skip
FLOATS = [s for s in field_specs(wire.State) if s.kind == "float"]


def _state(**over):
    base = dict(
        fleet="f", set_id=1, seq=1, t_ns=1, mode="active", setpoint_n=0.0, tension_n=0.0,
        voltage_v=0.0, u_ff_v=0.0, u_fb_v=0.0, temperature_c=0.0, faults={},
        missed_deadlines=0, rejected_inputs=0, setpoint_seq=0,
    )  # fmt: skip
    base.update(over)
    return wire.State.clamped(**base)


@pytest.mark.parametrize("spec", FLOATS, ids=lambda s: s.name)
def test_clamped_agrees_with_fieldspec_clamp(spec):
    assert FLOATS, "State has bounded float fields"
    for v in ODD:
        got = getattr(_state(**{spec.name: v}), spec.name)
        assert type(got) is float
        assert got == spec.clamp(v), (spec.name, v)
        assert math.isfinite(got)


def test_clamped_state_encodes():
    m = _state(tension_n=math.nan, voltage_v=1e9, temperature_c=-math.inf)
    assert wire.decode_for_key(wire.state_key("f", 1), wire.encode(m)) == m
