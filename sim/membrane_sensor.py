"""What a real membrane sensor would give the supervisor: strains at a few points, a wrinkle map.

It stands for photogrammetry of the film (a coarse map of where it is slack or wrinkled) plus
strain rosettes (or fibre-Bragg gratings) bonded at ``n_points`` places. The rosettes are
self-temperature-compensated, matched to the film's expansion, so they read the elastic
(stress-producing) strain ``D^-1 sigma``, averaged over their gauge length (elements whose
centroid lies within ``gauge_radius_m``). The frames carry noise (``strain_noise``, one
standard deviation, in microstrain), arrive ``latency_s`` after their sample time and are
dropped with probability ``drop_probability``; the wrinkle map is the area fraction of
wrinkled film per cell of a ``wrinkle_grid_n`` x ``wrinkle_grid_n`` grid, with ``wrinkle_noise``.

The true stress field and the disturbance stay in the simulator; a frame holds only the
measurements (:class:`contract.wire.MembraneSense`), published on ``sma/<fleet>/membrane/sense``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from contract import wire
from contract.wire import MembraneSense
from sim import tension_field as tf
from sim.membrane import Membrane

__all__ = [
    "MembraneSense",
    "MembraneSensor",
    "SensorConfig",
    "default_points_m",
    "points_of",
    "sense_key",
    "strains_of",
    "wrinkles_of",
]


def sense_key(fleet: str) -> str:
    """The key the sensor frames are published on (:func:`contract.wire.membrane_sense_key`)."""
    return wire.membrane_sense_key(fleet)


def default_points_m(n_points: int = 16, side_m: float = 0.5, span: float = 0.7) -> np.ndarray:
    """A square grid of ``n_points`` (a square number) over ``span`` of the film's side."""
    k = round(math.sqrt(n_points))
    if k * k != n_points or k < 1:
        raise ValueError(f"n_points = {n_points}: the default layout needs a square number")
    h = span * side_m / 2
    c = np.linspace(-h, h, k) if k > 1 else np.zeros(1)
    xx, yy = np.meshgrid(c, c)
    return np.column_stack([xx.ravel(), yy.ravel()])


