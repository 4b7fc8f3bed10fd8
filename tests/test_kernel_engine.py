"""The kernel engine (actuator_agent._jit): interpreted kernels are numba's kernels, run by
Python, and a process on that engine loads neither numba, llvmlite nor scipy.

The interpreted run happens in a child process (``SMA_KERNELS=python``); this process runs
the same ticks on numba and the two must agree to rounding.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from actuator_agent import _jit

REPO = Path(__file__).resolve().parents[1]

#: ticks of each model's controller: the same sine setpoint and lagged tension for every model
SCRIPT = r"""
import dataclasses, json, math, sys
from actuator_agent.control.controller import Controller, ControllerConfig
from actuator_agent.hysteresis.maxwell import MaxwellModel
from actuator_agent.hysteresis.prandtl_ishlinskii import PrandtlIshlinskiiModel
from actuator_agent.hysteresis.preisach import PreisachModel
from actuator_agent.hysteresis.thermal import ThermalParams
from actuator_agent.model.set_model import SetModel
from actuator_agent.model.wire_thermal import ObserverParams
from actuator_agent import _jit

# an identified thermal model (sma.model/2): the controller derives its protection from it
identified = SetModel(MaxwellModel.classical([0.05, 0.03], [0.5, 1.0]), "temperature", None, ThermalParams())
identified.thermal_model = {"params": dataclasses.asdict(ObserverParams(convection_w_m2_k=60.0))}

models = {
    "maxwell-voltage": SetModel(MaxwellModel.classical([1.0, 0.6, 0.3], [0.4, 0.8, 1.5]), "voltage", 2.0),
    "maxwell-temperature": SetModel(MaxwellModel.classical([0.05, 0.03], [0.5, 1.0]), "temperature", None, ThermalParams()),
    "prandtl-ishlinskii": SetModel(PrandtlIshlinskiiModel([0.0, 0.5, 1.0], [1.0, 0.5, 0.25]), "voltage", 2.0),
    "preisach": SetModel(PreisachModel(0.0, 7.0, 20), "voltage", 2.0),
    "identified-thermal": identified,
}
out = {"engine": _jit.engine()}
for name, m in models.items():
    ctl = Controller(ControllerConfig.from_dict(
        {"kind": "ff+pi-p3", "kp_v_per_n": 7.52, "ki_v_per_ns": 6.62, "kt_v_per_n3": 1.61,
         "limits": {"u_min_v": 1.0, "u_max_v": 7.0, "max_temperature_c": 90.0}}), m, 0.01)
    rows = []
    for i in range(400):
        sp = 3.0 + 2.0 * math.sin(2 * math.pi * i / 200)
        y = 3.0 + 2.0 * math.sin(2 * math.pi * (i - 20) / 200)
        o = ctl.update(sp, y, True)
        rows.append([o.voltage_v, o.u_ff_v, o.u_fb_v, o.temperature_c])
    out[name] = rows
heavy = ("numba", "llvmlite", "scipy")
out["loaded"] = sorted(m for m in sys.modules if m.split(".")[0] in heavy)
print(json.dumps(out))
"""


def _run(engine: str) -> dict:
    env = {**os.environ, _jit.ENV: engine}
    p = subprocess.run(
        [sys.executable, "-c", SCRIPT], cwd=REPO, env=env, capture_output=True, timeout=300
    )
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    return json.loads(p.stdout.decode().strip().splitlines()[-1])


@pytest.mark.processes
def test_interpreted_kernels_agree_with_numba_and_load_no_numba_or_scipy():
    py = _run("python")
    assert py["engine"] == "python"
    # not numba, not llvmlite (LLVM), not scipy (not even for the identified thermal model's
    # protection, which lives beside its fit)
    assert py["loaded"] == []
    nb = _run("numba")
    assert nb["engine"] == "numba" and "numba" in nb["loaded"]
    names = ("maxwell-voltage", "maxwell-temperature", "prandtl-ishlinskii", "preisach")
    for name in (*names, "identified-thermal"):
        a, b = np.array(py[name]), np.array(nb[name])
        assert a.shape == (400, 4) and np.all(np.isfinite(a[:, 0]))
        assert np.ptp(a[:, 1]) > 0.1, name  # the feedforward really moved
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9, err_msg=name)


def test_engine_choice_is_checked():
    with pytest.raises(ValueError, match="expected one of"):
        _jit.use_engine("cuda")
    import actuator_agent.hysteresis.maxwell_kernels  # noqa: F401  kernels built here

    other = "python" if _jit.engine() == "numba" else "numba"
    with pytest.raises(RuntimeError, match="already built"):
        _jit.use_engine(other)
    _jit.use_engine(_jit.engine())  # the same engine again is fine


def test_bad_engine_in_the_environment_is_an_error():
    env = {**os.environ, _jit.ENV: "fast"}
    p = subprocess.run(
        [sys.executable, "-c", "import actuator_agent.hysteresis.lag"],
        cwd=REPO,
        env=env,
        capture_output=True,
        timeout=120,
    )
    assert p.returncode != 0 and b"SMA_KERNELS='fast'" in p.stderr


def test_the_host_chooses_interpreted_kernels_below_the_rate_budget():
    from actuator_agent.cli.host import PYTHON_KERNELS_MAX_TICKS_PER_S, choose_kernels
    from actuator_agent.runtime.config import AgentConfig

    def cfgs(n, rate, daq):
        out = []
        for i in range(n):
            c = AgentConfig(fleet="f", set_id=i, rate_hz=rate)
            c.daq.backend = daq
            out.append(c)
        return out

    import actuator_agent.hysteresis.lag  # noqa: F401  this process's kernels: numba

    assert _jit.engine() == "numba"
    saved = os.environ.pop(_jit.ENV, None)
    try:
        assert 20 * 100 <= PYTHON_KERNELS_MAX_TICKS_PER_S < 20 * 1000

        def auto(*a):
            os.environ.pop(_jit.ENV, None)  # a choice is written to the environment
            return choose_kernels("auto", cfgs(*a))

        # this process's kernels are numba: only a numba choice can be taken here
        assert auto(20, 1000.0, "zenoh-sim") == "numba"
        assert auto(4, 100.0, "sim") == "numba"  # the in-process plants are numba anyway
        with pytest.raises(SystemExit):  # python chosen, and refused: kernels are numba here
            auto(4, 100.0, "zenoh-sim")
        with pytest.raises(SystemExit):
            auto(20, 100.0, "nidaqmx")
        os.environ[_jit.ENV] = "numba"  # the environment wins over the rule
        assert choose_kernels("auto", cfgs(4, 100.0, "zenoh-sim")) == "numba"
    finally:
        if saved is not None:
            os.environ[_jit.ENV] = saved
        else:
            os.environ.pop(_jit.ENV, None)
