"""The constrained PSMC problems with state, output and linear bounds, hard and soft,
built here independently of cpsmc's assembly: the prediction by simulating the model
input by input, the rows by their definitions, the soft QP with the cost ``J + l1 sum(e)
+ l2 e'e`` unhalved. Solved by :mod:`active_set`."""

from __future__ import annotations

import numpy as np

from . import active_set


def state_prediction(A, B, N, M):
    """``X = Phi x + Psi U`` by simulation: ``Phi`` from ``x(0) = e_i``, ``Psi`` from
    impulses ``U = e_l`` (inputs beyond the horizon zero)."""
    n, m = B.shape
    Phi = np.zeros((n * N, n))
    Psi = np.zeros((n * N, m * M))
    for i in range(n):
        x = np.eye(n)[i]
        for j in range(N):
            x = A @ x
            Phi[j * n : (j + 1) * n, i] = x
    for column in range(m * M):
        U = np.zeros((M, m))
        U.reshape(-1)[column] = 1.0
        x = np.zeros(n)
        for j in range(N):
            x = A @ x + B @ (U[j] if j < M else np.zeros(m))
            Psi[j * n : (j + 1) * n, column] = x
    return Phi, Psi


def rows(problem, Phi, Psi, x, n, N, m, M):
    """``(G, lower, upper, soft)`` of every bound of ``problem`` at state ``x``."""
    out = []
    for kind, data in problem["bounds"]:
        if kind == "state":
            C = np.eye(n)
            lo, hi = np.broadcast_to(data["lower"], (n,)), np.broadcast_to(data["upper"], (n,))
        elif kind == "output":
            C = np.asarray(data["C"], dtype=float)
            lo, hi = np.asarray(data["lower"], dtype=float), np.asarray(data["upper"], dtype=float)
        else:  # linear: G_x X + G_u U <= h + F x
            G = data["G_x"] @ Psi + data["G_u"]
            out.append(
                (
                    G,
                    np.full(G.shape[0], -np.inf),
                    data["h"] + (data["F"] - data["G_x"] @ Phi) @ x,
                    data["soft"],
                )
            )
            continue
        G, lower, upper = [], [], []
        for j in range(N):
            for i in range(C.shape[0]):
                if np.isfinite(lo[i]) or np.isfinite(hi[i]):
                    G.append(C[i] @ Psi[j * n : (j + 1) * n])
                    predicted_free = C[i] @ Phi[j * n : (j + 1) * n] @ x
                    lower.append(lo[i] - predicted_free)
                    upper.append(hi[i] - predicted_free)
        out.append((np.array(G), np.array(lower), np.array(upper), data["soft"]))
    return out


def solve(problem, hessian, U_cf, x, u_prev, A_model, B_model, N, M):
    """The optimal sequence ``U`` (``(M, m)``) and slacks of one problem."""
    n, m = B_model.shape
    Phi, Psi = state_prediction(A_model, B_model, N, M)
    n_u = m * M
    blocks = rows(problem, Phi, Psi, x, n, N, m, M)
    n_soft = sum(G.shape[0] for G, _, _, soft in blocks if soft)
    n_z = n_u + n_soft
    l1, l2 = problem.get("soft_l1", 0.0), problem.get("soft_l2", 0.0)
    # J = (U - U_cf)' H (U - U_cf) + const, so the unhalved cost has P = 2 H, q = -2 H U_cf
    P = np.zeros((n_z, n_z))
    P[:n_u, :n_u] = 2 * hessian
    P[n_u:, n_u:] = 2 * l2 * np.eye(n_soft)
    q = np.concatenate([-2 * hessian @ U_cf.reshape(-1), np.full(n_soft, l1)])
    A_rows, lower, upper = [], [], []
    u_min, u_max, du_min, du_max = (np.tile(problem[k], M) for k in ("u_min", "u_max", "du_min", "du_max"))
    A_rows.append(np.hstack([np.eye(n_u), np.zeros((n_u, n_soft))]))
    lower.append(u_min)
    upper.append(u_max)
    D = np.eye(n_u) - np.eye(n_u, k=-m)
    anchor = np.concatenate([u_prev, np.zeros(n_u - m)])
    A_rows.append(np.hstack([D, np.zeros((n_u, n_soft))]))
    lower.append(du_min + anchor)
    upper.append(du_max + anchor)
    A_rows.append(np.hstack([np.zeros((n_soft, n_u)), np.eye(n_soft)]))
    lower.append(np.zeros(n_soft))
    upper.append(np.full(n_soft, np.inf))
    offset = 0
    for G, lo, hi, soft in blocks:
        r = G.shape[0]
        if not soft:
            A_rows.append(np.hstack([G, np.zeros((r, n_soft))]))
            lower.append(lo)
            upper.append(hi)
            continue
        E = np.zeros((r, n_soft))
        E[:, offset : offset + r] = np.eye(r)
        A_rows += [np.hstack([G, -E]), np.hstack([G, E])]
        lower += [np.full(r, -np.inf), lo]
        upper += [hi, np.full(r, np.inf)]
        offset += r
    z, _ = active_set.solve(P, q, np.vstack(A_rows), np.concatenate(lower), np.concatenate(upper))
    return z[:n_u].reshape(M, m), z[n_u:]
