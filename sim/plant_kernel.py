"""Numba kernel of one SMA set on flat float64 arrays, plus a plain-Python reference.

Physics per fixed step dt (all per wire; the set has ``n_wires`` identical wires, electrically
in series so each carries the converter current, mechanically in parallel):

* electrical: u clamped to [0, command_max_v]; I = u / R_conv; R = R_M + (R_A - R_M)(1 - xi)
  (resistivity changes with phase); Joule power P = I^2 R.
* thermal (thesis eq. 2.1 + latent heat + radiation):
  m c dT/dt = P - h A_s (T - T0) - eps sigma_SB A_s (T^4 - T0^4) + m L_h dxi/dt.
* mechanics: wire strain eps in series with the beam (stiffness k_b):
  L0 eps + F / k_b = c - d, F = n A sigma, sigma = E(xi) (eps - eps_L xi - alpha(xi)(T - T0)),
  with c fixed by the pre-tension and d = attach_disp_m (positive slackens). Slack wire: F = 0.
* material: Liang-Rogers cosine kinetics in the effective temperature Te = T - sigma / C
  (stress-shifted transformation temperatures, C_A = C_M = C). Each branch passes through its
  reversal point (Te_r, xi_r): heating xi = S_h g_A(Te), g_A = (cos(a_A(Te - As)) + 1) / 2;
  cooling 1 - xi = S_c k_M(Te), k_M = (1 - cos(a_M(Te - Mf))) / 2, with S_h, S_c set at each
  reversal. Partial cycles therefore give minor loops inside the major loop.
* coupling: T, xi and sigma are solved together per step: one Newton step on
  h(xi') = xi' - f(Te(xi', T* + lambda (xi' - xi))) with lambda = L_h / c, whose derivative is
  >= 1 by construction (unconditionally stable at any transformation slope).

State layout (``S_*`` indices into the state array, length ``N_STATE``) and the packed
parameter layout (``P_*``, length ``N_PARAMS``) are the binding interface for
``sim.fleet`` (MEMBRANE), which calls ``step_row`` on its 2-D arrays inside its own njit
loop.
"""

from __future__ import annotations

import math

import numpy as np

from sim._jit import njit
from sim.plant_params import PlantParams

# ---------------- state layout ----------------
S_TEMP_C = 0  # wire temperature, C
S_XI = 1  # martensite fraction, 0 (austenite) .. 1 (martensite)
S_MODE = 2  # +1 heating branch, -1 cooling branch
S_SCALE = 3  # branch scale S_h (heating) or S_c (cooling) of the current branch
S_TE_C = 4  # effective temperature T - sigma/C at the end of the last step, C
S_TENSION_N = 5  # true tension on the beam (all wires), N
S_STRESS_PA = 6  # wire stress, Pa
S_TMAX_C = 7  # highest wire temperature so far, C
S_OVERTEMP_S = 8  # accumulated time above the damage temperature, s
S_TIME_S = 9  # simulated time since init, s
S_POWER_W = 10  # Joule power per wire in the last step, W
S_CURRENT_A = 11  # wire current in the last step, A
N_STATE = 12

# ---------------- packed parameter layout ----------------
P_DT_S = 0
P_T0_C = 1  # ambient, C
P_R_CONV_OHM = 2
P_U_MAX_V = 3
P_R_M_OHM = 4  # one wire, martensite
P_R_A_OHM = 5  # one wire, austenite
P_MC_J_K = 6  # heat capacity of one wire m c
P_HA_W_K = 7  # h * surface area
P_RAD_W_K4 = 8  # emissivity * sigma_SB * surface area
P_LAMBDA_K = 9  # latent heat / specific heat (temperature equivalent of full transformation)
P_MF_C = 10
P_MS_C = 11
P_AS_C = 12
P_AF_C = 13
P_A_M = 14  # pi / (Ms - Mf)
P_A_A = 15  # pi / (Af - As)
P_C_PA_K = 16  # stress coefficient C
P_E_A_PA = 17
P_E_M_PA = 18
P_EPS_L = 19
P_ALPHA_A = 20
P_ALPHA_M = 21
P_L0_M = 22
P_AREA_M2 = 23  # cross-section of one wire
P_N_WIRES = 24
P_K_BEAM = 25
P_C_ASSEMBLY_M = 26  # c in L0 eps + F/k_b = c - d
P_T_DAMAGE_C = 27
P_CAL_OFFSET_V = 28
P_CAL_N_PER_V = 29
P_NOISE_V = 30
P_ADC_RANGE_V = 31
P_ADC_LSB_V = 32
# derived constants, precomputed at pack time so the kernel does not redo them every step
P_INV_R_CONV = 33  # 1 / R_conv
P_DR_OHM = 34  # R_A - R_M
P_T0K4 = 35  # (T0 + 273.15)^4
P_INV_MC = 36  # 1 / (m c)
P_DE_PA = 37  # E_M - E_A
P_DALPHA = 38  # alpha_M - alpha_A
P_NAK = 39  # n A / k_beam
P_INV_C = 40  # 1 / C
P_NA_M2 = 41  # n A (stress -> tension)
N_PARAMS = 42

