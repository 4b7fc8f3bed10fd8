"""Geometry of the square film: triangle mesh, clamp (attachment) layout, P1 strain operators.

The mesh is a structured grid whose squares are split along alternating diagonals (a
checkerboard), so no diagonal direction is preferred: corner-loading tests need that. Each
clamp is a rigid strip of boundary nodes that translates with two degrees of freedom; the
set pulls it along ``normal`` (outward). Layouts:

- ``"edges"``: ``per_edge`` clamps on each edge, centred at (k + 1/2) L / per_edge, numbered
  counter-clockwise from the bottom-left: bottom edge left to right (0..4), right edge bottom
  to top (5..9), top edge right to left (10..14), left edge top to bottom (15..19), so set i's
  neighbours along the boundary are i-1 and i+1 (mod 20).
- ``"corners"``: four L-shaped corner clamps pulled along the diagonals (Wong & Pellegrino's
  wrinkling experiment), numbered counter-clockwise from the bottom-left corner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from skfem import MeshTri


@dataclass(frozen=True)
class Clamp:
    """One attachment: boundary node ids, outward pull direction and the wire's anchor point."""

    nodes: np.ndarray
    normal: np.ndarray  # unit, outward (the direction the set pulls)
    point_m: np.ndarray  # where the set's force acts (clamp centre), for moments


def structured_mesh(side_m: float, n_div: int) -> MeshTri:
    """A square ``[-L/2, L/2]^2`` with ``n_div`` x ``n_div`` cells, alternating diagonals."""
    if n_div < 2:
        raise ValueError(f"mesh n_div must be >= 2, got {n_div}")
    xs = np.linspace(-side_m / 2, side_m / 2, n_div + 1)
    xx, yy = np.meshgrid(xs, xs, indexing="xy")
    p = np.vstack([xx.ravel(), yy.ravel()])
    i, j = np.meshgrid(np.arange(n_div), np.arange(n_div), indexing="xy")
    i, j = i.ravel(), j.ravel()
    n00 = j * (n_div + 1) + i
    n10 = n00 + 1
    n01 = n00 + n_div + 1
    n11 = n01 + 1
    even = (i + j) % 2 == 0
    # even cells: diagonal n00-n11; odd cells: diagonal n10-n01 (counter-clockwise triangles)
    t1 = np.where(even, np.vstack([n00, n10, n11]), np.vstack([n00, n10, n01]))
    t2 = np.where(even, np.vstack([n00, n11, n01]), np.vstack([n10, n11, n01]))
    t = np.hstack([t1, t2])
    return MeshTri(p, t)


def clamp_layout(
    p: np.ndarray, side_m: float, layout: str, per_edge: int, clamp_width_m: float
) -> list[Clamp]:
    """Clamps for ``layout`` on node coordinates ``p`` (2, n)."""
    h = side_m / 2
    tol = 1e-9 * side_m
    x, y = p
    clamps: list[Clamp] = []
    if layout == "edges":
        s = -h + (np.arange(per_edge) + 0.5) * side_m / per_edge
        half = clamp_width_m / 2 + tol
        edges = [  # (on-edge mask, coordinate along, outward normal, point builder), CCW order
            (np.abs(y + h) < tol, x, (0.0, -1.0), lambda c: (c, -h), s),
            (np.abs(x - h) < tol, y, (1.0, 0.0), lambda c: (h, c), s),
            (np.abs(y - h) < tol, x, (0.0, 1.0), lambda c: (c, h), s[::-1]),
            (np.abs(x + h) < tol, y, (-1.0, 0.0), lambda c: (-h, c), s[::-1]),
        ]
        for on, along, nrm, point, centres in edges:
            for c in centres:
                nodes = np.flatnonzero(on & (np.abs(along - c) <= half))
                if len(nodes) < 2:
                    raise ValueError(
                        f"clamp of width {clamp_width_m} m at {c:+.3f} m covers {len(nodes)} "
                        "mesh nodes; refine the mesh or widen the clamps"
                    )
                clamps.append(Clamp(nodes, np.array(nrm), np.array(point(c), dtype=float)))
    elif layout == "corners":
        for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            cx, cy = sx * h, sy * h
            on_x = (np.abs(x - cx) < tol) & (np.abs(y - cy) <= clamp_width_m + tol)
            on_y = (np.abs(y - cy) < tol) & (np.abs(x - cx) <= clamp_width_m + tol)
            nodes = np.flatnonzero(on_x | on_y)
            if len(nodes) < 3:
                raise ValueError("corner clamp covers too few nodes; refine the mesh")
            nrm = np.array([sx, sy], dtype=float) / np.sqrt(2.0)
            clamps.append(Clamp(nodes, nrm, np.array([cx, cy])))
    else:
        raise ValueError(f"unknown attachment layout {layout!r}: use 'edges' or 'corners'")
    used = np.concatenate([c.nodes for c in clamps])
    if len(np.unique(used)) != len(used):
        raise ValueError("clamps overlap; make them narrower")
    return clamps


def p1_strain_operators(p: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Element areas (m^2) and strain-displacement matrices B (n_el, 3, 6) for P1 triangles.

    Element DOFs are ordered ``[u0x, u0y, u1x, u1y, u2x, u2y]`` as in scikit-fem's
    ``ElementVector(ElementTriP1())``; strains are ``[exx, eyy, gxy]``.
    """
    x = p[0][t]  # (3, n_el)
    y = p[1][t]
    two_a = (x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0])
    if np.any(np.abs(two_a) <= 1e-14 * np.abs(two_a).max()):
        raise ValueError("mesh has degenerate triangles")
    b = np.stack([y[1] - y[2], y[2] - y[0], y[0] - y[1]]) / two_a  # d N_k / dx
    c = np.stack([x[2] - x[1], x[0] - x[2], x[1] - x[0]]) / two_a  # d N_k / dy
    n_el = t.shape[1]
    bm = np.zeros((n_el, 3, 6))
    for k in range(3):
        bm[:, 0, 2 * k] = b[k]
        bm[:, 1, 2 * k + 1] = c[k]
        bm[:, 2, 2 * k] = c[k]
        bm[:, 2, 2 * k + 1] = b[k]
    return 0.5 * np.abs(two_a), bm  # gradients hold for either orientation
