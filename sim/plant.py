"""One simulated SMA set as an object (``SmaPlant``) and the open-loop runner ``run_openloop``.

The plant steps the numba kernel (sim.plant_kernel) at its fixed internal step (default
1 ms), independent of the caller's rate: ``advance(voltage_v, duration_s)`` holds the voltage
and runs as many internal steps as the elapsed simulated time requires (a remainder carries
over, so any controller period works). ``gauge_v()`` is what the DAQ reads: strain-gauge
amplifier volts with noise and ADC quantisation; convert with ``params.calib_offset_v`` and
``params.calib_n_per_v`` as with the real Ectron board.
"""

from __future__ import annotations

import math

import numpy as np

from sim import plant_kernel as pk
from sim.plant_params import PlantParams

OVER_TEMPERATURE = "over_temperature"
_NOISE_BLOCK = 4096


pk.warmup()  # compile / load the kernels at import, never on a control path


class SmaPlant:
    """One SMA set (two wires + beam + gauge) in simulated time."""

    def __init__(self, params: PlantParams | None = None, seed: int = 0):
        self.params = params if params is not None else PlantParams()
        self.p = pk.pack_params(self.params)
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        """Back to the rest state (ambient, martensite, pre-tension); noise stream restarts."""
        self.state = pk.init_state(self.p)
        self._rng = np.random.default_rng(self.seed)
        self._noise = np.empty(0)
        self._noise_i = 0
        self._steps_done = 0
        self._t_target_s = 0.0

    def change(self, **fields: object) -> None:
        """Change plant parameters at run time, keeping the state (wire temperature, phase,
        tension): an ambient step, a convection change (``environment``, ``h_still_air_w_m2k``
        ...), validated like a plant file. The mechanics are re-referred to the new ambient
        (the assembly keeps its pre-tension there), so only the heat exchange changes."""
        self.params = self.params.replace(**fields)
        self.p = pk.pack_params(self.params)

    @property
    def dt_s(self) -> float:
        """Fixed internal integration step."""
        return self.params.dt_s

    @property
    def t_s(self) -> float:
        """Simulated time since reset (internal steps done x dt)."""
        return self._steps_done * self.params.dt_s

    def advance(self, voltage_v: float, duration_s: float, attach_disp_m: float = 0.0) -> None:
        """Hold ``voltage_v`` for ``duration_s`` of simulated time (internal fixed steps)."""
        if not math.isfinite(duration_s) or duration_s < 0.0:
            raise ValueError(f"advance: duration_s must be finite and >= 0, got {duration_s!r}")
        if not math.isfinite(attach_disp_m):
            raise ValueError(f"advance: attach_disp_m must be finite, got {attach_disp_m!r}")
        self._t_target_s += duration_s
        n = math.floor(self._t_target_s / self.params.dt_s + 1e-9) - self._steps_done
        if n <= 0:
            return
        u = float(voltage_v) if math.isfinite(voltage_v) else 0.0
        pk.run_steps(self.state, self.p, u, float(attach_disp_m), n)
        self._steps_done += n

    @property
    def tension_n(self) -> float:
        """True tension on the beam (both wires), N."""
        return float(self.state[pk.S_TENSION_N])

    @property
    def temperature_c(self) -> float:
        """Wire temperature, C."""
        return float(self.state[pk.S_TEMP_C])

    @property
    def martensite_fraction(self) -> float:
        """Martensite fraction xi (1 = cold, 0 = fully transformed)."""
        return float(self.state[pk.S_XI])

    @property
    def max_temperature_c(self) -> float:
        """Highest wire temperature since reset, C."""
        return float(self.state[pk.S_TMAX_C])

    @property
    def overtemperature_s(self) -> float:
        """Accumulated time above the damage temperature since reset, s."""
        return float(self.state[pk.S_OVERTEMP_S])

    @property
    def faults(self) -> set[str]:
        """Current faults: ``"over_temperature"`` while the wire is above the damage threshold."""
        out = set()
        if self.state[pk.S_TEMP_C] > self.params.damage_temperature_c:
            out.add(OVER_TEMPERATURE)
        return out

    def _next_noise(self) -> float:
        if self._noise_i >= self._noise.shape[0]:
            self._noise = self._rng.standard_normal(_NOISE_BLOCK) * self.params.gauge_noise_v
            self._noise_i = 0
        v = self._noise[self._noise_i]
        self._noise_i += 1
        return float(v)

    def gauge_v(self) -> float:
        """One noisy, ADC-quantised reading of the strain-gauge amplifier, V."""
        return float(pk.gauge_volts(self.state[pk.S_TENSION_N], self._next_noise(), self.p))

    def measured_tension_n(self) -> float:
        """One gauge reading converted with the calibration (what the agent computes)."""
        return (self.gauge_v() - self.params.calib_offset_v) * self.params.calib_n_per_v


def gauge_array_v(tension_n: np.ndarray, params: PlantParams, rng: np.random.Generator):
    """Vectorised gauge readings (noise + clipping + quantisation) for a tension array."""
    lsb = 2.0 * params.adc_range_v / 2.0**params.adc_bits
    v = params.calib_offset_v + tension_n / params.calib_n_per_v
    v = v + rng.standard_normal(tension_n.shape) * params.gauge_noise_v
    v = np.clip(v, -params.adc_range_v, params.adc_range_v)
    return np.floor(v / lsb + 0.5) * lsb


def steps_for_samples(n_samples: int, period_s: float, dt_s: float) -> np.ndarray:
    """Internal steps per controller sample so sample k ends at (k+1) period_s (rounded down)."""
    ends = np.floor(np.arange(1, n_samples + 1) * (period_s / dt_s) + 1e-9).astype(np.int64)
    return np.diff(np.concatenate([[0], ends]))


def run_openloop(
    u_v: np.ndarray,
    period_s: float,
    params: PlantParams | None = None,
    seed: int = 0,
    attach_disp_m: float = 0.0,
) -> dict[str, np.ndarray]:
    """Run one set from rest with ``u_v[k]`` held over [k, k+1) * period_s.

    Sample k is read at t_k = k * period_s *before* u_v[k] is applied (as a controller reads
    then writes). Returns arrays ``t_s, voltage_v, tension_n`` (gauge + calibration, i.e.
    noisy and quantised), ``true_tension_n``, ``temperature_c``.
    """
    params = params if params is not None else PlantParams()
    u = np.asarray(u_v, dtype=np.float64)
    if u.ndim != 1:
        raise ValueError(f"run_openloop: u_v must be 1-D, got shape {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError("run_openloop: u_v contains NaN or inf")
    if not (math.isfinite(period_s) and period_s > 0.0):
        raise ValueError(f"run_openloop: period_s must be > 0, got {period_s!r}")
    p = pk.pack_params(params)
    state = pk.init_state(p)
    steps = steps_for_samples(u.shape[0], period_s, params.dt_s)
    true_t = np.empty(u.shape[0])
    temp = np.empty(u.shape[0])
    pk.run_open_loop_kernel(state, p, u, steps, float(attach_disp_m), true_t, temp)
    rng = np.random.default_rng(seed)
    gauge = gauge_array_v(true_t, params, rng)
    return {
        "t_s": np.arange(u.shape[0]) * period_s,
        "voltage_v": u.copy(),
        "tension_n": (gauge - params.calib_offset_v) * params.calib_n_per_v,
        "true_tension_n": true_t,
        "temperature_c": temp,
    }