SIGMA_SB = 5.670374419e-8  # Stefan-Boltzmann, W/(m2 K4)
KELVIN = 273.15


def pack_params(p: PlantParams) -> np.ndarray:
    """Flatten PlantParams (plus derived constants) into the kernel's float64 parameter array."""
    a = np.zeros(N_PARAMS)
    area = math.pi * p.wire_diameter_m**2 / 4.0
    surface = math.pi * p.wire_diameter_m * p.wire_length_m
    mass = p.density_kg_m3 * area * p.wire_length_m
    r_m, r_a = p.wire_resistance_ohm
    a[P_DT_S] = p.dt_s
    a[P_T0_C] = p.ambient_c
    a[P_R_CONV_OHM] = p.converter_ohm
    a[P_U_MAX_V] = p.command_max_v
    a[P_R_M_OHM] = r_m
    a[P_R_A_OHM] = r_a
    a[P_MC_J_K] = mass * p.specific_heat_j_kgk
    a[P_HA_W_K] = p.h_w_m2k * surface
    a[P_RAD_W_K4] = p.emissivity * SIGMA_SB * surface
    a[P_LAMBDA_K] = p.latent_heat_j_kg / p.specific_heat_j_kgk
    a[P_MF_C] = p.martensite_finish_c
    a[P_MS_C] = p.martensite_start_c
    a[P_AS_C] = p.austenite_start_c
    a[P_AF_C] = p.austenite_finish_c
    a[P_A_M] = math.pi / (p.martensite_start_c - p.martensite_finish_c)
    a[P_A_A] = math.pi / (p.austenite_finish_c - p.austenite_start_c)
    a[P_C_PA_K] = p.stress_coeff_pa_per_k
    a[P_E_A_PA] = p.youngs_austenite_pa
    a[P_E_M_PA] = p.youngs_martensite_pa
    a[P_EPS_L] = p.transformation_strain
    a[P_ALPHA_A] = p.thermal_expansion_austenite_per_k
    a[P_ALPHA_M] = p.thermal_expansion_martensite_per_k
    a[P_L0_M] = p.wire_length_m
    a[P_AREA_M2] = area
    a[P_N_WIRES] = float(p.n_wires)
    a[P_K_BEAM] = p.beam_stiffness_n_per_m
    # pre-tension at ambient, xi = 1, d = 0: sigma = E_M N / D_M  ->  N = sigma D_M / E_M,
    # c = N + L0 eps_L (the thermal term vanishes at T0).
    sigma_pre = p.pretension_n / (p.n_wires * area)
    d_m = p.wire_length_m + p.n_wires * area * p.youngs_martensite_pa / p.beam_stiffness_n_per_m
    a[P_C_ASSEMBLY_M] = sigma_pre * d_m / p.youngs_martensite_pa + (
        p.wire_length_m * p.transformation_strain
    )
    a[P_T_DAMAGE_C] = p.damage_temperature_c
    a[P_CAL_OFFSET_V] = p.calib_offset_v
    a[P_CAL_N_PER_V] = p.calib_n_per_v
    a[P_NOISE_V] = p.gauge_noise_v
    a[P_ADC_RANGE_V] = p.adc_range_v
    a[P_ADC_LSB_V] = 2.0 * p.adc_range_v / (2.0**p.adc_bits)
    a[P_INV_R_CONV] = 1.0 / a[P_R_CONV_OHM]
    a[P_DR_OHM] = a[P_R_A_OHM] - a[P_R_M_OHM]
    t0k2 = (a[P_T0_C] + KELVIN) * (a[P_T0_C] + KELVIN)
    a[P_T0K4] = t0k2 * t0k2
    a[P_INV_MC] = 1.0 / a[P_MC_J_K]
    a[P_DE_PA] = a[P_E_M_PA] - a[P_E_A_PA]
    a[P_DALPHA] = a[P_ALPHA_M] - a[P_ALPHA_A]
    a[P_NAK] = a[P_N_WIRES] * a[P_AREA_M2] / a[P_K_BEAM]
    a[P_INV_C] = 1.0 / a[P_C_PA_K]
    a[P_NA_M2] = a[P_N_WIRES] * a[P_AREA_M2]
    return a


