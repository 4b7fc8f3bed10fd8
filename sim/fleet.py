"""The in-process fleet: SMA sets coupled through the membrane, stepped in lockstep.

Every set is the plant kernel of :mod:`sim.plant_kernel` (own parameters from
``PlantParams.with_spread(seed + i)``); all of them advance together at the plant's fixed
step (1 ms) inside one numba loop, so the fleet runs far faster than real time.

Coupling. The film's condensed boundary stiffness ``S`` (from
:meth:`sim.membrane.Membrane.boundary_stiffness`, linear model, computed once) relates the
outward displacements ``u`` of the attachment points to the tensions the sets apply:
``S (u - u_th) = T`` (``u_th``: the clamps' free thermal displacement under a temperature
disturbance). Each plant sees ``attach_disp_m = u_i`` (positive slackens its wire) and its
tension responds. The sets and the film have no inertia, so this is an algebraic loop; each
plant step does one relaxation sweep ``u += A (T - S (u - u_th))`` with
``A = (S + K)^-1`` and ``K`` the sets' nominal stiffness (wire in series with beam). With
``K`` equal to the true set stiffness that sweep is exact; with the phase-dependent real
stiffness it contracts by ``|A (K - K_true)|`` (a few per cent) per millisecond, far faster
than the thermal dynamics. ``coupling_matrix`` is ``A``: how far attachment j moves per
newton of set i's free pull.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from sim import plant_kernel as pk
from sim.fleet_kernel import fleet_run
from sim.membrane import Membrane, MembraneConfig, parse_disturbance
from sim.plant_params import PlantParams

OVER_TEMPERATURE = "over_temperature"
DEAD = "dead"


def fleet_step_ref(plants, volts, alive, u, u_th, s_mat, a_mat, dt_s) -> None:
    """Plain-Python reference of one coupled ``fleet_run`` step on ``SmaPlant`` objects.

    Written in the residual form ``u += A (T - S (u - u_th))`` (the same sweep).
    """
    tens = np.zeros(len(plants))
    for i, pl in enumerate(plants):
        if alive[i]:
            pl.advance(float(volts[i]), dt_s, attach_disp_m=float(u[i]))
            tens[i] = pl.tension_n
    u += a_mat @ (tens - s_mat @ (u - u_th))


class SimFleet:
    """``n_sets`` simulated SMA sets on one film, in simulated time (see the module doc).

    ``membrane``: a :class:`Membrane`, a :class:`MembraneConfig`, ``None`` (the default film
    with ``n_sets // 4`` sets per edge) or ``False`` (uncoupled sets, any count).

    ``boundary_stiffness_n_per_m``: the film's condensed stiffness ``S`` computed elsewhere
    (``Membrane.boundary_stiffness`` in the fleet server's membrane worker, which builds the
    film anyway): the sets are coupled exactly as with the film, without building it here
    (``membrane`` is then None; :meth:`membrane_result` and a static disturbance's thermal
    displacement need the film and come from its owner, :meth:`set_thermal_displacement`).

    ``kernel``: the coupled step, :func:`sim.fleet_kernel.fleet_run` (numba, the default) or
    its ahead-of-time build (:func:`sim.fleet_aot.load`), which runs without numba.
    """

    def __init__(
        self,
        n_sets: int = 20,
        params: PlantParams | None = None,
        seed: int = 0,
        membrane: Membrane | MembraneConfig | bool | None = None,
        boundary_stiffness_n_per_m: np.ndarray | None = None,
        kernel: Callable[..., None] | None = None,
    ) -> None:
        self._run = fleet_run if kernel is None else kernel
        if isinstance(n_sets, bool) or not isinstance(n_sets, int) or n_sets < 1:
            raise ValueError(f"SimFleet: n_sets must be a positive integer, got {n_sets!r}")
        self.n_sets = n_sets
        base = params if params is not None else PlantParams()
        self.params = [base.with_spread(seed + i) for i in range(n_sets)]
        self.seed = seed
        self._p = np.ascontiguousarray(np.stack([pk.pack_params(q) for q in self.params]))
        dts = {q.dt_s for q in self.params}
        if len(dts) != 1:
            raise ValueError(f"SimFleet: all sets need the same plant step, got {sorted(dts)}")
        self.dt_s = dts.pop()
        s_given = None
        if boundary_stiffness_n_per_m is not None:
            s_given = np.array(boundary_stiffness_n_per_m, dtype=np.float64)
            if s_given.shape != (n_sets, n_sets) or not np.all(np.isfinite(s_given)):
                raise ValueError(
                    f"SimFleet: boundary_stiffness_n_per_m must be {n_sets}x{n_sets} finite values"
                )
            if membrane is False or isinstance(membrane, Membrane):
                raise ValueError("SimFleet: give a boundary stiffness or a membrane, not both")
        if membrane is False or s_given is not None:
            self.membrane = None
        elif isinstance(membrane, Membrane):
            self.membrane = membrane
        else:
            if n_sets % 4:
                raise ValueError(
                    f"SimFleet: {n_sets} sets cannot sit 'n per edge' on the square film; "
                    "use a multiple of 4 or membrane=False (uncoupled sets)"
                )
            cfg = membrane if isinstance(membrane, MembraneConfig) else MembraneConfig()
            if cfg.sets_per_edge * 4 != n_sets:
                cfg = dataclasses.replace(cfg, sets_per_edge=n_sets // 4)
            self.membrane = Membrane(cfg)
        if self.membrane is not None and self.membrane.n_sets != n_sets:
            raise ValueError(
                f"SimFleet: the membrane holds {self.membrane.n_sets} sets, not {n_sets}"
            )
        self.coupled = self.membrane is not None or s_given is not None
        if s_given is not None:
            self._s = np.ascontiguousarray(s_given)
        elif self.membrane is not None:
            self._s = np.ascontiguousarray(self.membrane.boundary_stiffness())
        else:
            self._s = np.zeros((n_sets, n_sets))
        self._alive = np.ones(n_sets, dtype=np.bool_)
        self._disturbance = parse_disturbance(None, n_sets)
        self._u_th = np.zeros(n_sets)
        self.reset()
        # compile / load the kernel now, never on the caller's control path
        self._run(
            self._states.copy(), self._p, np.zeros(n_sets), self._alive, self._u.copy(),
            self._k, self._offset, self._a_t, 1, self.dt_s, self.coupled,
        )  # fmt: skip

    # ----------------------------------------------------------------- state

    def reset(self) -> None:
        """Every set back to rest (ambient, martensite, pre-tension), film relaxed, time 0."""
        self._states = np.ascontiguousarray(np.stack([pk.init_state(p) for p in self._p]))
        self._states[~self._alive, pk.S_TENSION_N] = 0.0
        self._u = np.zeros(self.n_sets)
        self._rng = np.random.default_rng(self.seed)
        self._steps_done = 0
        self._t_target_s = 0.0
        self._update_coupling()
        if self.coupled:  # start from the coupled equilibrium of the rest state
            self.advance(np.zeros(self.n_sets), 0.2)
            self._steps_done, self._t_target_s = 0, 0.0
            self._states[:, pk.S_TIME_S] = 0.0

    def nominal_stiffness_n_per_m(self) -> np.ndarray:
        """The sets' stiffness K used by the coupling sweep (rest state; 0 if dead), N/m."""
        return self._k.copy()

    def _update_coupling(self) -> None:
        """Nominal set stiffness K (at rest, 0 for dead sets), A = (S + K)^-1, A S u_th."""
        n = self.n_sets
        k = np.array([pk.set_stiffness_n_per_m(pk.init_state(p), p) for p in self._p])
        k[~self._alive] = 0.0
        self._k = np.ascontiguousarray(k)
        if not self.coupled:
            self._a = np.zeros((n, n))
            self._a_t = self._a
            self._offset = np.zeros(n)
            return
        self._a = np.ascontiguousarray(np.linalg.inv(self._s + np.diag(k)))
        self._a_t = np.ascontiguousarray(self._a.T)  # fleet_run's column-wise mat-vec
        self._offset = np.ascontiguousarray(self._a @ (self._s @ self._u_th))

    @property
    def coupling_matrix(self) -> np.ndarray:
        """Attachment displacement per newton of free pull, ``(S + K)^-1`` (m/N), symmetric."""
        return self._a.copy()

    @property
    def film_stiffness_n_per_m(self) -> np.ndarray:
        """The membrane's condensed boundary stiffness ``S`` (N/m)."""
        return self._s.copy()

    @property
    def t_s(self) -> float:
        return self._steps_done * self.dt_s

    @property
    def tensions_n(self) -> np.ndarray:
        """True tension of every set (N); 0 for dead sets."""
        return self._states[:, pk.S_TENSION_N].copy()

    @property
    def temperatures_c(self) -> np.ndarray:
        return self._states[:, pk.S_TEMP_C].copy()

    @property
    def attach_disp_m(self) -> np.ndarray:
        """Outward displacement of every attachment point (toward its set), m."""
        return self._u.copy()

    @property
    def dead_sets(self) -> tuple[int, ...]:
        return tuple(int(i) for i in np.flatnonzero(~self._alive))

    def _check_id(self, i: int) -> int:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or not 0 <= i < self.n_sets:
            raise ValueError(f"set id {i!r} is not in 0..{self.n_sets - 1}")
        return int(i)

    def faults(self, i: int) -> set[str]:
        """Faults of set ``i``: ``over_temperature`` (wire above its damage limit), ``dead``."""
        i = self._check_id(i)
        out = set()
        if not self._alive[i]:
            out.add(DEAD)
        if self._states[i, pk.S_TEMP_C] > self.params[i].damage_temperature_c:
            out.add(OVER_TEMPERATURE)
        return out

    def wire_temperature_record(self) -> dict[str, list[float]]:
        """Every set's hottest true wire temperature (C) and time above its damage limit (s)
        since start: what a run must show never passed the limit."""
        return {
            "max_wire_temperature_c": [round(float(x), 2) for x in self._states[:, pk.S_TMAX_C]],
            "over_temperature_s": [round(float(x), 4) for x in self._states[:, pk.S_OVERTEMP_S]],
        }

    def set_dead(self, i: int, dead: bool = True) -> None:
        """Kill (or revive) set ``i``: a broken wire carries no tension and has no stiffness."""
        i = self._check_id(i)
        self._alive[i] = not dead
        if dead:
            self._states[i, pk.S_TENSION_N] = 0.0
        else:
            self._states[i] = pk.init_state(self._p[i])
        self._update_coupling()

    def set_disturbance(self, disturbance) -> None:
        """Apply a temperature field on the film (``"hot-spot"``, ...): the attachments move by
        the film's free thermal expansion. Dead sets in the spec are killed."""
        d = parse_disturbance(disturbance, self.n_sets)
        self._disturbance = d
        for i in d.dead_sets:
            self.set_dead(i)
        if self.membrane is not None:
            self._u_th = self.membrane.thermal_clamp_displacement(d)
        self._update_coupling()

    def set_thermal_displacement(self, u_th_m: np.ndarray) -> None:
        """Set the clamps' free thermal displacement (m) directly: for a field that changes in
        time, whose (costly) solve runs outside the real-time loop."""
        u = np.asarray(u_th_m, dtype=float).reshape(-1)
        if u.shape != (self.n_sets,) or not np.all(np.isfinite(u)):
            raise ValueError(f"set_thermal_displacement: need {self.n_sets} finite values")
        self._u_th = u.copy()
        self._update_coupling()

    # ----------------------------------------------------------------- stepping

    def change(self, **fields: object) -> None:
        """Change every set's plant parameters at run time, keeping the state (an ambient
        step, a convection change), as :meth:`SmaPlant.change` does for one set."""
        new = [q.replace(**fields) for q in self.params]
        self._p = np.ascontiguousarray(np.stack([pk.pack_params(q) for q in new]))
        self.params = new

    def schedule_changes(self, changes: list[tuple[float, dict]]) -> None:
        """Apply each ``(t_s, fields)`` with :meth:`change` once simulated time reaches t_s."""
        for _t, f in changes:
            self.params[0].replace(**f)  # validates now, not at t_s
        self._changes = sorted(changes, key=lambda c: c[0])

    def advance(self, voltages_v, duration_s: float) -> None:
        """Hold ``voltages_v`` (one per set) for ``duration_s`` of simulated time."""
        due = getattr(self, "_changes", None)
        while due and due[0][0] <= self._steps_done * self.dt_s + 1e-9:
            self.change(**due.pop(0)[1])
        v = np.asarray(voltages_v, dtype=np.float64).reshape(-1)
        if v.shape != (self.n_sets,):
            raise ValueError(f"advance: need {self.n_sets} voltages, got {v.size}")
        if not (isinstance(duration_s, (int, float)) and math.isfinite(duration_s)):
            raise ValueError(f"advance: duration_s must be finite, got {duration_s!r}")
        if duration_s < 0:
            raise ValueError(f"advance: duration_s must be >= 0, got {duration_s}")
        v = np.where(np.isfinite(v), v, 0.0)  # NaN -> 0 V, as the kernel does
        self._t_target_s += float(duration_s)
        n = math.floor(self._t_target_s / self.dt_s + 1e-9) - self._steps_done
        if n <= 0:
            return
        self._run(
            self._states, self._p, np.ascontiguousarray(v), self._alive, self._u, self._k,
            self._offset, self._a_t, n, self.dt_s, self.coupled,
        )  # fmt: skip
        self._steps_done += n

    def gauge_v(self) -> np.ndarray:
        """One noisy, quantised strain-gauge amplifier reading per set (V)."""
        p = self._p
        v = p[:, pk.P_CAL_OFFSET_V] + self.tensions_n / p[:, pk.P_CAL_N_PER_V]
        v = v + self._rng.standard_normal(self.n_sets) * p[:, pk.P_NOISE_V]
        r = p[:, pk.P_ADC_RANGE_V]
        v = np.clip(v, -r, r)
        lsb = p[:, pk.P_ADC_LSB_V]
        return np.floor(v / lsb + 0.5) * lsb

    # ----------------------------------------------------------------- membrane

    def membrane_result(self, disturbance=None):
        """Full wrinkle solution of the film for the current tensions (costly: about 1 s)."""
        if self.membrane is None:
            raise ValueError("this fleet has no membrane (membrane=False)")
        d = self._disturbance if disturbance is None else parse_disturbance(disturbance)
        dead = tuple(sorted(set(d.dead_sets) | set(self.dead_sets)))
        d = dataclasses.replace(d, dead_sets=dead)
        return self.membrane.solve(np.maximum(self.tensions_n, 0.0), d)

    def membrane_state(self, disturbance=None) -> dict:
        """The MembraneState wire fields (metrics, coarse stress/wrinkle grids) right now."""
        return self.membrane_result(disturbance).wire_fields()
