"""The paper's example written from its equations in plain numpy, without cpsmc.

Shared by the scripts that regenerate the stored reference values, so that those values
check cpsmc against a second, independent derivation.
"""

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
        Psi[(p - 1) * m : p * m, (j - 1) * m : j * m] = C @ np.linalg.matrix_power(A, p - j) @ B


def chattering_free(s):
    """(12)-(14), written per component."""
    if max(abs(v) for v in s) > eta:
        return np.array([(1 - q * T) * v - eps * T * np.sign(v) for v in s])
    return np.array([-eps * T * v * v / eta * np.sign(v) for v in s])


def reference(x):
    """S_r(k+1) of (15), stacked."""
    s = C @ x
    out = []
    for _ in range(N):
        s = chattering_free(s)
        out.append(s)
    return np.concatenate(out)


def sequence(x):
    """(23) with Q = I, R = 0, E = 0 (perfect model), solved by least squares."""
    U, *_ = np.linalg.lstsq(Psi, -(Phi @ x - reference(x)), rcond=None)
    return U.reshape(M, m)