# ============================ numba kernel ============================


# The helpers below take scalars, not the parameter array, and ``step_row`` reads its rows
# into locals first and writes the state back in one block at the end. Reason: numba inlines
# ``inline="always"`` functions at IR level, binding every array argument to a new variable
# with an atomic incref/decref; LLVM's refcount pruning drops the pair only when the array's
# last use sits in a single block. Array accesses inside branches kept three such pairs
# (function calls with atomic adds) per set-step in ``fleet_run``, about a fifth of its time.


@njit(cache=True, inline="always")
def _stress(de, e_a, dalpha, alpha_a, l0, t0, c_asm, eps_l, nak, xi, temp_c, disp_m):
    """Wire stress (Pa), its partial derivatives d/dxi, d/dT at fixed assembly, and
    1 / (L0 + n A E(xi) / k_b) (reused by the caller while xi does not change).
    Arguments: the ``P_DE_PA .. P_NAK`` parameters (see ``step_row``), then the state."""
    e = e_a + xi * de
    alpha = alpha_a + xi * dalpha
    dtemp = temp_c - t0
    num = c_asm - disp_m - l0 * (eps_l * xi + alpha * dtemp)
    inv_den = 1.0 / (l0 + nak * e)
    if num <= 0.0:
        return 0.0, 0.0, 0.0, inv_den
    sigma = e * num * inv_den
    dnum_dxi = -l0 * (eps_l + dalpha * dtemp)
    dsig_dxi = ((de * num + e * dnum_dxi) - sigma * nak * de) * inv_den
    dsig_dt = -e * l0 * alpha * inv_den
    return sigma, dsig_dxi, dsig_dt, inv_den


@njit(cache=True, inline="always")
def _stress_only(
    de, e_a, dalpha, alpha_a, l0, t0, c_asm, eps_l, nak, xi, temp_c, disp_m, xi_old, inv_den_old
):
    """Wire stress (Pa) alone (no derivatives), same formula as :func:`_stress`; reuses
    ``inv_den_old`` (computed at ``xi_old``) when ``xi == xi_old`` instead of dividing again."""
    e = e_a + xi * de
    alpha = alpha_a + xi * dalpha
    num = c_asm - disp_m - l0 * (eps_l * xi + alpha * (temp_c - t0))
    if num <= 0.0:
        return 0.0
    if xi == xi_old:
        return e * num * inv_den_old
    return e * num / (l0 + nak * e)


@njit(cache=True, inline="always")
def _heat_g(as_c, af_c, a_a, te):
    """Heating shape g_A(Te) in [0, 1] (1 below As, 0 above Af) and its derivative."""
    if te <= as_c:
        return 1.0, 0.0
    if te >= af_c:
        return 0.0, 0.0
    c = math.cos(a_a * (te - as_c))
    s = math.sqrt(max(0.0, 1.0 - c * c))  # argument in (0, pi): sin >= 0
    return 0.5 * (c + 1.0), -0.5 * a_a * s


@njit(cache=True, inline="always")
def _cool_k(mf_c, ms_c, a_m, te):
    """Cooling shape k_M(Te) in [0, 1] (1 above Ms, 0 below Mf) and its derivative."""
    if te >= ms_c:
        return 1.0, 0.0
    if te <= mf_c:
        return 0.0, 0.0
    c = math.cos(a_m * (te - mf_c))
    s = math.sqrt(max(0.0, 1.0 - c * c))
    return 0.5 * (1.0 - c), 0.5 * a_m * s


