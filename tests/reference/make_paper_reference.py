"""Regenerate ``paper_reference.npz``: Phi, Psi, eta, first sequences, a short closed loop.

Uses the independent plain-numpy model in ``paper_model.py``. Run from the repository
root:

    python tests/reference/make_paper_reference.py
"""

from pathlib import Path

import numpy as np
from paper_model import A, B, M, Phi, Psi, eta, m, n, sequence, x0

# a fixed admissible lumped delay trace (d(k) <= k, grows by at most 1)
delays = np.array(
    [
        0,
        1,
        2,
        0,
        1,
        1,
        2,
        3,
        4,
        0,
        0,
        1,
        2,
        3,
        4,
        5,
        6,
        0,
        1,
        0,
        1,
        2,
        3,
        1,
        2,
        3,
        4,
        5,
        6,
        7,
        8,
        0,
        1,
        2,
        0,
        0,
        1,
        0,
        1,
        2,
    ]
)
assert delays.max() <= M - 1
steps = delays.size
x = np.zeros((steps + 1, n))
u = np.zeros((steps, m))
x[0] = x0
sequences = {}
for k in range(steps):
    stamp = k - delays[k]
    if stamp not in sequences:
        sequences[stamp] = sequence(x[stamp])
    u[k] = sequences[stamp][delays[k]]  # compensator (25): entry d(k) of Ubar(k - d(k))
    x[k + 1] = A @ x[k] + B @ u[k]

first_sequences = np.stack([sequence(x[k]) for k in range(3)])
np.savez(
    Path(__file__).with_name("paper_reference.npz"),
    Phi=Phi,
    Psi=Psi,
    eta=eta,
    first_sequences=first_sequences,
    delays=delays,
    x=x,
    u=u,
)
print("first input at x0:", first_sequences[0, 0])
