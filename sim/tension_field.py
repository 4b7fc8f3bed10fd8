"""Tension-field constitutive law of a thin film: taut / wrinkled / slack, as a smooth energy.

Instead of switching element stiffnesses between passes (which never settled in a prototype:
1-10 % of the elements flipped every pass), the film uses Pipkin's *relaxed* strain energy
of an isotropic linear-elastic membrane. It is convex and continuously differentiable in the
strain, so the film's total potential energy has one minimum, the stress is a continuous
function of the strain, and Newton's method with a line search on the energy converges
(locally quadratically, with the exact tangent below). With principal strains e1 >= e2:

- taut     (minor principal stress sigma2 = E/(1-nu^2) (e2 + nu e1) > 0): plane-stress Hooke,
- wrinkled (e1 > 0, sigma2 <= 0): uniaxial tension E e1 along the major principal direction,
- slack    (e1 <= 0): no stress.

A small fraction ``eta`` of the taut energy is kept everywhere (``W = (1-eta) W_relaxed +
eta W_taut``) so wrinkled and slack regions keep a near-zero stiffness and the tangent stays
non-singular. Strains are Voigt vectors ``[exx, eyy, gxy]`` (engineering shear); stresses
``[sxx, syy, txy]``. Everything is vectorised over elements (arrays of shape ``(n, 3)``).
"""

from __future__ import annotations

import numpy as np

TAUT, WRINKLED, SLACK = 0, 1, 2
STATE_NAMES = ("taut", "wrinkled", "slack")


def plane_stress_d(e_pa: float, nu: float) -> np.ndarray:
    """The 3x3 plane-stress stiffness (Pa) in Voigt notation with engineering shear."""
    c = e_pa / (1.0 - nu * nu)
    return np.array([[c, c * nu, 0.0], [c * nu, c, 0.0], [0.0, 0.0, c * (1.0 - nu) / 2.0]])


def principal(v: np.ndarray, shear_factor: float = 0.5) -> tuple[np.ndarray, ...]:
    """Principal values and direction of Voigt tensors ``v`` (n, 3).

    ``shear_factor`` converts the third component to the tensor off-diagonal (0.5 for
    engineering strain, 1.0 for stress). Returns ``(major, minor, angle_rad)`` where the major
    direction is ``(cos angle, sin angle)``.
    """
    p = 0.5 * (v[:, 0] - v[:, 1])
    q = shear_factor * v[:, 2]
    m = 0.5 * (v[:, 0] + v[:, 1])
    r = np.hypot(p, q)
    return m + r, m - r, 0.5 * np.arctan2(q, p)


def classify(eps: np.ndarray, nu: float) -> np.ndarray:
    """Element states (TAUT/WRINKLED/SLACK) from mechanical strains (n, 3), by the criterion."""
    e1, e2, _ = principal(eps)
    state = np.full(len(eps), WRINKLED, dtype=np.int8)
    state[e2 + nu * e1 > 0.0] = TAUT
    state[e1 <= 0.0] = SLACK
    return state


def taut_minor_stress(eps: np.ndarray, e_pa: float, nu: float) -> np.ndarray:
    """Minor principal stress (Pa) the film would carry if it could not wrinkle (Hooke's law)."""
    e1, e2, _ = principal(eps)
    return e_pa / (1.0 - nu * nu) * (e2 + nu * e1)


def energy_density(eps: np.ndarray, e_pa: float, nu: float, eta: float) -> np.ndarray:
    """Regularised relaxed strain energy per unit volume (J/m^3) of each element."""
    d = plane_stress_d(e_pa, nu)
    w_taut = 0.5 * np.einsum("ni,ij,nj->n", eps, d, eps)
    e1, e2, _ = principal(eps)
    w = np.where(e2 + nu * e1 > 0.0, w_taut, np.where(e1 > 0.0, 0.5 * e_pa * e1 * e1, 0.0))
    return (1.0 - eta) * w + eta * w_taut


def stress_tangent(
    eps: np.ndarray, e_pa: float, nu: float, eta: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stress (n, 3), consistent tangent (n, 3, 3) and state (n,) for strains ``eps`` (n, 3).

    The wrinkled tangent is the exact Hessian of ``E e1^2 / 2``: the uniaxial term along the
    major direction plus the (positive) term from the rotation of that direction.
    """
    n = len(eps)
    d = plane_stress_d(e_pa, nu)
    state = classify(eps, nu)
    sig_taut = eps @ d
    sig = np.zeros((n, 3))
    tan = np.zeros((n, 3, 3))

    t = state == TAUT
    sig[t] = sig_taut[t]
    tan[t] = d

    w = state == WRINKLED
    if np.any(w):
        ew = eps[w]
        p = 0.5 * (ew[:, 0] - ew[:, 1])
        q = 0.5 * ew[:, 2]
        r = np.hypot(p, q)
        e1 = 0.5 * (ew[:, 0] + ew[:, 1]) + r
        rs = np.where(r > 0.0, r, 1.0)
        c2, s2 = p / rs, q / rs  # cos, sin of twice the major angle
        # g = d e1 / d eps (Voigt): (nx^2, ny^2, nx ny)
        g = np.stack([0.5 * (1 + c2), 0.5 * (1 - c2), 0.5 * s2], axis=1)
        v = np.stack([0.5 * s2, -0.5 * s2, -0.5 * c2], axis=1)
        sig[w] = e_pa * e1[:, None] * g
        tan[w] = e_pa * (
            g[:, :, None] * g[:, None, :] + (e1 / rs)[:, None, None] * v[:, :, None] * v[:, None, :]
        )
    # slack: zero stress and stiffness (left as zeros)
    sig = (1.0 - eta) * sig + eta * sig_taut
    tan = (1.0 - eta) * tan + eta * d
    return sig, tan, state