@dataclass
class SensorConfig:
    """Sensor layout and imperfections (SI units; strain noise in microstrain)."""

    n_points: int = 25  # 5 x 5: 75 readings against the 20 + 37 unknowns of the estimate
    points_m: tuple[tuple[float, float], ...] | None = None  # default: default_points_m
    gauge_radius_m: float = 0.01  # rosette gauge half-length: stress averaged within it
    strain_noise: float = 2.0  # microstrain, one standard deviation per component
    wrinkle_grid_n: int = 8
    wrinkle_noise: float = 0.0  # added to the cell fractions (clipped to [0, 1])
    latency_s: float = 0.3  # sample time -> delivery
    drop_probability: float = 0.0
    rate_hz: float = 1.0
    seed: int = 0

    def validate(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"SensorConfig.{name} = {getattr(self, name)!r}: {why}")

        if self.points_m is None and self.n_points < 1:
            raise bad("n_points", "must be >= 1")
        for name in ("gauge_radius_m", "rate_hz"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise bad(name, "must be a positive finite number")
        for name in ("strain_noise", "wrinkle_noise", "latency_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise bad(name, "must be a finite number >= 0")
        if not 0.0 <= self.drop_probability < 1.0:
            raise bad("drop_probability", "must be in [0, 1)")
        if not 1 <= self.wrinkle_grid_n <= 64:
            raise bad("wrinkle_grid_n", "must be in 1..64")

    def points(self, side_m: float) -> np.ndarray:
        if self.points_m is not None:
            p = np.asarray(self.points_m, dtype=float).reshape(-1, 2)
            if not np.all(np.isfinite(p)) or np.any(np.abs(p) > side_m / 2):
                raise ValueError(f"SensorConfig.points_m: {p.tolist()} must lie on the film")
            return p
        return default_points_m(self.n_points, side_m)


def points_of(frame: MembraneSense) -> np.ndarray:
    """The rosette positions ``(P, 2)`` (m) of a frame."""
    return np.asarray(frame.points_m, dtype=float).reshape(-1, 2)


def strains_of(frame: MembraneSense) -> np.ndarray:
    """The rosette readings ``(P, 3)`` (microstrain) of a frame."""
    return np.asarray(frame.strains_microstrain, dtype=float).reshape(-1, 3)


def wrinkles_of(frame: MembraneSense) -> np.ndarray:
    """The wrinkle map ``(grid_n, grid_n)`` of a frame (zeros if it has none)."""
    n = frame.grid_n
    if n == 0:
        return np.zeros((1, 1))
    return np.asarray(frame.wrinkle_grid, dtype=float).reshape(n, n)


@dataclass
class _Pending:
    deliver_s: float
    frame: MembraneSense


class MembraneSensor:
    """Samples a membrane stress field into :class:`MembraneSense` frames (module doc)."""

    def __init__(self, membrane: Membrane, config: SensorConfig | None = None, fleet: str = "sim"):
        self.config = cfg = config or SensorConfig()
        cfg.validate()
        self.membrane = membrane
        self.fleet = fleet
        side = membrane.config.side_m
        self.points_m = cfg.points(side)
        self.averaging = gauge_averaging(membrane, self.points_m, cfg.gauge_radius_m)
        self.compliance = np.linalg.inv(membrane.d_pa)  # stress (Pa) -> strain
        self._rng = np.random.default_rng(cfg.seed)
        self._seq = 0
        self._pending: list[_Pending] = []
        self._next_sample_s = 0.0
        n = cfg.wrinkle_grid_n
        ij = np.clip(((membrane.centroids_m + side / 2) / side * n).astype(int), 0, n - 1)
        self._cell = ij[:, 1] * n + ij[:, 0]
        ac = np.bincount(self._cell, weights=membrane.area_m2, minlength=n * n)
        self._cell_area = np.where(ac > 0, ac, 1.0)
        self.dropped = 0
        self.sent = 0
        self.pending_frames: list[MembraneSense] = []

    def elastic_strain_microstrain(self, stress_pa: np.ndarray) -> np.ndarray:
        """Noise-free rosette readings ``(n_points, 3)`` for an element stress field."""
        return (self.averaging @ stress_pa) @ self.compliance.T * 1e6

    def wrinkle_map(self, stress_pa: np.ndarray, tensions_n: np.ndarray) -> np.ndarray:
        """Area fraction per cell where the Hooke minor stress is below the membrane model's
        wrinkle threshold (the same criterion as the simulator's metrics)."""
        mem = self.membrane
        cfg = mem.config
        eps = stress_pa @ self.compliance.T
        minor = tf.taut_minor_stress(eps, cfg.youngs_pa, cfg.poisson)
        sig_ref = float(np.sum(tensions_n)) / (4 * cfg.side_m * cfg.thickness_m)
        wr = minor < -cfg.wrinkle_threshold * max(sig_ref, 1e-30)
        n = self.config.wrinkle_grid_n
        g = np.bincount(self._cell, weights=mem.area_m2 * wr, minlength=n * n) / self._cell_area
        return g

    def frame(
        self,
        t_s: float,
        stress_pa: np.ndarray,
        tensions_n: np.ndarray,
        t0_ns: int = 0,
        wrinkled: np.ndarray | None = None,
    ) -> MembraneSense:
        """One frame sampled now (noise applied, no drop / latency). ``wrinkled``: the
        element mask of a full wrinkle solution (default: the linear-model criterion)."""
        cfg = self.config
        s = self.elastic_strain_microstrain(stress_pa)
        s = s + self._rng.standard_normal(s.shape) * cfg.strain_noise
        if wrinkled is not None:
            n = cfg.wrinkle_grid_n
            mem = self.membrane
            w = (
                np.bincount(self._cell, weights=mem.area_m2 * wrinkled, minlength=n * n)
                / self._cell_area
            )
        else:
            w = self.wrinkle_map(stress_pa, tensions_n)
        if cfg.wrinkle_noise > 0:
            w = np.clip(w + self._rng.standard_normal(w.shape) * cfg.wrinkle_noise, 0.0, 1.0)
        self._seq += 1
        return MembraneSense(
            fleet=self.fleet,
            seq=self._seq,
            t_ns=int(t0_ns + round(t_s * 1e9)),
            points_m=[round(float(x), 6) for x in self.points_m.ravel()],
            strains_microstrain=[round(float(x), 4) for x in np.clip(s, -1e9, 1e9).ravel()],
            grid_n=cfg.wrinkle_grid_n,
            wrinkle_grid=[min(max(round(float(x), 4), 0.0), 1.0) for x in w],
            side_m=float(self.membrane.config.side_m),
        )

    def drop(self) -> bool:
        """Whether the sensor drops this frame (``drop_probability``); counts it."""
        if self._rng.random() < self.config.drop_probability:
            self.dropped += 1
            return True
        return False

    def due(self, t_s: float) -> bool:
        """Whether a sample is due at ``t_s`` (``rate_hz``)."""
        return t_s + 1e-9 >= self._next_sample_s

    def sample(
        self, t_s: float, stress_pa: np.ndarray, tensions_n: np.ndarray, t0_ns: int = 0
    ) -> None:
        """Take a sample at ``t_s`` (it may be dropped); :meth:`poll` delivers it later."""
        self._next_sample_s = max(self._next_sample_s + 1.0 / self.config.rate_hz, t_s)
        f = self.frame(t_s, stress_pa, tensions_n, t0_ns)
        if self.drop():
            return
        self._pending.append(_Pending(t_s + self.config.latency_s, f))

    def poll(self, t_s: float) -> list[MembraneSense]:
        """Frames whose delivery time has come, oldest first."""
        out = [p.frame for p in self._pending if p.deliver_s <= t_s + 1e-9]
        self._pending = [p for p in self._pending if p.deliver_s > t_s + 1e-9]
        self.sent += len(out)
        return out


def gauge_averaging(mem: Membrane, points_m: np.ndarray, radius_m: float):
    """Area-weighted averaging matrix ``(n_points, n_el)``: elements whose centroid is within
    ``radius_m`` of each point (at least the nearest element)."""
    import scipy.sparse as sp

    c = mem.centroids_m
    rows, cols, vals = [], [], []
    for k, p in enumerate(np.asarray(points_m, dtype=float)):
        d = np.hypot(c[:, 0] - p[0], c[:, 1] - p[1])
        idx = np.flatnonzero(d <= radius_m)
        if len(idx) == 0:
            idx = np.array([int(np.argmin(d))])
        w = mem.area_m2[idx]
        rows += [k] * len(idx)
        cols += idx.tolist()
        vals += (w / w.sum()).tolist()
    return sp.csr_matrix((vals, (rows, cols)), shape=(len(points_m), len(c)))


@dataclass
class TruthState:
    """The simulator's truth at one instant (never given to the supervisor)."""

    stress_pa: np.ndarray
    film_tensions_n: np.ndarray
    interior_cv: float
    interior_wrinkled_fraction: float
    extra: dict = field(default_factory=dict)