@njit(cache=True, inline="always")
def step_row(states, i, p, voltage_v, attach_disp_m, dt_s):
    """Advance set ``i`` (state row ``states[i]``, parameter row ``p[i]`` of 2-D arrays) by
    one fixed step ``dt_s`` in place: the physics of :func:`step_set`.

    Rows are indexed in place (a slice ``states[i]`` would be a new array view per step)
    and touched only at the top and the bottom (see the note above ``_stress``). Inlined at
    numba IR level, so it compiles with its caller's flags: ``sim.fleet.fleet_run`` allows
    FMA contraction, the single-set loops here do not (never nnan/ninf: NaN volts must
    still map to 0 V). Results stay within 1e-12 relative of ``step_set_ref``.
    """
    # ---- read the rows (one block: no branch may touch ``p`` or ``states`` below)
    u_max = p[i, P_U_MAX_V]
    inv_r_conv = p[i, P_INV_R_CONV]
    r_m = p[i, P_R_M_OHM]
    dr = p[i, P_DR_OHM]
    t0 = p[i, P_T0_C]
    ha = p[i, P_HA_W_K]
    rad = p[i, P_RAD_W_K4]
    t0k4 = p[i, P_T0K4]
    inv_mc = p[i, P_INV_MC]
    de = p[i, P_DE_PA]
    e_a = p[i, P_E_A_PA]
    dalpha = p[i, P_DALPHA]
    alpha_a = p[i, P_ALPHA_A]
    l0 = p[i, P_L0_M]
    c_asm = p[i, P_C_ASSEMBLY_M]
    eps_l = p[i, P_EPS_L]
    nak = p[i, P_NAK]
    inv_c = p[i, P_INV_C]
    as_c = p[i, P_AS_C]
    af_c = p[i, P_AF_C]
    a_a = p[i, P_A_A]
    mf_c = p[i, P_MF_C]
    ms_c = p[i, P_MS_C]
    a_m = p[i, P_A_M]
    lam = p[i, P_LAMBDA_K]
    na = p[i, P_NA_M2]
    t_damage = p[i, P_T_DAMAGE_C]
    temp = states[i, S_TEMP_C]
    xi = states[i, S_XI]
    mode = states[i, S_MODE]
    scale = states[i, S_SCALE]
    te_prev = states[i, S_TE_C]
    t_max = states[i, S_TMAX_C]
    overtemp_s = states[i, S_OVERTEMP_S]
    time_s = states[i, S_TIME_S]
    # ---- electrical
    u = voltage_v
    if not (u > 0.0):  # also maps NaN to 0 V
        u = 0.0
    if u > u_max:
        u = u_max
    cur = u * inv_r_conv
    res = r_m + dr * (1.0 - xi)
    power = cur * cur * res
    # ---- thermal, without latent heat (added implicitly below)
    tk = temp + KELVIN
    tk2 = tk * tk
    q_loss = ha * (temp - t0) + rad * (tk2 * tk2 - t0k4)
    t_star = temp + dt_s * (power - q_loss) * inv_mc
    # ---- trial effective temperature at frozen xi -> direction, reversal bookkeeping
    sig, dsig_dxi, dsig_dt, inv_den = _stress(
        de, e_a, dalpha, alpha_a, l0, t0, c_asm, eps_l, nak, xi, t_star, attach_disp_m
    )
    te_trial = t_star - sig * inv_c
    if te_trial > te_prev and mode < 0.0:
        mode = 1.0
        g_r, _ = _heat_g(as_c, af_c, a_a, te_prev)
        scale = xi / g_r if g_r > 1e-12 else 0.0
    elif te_trial < te_prev and mode > 0.0:
        mode = -1.0
        k_r, _ = _cool_k(mf_c, ms_c, a_m, te_prev)
        scale = (1.0 - xi) / k_r if k_r > 1e-12 else 0.0
    if mode > 0.0:
        g, dg = _heat_g(as_c, af_c, a_a, te_trial)
        f = scale * g
        df = scale * dg
    else:
        k, dk = _cool_k(mf_c, ms_c, a_m, te_trial)
        f = 1.0 - scale * k
        df = -scale * dk
    dte_dxi = lam - (dsig_dxi + dsig_dt * lam) * inv_c
    hp = 1.0 - df * dte_dxi
    dxi = -(xi - f)
    if hp > 1.0:  # hp is clamped to >= 1; dividing by exactly 1 is skipped (same result)
        dxi = dxi / hp
    if mode > 0.0:
        if dxi > 0.0:
            dxi = 0.0
    elif dxi < 0.0:
        dxi = 0.0
    xi_new = xi + dxi
    if xi_new < 0.0:
        xi_new = 0.0
    elif xi_new > 1.0:
        xi_new = 1.0
    temp_new = t_star + lam * (xi_new - xi)
    sig_new = _stress_only(
        de, e_a, dalpha, alpha_a, l0, t0, c_asm, eps_l, nak,
        xi_new, temp_new, attach_disp_m, xi, inv_den,
    )  # fmt: skip
    if temp_new > t_max:
        t_max = temp_new
    if temp_new > t_damage:
        overtemp_s += dt_s
    # ---- write the row back (one block)
    states[i, S_TEMP_C] = temp_new
    states[i, S_XI] = xi_new
    states[i, S_MODE] = mode
    states[i, S_SCALE] = scale
    states[i, S_TE_C] = temp_new - sig_new * inv_c
    states[i, S_TENSION_N] = sig_new * na
    states[i, S_STRESS_PA] = sig_new
    states[i, S_TMAX_C] = t_max
    states[i, S_OVERTEMP_S] = overtemp_s
    states[i, S_TIME_S] = time_s + dt_s
    states[i, S_POWER_W] = power
    states[i, S_CURRENT_A] = cur


