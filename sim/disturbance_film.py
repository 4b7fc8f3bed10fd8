"""An in-process film under a disturbance schedule, for fast deterministic flatness-loop tests.

The film is the membrane model's linear (all-taut) superposition: the stress is
``sum_i a_i T_i unit_i + thermal(field(t))``, with ``T_i`` the tension set i's gauge reads,
``a_i`` its authority (the fraction the film really carries) and the thermal stress of the
schedule's temperature field at time t (one linear solve per distinct field, cached). The
sets are first-order actuators tracking their setpoints (time constant ``tau_s``, clipped to
what they can hold); their measured tensions carry gauge noise. A :class:`MembraneSensor`
samples the stress at its rate. Metrics (interior CV of the major principal stress, interior
wrinkled fraction) follow :class:`sim.membrane.MembraneResult`'s definitions on the linear
model; :meth:`FilmSim.confirm` runs the full wrinkle iteration for a final check.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from sim import tension_field as tf
from sim.disturbance import DisturbanceSchedule, ThermalField
from sim.membrane import Membrane, MembraneResult
from sim.membrane_sensor import MembraneSense, MembraneSensor, SensorConfig


class FilmTruth:
    """Linear-model stress and metrics of a film for given gauge tensions, authority, field."""

    def __init__(self, membrane: Membrane, cache_size: int = 64) -> None:
        self.membrane = membrane
        self.unit_pa = membrane.linear_fields(None).unit_pa  # (n, n_el, 3)
        self._thermal: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self._cache_size = cache_size
        inn = membrane.interior
        self._ai = membrane.area_m2[inn]
        self._inn = inn

    def thermal_pa(self, field: ThermalField) -> np.ndarray:
        key = (tuple(tuple(round(x, 9) for x in s) for s in field.spots), field.quadratic_k)
        hit = self._thermal.get(key)
        if hit is None:
            if field.is_zero:
                hit = np.zeros(self.unit_pa.shape[1:])
            else:
                f0 = dataclasses.replace(field, dead_sets=())
                hit = self.membrane.linear_fields(f0).thermal_pa
            self._thermal[key] = hit
            while len(self._thermal) > self._cache_size:
                self._thermal.popitem(last=False)
        return hit

    def stress(self, tensions_n, authority, field: ThermalField) -> np.ndarray:
        film = np.asarray(authority, dtype=float) * np.asarray(tensions_n, dtype=float)
        return np.tensordot(film, self.unit_pa, axes=1) + self.thermal_pa(field)

    def metrics(self, stress_pa: np.ndarray, film_tensions_n: np.ndarray) -> dict:
        """Interior CV and wrinkled fraction (the membrane model's definitions, linear)."""
        cfg = self.membrane.config
        s1, _, _ = tf.principal(stress_pa, shear_factor=1.0)
        d_inv = np.linalg.inv(self.membrane.d_pa)
        minor = tf.taut_minor_stress(stress_pa @ d_inv.T, cfg.youngs_pa, cfg.poisson)
        sig_ref = float(np.sum(film_tensions_n)) / (4 * cfg.side_m * cfg.thickness_m)
        wr = minor < -cfg.wrinkle_threshold * max(sig_ref, 1e-30)
        a, inn = self._ai, self._inn
        mean1 = float(a @ s1[inn] / a.sum())
        std1 = float(np.sqrt(a @ (s1[inn] - mean1) ** 2 / a.sum()))
        return {
            "interior_tension_cv": std1 / abs(mean1) if mean1 else float("inf"),
            "interior_wrinkled_fraction": float(a[wr[inn]].sum() / a.sum()),
            "wrinkled_elements": wr,
        }

    def evaluate(self, tensions_n, authority, field: ThermalField) -> dict:
        s = self.stress(tensions_n, authority, field)
        return self.metrics(s, np.asarray(authority) * np.asarray(tensions_n))


@dataclass
class ActuatorConfig:
    """First-order set actuators: tension tracks the setpoint with ``tau_s``, within range."""

    tau_s: float = 1.5
    min_n: float = 0.5
    max_n: float = 8.0
    gauge_noise_n: float = 0.02


class FilmSim:
    """The film, its sets (first-order) and the sensor under a schedule, in simulated time."""

    def __init__(
        self,
        membrane: Membrane,
        schedule: DisturbanceSchedule,
        sensor: SensorConfig | None = None,
        actuators: ActuatorConfig | None = None,
        initial_n: float = 5.0,
        seed: int = 0,
        truth: FilmTruth | None = None,
    ) -> None:
        self.membrane = membrane
        self.truth = truth or FilmTruth(membrane)
        self.schedule = schedule
        self.sensor = MembraneSensor(membrane, sensor or SensorConfig(seed=seed))
        self.act = actuators or ActuatorConfig()
        n = membrane.n_sets
        self.tensions_n = np.full(n, float(initial_n))
        self.setpoints_n = self.tensions_n.copy()
        self.t_s = 0.0
        self._rng = np.random.default_rng(seed + 1000)
        self.outage: tuple[float, float] | None = None  # (start, end): no frames sampled

    def measured_tensions_n(self) -> np.ndarray:
        return self.tensions_n + self._rng.standard_normal(len(self.tensions_n)) * (
            self.act.gauge_noise_n
        )

    def step(self, setpoints_n: np.ndarray, dt_s: float) -> list[MembraneSense]:
        """Advance ``dt_s`` holding ``setpoints_n``; returns the sensor frames delivered."""
        self.setpoints_n = np.asarray(setpoints_n, dtype=float).copy()
        target = np.clip(self.setpoints_n, self.act.min_n, self.act.max_n)
        self.tensions_n = target + (self.tensions_n - target) * np.exp(-dt_s / self.act.tau_s)
        self.t_s += dt_s
        if self.sensor.due(self.t_s):
            in_outage = self.outage is not None and self.outage[0] <= self.t_s < self.outage[1]
            if in_outage:
                self.sensor._next_sample_s = self.t_s + 1.0 / self.sensor.config.rate_hz
            else:
                field, auth = self.schedule.at(self.t_s)
                s = self.truth.stress(self.tensions_n, auth, field)
                self.sensor.sample(self.t_s, s, auth * self.tensions_n)
        return self.sensor.poll(self.t_s)

    def evaluate(self, tensions_n: np.ndarray | None = None, t_s: float | None = None) -> dict:
        """Truth metrics now (or for ``tensions_n`` at ``t_s``), linear model."""
        field, auth = self.schedule.at(self.t_s if t_s is None else t_s)
        return self.truth.evaluate(
            self.tensions_n if tensions_n is None else tensions_n, auth, field
        )

    def confirm(self, tensions_n: np.ndarray, t_s: float | None = None) -> MembraneResult:
        """The full wrinkle solution for ``tensions_n`` (the film carrying ``a * T``)."""
        field, auth = self.schedule.at(self.t_s if t_s is None else t_s)
        return self.membrane.solve(np.maximum(auth * np.asarray(tensions_n), 0.0), field)
