"""The D2Q9 velocity set, computed once.

Numbering (0-based, as in docs/method.md section 1): c0=(0,0); c1..c4 = (1,0),(0,1),(-1,0),(0,-1);
c5..c8 = (1,1),(-1,1),(-1,-1),(1,-1). Lattice units: dx = dt = 1, c_s^2 = 1/3.

Plain Python tuples are kept next to the NumPy arrays so that kernels can unroll loops over the
nine directions with ``ti.static`` and the constants fold into the generated code.
"""

from __future__ import annotations

import numpy as np

Q = 9
CS2 = 1.0 / 3.0  # lattice speed of sound squared


def _build():
    axis = [(1, 0), (0, 1), (-1, 0), (0, -1)]
    diagonal = [(1, 1), (-1, 1), (-1, -1), (1, -1)]
    c = np.array([(0, 0)] + axis + diagonal, dtype=np.int64)
    # weights from the speed class: |c|^2 = 0, 1, 2
    weight_of_norm = {0: 4.0 / 9.0, 1: 1.0 / 9.0, 2: 1.0 / 36.0}
    w = np.array([weight_of_norm[int(cx * cx + cy * cy)] for cx, cy in c])
    opposite = np.array([int(np.flatnonzero((c == -ci).all(axis=1))[0]) for ci in c])
    return c, w, opposite


C, W, OPPOSITE = _build()
CX = tuple(int(v) for v in C[:, 0])
CY = tuple(int(v) for v in C[:, 1])
WEIGHTS = tuple(float(v) for v in W)
OPP = tuple(int(v) for v in OPPOSITE)


def equilibrium_numpy(rho: np.ndarray, ux: np.ndarray, uy: np.ndarray) -> np.ndarray:
    """Reference f_i^eq = w_i rho [1 + 3 c.u + 9/2 (c.u)^2 - 3/2 u.u], shape (9, ...): the host-side
    twin of equilibrium.equilibrium_polynomial (initial states, tests), checked against it in
    tests/test_lattice.py."""
    cu = C[:, 0].reshape((Q,) + (1,) * np.ndim(ux)) * ux + C[:, 1].reshape((Q,) + (1,) * np.ndim(uy)) * uy
    usq = ux * ux + uy * uy
    wr = W.reshape((Q,) + (1,) * np.ndim(rho))
    return wr * rho * (1.0 + 3.0 * cu + 4.5 * cu * cu - 1.5 * usq)
