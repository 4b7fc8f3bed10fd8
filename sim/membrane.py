"""The film held by 20 SMA sets: plane-stress FE with tension-field wrinkling, metrics, coupling.

Model. A square polyimide film (P1 triangles on a scikit-fem mesh) is gripped by rigid clamps
(:mod:`sim.membrane_mesh`); each set pulls its clamp along the outward normal with its tension
``T_i`` (a force boundary condition: the agents hold the tensions the gauges read). The film
floats between the sets, so the sets' springs (wire plus beam, about 1e4 N/m each) hold its
rigid-body motion: if the tensions are not in equilibrium (a dead set, say), the film shifts
rigidly until the springs' reactions ``-k_i (rigid displacement)_i`` balance it, and those
reactions are part of the reported ``tensions_n``. For balanced tensions the reactions vanish
and the film carries exactly ``T_i``. The film follows the tension-field law of
:mod:`sim.tension_field`, solved by Newton's method with a line search on the (convex)
potential energy, starting from the linear (all-taut) solution.

Temperature disturbances enter as thermal strain ``alpha dT`` (the sign: heating expands the
film and lowers its tension). A linear temperature gradient on this force-loaded free film
is compatible (stress-free); hot spots and quadratic profiles are not.

Metrics (:class:`MembraneResult`): the *interior* is the central square with
``interior_fraction`` (80 %) of the side, i.e. everything more than 50 mm from the edge of
a 0.5 m film; the rest is the *edge band*, where the free edges between clamps are always
slack or uniaxial. An element counts as wrinkled (or slack) when its minor principal stress
by Hooke's law (what it would carry if it could not buckle) is below ``-wrinkle_threshold``
(1 %) of the mean boundary stress ``sum(T) / (perimeter * thickness)``. Fractions are by
area; ``interior_tension_cv`` is the area-weighted coefficient of variation of the major
principal stress over the interior.

Clamp width. With 5 clamps per 0.5 m edge (100 mm pitch) the boundary load is a periodic
ripple that decays into the film as ``exp(-2 pi d / 100 mm)`` (St Venant): at the interior's
edge (d = 50 mm) it is still a few per cent of the mean, and it dominates the uniform-tension
interior CV. The default width, 60 mm ("a few cm"), is near the minimum of that CV over the
widths tried (the scan is in the README's results).

Coupling (:meth:`Membrane.boundary_stiffness`, :meth:`Membrane.coupling`): from one
factorisation of the linear system, the film's condensed stiffness at the clamps' normal
displacements (20x20, symmetric, three rigid-body null modes) and, with the sets' springs, the
tension coupling ``dT_j / dT_free_i`` (how one set's pull changes the others' tension).
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import scipy.sparse as sp

    from sim.membrane_mesh import Clamp

from sim import tension_field as tf

__all__ = [
    "Disturbance",
    "Membrane",
    "MembraneConfig",
    "MembraneResult",
    "parse_disturbance",
    "parse_tensions",
]


@dataclass
class MembraneConfig:
    """Film, mesh, clamps and solver settings (SI units; defaults: DESIGN.md section 3)."""

    side_m: float = 0.5  # square film side
    thickness_m: float = 25e-6  # polyimide film (Kapton HN 25 um)
    youngs_pa: float = 3.0e9  # Kapton HN about 2.5-3 GPa
    poisson: float = 0.31
    cte_per_k: float = 20e-6  # Kapton HN in-plane CTE about 20 ppm/K
    mesh_div: int = 100  # cells per side: (mesh_div+1)^2 nodes, about 20.4k DOF at 100
    layout: str = "edges"  # "edges" (5 per edge) or "corners" (Wong & Pellegrino)
    sets_per_edge: int = 5
    clamp_width_m: float = 0.06  # edge clamp width (see the CV-vs-width note in the docstring)
    corner_clamp_leg_m: float = 0.03  # corner clamp: length gripped along each edge
    set_stiffness_n_per_m: float | tuple[float, ...] = 1.0e4  # wire + beam, per set
    # sideways stiffness of a set: a wire of length L under tension T swings with T / L
    # (6 N / 66 mm ~ 90 N/m), i.e. about 1 % of the axial stiffness
    tangential_stiffness_ratio: float = 0.01
    interior_fraction: float = 0.8  # of the side: central 0.4 m x 0.4 m of a 0.5 m film
    wrinkle_threshold: float = 0.01  # of the mean boundary stress
    # energy fraction kept in wrinkled/slack elements (their near-zero stiffness). Interior
    # metrics do not depend on it; the edge-band wrinkled fraction moves a little (uniform
    # 6 N: 0.89 / 1.00 / 1.33 % at 1e-3 / 3e-3 / 1e-2), Newton passes drop (10-20 / 9-13 /
    # 6-10); at 1e-4 slack regions are near-mechanisms and Newton can stall.
    slack_stiffness_ratio: float = 3e-3
    max_passes: int = 40
    residual_tol: float = 1e-7  # |gradient| / |external load|
    state_change_tol: float = 1e-3  # area fraction of state changes in the last pass
    grid_n: int = 16  # coarse grid for the MembraneState wire message

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"MembraneConfig.{name} = {getattr(self, name)!r}: {why}")

        for name in ("side_m", "thickness_m", "youngs_pa", "clamp_width_m", "corner_clamp_leg_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise bad(name, "must be a positive finite number")
        if not 0.0 <= self.poisson < 0.5:
            raise bad("poisson", "must be in [0, 0.5)")
        if not math.isfinite(self.cte_per_k):
            raise bad("cte_per_k", "must be finite")
        if int(self.mesh_div) != self.mesh_div or self.mesh_div < 8:
            raise bad("mesh_div", "must be an integer >= 8")
        if self.layout not in ("edges", "corners"):
            raise bad("layout", "must be 'edges' or 'corners'")
        if self.sets_per_edge < 1:
            raise bad("sets_per_edge", "must be >= 1")
        if self.layout == "edges" and self.clamp_width_m * self.sets_per_edge >= self.side_m:
            raise bad("clamp_width_m", "clamps would cover the whole edge")
        if not 0.0 < self.interior_fraction < 1.0:
            raise bad("interior_fraction", "must be in (0, 1)")
        if not 0.0 < self.slack_stiffness_ratio < 0.1:
            raise bad("slack_stiffness_ratio", "must be in (0, 0.1)")
        k = np.atleast_1d(np.asarray(self.set_stiffness_n_per_m, dtype=float))
        if not np.all(np.isfinite(k)) or np.any(k <= 0):
            raise bad("set_stiffness_n_per_m", "must be positive and finite")
        if len(k) not in (1, self.n_sets):
            raise bad("set_stiffness_n_per_m", f"needs 1 or {self.n_sets} values")
        if self.grid_n < 1 or self.grid_n > 256:
            raise bad("grid_n", "must be in 1..256")

    @property
    def n_sets(self) -> int:
        return 4 * self.sets_per_edge if self.layout == "edges" else 4

    def set_stiffness(self) -> np.ndarray:
        """Axial stiffness of every set (N/m), shape (n_sets,)."""
        k = np.atleast_1d(np.asarray(self.set_stiffness_n_per_m, dtype=float))
        return np.broadcast_to(k, (self.n_sets,)).copy()


# --------------------------------------------------------------------------- disturbances


@dataclass(frozen=True)
class Disturbance:
    """A temperature field on the film and/or dead sets (no tension, no stiffness).

    ``thermal``: "none"; "hot-spot" (Gaussian, ``delta_t_k`` at ``center_m``, std
    ``radius_m``); "quadratic" (``delta_t_k (1 - r^2 / (L/2)^2)`` about the centre: hot
    centre, cool corners); "linear" (``delta_t_k x / (L/2)``: stress-free on a free film).
    """

    thermal: str = "none"
    delta_t_k: float = 0.0
    center_m: tuple[float, float] = (0.0, 0.0)
    radius_m: float = 0.07
    dead_sets: tuple[int, ...] = ()

    @property
    def name(self) -> str:
        parts = [] if self.thermal == "none" else [self.thermal]
        if self.dead_sets:
            parts.append("dead-set:" + ",".join(str(i) for i in self.dead_sets))
        return "+".join(parts) or "none"

    def temperature_k(self, x: np.ndarray, y: np.ndarray, side_m: float) -> np.ndarray:
        """Temperature rise (K) over the reference state at points ``x, y`` (m, centred)."""
        h = side_m / 2
        if self.thermal == "none":
            return np.zeros_like(x)
        if self.thermal == "hot-spot":
            r2 = (x - self.center_m[0]) ** 2 + (y - self.center_m[1]) ** 2
            return self.delta_t_k * np.exp(-0.5 * r2 / self.radius_m**2)
        if self.thermal == "quadratic":
            return self.delta_t_k * (1.0 - (x * x + y * y) / (h * h))
        if self.thermal == "linear":
            return self.delta_t_k * x / h
        raise ValueError(f"unknown thermal disturbance {self.thermal!r}")


# Defaults: an off-centre hot spot (a local heat source or sun glint, 25 K, 70 mm std) and
# a radiative centre-to-corner profile (20 K); a linear gradient as the stress-free control.
THERMAL_DEFAULTS = {
    "hot-spot": dict(delta_t_k=25.0, center_m=(0.08, 0.05), radius_m=0.07),
    "quadratic": dict(delta_t_k=20.0),
    "linear": dict(delta_t_k=20.0),
}


def parse_disturbance(spec: str | Disturbance | None, n_sets: int = 20) -> Disturbance:
    """``None|"none"|"hot-spot"|"quadratic"|"linear"|"dead-set:N[,M]"``, joined with ``+``."""
    if isinstance(spec, Disturbance):
        d = spec
    elif spec is None or spec == "" or spec == "none":
        d = Disturbance()
    elif not isinstance(spec, str):
        raise ValueError(f"disturbance must be a string, got {type(spec).__name__}")
    else:
        thermal, kw, dead = "none", {}, []
        for part in spec.split("+"):
            part = part.strip()
            if part.startswith("dead-set:"):
                try:
                    dead += [int(s) for s in part.split(":", 1)[1].split(",")]
                except ValueError:
                    raise ValueError(
                        f"disturbance {spec!r}: dead-set needs set ids, e.g. dead-set:3"
                    ) from None
            elif part in THERMAL_DEFAULTS:
                if thermal != "none":
                    raise ValueError(f"disturbance {spec!r}: one temperature field at most")
                thermal, kw = part, THERMAL_DEFAULTS[part]
            else:
                raise ValueError(
                    f"unknown disturbance {part!r} in {spec!r}: use hot-spot, quadratic, "
                    "linear or dead-set:N"
                )
        d = Disturbance(thermal=thermal, dead_sets=tuple(sorted(set(dead))), **kw)
    for i in d.dead_sets:
        if not 0 <= i < n_sets:
            raise ValueError(f"disturbance {d.name!r}: dead set {i} is not in 0..{n_sets - 1}")
    if len(d.dead_sets) > n_sets - 3:
        raise ValueError(f"disturbance {d.name!r}: too many dead sets to hold the film")
    return d


def parse_tensions(spec: str, n_sets: int = 20) -> np.ndarray:
    """``uniform:T`` or a file (one tension per line, or comma/space separated) -> (n_sets,)."""
    if spec.startswith("uniform:"):
        try:
            t = float(spec.split(":", 1)[1])
        except ValueError:
            raise ValueError(f"tensions {spec!r}: uniform needs a number, e.g. uniform:6") from None
        arr = np.full(n_sets, t)
    else:
        path = Path(spec)
        if not path.is_file():
            raise ValueError(f"tensions {spec!r}: not 'uniform:T' and no such file")
        text = path.read_text().replace(",", " ").split()
        try:
            arr = np.array([float(s) for s in text])
        except ValueError as e:
            raise ValueError(f"tensions file {path}: {e}") from None
        if len(arr) != n_sets:
            raise ValueError(f"tensions file {path}: {len(arr)} values, need {n_sets}")
    return check_tensions(arr, n_sets, where=spec)


def check_tensions(t: np.ndarray, n_sets: int, where: str = "tensions_n") -> np.ndarray:
    """Validate a tension vector: shape (n_sets,), finite, non-negative (sets only pull)."""
    arr = np.asarray(t, dtype=float).reshape(-1)
    if arr.shape != (n_sets,):
        raise ValueError(f"{where}: need {n_sets} tensions, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{where}: tensions must be finite, got {arr.tolist()}")
    if np.any(arr < 0):
        raise ValueError(f"{where}: tensions must be >= 0 (a set can only pull), got {arr.min()}")
    return arr


# --------------------------------------------------------------------------- results


@dataclass
class MembraneResult:
    """Metrics and fields of one membrane solution (see the module docstring for definitions)."""

    interior_wrinkled_fraction: float
    interior_tension_cv: float
    edge_wrinkled_fraction: float
    wrinkled_fraction: float
    converged: bool
    passes: int
    interior_mean_stress_pa: float
    interior_min_minor_stress_pa: float  # most compressive Hooke minor stress in the interior
    mean_boundary_stress_pa: float
    residual: float
    seconds: float
    disturbance: str
    requested_tensions_n: np.ndarray
    tensions_n: np.ndarray  # what the film carries: requested + spring reactions
    state_changes: list[float] = field(default_factory=list)  # area fraction per pass
    residuals: list[float] = field(default_factory=list)  # |gradient| / |load| per pass
    steps: list[float] = field(default_factory=list)  # line-search step per pass
    # fields (per element) for viewing
    state: np.ndarray = field(default=None, repr=False)  # tf.TAUT/WRINKLED/SLACK
    wrinkled: np.ndarray = field(default=None, repr=False)  # metric mask (threshold)
    sigma1_pa: np.ndarray = field(default=None, repr=False)
    sigma2_pa: np.ndarray = field(default=None, repr=False)
    angle_rad: np.ndarray = field(default=None, repr=False)  # major direction
    centroids_m: np.ndarray = field(default=None, repr=False)
    clamp_disp_m: np.ndarray = field(default=None, repr=False)  # outward, per set
    grid_n: int = 0
    stress_grid_pa: np.ndarray = field(default=None, repr=False)  # (grid_n, grid_n), row = y
    wrinkle_grid: np.ndarray = field(default=None, repr=False)

    METRIC_KEYS = (
        "interior_wrinkled_fraction",
        "interior_tension_cv",
        "edge_wrinkled_fraction",
        "wrinkled_fraction",
        "converged",
        "passes",
        "interior_mean_stress_pa",
        "interior_min_minor_stress_pa",
        "mean_boundary_stress_pa",
        "residual",
        "seconds",
        "disturbance",
    )

    def metrics(self) -> dict:
        """JSON-ready metrics (no per-element fields)."""
        d = {k: getattr(self, k) for k in self.METRIC_KEYS}
        for k, v in d.items():
            if isinstance(v, np.generic):
                d[k] = v.item()
        d["tensions_n"] = [float(x) for x in self.tensions_n]
        d["requested_tensions_n"] = [float(x) for x in self.requested_tensions_n]
        d["state_changes"] = [float(x) for x in self.state_changes]
        return d

    def wire_fields(self) -> dict:
        """The fields of ``contract.wire.MembraneState`` this result fills."""
        return dict(
            tensions_n=[float(x) for x in self.tensions_n],
            wrinkled_fraction=float(self.wrinkled_fraction),
            interior_wrinkled_fraction=float(self.interior_wrinkled_fraction),
            edge_wrinkled_fraction=float(self.edge_wrinkled_fraction),
            interior_tension_cv=float(min(self.interior_tension_cv, 1e6)),
            converged=bool(self.converged),
            passes=int(min(self.passes, 10_000)),
            grid_n=int(self.grid_n),
            stress_grid_pa=[round(float(x), 1) for x in self.stress_grid_pa.ravel()],
            wrinkle_grid=[round(float(x), 4) for x in self.wrinkle_grid.ravel()],
        )


@dataclass
class LinearFields:
    """Stresses of the all-taut (linear) model, for superposition: ``stress(T)``.

    ``unit_pa[i]`` (n_el, 3) is the Voigt stress per newton requested of set i, including the
    springs' reaction for the disturbance's dead sets (zero fields for those); ``thermal_pa``
    the disturbance's thermal stress; ``tension_map`` the tensions the film carries per
    requested tension (identity on balanced loads).
    """

    unit_pa: np.ndarray  # (n_sets, n_el, 3)
    thermal_pa: np.ndarray  # (n_el, 3)
    tension_map: np.ndarray  # (n_sets, n_sets)

    def stress(self, tensions_n: np.ndarray) -> np.ndarray:
        return np.tensordot(np.asarray(tensions_n, dtype=float), self.unit_pa, axes=1) + (
            self.thermal_pa
        )


# --------------------------------------------------------------------------- the model


class _Factor:
    """Sparse LU of an SPD matrix in a fixed symmetric fill-reducing order (computed once)."""

    def __init__(self, mat_perm: sp.csc_matrix, perm: np.ndarray, iperm: np.ndarray) -> None:
        from scipy.sparse.linalg import splu

        self.lu = splu(
            mat_perm,
            permc_spec="NATURAL",
            diag_pivot_thresh=0.0,
            options=dict(SymmetricMode=True),
        )
        self.perm, self.iperm = perm, iperm

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self.lu.solve(np.ascontiguousarray(b[self.perm]))[self.iperm]


class Membrane:
    """The film model: build once (mesh, ordering), then :meth:`solve` many load cases.

    Unknowns: the film's nodal displacements off the clamps, and three per clamp (x, y
    translation and an in-plane rotation about the clamp centre: a set pulls at one point and
    exerts no moment). Clamp nodes follow their clamp rigidly.
    """

    def __init__(self, config: MembraneConfig | None = None) -> None:
        # the mesh (scikit-fem, scipy) only where the film is built (see _build_pattern)
        from sim.membrane_mesh import clamp_layout, p1_strain_operators, structured_mesh

        self.config = cfg = config or MembraneConfig()
        self.mesh = structured_mesh(cfg.side_m, int(cfg.mesh_div))
        p, t = self.mesh.p, self.mesh.t
        leg = cfg.clamp_width_m if cfg.layout == "edges" else cfg.corner_clamp_leg_m
        self.clamps: list[Clamp] = clamp_layout(p, cfg.side_m, cfg.layout, cfg.sets_per_edge, leg)
        self.n_sets = len(self.clamps)
        self.area_m2, self.bmat = p1_strain_operators(p, t)
        self.centroids_m = p[:, t].mean(axis=1).T  # (n_el, 2)
        self.d_pa = tf.plane_stress_d(cfg.youngs_pa, cfg.poisson)
        h = cfg.interior_fraction * cfg.side_m / 2
        self.interior = np.all(np.abs(self.centroids_m) <= h + 1e-12, axis=1)
        self._build_dofs()
        self._build_pattern()
        self._taut_factor: _Factor | None = None
        self._unit_pa: np.ndarray | None = None
        self._coupling: dict | None = None

    # ----------------------------------------------------------------- assembly plumbing

    @property
    def n_dof(self) -> int:
        """Unknowns of the reduced system (film DOFs + 3 per clamp)."""
        return self.n_red

    def _build_dofs(self) -> None:
        """Map every full nodal DOF to one or two reduced DOFs: ``u = ca u[ia] + cb u[ib]``."""
        p = self.mesh.p
        n_nodes = p.shape[1]
        owner = np.full(n_nodes, -1)
        for c, clamp in enumerate(self.clamps):
            owner[clamp.nodes] = c
        free = np.flatnonzero(owner < 0)
        n_free = 2 * len(free)
        self.n_red = n_free + 3 * self.n_sets
        cidx = n_free + 3 * np.arange(self.n_sets)
        self.cx, self.cy, self.cr = cidx, cidx + 1, cidx + 2
        self.clamp_dofs = np.stack([self.cx, self.cy, self.cr], axis=1).ravel()
        self.clamp_xy_dofs = np.stack([self.cx, self.cy], axis=1).ravel()
        ia = np.zeros(2 * n_nodes, dtype=np.int64)
        ib = np.zeros(2 * n_nodes, dtype=np.int64)
        ca = np.ones(2 * n_nodes)
        cb = np.zeros(2 * n_nodes)
        ia[2 * free] = 2 * np.arange(len(free))
        ia[2 * free + 1] = 2 * np.arange(len(free)) + 1
        self.normals = np.array([c.normal for c in self.clamps])  # (n_sets, 2)
        self.tangents = np.stack([-self.normals[:, 1], self.normals[:, 0]], axis=1)
        self.points = np.array([c.point_m for c in self.clamps])
        for c, clamp in enumerate(self.clamps):
            nd = clamp.nodes
            dx = p[0, nd] - self.points[c, 0]
            dy = p[1, nd] - self.points[c, 1]
            ia[2 * nd], ib[2 * nd], cb[2 * nd] = self.cx[c], self.cr[c], -dy
            ia[2 * nd + 1], ib[2 * nd + 1], cb[2 * nd + 1] = self.cy[c], self.cr[c], dx
        self.ia, self.ib, self.ca, self.cb = ia, ib, ca, cb
        t = self.mesh.t
        el = np.empty((t.shape[1], 6), dtype=np.int64)
        for k in range(3):
            el[:, 2 * k] = 2 * t[k]
            el[:, 2 * k + 1] = 2 * t[k] + 1
        self.el_full = el
        on_clamp = (owner >= 0)[t].any(axis=0)
        self.el_plain = np.flatnonzero(~on_clamp)
        self.el_clamp = np.flatnonzero(on_clamp)
        self._slots_plain = ia[el[self.el_plain]]  # (n_a, 6)
        ec = el[self.el_clamp]
        self._slots_clamp = np.hstack([ia[ec], ib[ec]])  # (n_b, 12)
        self._coef_clamp = np.hstack([ca[ec], cb[ec]])
        # rigid modes of the clamp DOFs: x, y translation and rotation about the film centre
        phi = np.zeros((3 * self.n_sets, 3))
        phi[0::3, 0] = 1.0
        phi[1::3, 1] = 1.0
        phi[0::3, 2] = -self.points[:, 1]
        phi[1::3, 2] = self.points[:, 0]
        phi[2::3, 2] = 1.0
        self.rigid_modes = phi
        # three pinned film DOFs remove the rigid-body modes; the film is always loaded by
        # balanced forces (see force_map), so the pins carry nothing
        a = free[np.argmin(np.hypot(p[0, free], p[1, free]))]
        b = free[np.argmin(np.hypot(p[0, free] - self.config.side_m / 4, p[1, free] - p[1, a]))]
        self.pin_dofs = np.array([ia[2 * a], ia[2 * a + 1], ia[2 * b + 1]])
        self.pin_k = np.full(3, self.config.youngs_pa * self.config.thickness_m)

    def _build_pattern(self) -> None:
        """Fix the sparsity pattern and a fill-reducing symmetric order once."""
        # scipy only where the film is built: the fleet's plant process needs only the
        # configuration and disturbance parsing of this module
        import scipy.sparse as sp
        from scipy.sparse.linalg import splu

        n = self.n_red
        sa, sb, pins = self._slots_plain, self._slots_clamp, self.pin_dofs
        rows = np.concatenate(
            [np.repeat(sa, 6, axis=1).ravel(), np.repeat(sb, 12, axis=1).ravel(), pins]
        )
        cols = np.concatenate([np.tile(sa, (1, 6)).ravel(), np.tile(sb, (1, 12)).ravel(), pins])
        struct = sp.csc_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
        struct.sum_duplicates()
        struct = (struct + sp.identity(n, format="csc") * float(n)).tocsc()
        lu = splu(
            struct,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options=dict(SymmetricMode=True),
        )
        iperm = np.asarray(lu.perm_c, dtype=np.int64)  # old index -> new position
        perm = np.empty(n, dtype=np.int64)
        perm[iperm] = np.arange(n)
        self._perm, self._iperm = perm, iperm
        key = iperm[cols] * n + iperm[rows]  # CSC order: by column, then row
        uniq, inv = np.unique(key, return_inverse=True)
        self._inv = inv
        self._indices = (uniq % n).astype(np.int32)
        counts = np.bincount(uniq // n, minlength=n)
        self._indptr = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
        self._nnz = len(uniq)

    def _factor(self, tan_el: np.ndarray) -> _Factor:
        """Assemble ``sum_e t A_e B^T D_e B + pins`` in the reduced DOFs and factorise it."""
        import scipy.sparse as sp

        w = self.config.thickness_m * self.area_m2
        bt = self.bmat.transpose(0, 2, 1)
        ke = np.matmul(np.matmul(bt, tan_el), self.bmat) * w[:, None, None]
        kb = np.tile(ke[self.el_clamp], (1, 2, 2))
        kb *= self._coef_clamp[:, :, None] * self._coef_clamp[:, None, :]
        vals = np.concatenate([ke[self.el_plain].ravel(), kb.ravel(), self.pin_k])
        data = np.bincount(self._inv, weights=vals, minlength=self._nnz)
        mat = sp.csc_matrix((data, self._indices, self._indptr), shape=(self.n_red, self.n_red))
        return _Factor(mat, self._perm, self._iperm)

    def _spring_matrix(self, dead: tuple[int, ...]) -> np.ndarray:
        """Set springs on the clamp DOFs (axial k, sideways k * ratio, no rotation), (3n, 3n)."""
        k = self.config.set_stiffness()
        k[list(dead)] = 0.0
        kt = k * self.config.tangential_stiffness_ratio
        km = np.zeros((3 * self.n_sets, 3 * self.n_sets))
        for i in range(self.n_sets):
            n, t = self.normals[i], self.tangents[i]
            km[3 * i : 3 * i + 2, 3 * i : 3 * i + 2] = k[i] * np.outer(n, n) + kt[i] * np.outer(
                t, t
            )
        return km

    def force_map(self, dead: tuple[int, ...] = ()) -> np.ndarray:
        """Clamp forces (x, y per clamp) per requested tension, ``(2n, n)``.

        The requested pull along each normal plus the springs' reaction to the rigid-body
        shift that balances any net force or moment (zero for balanced tensions). Dead sets'
        columns are zero.
        """
        dead = tuple(sorted(dead))
        n = self.n_sets
        f_unit = np.zeros((3 * n, n))
        idx = np.arange(n)
        f_unit[3 * idx, idx] = self.normals[:, 0]
        f_unit[3 * idx + 1, idx] = self.normals[:, 1]
        f_unit[:, list(dead)] = 0.0
        phi = self.rigid_modes
        kp = self._spring_matrix(dead) @ phi
        full = f_unit - kp @ np.linalg.solve(phi.T @ kp, phi.T @ f_unit)
        keep = np.ones(3 * n, dtype=bool)
        keep[2::3] = False  # springs exert no moment
        return full[keep]

    def tension_map(self, dead: tuple[int, ...] = ()) -> np.ndarray:
        """Tensions the film carries per requested tension (n, n): the normal clamp forces."""
        fm = self.force_map(dead)
        return fm[0::2] * self.normals[:, [0]] + fm[1::2] * self.normals[:, [1]]

    def _clamp_load(self, forces_xy: np.ndarray) -> np.ndarray:
        f = np.zeros(self.n_red)
        f[self.clamp_xy_dofs] = forces_xy
        return f

    def _load(self, tensions_n: np.ndarray) -> np.ndarray:
        f = np.zeros(self.n_red)
        f[self.cx] = tensions_n * self.normals[:, 0]
        f[self.cy] = tensions_n * self.normals[:, 1]
        return f

    def _thermal_strain(self, dist: Disturbance) -> np.ndarray:
        """Element eigenstrains (n_el, 3) of a temperature field (nodal values averaged).

        The clamps follow the film's free thermal expansion along their length (a clamp of
        matching expansion at the local film temperature) and are rigid otherwise; their
        expansion enters as the eigenstrain ``-B u0`` of the prescribed clamp-node offsets
        ``u0``. So a uniform or linear temperature field leaves the film stress-free.
        """
        p, t = self.mesh.p, self.mesh.t
        dt_nodes = dist.temperature_k(p[0], p[1], self.config.side_m)
        dt = dt_nodes[t].mean(axis=0)
        eps = np.zeros((len(dt), 3))
        eps[:, 0] = eps[:, 1] = self.config.cte_per_k * dt
        if not np.any(dt_nodes):
            return eps
        u0 = np.zeros(2 * p.shape[1])
        for clamp in self.clamps:
            for nodes, tan in self._clamp_legs(clamp):
                s = (p[:, nodes].T - clamp.point_m) @ tan  # distance along the leg
                order = np.argsort(s)
                nd, ss = nodes[order], s[order]
                strain = self.config.cte_per_k * dt_nodes[nd]
                along = np.concatenate(
                    [[0.0], np.cumsum(0.5 * (strain[1:] + strain[:-1]) * np.diff(ss))]
                )
                along -= np.interp(0.0, ss, along)  # measured from the clamp point
                u0[2 * nd] += along * tan[0]
                u0[2 * nd + 1] += along * tan[1]
        eps -= np.einsum("nij,nj->ni", self.bmat, u0[self.el_full])
        return eps

    def _clamp_legs(self, clamp: Clamp) -> list[tuple[np.ndarray, np.ndarray]]:
        """The straight legs of a clamp: (node ids, unit direction away from the clamp point)."""
        p = self.mesh.p
        rel = p[:, clamp.nodes].T - clamp.point_m
        if self.config.layout == "edges":
            tan = np.array([-clamp.normal[1], clamp.normal[0]])
            return [(clamp.nodes, tan)]
        tol = 1e-9 * self.config.side_m
        legs = []
        for axis in (0, 1):  # corner clamp: one leg along x, one along y (corner node in both)
            on = np.abs(rel[:, 1 - axis]) < tol
            direction = np.zeros(2)
            direction[axis] = -np.sign(clamp.point_m[axis])
            legs.append((clamp.nodes[on], direction))
        return legs

    def _full(self, u: np.ndarray) -> np.ndarray:
        """Nodal displacements (2 per node) from the reduced unknowns; works on (n,) or (n, k)."""
        if u.ndim == 1:
            return self.ca * u[self.ia] + self.cb * u[self.ib]
        return self.ca[:, None] * u[self.ia] + self.cb[:, None] * u[self.ib]

    def _strain(self, u: np.ndarray) -> np.ndarray:
        return np.einsum("nij,nj->ni", self.bmat, self._full(u)[self.el_full])

    def _internal_force(self, sig: np.ndarray) -> np.ndarray:
        w = self.config.thickness_m * self.area_m2
        fe = np.einsum("nji,nj->ni", self.bmat, sig) * w[:, None]
        ff = np.bincount(self.el_full.ravel(), weights=fe.ravel(), minlength=len(self.ia))
        return np.bincount(self.ia, weights=self.ca * ff, minlength=self.n_red) + np.bincount(
            self.ib, weights=self.cb * ff, minlength=self.n_red
        )

    def taut_factor(self) -> _Factor:
        """The factorised linear (all-taut) system, computed once."""
        if self._taut_factor is None:
            tan = np.broadcast_to(self.d_pa, (self.el_full.shape[0], 3, 3))
            self._taut_factor = self._factor(tan)
        return self._taut_factor

    # ----------------------------------------------------------------- solving

    def _prepare(self, tensions_n, disturbance) -> tuple[np.ndarray, Disturbance]:
        dist = parse_disturbance(disturbance, self.n_sets)
        t = check_tensions(tensions_n, self.n_sets).copy()
        t[list(dist.dead_sets)] = 0.0
        return t, dist

    def solve(
        self, tensions_n, disturbance: str | Disturbance | None = None, *, linear: bool = False
    ) -> MembraneResult:
        """Equilibrium for set tensions ``tensions_n`` (N) under ``disturbance``.

        ``linear=True`` skips the wrinkle iteration (all elements taut): the superposable model.
        """
        t0 = time.perf_counter()
        cfg = self.config
        tens, dist = self._prepare(tensions_n, disturbance)
        dead = dist.dead_sets
        eps_th = self._thermal_strain(dist)
        f = self._clamp_load(self.force_map(dead) @ tens)  # balanced: pull + spring reactions
        fth = self._internal_force(eps_th @ self.d_pa)
        ext_norm = float(np.linalg.norm(f + fth)) or 1.0
        e, nu = cfg.youngs_pa, cfg.poisson
        pins, pin_k = self.pin_dofs, self.pin_k
        eta = cfg.slack_stiffness_ratio

        u = self.taut_factor().solve(f + fth)  # the linear (all-taut) solution

        def gradient(uu: np.ndarray) -> np.ndarray:
            sg, _, _ = tf.stress_tangent(self._strain(uu) - eps_th, e, nu, eta)
            gg = self._internal_force(sg) - f
            gg[pins] += pin_k * uu[pins]
            return gg

        passes, changes, converged, residual, history, steps = 0, [], linear, 0.0, [], []
        prev_state = None
        area_tot = float(self.area_m2.sum())
        while True:
            eps = self._strain(u) - eps_th
            if linear:
                sig, state = eps @ self.d_pa, tf.classify(eps, nu)
                break
            sig, tan, state = tf.stress_tangent(eps, e, nu, eta)
            g = self._internal_force(sig) - f
            g[pins] += pin_k * u[pins]
            residual = float(np.linalg.norm(g)) / ext_norm
            history.append(residual)
            if prev_state is not None:
                changes.append(float(self.area_m2[state != prev_state].sum()) / area_tot)
            prev_state = state
            settled = not changes or changes[-1] < cfg.state_change_tol
            if residual < cfg.residual_tol and settled:
                converged = True
                break
            if passes >= cfg.max_passes:
                break
            d = -self._factor(tan).solve(g)
            passes += 1
            alpha = self._line_search(u, d, float(g @ d), gradient)
            u = u + alpha * d
            steps.append(alpha)

        out = self._result(u, eps, sig, state, tens, dist, passes, changes, converged, residual, t0)
        out.residuals, out.steps = history, steps
        return out

    @staticmethod
    def _line_search(u, d, slope0: float, gradient, max_evals: int = 12) -> float:
        """Step length along ``d`` minimising the convex energy: root of ``grad(u + a d) . d``.

        The directional derivative is monotone, so a safeguarded regula falsi (Illinois)
        between 0 and the first step with a positive slope converges fast; Newton's full step
        usually needs one evaluation.
        """
        a_lo, s_lo = 0.0, slope0
        a_hi, s_hi = 1.0, float(gradient(u + d) @ d)
        evals = 1
        while s_hi < 0.0 and evals < 4:  # the minimum lies beyond: extend
            a_lo, s_lo = a_hi, s_hi
            a_hi *= 2.0
            s_hi = float(gradient(u + a_hi * d) @ d)
            evals += 1
        if s_hi < 0.0:
            return a_hi
        if abs(s_hi) <= 0.1 * abs(slope0):
            return a_hi
        side = 0
        a = a_hi
        while evals < max_evals:
            a = a_lo - s_lo * (a_hi - a_lo) / (s_hi - s_lo)
            s = float(gradient(u + a * d) @ d)
            evals += 1
            if abs(s) <= 0.1 * abs(slope0):
                break
            if s < 0.0:
                a_lo, s_lo = a, s
                if side == -1:
                    s_hi *= 0.5
                side = -1
            else:
                a_hi, s_hi = a, s
                if side == 1:
                    s_lo *= 0.5
                side = 1
        return a

    def _result(self, u, eps, sig, state, tens, dist, passes, changes, converged, residual, t0):
        cfg = self.config
        s1, s2, ang = tf.principal(sig, shear_factor=1.0)
        carried = self.tension_map(dist.dead_sets) @ tens
        perimeter = 4 * cfg.side_m
        sig_ref = float(carried.sum()) / (perimeter * cfg.thickness_m)
        hooke_minor = tf.taut_minor_stress(eps, cfg.youngs_pa, cfg.poisson)
        wr = hooke_minor < -cfg.wrinkle_threshold * max(sig_ref, 1e-30)
        a = self.area_m2
        inn, edge = self.interior, ~self.interior

        def frac(mask: np.ndarray, region: np.ndarray) -> float:
            return float(a[mask & region].sum() / a[region].sum())

        ai = a[inn]
        mean1 = float(ai @ s1[inn] / ai.sum())
        std1 = float(np.sqrt(ai @ (s1[inn] - mean1) ** 2 / ai.sum()))
        cv = std1 / abs(mean1) if mean1 != 0 else float("inf")
        disp_n = u[self.cx] * self.normals[:, 0] + u[self.cy] * self.normals[:, 1]
        gs, wg = self._grids(s1, wr)
        return MembraneResult(
            interior_wrinkled_fraction=frac(wr, inn),
            interior_tension_cv=cv,
            edge_wrinkled_fraction=frac(wr, edge),
            wrinkled_fraction=float(a[wr].sum() / a.sum()),
            converged=bool(converged),
            passes=int(passes),
            interior_mean_stress_pa=mean1,
            interior_min_minor_stress_pa=float(hooke_minor[inn].min()),
            mean_boundary_stress_pa=sig_ref,
            residual=residual,
            seconds=time.perf_counter() - t0,
            disturbance=dist.name,
            requested_tensions_n=np.asarray(tens, dtype=float),
            tensions_n=carried,
            state_changes=changes,
            state=state,
            wrinkled=wr,
            sigma1_pa=s1,
            sigma2_pa=s2,
            angle_rad=ang,
            centroids_m=self.centroids_m,
            clamp_disp_m=disp_n,
            grid_n=cfg.grid_n,
            stress_grid_pa=gs,
            wrinkle_grid=wg,
        )

    def _grids(self, s1: np.ndarray, wr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, side = self.config.grid_n, self.config.side_m
        ij = np.clip(((self.centroids_m + side / 2) / side * n).astype(int), 0, n - 1)
        cell = ij[:, 1] * n + ij[:, 0]  # row = y
        a = self.area_m2
        ac = np.bincount(cell, weights=a, minlength=n * n)
        ac = np.where(ac > 0, ac, 1.0)
        sg = np.bincount(cell, weights=a * s1, minlength=n * n) / ac
        wg = np.bincount(cell, weights=a * wr, minlength=n * n) / ac
        return sg.reshape(n, n), wg.reshape(n, n)

    # ----------------------------------------------------------------- superposition

    def linear_fields(self, disturbance: str | Disturbance | None = None) -> LinearFields:
        """Unit-tension stress fields (cached) + the disturbance's thermal field (linear model)."""
        dist = parse_disturbance(disturbance, self.n_sets)
        fac = self.taut_factor()
        if self._unit_pa is None:  # stress per unit force on each clamp DOF (2n, n_el, 3)
            nc = 2 * self.n_sets
            rhs = np.zeros((self.n_red, nc))
            rhs[self.clamp_xy_dofs, np.arange(nc)] = 1.0
            uu = fac.lu.solve(np.ascontiguousarray(rhs[fac.perm]))[fac.iperm]  # (n_red, 2n)
            eps = np.einsum("nij,njk->nik", self.bmat, self._full(uu)[self.el_full])
            self._unit_pa = np.einsum("nik,ij->knj", eps, self.d_pa)
        per_set = np.tensordot(self.force_map(dist.dead_sets).T, self._unit_pa, axes=1)
        eps_th = self._thermal_strain(dist)
        if np.any(eps_th):
            u = fac.solve(self._internal_force(eps_th @ self.d_pa))
            th = (self._strain(u) - eps_th) @ self.d_pa
        else:
            th = np.zeros((self.el_full.shape[0], 3))
        return LinearFields(per_set, th, self.tension_map(dist.dead_sets))

    def thermal_clamp_displacement(self, disturbance: str | Disturbance | None) -> np.ndarray:
        """Outward displacement of every clamp under the temperature field alone (m).

        Linear model, tensions zero; defined up to a rigid-body motion (which the coupling
        ``S (u - u_th) = T`` ignores).
        """
        dist = parse_disturbance(disturbance, self.n_sets)
        eps_th = self._thermal_strain(dist)
        if not np.any(eps_th):
            return np.zeros(self.n_sets)
        u = self.taut_factor().solve(self._internal_force(eps_th @ self.d_pa))
        return u[self.cx] * self.normals[:, 0] + u[self.cy] * self.normals[:, 1]

    # ----------------------------------------------------------------- coupling

    def _condensed(self) -> dict:
        """Clamp-level condensation of the linear film, from the one taut factorisation."""
        if self._coupling is None:
            fac = self.taut_factor()
            n = self.n_sets
            # normal parts of the rigid modes; balanced normal loads span their complement
            phi_n = np.column_stack(
                [
                    self.normals,
                    self.points[:, 0] * self.normals[:, 1] - self.points[:, 1] * self.normals[:, 0],
                ]
            )
            uu, _, _ = np.linalg.svd(phi_n, full_matrices=True)
            basis = uu[:, 3:]  # (n, n-3), orthonormal, phi_n.T @ basis = 0
            loads = np.zeros((self.n_red, n - 3))
            loads[self.cx] = basis * self.normals[:, [0]]
            loads[self.cy] = basis * self.normals[:, [1]]
            disp = fac.lu.solve(np.ascontiguousarray(loads[fac.perm]))[fac.iperm]
            un = disp[self.cx] * self.normals[:, [0]] + disp[self.cy] * self.normals[:, [1]]
            # S un = basis and S phi_n = 0 (rigid motion costs nothing)
            s = np.hstack([basis, np.zeros((n, 3))]) @ np.linalg.inv(np.hstack([un, phi_n]))
            self._coupling = dict(stiffness=0.5 * (s + s.T))
        return self._coupling

    def boundary_stiffness(self) -> np.ndarray:
        """Film stiffness at the clamps' outward displacements (N/m), tangential forces free.

        Symmetric, (n_sets, n_sets), singular along the three rigid-body modes.
        """
        return self._condensed()["stiffness"].copy()

    def compliance(self, set_stiffness_n_per_m: np.ndarray | None = None) -> np.ndarray:
        """Clamp outward displacement per newton of free pull, film plus sets' springs (m/N)."""
        k = (
            self.config.set_stiffness()
            if set_stiffness_n_per_m is None
            else np.asarray(set_stiffness_n_per_m, dtype=float)
        )
        return np.linalg.inv(self.boundary_stiffness() + np.diag(k))

    def coupling(self, set_stiffness_n_per_m: np.ndarray | None = None) -> np.ndarray:
        """Tension coupling ``G[j, i] = dT_j / dT_free_i`` (n_sets, n_sets).

        A set changing its free pull by 1 N (heating its wires at a fixed anchor) changes the
        tension of set j by ``G[j, i]``: the film moves, and every set's spring follows it.
        Symmetric when the sets' stiffnesses are equal.
        """
        k = (
            self.config.set_stiffness()
            if set_stiffness_n_per_m is None
            else np.asarray(set_stiffness_n_per_m, dtype=float)
        )
        return np.eye(self.n_sets) - np.diag(k) @ self.compliance(k)

    # ----------------------------------------------------------------- picture

    def png(self, result: MembraneResult, path: str | Path, title: str | None = None) -> Path:
        """Save the major principal stress map and the wrinkle map of ``result`` as a PNG."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.colors import ListedColormap
        from matplotlib.tri import Triangulation

        p, t = self.mesh.p * 1e3, self.mesh.t
        tri = Triangulation(p[0], p[1], t.T)
        fig, axs = plt.subplots(1, 2, figsize=(11, 5), constrained_layout=True)
        im = axs[0].tripcolor(tri, facecolors=result.sigma1_pa / 1e6, cmap="viridis")
        fig.colorbar(im, ax=axs[0], label="major principal stress (MPa)")
        axs[0].set_title("major principal stress")
        state = result.state.astype(float)
        cmap = ListedColormap(["#d9d9d9", "#e6550d", "#3182bd"])
        axs[1].tripcolor(tri, facecolors=state, cmap=cmap, vmin=-0.5, vmax=2.5)
        wr = np.flatnonzero(result.state == tf.WRINKLED)
        if len(wr):  # wrinkles run along the major (tension) direction
            step = max(1, len(wr) // 1500)
            wr = wr[::step]
            c = result.centroids_m[wr] * 1e3
            a = result.angle_rad[wr]
            axs[1].quiver(
                c[:, 0], c[:, 1], np.cos(a), np.sin(a), headwidth=0, headlength=0,
                headaxislength=0, pivot="middle", scale=60, width=0.002, color="k",
            )  # fmt: skip
        axs[1].set_title("state: grey taut, orange wrinkled, blue slack")
        h = self.config.interior_fraction * self.config.side_m / 2 * 1e3
        for ax in axs:
            ax.set_aspect("equal")
            ax.plot([-h, h, h, -h, -h], [-h, -h, h, h, -h], "w--", lw=0.8)
            for i, c in enumerate(self.clamps):
                xy = p[:, c.nodes]
                ax.plot(xy[0], xy[1], "r-", lw=3)
                lab = c.point_m * 1e3 + c.normal * 12
                ax.text(lab[0], lab[1], str(i), ha="center", va="center", fontsize=7)
            ax.set_xlabel("x (mm)")
            ax.set_ylabel("y (mm)")
        fig.suptitle(
            title
            or (
                f"{result.disturbance}: interior CV {100 * result.interior_tension_cv:.2f} %, "
                f"interior wrinkled {100 * result.interior_wrinkled_fraction:.2f} %, "
                f"edge {100 * result.edge_wrinkled_fraction:.1f} %"
            )
        )
        path = Path(path)
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path


def config_dict(cfg: MembraneConfig) -> dict:
    """The config as a plain dict (for JSON output)."""
    d = asdict(cfg)
    if isinstance(d["set_stiffness_n_per_m"], tuple):
        d["set_stiffness_n_per_m"] = list(d["set_stiffness_n_per_m"])
    return d
