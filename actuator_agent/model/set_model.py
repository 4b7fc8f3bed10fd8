"""The identified model of one SMA set: input filter + hysteresis operator + output offset.

Two structures (the model file says which, ``input_kind``):

- ``"voltage"`` (thesis): ``y = H[L(u)] + y_offset`` with the thermal lag
  ``L = (s+1)/(tau s+1)`` (``lag_tau_s``, Tustin, see hysteresis/lag.py);
- ``"temperature"`` (physical): ``y = H[T(u)] + y_offset`` with the wire temperature from the
  set's identified thermal model (``thermal``: ``model.thermal_input.PhysicalThermal``: the
  observer's ``ObserverParams`` from ``thermal_model`` plus an explicit lag identified with
  the hysteresis; one definition with the output stage's observer), or, in files written
  before sma.model/3, the linear lumped heat equation the hysteresis fit tuned on its own
  (``ThermalParams``, exact ZOH, see hysteresis/thermal.py).

``simulate(u_v, period_s)`` runs a whole record from rest inside numba (one filter kernel,
one operator kernel; no Python per-sample loop) and resets the operator's streaming state.

Fitting interface (``get_params``/``set_params``/``param_bounds``/``param_names``): one vector
``[operator params..., y_offset_n, lag_tau_s]`` for "voltage", or
``[operator params..., y_offset_n, thermal_tau_s, thermal_gain_c_per_v2]`` for a linear
"temperature" input (ambient temperature is fixed, not fitted), or
``[operator params..., y_offset_n, thermal_lag_s]`` for the physical one (the thermal model
itself is identified before, by ``model.thermal_identify``).

File format: JSON object ``{"schema": "sma.model/3", "operator": {...}, "input_kind": ...,
"lag_tau_s": ..., "thermal": {...} | null, "y_offset_n": ..., "provenance": {...},
"fit": {...}, "thermal_model": {...} | null}``; a physical temperature input's "thermal" is
``{"model": "observer", "lag_s": ...}`` and its params are ``thermal_model["params"]``
(sma.model/1 files, without "thermal_model", and sma.model/2 files, whose temperature input
is the linear one, still load; ``migrated_from`` says so). Loading rejects a wrong schema, missing keys and NaN/inf with ModelFileError
naming the file and key.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from actuator_agent.hysteresis.lag import (
    LagPair,
    lag_coefficients,
    lag_coefficients_dtau,
    lag_run,
    lag_run_dtau,
)
from actuator_agent.hysteresis.registry import operator_from_dict
from actuator_agent.hysteresis.thermal import ThermalParams, decay, thermal_run, thermal_run_sens
from actuator_agent.model import thermal_input
from actuator_agent.model.thermal_input import PhysicalThermal
from contract.errors import SmaError

SCHEMA = "sma.model/3"
#: older schemas this code migrates on load (``sma.model/1``: no identified thermal model;
#: the observer then runs the stated conservative model and the agent says so)
#: ``sma.model/2``: the temperature input is always the linear ``ThermalParams`` one)
OLD_SCHEMAS = ("sma.model/1", "sma.model/2")
INPUT_KINDS = ("voltage", "temperature")
_REQUIRED = ("schema", "operator", "input_kind", "y_offset_n")

Y_OFFSET_BOUND_N = 100.0
TAU_BOUNDS_S = (0.05, 100.0)
#: a loaded model's lag beyond this is not a model of a wire (a day; 9e305 s made the
#: Tustin coefficients overflow to NaN, found by tests/test_fuzz_files.py)
MAX_LAG_TAU_S = 86_400.0
GAIN_BOUNDS_C_PER_V2 = (0.01, 200.0)


class ModelFileError(SmaError, ValueError):
    """A model file or dict that cannot be used (names the file/key and the problem)."""


def _finite(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ModelFileError(f"{name} must be a finite number, got {v!r}")
    return float(v)


def _reject_constant(token: str) -> float:
    raise ModelFileError(f"non-finite number {token!r} in model JSON")


def _parse_float(token: str) -> float:
    v = float(token)
    if not math.isfinite(v):
        raise ModelFileError(f"non-finite number {token!r} in model JSON")
    return v


class SetModel:
    """Operator + input filter (lag or thermal) + offset; simulate, save/load, fit params."""

    def __init__(
        self,
        operator: Any,
        input_kind: str = "voltage",
        lag_tau_s: float | None = 4.28,
        thermal: ThermalParams | PhysicalThermal | None = None,
        y_offset_n: float = 0.0,
        provenance: dict[str, Any] | None = None,
        fit: dict[str, Any] | None = None,
        thermal_model: dict[str, Any] | None = None,
    ) -> None:
        if input_kind not in INPUT_KINDS:
            raise ValueError(
                f"set model: input_kind must be one of {INPUT_KINDS}, got {input_kind!r}"
            )
        if input_kind == "voltage":
            if lag_tau_s is None or not (
                math.isfinite(lag_tau_s) and 0 < lag_tau_s <= MAX_LAG_TAU_S
            ):
                raise ValueError(
                    f"set model: voltage input needs 0 < lag_tau_s <= {MAX_LAG_TAU_S:g} s, "
                    f"got {lag_tau_s!r}"
                )
        elif thermal is None:
            raise ValueError("set model: temperature input needs thermal parameters")
        self.operator = operator
        self.input_kind = input_kind
        self.lag_tau_s = None if lag_tau_s is None else float(lag_tau_s)
        self.thermal = thermal
        self.y_offset_n = _finite("y_offset_n", y_offset_n)
        self.provenance = dict(provenance or {})
        self.fit = dict(fit or {})
        # the set's identified thermal model (``thermal_identify.ThermalFit.to_dict``): what
        # the output stage's observer runs; None (an sma.model/1 file): the conservative one
        self._thermal_model: dict[str, Any] | None = None
        if isinstance(thermal, PhysicalThermal) and thermal_model is None:
            thermal_model = {"params": thermal.params.to_dict()}
        self.thermal_model = thermal_model
        self.migrated_from: str | None = None
        # The operator rests where the filter rests: 0 V through the lag, ambient for T.
        if hasattr(operator, "x_rest"):
            operator.x_rest = self.rest_input
        operator.reset()

    @property
    def thermal_model(self) -> dict[str, Any] | None:
        """The set's identified thermal model (``ThermalFit.to_dict``) or None."""
        return self._thermal_model

    @thermal_model.setter
    def thermal_model(self, tm: dict[str, Any] | None) -> None:
        """Set it; a physical temperature input follows its params (one definition)."""
        if tm is None:
            if self.is_physical:
                raise ValueError("set model: a physical temperature input needs its thermal model")
            self._thermal_model = None
            return
        tm = dict(tm)
        if self.is_physical:
            from actuator_agent.model.wire_thermal import ObserverParams

            params = tm.get("params")
            if not isinstance(params, dict):
                raise ValueError("set model: 'thermal_model' needs 'params'")
            self.thermal = PhysicalThermal(ObserverParams.from_dict(params), self.thermal.lag_s)
        self._thermal_model = tm

    @property
    def is_physical(self) -> bool:
        """A temperature input on the set's identified thermal model (sma.model/3)."""
        return isinstance(getattr(self, "thermal", None), PhysicalThermal)

    # --- structure ---------------------------------------------------------------------------
    @property
    def rest_input(self) -> float:
        """Operator input at rest: 0 (lagged volts) or the ambient temperature (C)."""
        return 0.0 if self.input_kind == "voltage" else float(self.thermal.ambient_c)

    @property
    def kind(self) -> str:
        """The operator kind ("maxwell", "preisach", "prandtl-ishlinskii")."""
        return str(self.operator.KIND)

    def operator_input(self, u_v: np.ndarray, period_s: float) -> np.ndarray:
        """The operator's input over a record from rest: L(u) (lagged V) or T(u) (C); numba."""
        u = self._check_record(u_v)
        x = np.empty_like(u)
        if self.input_kind == "voltage":
            b0, b1, a1 = lag_coefficients(self.lag_tau_s, period_s)
            lag_run(u, b0, b1, a1, np.zeros(2), x)
        elif self.is_physical:
            x, _ = thermal_input.operator_input(self.thermal, u, period_s)
        else:
            th = self.thermal
            thermal_run(
                u, decay(th.tau_s, period_s), th.gain_c_per_v2, th.ambient_c,
                np.array([th.ambient_c]), x,
            )  # fmt: skip
        return x

    def simulate(self, u_v: np.ndarray, period_s: float, decimate: int = 1) -> np.ndarray:
        """Tension (N) over a voltage record from rest; resets the operator's state.

        ``decimate = q > 1`` runs the (rate-independent) operator on every q-th filter output
        only and returns those samples (the filter always runs at the record's rate).
        """
        q = self._check_decimate(decimate)
        x = self.operator_input(u_v, period_s)
        self.operator.reset()
        y = self.operator.run(x[::q] if q > 1 else x)
        self.operator.reset()
        return y + self.y_offset_n

    @property
    def supports_jacobian(self) -> bool:
        """Whether ``simulate_jac`` is available (the operator implements ``run_jac``)."""
        return hasattr(self.operator, "run_jac")

    def simulate_jac(
        self, u_v: np.ndarray, period_s: float, decimate: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        """``simulate`` plus its exact Jacobian d y / d ``get_params()`` (shape (N, P)).

        Forward-mode sensitivities through the filter (dx/dtau, dx/dgain) and the operator
        (piecewise linear: exact almost everywhere). For ``least_squares(jac=...)``.
        """
        if not self.supports_jacobian:
            raise NotImplementedError(f"set model: {self.kind} operator has no run_jac")
        q = self._check_decimate(decimate)
        u = self._check_record(u_v)
        x = np.empty_like(u)
        if self.input_kind == "voltage":
            g = np.empty((u.size, 1))
            b = lag_coefficients(self.lag_tau_s, period_s)
            db = lag_coefficients_dtau(self.lag_tau_s, period_s)
            gcol = np.empty_like(u)
            lag_run_dtau(u, *b, *db, x, gcol)
            g[:, 0] = gcol
        elif self.is_physical:
            x, gcol = thermal_input.operator_input(self.thermal, u, period_s, with_sens=True)
            g = gcol.reshape(-1, 1)
        else:
            th = self.thermal
            p = decay(th.tau_s, period_s)
            dp = p * period_s / (th.tau_s * th.tau_s)
            g_tau, g_gain = np.empty_like(u), np.empty_like(u)
            thermal_run_sens(u, p, dp, th.gain_c_per_v2, th.ambient_c, x, g_tau, g_gain)
            g = np.column_stack([g_tau, g_gain])
        if q > 1:
            x, g = x[::q].copy(), np.ascontiguousarray(g[::q])
        y, j_op, dyds = self.operator.run_jac(x, g)
        self.operator.reset()
        n_op = j_op.shape[1]
        jac = np.empty((y.size, n_op + 1 + g.shape[1]))
        jac[:, :n_op] = j_op
        jac[:, n_op] = 1.0
        jac[:, n_op + 1 :] = dyds
        return y + self.y_offset_n, jac

    @staticmethod
    def _check_decimate(decimate: int) -> int:
        q = int(decimate)
        if q < 1 or q != decimate:
            raise ValueError(f"set model: decimate must be a positive integer, got {decimate!r}")
        return q

    def lag_pair(self, period_s: float) -> LagPair:
        """A streaming lag/lead pair for this model's tau (voltage input only)."""
        if self.input_kind != "voltage":
            raise ValueError("set model: lag_pair is for voltage-input models")
        return LagPair(self.lag_tau_s, period_s)

    @staticmethod
    def _check_record(u_v: np.ndarray) -> np.ndarray:
        u = np.ascontiguousarray(u_v, dtype=np.float64)
        if u.ndim != 1:
            raise ValueError(f"set model: u_v must be 1-d, got shape {u.shape}")
        bad = np.nonzero(~np.isfinite(u))[0]
        if bad.size:
            raise ValueError(f"set model: u_v has non-finite values (first at index {int(bad[0])})")
        return u

    # --- fitting -----------------------------------------------------------------------------
    def _n_op(self) -> int:
        return int(np.asarray(self.operator.get_params()).size)

    def get_params(self) -> np.ndarray:
        """[operator..., y_offset_n, lag_tau_s] or [operator..., y_offset_n, tau_s, gain]."""
        if self.input_kind == "voltage":
            tail = [self.y_offset_n, self.lag_tau_s]
        elif self.is_physical:
            tail = [self.y_offset_n, self.thermal.lag_s]
        else:
            tail = [self.y_offset_n, self.thermal.tau_s, self.thermal.gain_c_per_v2]
        return np.concatenate([np.asarray(self.operator.get_params(), dtype=np.float64), tail])

    def set_params(self, p: np.ndarray) -> None:
        """Set from a vector laid out as ``get_params`` (resets the operator)."""
        p = np.asarray(p, dtype=np.float64).reshape(-1)
        n_op = self._n_op()
        n_tail = 2 if self.input_kind == "voltage" or self.is_physical else 3
        if p.size != n_op + n_tail:
            raise ValueError(f"set model: expected {n_op + n_tail} parameters, got {p.size}")
        if not np.all(np.isfinite(p)):
            raise ValueError("set model: parameters contain NaN or inf")
        self.operator.set_params(p[:n_op])
        self.y_offset_n = float(p[n_op])
        if self.input_kind == "voltage":
            if p[n_op + 1] <= 0:
                raise ValueError(f"set model: lag_tau_s must be > 0, got {p[n_op + 1]!r}")
            self.lag_tau_s = float(p[n_op + 1])
        elif self.is_physical:
            if p[n_op + 1] <= 0:
                raise ValueError(f"set model: thermal_lag_s must be > 0, got {p[n_op + 1]!r}")
            self.thermal = PhysicalThermal(self.thermal.params, float(p[n_op + 1]))
        else:
            th = self.thermal
            self.thermal = ThermalParams(float(p[n_op + 1]), float(p[n_op + 2]), th.ambient_c)

    def param_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds for ``get_params``: the operator's own, then offset, tau (and gain)."""
        lo, hi = (np.asarray(b, dtype=np.float64) for b in self.operator.param_bounds())
        tlo = [-Y_OFFSET_BOUND_N, TAU_BOUNDS_S[0]]
        thi = [Y_OFFSET_BOUND_N, TAU_BOUNDS_S[1]]
        if self.is_physical:
            tlo[1], thi[1] = thermal_input.LAG_BOUNDS_S
        elif self.input_kind == "temperature":
            tlo.append(GAIN_BOUNDS_C_PER_V2[0])
            thi.append(GAIN_BOUNDS_C_PER_V2[1])
        return np.concatenate([lo, tlo]), np.concatenate([hi, thi])

    def param_names(self) -> list[str]:
        """A name per entry of ``get_params`` (operator entries are ``op[i]``)."""
        names = [f"op[{i}]" for i in range(self._n_op())] + ["y_offset_n"]
        if self.input_kind == "voltage":
            return [*names, "lag_tau_s"]
        if self.is_physical:
            return [*names, "thermal_lag_s"]
        return [*names, "thermal_tau_s", "thermal_gain_c_per_v2"]

    # --- (de)serialisation -------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with the schema tag."""
        return {
            "schema": SCHEMA,
            "operator": self.operator.to_dict(),
            "input_kind": self.input_kind,
            "lag_tau_s": self.lag_tau_s,
            "thermal": None if self.thermal is None else self.thermal.to_dict(),
            "y_offset_n": self.y_offset_n,
            "provenance": self.provenance,
            "fit": self.fit,
            "thermal_model": self.thermal_model,
        }

    def observer_params(self) -> Any:
        """The identified ``ObserverParams`` (no margin), or None when the file has none."""
        from actuator_agent.model.wire_thermal import ObserverParams

        tm = self.thermal_model
        if not isinstance(tm, dict) or not isinstance(tm.get("params"), dict):
            return None
        return ObserverParams.from_dict(tm["params"])

    @classmethod
    def from_dict(cls, d: Any, source: str = "model") -> SetModel:
        """Build from a dict; ModelFileError naming ``source`` and the bad/missing key."""
        if not isinstance(d, dict):
            raise ModelFileError(f"{source}: expected a JSON object, got {type(d).__name__}")
        for key in _REQUIRED:
            if key not in d:
                raise ModelFileError(f"{source}: missing key {key!r}")
        if d["schema"] != SCHEMA and d["schema"] not in OLD_SCHEMAS:
            raise ModelFileError(
                f"{source}: unsupported schema {d['schema']!r} (this code reads {SCHEMA!r} "
                f"and migrates {', '.join(OLD_SCHEMAS)})"
            )
        kind = d["input_kind"]
        if kind not in INPUT_KINDS:
            raise ModelFileError(f"{source}: input_kind must be one of {INPUT_KINDS}, got {kind!r}")
        try:
            op = operator_from_dict(d["operator"])
            thermal = None
            tm = d.get("thermal_model")
            if kind == "temperature":
                if not isinstance(d.get("thermal"), dict):
                    raise ModelFileError("temperature input needs key 'thermal' (an object)")
                th = d["thermal"]
                if th.get("model") == "observer":
                    if d["schema"] != SCHEMA:
                        raise ModelFileError(f"thermal 'observer' needs schema {SCHEMA!r}")
                    if not isinstance(tm, dict) or not isinstance(tm.get("params"), dict):
                        raise ModelFileError(
                            "thermal 'observer' needs 'thermal_model' with 'params'"
                        )
                    from actuator_agent.model.wire_thermal import ObserverParams

                    if "lag_s" not in th:
                        raise ModelFileError("thermal 'observer' needs key 'lag_s'")
                    thermal = PhysicalThermal(
                        ObserverParams.from_dict(tm["params"]), _finite("lag_s", th["lag_s"])
                    )
                elif "model" in th and th["model"] != "linear":
                    raise ModelFileError(
                        f"thermal model {th['model']!r} unknown (known: 'observer', 'linear')"
                    )
                else:
                    thermal = ThermalParams.from_dict({k: v for k, v in th.items() if k != "model"})
            tau = d.get("lag_tau_s")
            if kind == "voltage":
                if "lag_tau_s" not in d:
                    raise ModelFileError("voltage input needs key 'lag_tau_s'")
                tau = _finite("lag_tau_s", tau)
            elif tau is not None:
                tau = _finite("lag_tau_s", tau)
            prov = d.get("provenance", {})
            fit = d.get("fit", {})
            if not isinstance(prov, dict) or not isinstance(fit, dict):
                raise ModelFileError("'provenance' and 'fit' must be objects")
            if tm is not None:
                if not isinstance(tm, dict) or not isinstance(tm.get("params"), dict):
                    raise ModelFileError("'thermal_model' must be an object with 'params'")
                from actuator_agent.model.wire_thermal import ObserverParams

                try:  # validate now, not on the control path
                    ObserverParams.from_dict(tm["params"])
                except (ValueError, TypeError) as e:
                    raise ModelFileError(f"'thermal_model': {e}") from None
            m = cls(op, kind, tau, thermal, _finite("y_offset_n", d["y_offset_n"]), prov, fit, tm)
            if d["schema"] != SCHEMA:
                m.migrated_from = d["schema"]
            return m
        except ModelFileError as e:
            raise ModelFileError(f"{source}: {e}") from e
        except (ValueError, TypeError) as e:
            raise ModelFileError(f"{source}: {e}") from e

    def to_json(self) -> str:
        """The JSON text of ``to_dict`` (NaN refused)."""
        return json.dumps(self.to_dict(), indent=2, allow_nan=False)

    def save(self, path: str | Path) -> None:
        """Write the model file (JSON, ``schema = SCHEMA``)."""
        Path(path).write_text(self.to_json() + "\n")

    @classmethod
    def from_json(cls, text: str, source: str = "model") -> SetModel:
        """Parse JSON text; ModelFileError on bad JSON, NaN/inf or invalid content."""
        try:
            d = json.loads(text, parse_constant=_reject_constant, parse_float=_parse_float)
        except ModelFileError as e:
            raise ModelFileError(f"{source}: {e}") from e
        except json.JSONDecodeError as e:
            raise ModelFileError(f"{source}: not valid JSON: {e}") from e
        return cls.from_dict(d, source=source)

    @classmethod
    def load(cls, path: str | Path) -> SetModel:
        """Read a model file; ModelFileError naming the file and the problem."""
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as e:
            raise ModelFileError(f"{p}: cannot read model file: {e}") from e
        except UnicodeDecodeError as e:
            raise ModelFileError(
                f"{p}: not a UTF-8 JSON model file ({e.reason} at byte {e.start})"
            ) from None
        return cls.from_json(text, source=str(p))

    def copy(self) -> SetModel:
        """Independent deep copy (through the dict form)."""
        return SetModel.from_dict(json.loads(json.dumps(self.to_dict())))

    def __repr__(self) -> str:
        return (
            f"SetModel({self.kind}, input_kind={self.input_kind!r}, lag_tau_s={self.lag_tau_s}, "
            f"thermal={self.thermal}, y_offset_n={self.y_offset_n})"
        )


def warmup() -> None:
    """Compile (or load from cache) every model kernel: call once at agent start."""
    from actuator_agent.hysteresis import lag, maxwell_kernels, prandtl_ishlinskii, thermal
    from actuator_agent.hysteresis.maxwell import MaxwellModel

    maxwell_kernels.warmup()
    lag.warmup()
    thermal.warmup()
    prandtl_ishlinskii.warmup()
    from actuator_agent.hysteresis import preisach

    preisach.warmup()
    for sm in (
        SetModel(MaxwellModel.classical([1.0], [1.0]), "voltage", 4.28),
        SetModel(MaxwellModel.classical([0.1], [1.0]), "temperature", None, ThermalParams()),
    ):
        sm.simulate(np.ones(3), 0.01)
        sm.simulate_jac(np.ones(3), 0.01)
