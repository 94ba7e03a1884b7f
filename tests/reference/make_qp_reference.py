"""Regenerate ``qp_reference.npz``: constrained PSMC problems of the paper's example and
their exact solutions from an active-set solver (quadprog, Goldfarb-Idnani).

The cost is built from the independent plain-numpy model in ``paper_model.py`` (``P =
Psi' Psi``, ``q = Psi' (Phi x - S_r)``: Q = I, R = 0, E = 0), not from cpsmc, and each
solution's KKT conditions are checked here with quadprog's own multipliers. Needs
``pip install quadprog``. Run from the repository root:

    python tests/reference/make_qp_reference.py
"""

from pathlib import Path

import numpy as np
import quadprog
from paper_model import M, Phi, Psi, m, reference, sequence, x0

INF = np.inf
rng = np.random.default_rng(2019)
cases = [  # (x, u_prev, u_min, u_max, du_min, du_max)
    (x0, [0, 0], [-40, -40], [40, 40], [-20, -20], [20, 20]),  # the issue: exact first input [20, 20]
    (x0, [0, 0], [-40, -40], [40, 40], [-INF, -INF], [INF, INF]),
    (x0, [10, -10], [-5, -60], [60, 30], [-25, -INF], [15, INF]),
    (0.5 * x0, [30, -30], [-40, -40], [40, 40], [-20, -20], [20, 20]),
    (x0, [0, 0], [-1000, -1000], [1000, 1000], [-1000, -1000], [1000, 1000]),  # nothing active
]
for _ in range(4):
    cases.append(
        (x0 * rng.uniform(-1, 1, 3), rng.uniform(-30, 30, 2), [-40, -40], [40, 40], [-20, -20], [20, 20])
    )

P = Psi.T @ Psi
D = np.eye(m * M) - np.eye(m * M, k=-m)
A = np.vstack([np.eye(m * M), D])
records = {key: [] for key in ("x", "u_prev", "u_min", "u_max", "du_min", "du_max", "U", "active")}
for x, u_prev, u_min, u_max, du_min, du_max in cases:
    x, u_prev = np.asarray(x, float), np.asarray(u_prev, float)
    q = Psi.T @ (Phi @ x - reference(x))
    lower = np.concatenate([np.tile(u_min, M), np.tile(du_min, M)]).astype(float)
    upper = np.concatenate([np.tile(u_max, M), np.tile(du_max, M)]).astype(float)
    lower[m * M : m * M + m] += u_prev
    upper[m * M : m * M + m] += u_prev
    fu, fl = np.isfinite(upper), np.isfinite(lower)
    # quadprog: min 1/2 x'Gx - a'x  s.t.  C'x >= b
    Cmat = np.vstack([-A[fu], A[fl]]).T
    b = np.concatenate([-upper[fu], lower[fl]])
    U, _, _, _, multipliers, _ = quadprog.solve_qp(P, -q, Cmat, b, 0)
    stationarity = P @ U + q - Cmat @ multipliers
    assert np.abs(stationarity).max() < 1e-9 * max(1, np.abs(q).max()), stationarity
    assert np.all(Cmat.T @ U - b >= -1e-9) and np.all(multipliers >= -1e-12)
    active = bool(np.any(np.abs(Cmat.T @ U - b) < 1e-9))
    if not active:
        np.testing.assert_allclose(U, sequence(x).reshape(-1), atol=1e-8)
    for key, value in (
        ("x", x),
        ("u_prev", u_prev),
        ("u_min", u_min),
        ("u_max", u_max),
        ("du_min", du_min),
        ("du_max", du_max),
        ("U", U.reshape(M, m)),
        ("active", active),
    ):
        records[key].append(np.asarray(value, dtype=float))

np.savez(Path(__file__).with_name("qp_reference.npz"), **{k: np.stack(v) for k, v in records.items()})
print("first constrained input at x0:", records["U"][0][0], "; active:", [bool(a) for a in records["active"]])
