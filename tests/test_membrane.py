"""Membrane FE + tension-field model: properties that would catch a wrong solver."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from skfem import Basis, ElementTriP1, ElementVector, asm
from skfem.models.elasticity import linear_elasticity

from contract import wire
from sim import tension_field as tf
from sim.membrane import Membrane, MembraneConfig, parse_disturbance, parse_tensions

E, NU = 3.0e9, 0.31


@pytest.fixture(scope="module")
def mem() -> Membrane:
    return Membrane(MembraneConfig(mesh_div=50))


@pytest.fixture(scope="module")
def corners() -> Membrane:
    return Membrane(MembraneConfig(mesh_div=60, layout="corners"))


@pytest.fixture(scope="module")
def uniform(mem: Membrane):
    return mem.solve(np.full(20, 6.0))


# ----------------------------------------------------------------- constitutive law


def _strains_in_every_state(rng: np.random.Generator) -> np.ndarray:
    eps = rng.normal(0, 1e-3, size=(600, 3))
    st = tf.classify(eps, NU)
    assert {tf.TAUT, tf.WRINKLED, tf.SLACK} <= set(st.tolist())
    return eps


def test_stress_is_energy_gradient_and_tangent_is_stress_gradient() -> None:
    rng = np.random.default_rng(1)
    eps = _strains_in_every_state(rng)
    eta = 1e-3
    sig, tan, st = tf.stress_tangent(eps, E, NU, eta)
    h = 1e-9
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        w_p = tf.energy_density(eps + d, E, NU, eta)
        w_m = tf.energy_density(eps - d, E, NU, eta)
        np.testing.assert_allclose((w_p - w_m) / (2 * h), sig[:, k], rtol=1e-5, atol=1e-2)
        s_p, _, st_p = tf.stress_tangent(eps + d, E, NU, eta)
        s_m, _, st_m = tf.stress_tangent(eps - d, E, NU, eta)
        same = (st_p == st) & (st_m == st)  # away from a state boundary
        fd = (s_p - s_m) / (2 * h)
        np.testing.assert_allclose(fd[same], tan[same][:, :, k], rtol=1e-4, atol=1e3)


def test_relaxed_law_states() -> None:
    # uniaxial strain along x with free lateral contraction beyond Poisson: wrinkled
    eps = np.array([[1e-3, -0.5e-3, 0.0], [1e-3, 0.0, 0.0], [-1e-3, -1e-3, 0.0]])
    sig, _, st = tf.stress_tangent(eps, E, NU, 0.0)
    assert st.tolist() == [tf.WRINKLED, tf.TAUT, tf.SLACK]
    np.testing.assert_allclose(sig[0], [E * 1e-3, 0.0, 0.0], atol=1.0)  # uniaxial E e1
    np.testing.assert_allclose(sig[2], 0.0)
    assert tf.principal(sig, 1.0)[1][1] > 0  # the taut one carries biaxial tension


def test_taut_stiffness_matches_scikit_fem(mem: Membrane) -> None:
    cfg = mem.config
    basis = Basis(mem.mesh, ElementVector(ElementTriP1()))
    lam = E * NU / (1 - NU**2)  # plane-stress Lame constants
    mu = E / (2 * (1 + NU))
    k_ref = asm(linear_elasticity(lam, mu), basis) * cfg.thickness_m
    w = cfg.thickness_m * mem.area_m2
    ke = np.einsum("nai,ab,nbj->nij", mem.bmat, mem.d_pa, mem.bmat) * w[:, None, None]
    el = mem.el_full
    rows = np.repeat(el, 6, axis=1).ravel()
    cols = np.tile(el, (1, 6)).ravel()
    k_mine = sp.csr_matrix((ke.ravel(), (rows, cols)), shape=k_ref.shape)
    diff = abs(k_mine - k_ref).max()
    assert diff <= 1e-9 * abs(k_ref).max()


# ----------------------------------------------------------------- uniform and linearity


def test_uniform_tension_interior_taut_and_uniform(uniform) -> None:
    r = uniform
    assert r.converged
    assert r.interior_wrinkled_fraction == 0.0
    assert r.interior_min_minor_stress_pa > 0.5 * r.mean_boundary_stress_pa
    assert r.interior_tension_cv <= 0.02
    # free edges between clamps wrinkle, but only in the edge band
    assert 0.0 < r.edge_wrinkled_fraction < 0.1
    np.testing.assert_allclose(r.tensions_n, 6.0, atol=1e-9)  # balanced: no reactions
    assert r.mean_boundary_stress_pa == pytest.approx(120.0 / (2.0 * 25e-6))
    # equilibrium: the interior mean stress is near the boundary stress
    assert r.interior_mean_stress_pa == pytest.approx(r.mean_boundary_stress_pa, rel=0.05)


def test_metrics_independent_of_tension_level(mem: Membrane) -> None:
    rng = np.random.default_rng(3)
    pattern = 4.0 + 4.0 * rng.random(20)  # uneven, so some wrinkles form
    a = mem.solve(pattern)
    b = mem.solve(2.5 * pattern)
    assert a.converged and b.converged
    assert a.wrinkled_fraction > 0
    for k in ("interior_tension_cv", "wrinkled_fraction", "edge_wrinkled_fraction"):
        assert getattr(b, k) == pytest.approx(getattr(a, k), rel=1e-6, abs=1e-9), k
    np.testing.assert_array_equal(a.state, b.state)
    np.testing.assert_allclose(b.sigma1_pa, 2.5 * a.sigma1_pa, rtol=1e-5, atol=1e-3 * 2.4e6)


# ----------------------------------------------------------------- corner loading


def test_symmetric_corner_loading_taut_centre_diagonal_tension_converges(corners) -> None:
    r = corners.solve(np.full(4, 5.0))
    assert r.converged and r.passes <= 20
    assert r.state_changes[-1] < 1e-3
    c = r.centroids_m
    centre = np.all(np.abs(c) < 0.04, axis=1)
    assert np.all(r.state[centre] == tf.TAUT)
    # on the diagonals, away from the centre, the major stress runs along the diagonal
    on_diag = (np.abs(np.abs(c[:, 0]) - np.abs(c[:, 1])) < 0.006) & (np.abs(c[:, 0]) > 0.1)
    on_diag &= np.abs(c[:, 0]) < 0.2
    assert on_diag.sum() > 10
    diag_angle = np.arctan2(np.sign(c[on_diag, 1]) * np.sign(c[on_diag, 0]), 1.0)  # +-45 deg
    err = np.angle(np.exp(2j * (r.angle_rad[on_diag] - diag_angle))) / 2
    assert np.degrees(np.abs(err)).max() < 10.0
    assert np.all(r.sigma1_pa[on_diag] > 2.0 * np.abs(r.sigma2_pa[on_diag]))


def test_asymmetric_corner_loading_wrinkles_along_loaded_diagonal(corners) -> None:
    sym = corners.solve(np.full(4, 5.0))
    r = corners.solve(np.array([5.0, 15.0, 5.0, 15.0]))  # corners 1, 3: (+,-) and (-,+)
    assert r.converged
    assert sym.interior_wrinkled_fraction == 0.0
    assert r.interior_wrinkled_fraction > 0.1
    c = r.centroids_m
    band = (np.abs(c[:, 0] + c[:, 1]) < 0.03) & (np.linalg.norm(c, axis=1) < 0.15)
    wr = band & (r.state == tf.WRINKLED)
    assert wr.sum() > 0.3 * band.sum()  # a wrinkle band across the centre
    loaded = -np.pi / 4  # direction (1, -1): from corner 3 to corner 1
    err = np.angle(np.exp(2j * (r.angle_rad[wr] - loaded))) / 2
    assert np.degrees(np.abs(err)).max() < 10.0


# ----------------------------------------------------------------- disturbances


def test_dead_set_raises_interior_cv_and_stays_balanced(mem: Membrane, uniform) -> None:
    t = np.full(20, 6.0)
    r = mem.solve(t, "dead-set:7")
    assert r.converged
    assert r.interior_tension_cv > 1.5 * uniform.interior_tension_cv
    assert r.tensions_n[7] == 0.0
    # the springs' reaction balances the film: net force and moment of the clamp forces
    t[7] = 0.0
    f = (mem.force_map((7,)) @ t).reshape(20, 2)
    np.testing.assert_allclose((f * mem.normals).sum(axis=1), r.tensions_n, atol=1e-12)
    moment = mem.points[:, 0] * f[:, 1] - mem.points[:, 1] * f[:, 0]
    assert np.abs(f.sum(axis=0)).max() < 1e-9 and abs(moment.sum()) < 1e-9
    # the set opposite the dead one (on the left edge) slackens, its own edge takes more
    assert r.tensions_n[17] < 6.0 < r.tensions_n[8]


def test_linear_gradient_is_stress_free_hot_spot_is_not(mem: Membrane, uniform) -> None:
    t = np.full(20, 6.0)
    lin = mem.solve(t, "linear")
    hot = mem.solve(t, "hot-spot")
    ref = uniform.mean_boundary_stress_pa
    inn = mem.interior
    d_lin = np.abs(lin.sigma1_pa - uniform.sigma1_pa)[inn].max() / ref
    d_hot = np.abs(hot.sigma1_pa - uniform.sigma1_pa)[inn].max() / ref
    # a 20 K linear gradient (4e-4 thermal strain at the edges, 1.2 MPa if constrained)
    # leaves only P1 discretisation error; a 25 K hot spot changes the stress by 10s of %
    assert d_lin < 0.01
    assert d_hot > 0.2
    assert hot.interior_tension_cv > 3 * uniform.interior_tension_cv
    assert abs(lin.interior_tension_cv - uniform.interior_tension_cv) < 0.001
    # heating expands the film locally: less tension at the spot than around it
    spot = np.linalg.norm(mem.centroids_m - np.array([0.08, 0.05]), axis=1) < 0.02
    assert hot.sigma1_pa[spot].mean() < uniform.sigma1_pa[spot].mean()
    quad = mem.solve(t, "quadratic")
    assert quad.interior_tension_cv > 3 * uniform.interior_tension_cv


# ----------------------------------------------------------------- coupling


def test_coupling_symmetric_consistent_and_signs(mem: Membrane) -> None:
    s = mem.boundary_stiffness()
    np.testing.assert_allclose(s, s.T, atol=1e-9 * np.abs(s).max())
    ev = np.linalg.eigvalsh(s)
    assert np.abs(ev[:3]).max() < 1e-8 * ev[-1]  # three rigid-body modes cost nothing
    assert ev[3] > 1e-3 * ev[-1]
    # S maps the clamp displacements of a full solve to the tensions (balanced pattern)
    rng = np.random.default_rng(5)
    pts, nrm = mem.points, mem.normals
    phi_n = np.column_stack([nrm, pts[:, 0] * nrm[:, 1] - pts[:, 1] * nrm[:, 0]])
    x = 5.0 + rng.random(20)
    tens = x - phi_n @ np.linalg.lstsq(phi_n, x, rcond=None)[0] + 5.0  # balanced pattern
    np.testing.assert_allclose(mem.tension_map() @ tens, tens, atol=1e-12)
    res = mem.solve(tens, linear=True)
    np.testing.assert_allclose(s @ res.clamp_disp_m, tens, rtol=1e-6, atol=1e-6)
    g = mem.coupling()
    np.testing.assert_allclose(g, g.T, atol=1e-12)
    for i in (2, 7):
        col = g[:, i]
        assert 0.3 < col[i] < 1.0  # the film gives way: the pull partly moves the film
        opposite = [(i + 10 + k) % 20 for k in range(-2, 3)]
        assert np.all(col[opposite] > 0.0)  # the far edge takes up the extra pull
        assert col[i - 1] < 0 and col[i + 1] < 0  # same-edge neighbours are dragged along


def test_one_factorisation_serves_coupling_and_fields(mem: Membrane) -> None:
    assert mem.n_dof == 2 * (51 * 51 - sum(len(c.nodes) for c in mem.clamps)) + 60
    f1 = mem.taut_factor()
    mem.boundary_stiffness()
    mem.linear_fields()
    assert mem.taut_factor() is f1


def test_linear_fields_superpose_to_the_linear_solve(mem: Membrane) -> None:
    rng = np.random.default_rng(9)
    t = 3.0 + 6.0 * rng.random(20)
    for dist in (None, "hot-spot", "dead-set:3"):
        fields = mem.linear_fields(dist)
        tt = t.copy()
        tt[list(parse_disturbance(dist).dead_sets)] = 0.0
        sig = fields.stress(tt)
        r = mem.solve(tt, dist, linear=True)
        s1, _, _ = tf.principal(sig, 1.0)
        np.testing.assert_allclose(s1, r.sigma1_pa, rtol=1e-7, atol=1e-6 * 2.4e6)


# ----------------------------------------------------------------- interface


def test_wire_fields_make_a_valid_membrane_state(uniform) -> None:
    f = uniform.wire_fields()
    msg = wire.MembraneState(fleet="t", seq=1, t_ns=5, **f)
    back = wire.decode("membrane_state", wire.encode(msg))
    assert back.grid_n == 16 and len(back.stress_grid_pa) == 256
    assert max(back.wrinkle_grid) > 0  # edge cells see the free-edge wrinkles
    g = np.array(back.stress_grid_pa).reshape(16, 16)
    assert g[8, 8] == pytest.approx(uniform.interior_mean_stress_pa, rel=0.05)


def test_bad_input_is_rejected(mem: Membrane, tmp_path) -> None:
    with pytest.raises(ValueError, match="need 20"):
        mem.solve(np.ones(19))
    with pytest.raises(ValueError, match="finite"):
        mem.solve(np.r_[np.ones(19), np.nan])
    with pytest.raises(ValueError, match=">= 0"):
        mem.solve(np.r_[np.ones(19), -1.0])
    with pytest.raises(ValueError, match="unknown disturbance"):
        mem.solve(np.ones(20), "volcano")
    with pytest.raises(ValueError, match=r"not in 0\.\.19"):
        mem.solve(np.ones(20), "dead-set:20")
    with pytest.raises(ValueError, match="set ids"):
        parse_disturbance("dead-set:x")
    with pytest.raises(ValueError, match="mesh_div"):
        MembraneConfig(mesh_div=3)
    with pytest.raises(ValueError, match="poisson"):
        MembraneConfig(poisson=0.7)
    bad = tmp_path / "t.txt"
    bad.write_text("1 2 3")
    with pytest.raises(ValueError, match="3 values"):
        parse_tensions(str(bad))
    assert parse_tensions("uniform:6").tolist() == [6.0] * 20


def test_png(mem: Membrane, uniform, tmp_path) -> None:
    out = mem.png(uniform, tmp_path / "m.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
