"""Regenerate ``paper_reference.npz``: an independent implementation of the paper's example.

Plain numpy, written from the paper's equations (16)-(27) without importing cpsmc, so
that the stored values check cpsmc against a second derivation. Run from the repository
root:

    python tests/reference/make_paper_reference.py
"""

from pathlib import Path

import numpy as np

A = np.array([[-0.8641, 0.1491, -0.01559], [-0.0073, 0.9445, -0.00532], [0.4759, -0.08775, 0.5990]])
B = np.array([[0.01935, 0.00468], [0.01731, 0.01059], [0.1853, -0.0959]])
C = np.array([[0.5028, 1.0, 0.0], [24.5525, 0.0, 1.0]])
x0 = np.array([1.2, 0.6, -0.8])
T, q, eps, N, M = 0.01, 8.0, 0.5, 12, 9
n, m = B.shape
eta = eps * T / (1 - q * T)

# (17): Phi = [CA; CA^2; ..; CA^N], Psi block (p, j) = C A^(p-j) B for j <= p
Phi = np.vstack([C @ np.linalg.matrix_power(A, p) for p in range(1, N + 1)])
Psi = np.zeros((m * N, m * M))
for p in range(1, N + 1):
    for j in range(1, min(p, M) + 1):
        Psi[(p - 1) * m:p * m, (j - 1) * m:j * m] = C @ np.linalg.matrix_power(A, p - j) @ B


def chattering_free(s):
    """(12)-(14), written per component."""
    if max(abs(v) for v in s) > eta:
        return np.array([(1 - q * T) * v - eps * T * np.sign(v) for v in s])
    return np.array([-eps * T * v * v / eta * np.sign(v) for v in s])


def sequence(x):
    """(23) with Q = I, R = 0, E = 0 (perfect model), solved by least squares."""
    s = C @ x
    refs = []
    for _ in range(N):
        s = chattering_free(s)
        refs.append(s)
    Sr = np.concatenate(refs)
    U, *_ = np.linalg.lstsq(Psi, -(Phi @ x - Sr), rcond=None)
    return U.reshape(M, m)


# a fixed admissible lumped delay trace (d(k) <= k, grows by at most 1)
delays = np.array([0, 1, 2, 0, 1, 1, 2, 3, 4, 0, 0, 1, 2, 3, 4, 5, 6, 0, 1, 0,
                   1, 2, 3, 1, 2, 3, 4, 5, 6, 7, 8, 0, 1, 2, 0, 0, 1, 0, 1, 2])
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
np.savez(Path(__file__).with_name("paper_reference.npz"), Phi=Phi, Psi=Psi, eta=eta,
         first_sequences=first_sequences, delays=delays, x=x, u=u)
print("first input at x0:", first_sequences[0, 0])