@njit(cache=True, inline="always")
def step_set(state, p, voltage_v, attach_disp_m, dt_s):
    """Advance one set (1-D ``state``, 1-D ``p``) by one fixed step ``dt_s`` in place (see the
    module docstring); :func:`step_row` on 1-row views. In a loop over many sets call
    :func:`step_row` on the 2-D arrays instead (no per-step views)."""
    step_row(state[np.newaxis, :], 0, p[np.newaxis, :], voltage_v, attach_disp_m, dt_s)


@njit(cache=True, error_model="numpy")
def run_steps(state, p, voltage_v, attach_disp_m, n_steps):
    """Hold ``voltage_v`` for ``n_steps`` internal steps of ``p[P_DT_S]`` (in place).

    numpy's error model drops the ZeroDivisionError checks, a branch per division in the
    loop; every divisor in ``step_row`` is guarded or positive, so results are unchanged."""
    dt = p[P_DT_S]
    s2 = state[np.newaxis, :]
    p2 = p[np.newaxis, :]
    for _ in range(n_steps):
        step_row(s2, 0, p2, voltage_v, attach_disp_m, dt)


@njit(cache=True, error_model="numpy")
def run_open_loop_kernel(
    state, p, voltage_v, steps_per_sample, attach_disp_m, out_tension_n, out_temp_c
):
    """Hold ``voltage_v[k]`` for ``steps_per_sample[k]`` internal steps, for every sample k.

    Records the state at the *start* of each sample (what a controller reads before it
    writes), i.e. ``out_*[k]`` is the plant before ``voltage_v[k]`` is applied. Error model
    as in :func:`run_steps`.
    """
    dt = p[P_DT_S]
    s2 = state[np.newaxis, :]
    p2 = p[np.newaxis, :]
    for k in range(voltage_v.shape[0]):
        out_tension_n[k] = state[S_TENSION_N]
        out_temp_c[k] = state[S_TEMP_C]
        u = voltage_v[k]
        for _ in range(steps_per_sample[k]):
            step_row(s2, 0, p2, u, attach_disp_m, dt)


@njit(cache=True)
def gauge_volts(tension_n, noise_v, p):
    """Amplifier output seen by the ADC: offset + F / k + noise, clipped and quantised."""
    v = p[P_CAL_OFFSET_V] + tension_n / p[P_CAL_N_PER_V] + noise_v
    r = p[P_ADC_RANGE_V]
    if v > r:
        v = r
    elif v < -r:
        v = -r
    lsb = p[P_ADC_LSB_V]
    return math.floor(v / lsb + 0.5) * lsb


@njit(cache=True)
def set_stiffness_n_per_m(state, p):
    """Tangent stiffness dF/d(-attach_disp) of the set (wires in series with the beam) at the
    current phase; 0 when the wire is slack."""
    if state[S_TENSION_N] <= 0.0:
        return 0.0
    e = p[P_E_A_PA] + state[S_XI] * (p[P_E_M_PA] - p[P_E_A_PA])
    k_wire = p[P_N_WIRES] * p[P_AREA_M2] * e / p[P_L0_M]
    return 1.0 / (1.0 / k_wire + 1.0 / p[P_K_BEAM])


def init_state(p: np.ndarray) -> np.ndarray:
    """Rest state: ambient temperature, full (oriented) martensite under the pre-tension, on a
    cooling branch (the first heating is a reversal from the virgin major loop)."""
    s = np.zeros(N_STATE)
    t0 = p[P_T0_C]
    sig, _, _ = _stress_ref(p, 1.0, t0, 0.0)
    s[S_TEMP_C] = t0
    s[S_XI] = 1.0
    s[S_MODE] = -1.0
    s[S_SCALE] = 0.0
    s[S_TE_C] = t0 - sig / p[P_C_PA_K]
    s[S_STRESS_PA] = sig
    s[S_TENSION_N] = sig * p[P_N_WIRES] * p[P_AREA_M2]
    s[S_TMAX_C] = t0
    return s


# ============================ plain-Python reference ============================
# Written separately (readable, named quantities) so the test compares two implementations.


def _stress_ref(p, xi, temp_c, disp_m):
    """Reference: wire stress and partials, from the compatibility of wire and beam."""
    e_a, e_m = p[P_E_A_PA], p[P_E_M_PA]
    young = e_a + xi * (e_m - e_a)
    alpha = p[P_ALPHA_A] + xi * (p[P_ALPHA_M] - p[P_ALPHA_A])
    length, eps_l = p[P_L0_M], p[P_EPS_L]
    excess = temp_c - p[P_T0_C]
    # free length mismatch the elastic strains must take up
    mismatch = p[P_C_ASSEMBLY_M] - disp_m - length * (eps_l * xi + alpha * excess)
    if mismatch <= 0.0:
        return 0.0, 0.0, 0.0
    beam_term = p[P_N_WIRES] * p[P_AREA_M2] / p[P_K_BEAM]
    denom = length + beam_term * young
    sigma = young * mismatch / denom
    # quotient rule on young(xi) * mismatch(xi) / denom(xi)
    d_young = e_m - e_a
    d_mismatch = -length * (eps_l + (p[P_ALPHA_M] - p[P_ALPHA_A]) * excess)
    d_denom = beam_term * d_young
    d_sigma_d_xi = (d_young * mismatch + young * d_mismatch) / denom - (
        young * mismatch * d_denom / denom**2
    )
    d_sigma_d_t = young * (-length * alpha) / denom
    return sigma, d_sigma_d_xi, d_sigma_d_t


def _branch_ref(p, heating, scale, te):
    """Reference: branch value xi = f(Te) and df/dTe on the current branch."""
    if heating:
        a_s, a_f, a = p[P_AS_C], p[P_AF_C], p[P_A_A]
        if te <= a_s:
            return scale, 0.0
        if te >= a_f:
            return 0.0, 0.0
        phase = a * (te - a_s)
        cos_ph = math.cos(phase)
        sin_ph = math.sqrt(max(0.0, 1.0 - cos_ph**2))
        return scale * 0.5 * (cos_ph + 1.0), -scale * 0.5 * a * sin_ph
    m_f, m_s, a = p[P_MF_C], p[P_MS_C], p[P_A_M]
    if te >= m_s:
        return 1.0 - scale, 0.0
    if te <= m_f:
        return 1.0, 0.0
    phase = a * (te - m_f)
    cos_ph = math.cos(phase)
    sin_ph = math.sqrt(max(0.0, 1.0 - cos_ph**2))
    return 1.0 - scale * 0.5 * (1.0 - cos_ph), -scale * 0.5 * a * sin_ph


def _shape_at_ref(p, heating, te):
    """Reference: g_A(Te) (heating) or k_M(Te) (cooling) at a reversal point."""
    value, _ = _branch_ref(p, heating, 1.0, te)
    return value if heating else 1.0 - value


def step_set_ref(state, p, voltage_v, attach_disp_m, dt_s):
    """Plain-Python reference of ``step_set`` (same contract, independent code)."""
    temp, xi = state[S_TEMP_C], state[S_XI]
    volts = min(max(voltage_v, 0.0), p[P_U_MAX_V]) if voltage_v == voltage_v else 0.0
    current = volts / p[P_R_CONV_OHM]
    resistance = p[P_R_M_OHM] * xi + p[P_R_A_OHM] * (1.0 - xi)
    joule = current**2 * resistance
    ambient = p[P_T0_C]
    convection = p[P_HA_W_K] * (temp - ambient)
    radiation = p[P_RAD_W_K4] * ((temp + KELVIN) ** 4 - (ambient + KELVIN) ** 4)
    t_star = temp + dt_s * (joule - convection - radiation) / p[P_MC_J_K]

    sigma, ds_dxi, ds_dt = _stress_ref(p, xi, t_star, attach_disp_m)
    coeff = p[P_C_PA_K]
    te_trial = t_star - sigma / coeff
    heating = state[S_MODE] > 0.0
    if te_trial > state[S_TE_C] and not heating:
        heating = True
        shape = _shape_at_ref(p, True, state[S_TE_C])
        state[S_SCALE] = xi / shape if shape > 1e-12 else 0.0
    elif te_trial < state[S_TE_C] and heating:
        heating = False
        shape = _shape_at_ref(p, False, state[S_TE_C])
        state[S_SCALE] = (1.0 - xi) / shape if shape > 1e-12 else 0.0
    f, df = _branch_ref(p, heating, state[S_SCALE], te_trial)
    lam = p[P_LAMBDA_K]
    slope = max(1.0, 1.0 - df * (lam - (ds_dxi + ds_dt * lam) / coeff))
    dxi = (f - xi) / slope
    dxi = min(dxi, 0.0) if heating else max(dxi, 0.0)
    xi_new = min(max(xi + dxi, 0.0), 1.0)
    temp_new = t_star + lam * (xi_new - xi)
    sigma_new, _, _ = _stress_ref(p, xi_new, temp_new, attach_disp_m)

    state[S_TEMP_C] = temp_new
    state[S_XI] = xi_new
    state[S_MODE] = 1.0 if heating else -1.0
    state[S_TE_C] = temp_new - sigma_new / coeff
    state[S_STRESS_PA] = sigma_new
    state[S_TENSION_N] = sigma_new * p[P_N_WIRES] * p[P_AREA_M2]
    state[S_TMAX_C] = max(state[S_TMAX_C], temp_new)
    if temp_new > p[P_T_DAMAGE_C]:
        state[S_OVERTEMP_S] += dt_s
    state[S_TIME_S] += dt_s
    state[S_POWER_W] = joule
    state[S_CURRENT_A] = current


def run_open_loop_ref(state, p, voltage_v, steps_per_sample, attach_disp_m=0.0):
    """Reference of ``run_open_loop_kernel``: returns (tension_n, temperature_c) arrays."""
    n = len(voltage_v)
    ten, tmp = np.zeros(n), np.zeros(n)
    for k in range(n):
        ten[k], tmp[k] = state[S_TENSION_N], state[S_TEMP_C]
        for _ in range(int(steps_per_sample[k])):
            step_set_ref(state, p, float(voltage_v[k]), attach_disp_m, p[P_DT_S])
    return ten, tmp


def warmup() -> None:
    """Compile (or load from the on-disk cache) every kernel of this module once."""
    p = pack_params(PlantParams())
    s = init_state(p)
    step_set(s, p, 1.0, 0.0, p[P_DT_S])
    run_steps(s, p, 1.0, 0.0, 1)
    one = np.zeros(1)
    run_open_loop_kernel(s, p, one, np.ones(1, dtype=np.int64), 0.0, one.copy(), one.copy())
    gauge_volts(1.0, 0.0, p)
    set_stiffness_n_per_m(s, p)
