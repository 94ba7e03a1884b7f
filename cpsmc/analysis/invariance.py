"""The loop from its real start without a rank decision: the delay-free trajectory plus
the deviation that the exact invariance residuals drive.

In mode ``(.., a)`` the actuator applies ``-G_e x(k - a)`` (``e`` the compensator's
entry for the applied delay ``a``). The delay-free loop applies ``-G_0 x(k)``; call its
trajectory ``x_f(k) = A_cl^k x0`` with ``A_cl = A - B G_0`` (the simulated plant's ``A``,
``B``). With ``x = x_f + eta``,

    eta(k+1) = A eta(k) - B G_e eta(k - a) - B R_a x_f(k - a),   R_a = G_e - G_0 A_cl^a,

a jump linear system started at ``eta(0) = 0`` and driven by the known ``x_f``. The
residuals ``R_a`` are computed in exact rational arithmetic from the floating-point data
of the plant, surface and weights (Sec. III-C's invariance makes them exactly zero when
``N = M``; with ``N > M`` they are small but not zero), so no tolerance decides whether
the deviation exists. The first and second moments of ``eta`` per mode follow exact
linear recursions, and ``E|x(k)|^2 = |x_f(k)|^2 + 2 x_f(k)' E[eta(k)] + E|eta(k)|^2``.
"""

from __future__ import annotations

from fractions import Fraction
from typing import Any

import numpy as np

from ..control.compensator import Compensator
from ..control.controller import Controller
from ..errors import ProblemError
from ..model.baselines import BaselineLaw
from ..model.plant import Plant

__all__ = ["exact_cost", "exact_gain", "invariance_residuals", "start_moments"]

#: Seconds cpsmc lets the exact residuals take before it refuses them with the estimate.
EXACT_SECONDS = 120.0
# Seconds per bit operation of the exact gain's solve and of the integer powers of A_cl,
# fitted on a 2-core x86-64 machine (N = M = 12..144 and delays up to 160 of the paper's
# plant; within 1.5x of the measured times above 1 s)
_GAIN_SECONDS_PER_BIT = 7.2e-10
_POWER_SECONDS_PER_BIT = 2.1e-9


def _exact(array: Any) -> Any:
    """The float matrix as an exact rational matrix (every float is a rational)."""
    import flint

    values = np.atleast_2d(np.asarray(array, dtype=float))
    rows, columns = values.shape
    entries = []
    for value in values.flat:
        fraction = Fraction(float(value))
        entries.append(flint.fmpq(fraction.numerator, fraction.denominator))
    return flint.fmpq_mat(rows, columns, entries)


def _blocks(blocks: list[list[Any]]) -> Any:
    """A block matrix of exact matrices (rows of blocks of equal heights and widths)."""
    import flint

    heights = [row[0].nrows() for row in blocks]
    widths = [block.ncols() for block in blocks[0]]
    out = flint.fmpq_mat(sum(heights), sum(widths))
    top = 0
    for row, height in zip(blocks, heights, strict=True):
        left = 0
        for block, width in zip(row, widths, strict=True):
            for i in range(height):
                for j in range(width):
                    out[top + i, left + j] = block[i, j]
            left += width
        top += height
    return out


def _rows(matrix: Any, start: int, stop: int) -> Any:
    import flint

    out = flint.fmpq_mat(stop - start, matrix.ncols())
    for i in range(start, stop):
        for j in range(matrix.ncols()):
            out[i - start, j] = matrix[i, j]
    return out


def _quotient(numerator: int, denominator: int) -> float:
    """``numerator / denominator`` rounded once; +-inf past the float range."""
    try:
        return numerator / denominator  # CPython rounds an int quotient correctly (once)
    except OverflowError:
        return float(np.copysign(np.inf, numerator * denominator))


def exact_gain(controller: Controller) -> Any:
    """``K Phi`` of law (23) in exact rational arithmetic (an ``(M m, n)`` FLINT rational
    matrix): ``K = (Psi' Q Psi + R)^-1 Psi' Q`` with ``Psi``, ``Phi`` built as
    :class:`~cpsmc.model.prediction.PredictionModel` builds them, from the exact values
    of the model's floating-point ``A``, ``B``, ``C``, ``Q`` and ``R``.

    Parameters
    ----------
    controller : Controller
        The closed-form controller.
    """
    import flint

    law = controller.law
    if isinstance(law, BaselineLaw):  # its gain is the matrix it applies: exact as stored
        return _exact(law.state_gain)
    model = law.prediction
    A, B, C = _exact(model.plant.A), _exact(model.plant.B), _exact(model.C)
    m = C.nrows()
    N, M = model.N, model.M
    powers = [C]
    for _ in range(N):
        powers.append(powers[-1] * A)
    markov = [power * B for power in powers[:N]]
    zero = flint.fmpq_mat(m, m)
    Phi = _blocks([[power] for power in powers[1:]])
    Psi = _blocks(
        [[markov[p - j] if j <= min(p, M) else zero for j in range(1, M + 1)] for p in range(1, N + 1)]
    )
    Q, R = _exact(law.Q), _exact(law.R)
    hessian = Psi.transpose() * Q * Psi + R
    return hessian.solve(Psi.transpose() * Q * Phi)  # K Phi = H^-1 Psi' Q Phi, exactly


def invariance_residuals(
    controller: Controller, delays: list[int], plant: Plant | None = None
) -> dict[int, float]:
    """The largest ``|entry|`` of ``R_a = G_e(a) - G_0 A_cl^a`` for each applied delay
    ``a``, computed exactly and rounded once (0.0 exactly where the invariance holds).

    Parameters
    ----------
    controller : Controller
        The closed-form controller and its compensation.
    delays : list of int
        The applied delays.
    plant : Plant, optional
        The simulated plant (the model by default): ``A_cl = A - B G_0`` is its.
    """
    return {a: float(np.abs(matrix).max()) for a, matrix in _residuals(controller, delays, plant).items()}


def _residuals(controller: Controller, delays: list[int], plant: Plant | None) -> dict[int, np.ndarray]:
    import flint

    model = controller.law.prediction
    plant = model.plant if plant is None else plant
    m = model.m
    _check_cost(exact_cost(controller, delays, plant))
    gain = exact_gain(controller)
    compensator = Compensator(model.M, m, controller.compensation)
    G0 = _rows(gain, 0, m)
    # A_cl = Z / d with Z an integer matrix: its powers Z^a / d^a need no gcd per product,
    # which made the rational powers of long delays minutes slower
    Z, d = (_exact(plant.A) - _exact(plant.B) * G0).numer_denom()
    Y, e = G0.numer_denom()
    _check_cost(exact_cost(controller, delays, plant, int(d).bit_length()))  # now with the real size
    power, scale, done = None, flint.fmpz(1), 0  # Z^done (None: the identity), d^done
    out = {}
    for a in sorted(set(delays)):
        for _ in range(a - done):
            power = Z if power is None else power * Z
            scale *= d
        done = a
        X, f = _rows(gain, compensator.entry(a) * m, (compensator.entry(a) + 1) * m).numer_denom()
        driven = Y if power is None else Y * power  # G_0 A_cl^a = driven / (e d^a)
        # R_a = X / f - driven / (e d^a), each entry rounded once
        e_scale = e * scale
        denominator = int(f * e_scale)
        out[a] = np.array(
            [
                [_quotient(int(X[i, j] * e_scale - f * driven[i, j]), denominator) for j in range(X.ncols())]
                for i in range(X.nrows())
            ],
            dtype=float,
        )
    return out


def start_moments(
    loop: Any,
    controller: Controller,
    x0: np.ndarray,
    steps: int,
    plant: Plant | None = None,
    W: np.ndarray | None = None,
    weights: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, dict[int, float], np.ndarray]:
    """``E|x(k)|^2`` for ``k = 0..steps`` from ``x0`` in mode ``(0, 0, 0)``, the residual
    norm of every applied delay (see the module docstring), and the expected stage cost
    ``E[x(k)' Q_x x(k) + u(k)' R_u u(k)]`` for ``k = 0..steps - 1``.

    Parameters
    ----------
    loop : LoopModel
        The linearized loop (its modes, jump system and history).
    controller : Controller
        Its controller.
    x0 : numpy.ndarray
        ``(n,)`` start.
    steps : int
        Steps of the transient.
    plant : Plant, optional
        The simulated plant (the model by default).
    W : numpy.ndarray, optional
        ``(n, n)`` covariance of an additive white disturbance on ``x(k+1)``.
    weights : (numpy.ndarray, numpy.ndarray), optional
        ``(Q_x, R_u)``, ``(n, n)`` and ``(m, m)``: identity and zero by default.
    """
    model = controller.law.prediction
    plant = model.plant if plant is None else plant
    n, m, D = loop.n_states, model.m, loop.history
    system = loop.system
    S, d = system.modes, system.dimension
    delays = [mode[2] for mode in loop.modes]
    residuals = _residuals(controller, delays, plant)
    G0 = np.asarray(controller.law.state_gain)[:m]
    closed = plant.A - plant.B @ G0
    # x_f(k) for k = -D .. steps: zero before time 0 (the loop's history starts empty)
    free = np.zeros((steps + 1 + D, n))
    free[D] = x0
    for k in range(steps):
        free[D + k + 1] = closed @ free[D + k]
    BR = np.stack([-plant.B @ residuals[a] for a in delays])  # (S, n, n)
    any_drive = any(np.any(r) for r in residuals.values()) or W is not None
    Q_x, R_u = weights if weights is not None else (np.eye(n), np.zeros((m, m)))
    compensator = Compensator(model.M, m, controller.compensation)
    gain = np.asarray(controller.law.state_gain)
    entries = [compensator.entry(a) for a in delays]
    # u(k) = -G_e x(k - a) in mode (.., a): its weight on x(k - a), per mode
    input_weight = np.stack([gain[e * m : (e + 1) * m].T @ R_u @ gain[e * m : (e + 1) * m] for e in entries])
    blocks = [slice(a * n, (a + 1) * n) for a in delays]
    cost = np.empty(steps)
    p = np.zeros(S)
    p[loop.modes.index((0, 0, 0))] = 1.0
    mean = np.zeros((S, d))
    second = np.zeros((S, d, d))
    noise = np.zeros((n, n)) if W is None else np.asarray(W, dtype=float)
    out = np.empty(steps + 1)
    for k in range(steps + 1):
        history = free[D + k - np.arange(D + 1)].reshape(-1)  # xi_f(k) = [x_f(k); ..; x_f(k-D)]
        x_f = history[:n]
        total_mean = mean.sum(axis=0)[:n]
        total_second = second.sum(axis=0)[:n, :n]
        out[k] = float(x_f @ x_f + 2.0 * x_f @ total_mean + np.trace(total_second))
        if k == steps:
            break
        stage = float(x_f @ Q_x @ x_f + 2.0 * x_f @ Q_x @ total_mean + np.sum(Q_x * total_second))
        for j, (block, weight) in enumerate(zip(blocks, input_weight, strict=True)):
            if p[j] == 0.0 or not np.any(weight):
                continue
            z = history[block]  # x_f(k - a_j)
            stage += float(
                p[j] * z @ weight @ z
                + 2.0 * z @ weight @ mean[j, block]
                + np.sum(weight * second[j][block, block])
            )
        cost[k] = stage
        if not any_drive:  # the loop is its delay-free trajectory; only the modes' probabilities move
            p = system.propagate(p)
            continue
        # the drive of mode i at time k: beta_i = [-B R_a x_f(k - a_i); 0 ..], nonzero in x(k+1)
        # only, so its terms F m beta' + beta (F m)' + p (beta beta' + W) sit in the first n
        # rows and columns
        beta = np.einsum("sij,sj->si", BR, free[D + k - np.array(delays)])  # (S, n)
        Fm = system.apply_modes(mean)  # (S, d)
        cross = np.einsum("si,sj->sij", Fm, beta)  # (S, d, n)
        corner = p[:, None, None] * (np.einsum("si,sj->sij", beta, beta) + noise)
        second = system.step(second)
        moved = system.propagate_images(cross)
        second[:, :, :n] += moved
        second[:, :n, :] += moved.transpose(0, 2, 1)
        second[:, :n, :n] += system.propagate_images(corner)
        lifted = Fm.copy()
        lifted[:, :n] += p[:, None] * beta
        mean = system.propagate_images(lifted)
        p = system.propagate(p)
    return out, {a: float(np.abs(r).max()) for a, r in residuals.items()}, cost


def _data_bits(controller: Controller) -> int:
    """The largest bit size (numerator and denominator) of an exact entry of the model's
    ``A``, ``B``, ``C`` and weights: what every exact product starts from."""
    law = controller.law
    if isinstance(law, BaselineLaw):
        arrays = [law.state_gain]
    else:
        model = law.prediction
        arrays = [model.plant.A, model.plant.B, model.C, np.asarray(law.Q), np.asarray(law.R)]
    bits = 1
    for array in arrays:
        for value in np.unique(np.asarray(array, dtype=float)):  # weights are mostly 0 and 1
            fraction = Fraction(float(value))
            bits = max(bits, fraction.numerator.bit_length() + fraction.denominator.bit_length())
    return bits


def exact_cost(
    controller: Controller, delays: list[int], plant: Plant | None = None, power_bits: int | None = None
) -> dict[str, Any]:
    """Estimate the time and memory of :func:`invariance_residuals`, before doing it.

    The exact gain ``K Phi`` solves ``M m`` rational unknowns whose entries grow to about
    ``4 N b`` bits (``b`` the bits of the data's exact entries): about ``(M m)^3 N b`` bit
    operations. The powers ``A_cl^a`` up to the largest delay ``a`` grow by the bits of
    ``A_cl``'s denominator per power: about ``(n^3 + m n^2) b_cl a^2 / 2``.

    Parameters
    ----------
    controller : Controller
        The closed-form controller.
    delays : list of int
        The applied delays.
    plant : Plant, optional
        The simulated plant (the model by default).
    power_bits : int, optional
        The bits of ``A_cl``'s common denominator, once known (``4 N b`` before).

    Returns
    -------
    dict
        ``seconds`` and ``bytes`` (estimates), ``what`` (the part that dominates) and
        ``fix`` (what makes it smaller).
    """
    law, model = controller.law, controller.law.prediction
    n, m, N, M = (model.plant if plant is None else plant).n_states, model.m, model.N, model.M
    b = _data_bits(controller)
    if isinstance(law, BaselineLaw):  # its gain is stored: nothing to solve
        gain_seconds = gain_bytes = 0.0
    else:
        unknowns = M * m
        gain_seconds = _GAIN_SECONDS_PER_BIT * float(unknowns) ** 3 * N * b
        gain_bytes = 3.0 * (N * m) * unknowns * (4 * N * b) / 8  # Psi, Psi' Q and the solve
    largest = max(delays, default=0)
    bits = power_bits if power_bits is not None else 4 * N * b
    power_seconds = _POWER_SECONDS_PER_BIT * (n**3 + m * n * n) * float(bits) * largest**2 / 2
    power_bytes = 3.0 * n * n * bits * largest / 8  # the power, its product and the drive
    if gain_seconds >= power_seconds:
        what = f"the exact gain K Phi of N = {N}, M = {M} (about {(M * m) ** 3 * N * b:.3g} bit operations)"
        fix = "use shorter horizons N and M"
    else:
        what = f"the exact powers A_cl^a up to the largest applied delay a = {largest}"
        fix = "analyze shorter delay and dropout bounds (tau_max and rho_max of each link)"
    return {
        "seconds": gain_seconds + power_seconds,
        "bytes": max(gain_bytes, power_bytes),
        "what": what,
        "fix": fix,
    }


def _check_cost(cost: dict[str, Any]) -> None:
    from .._validation import check_memory, format_duration

    what = f"{cost['what']}, for the exact invariance residuals,"
    check_memory(cost["bytes"], what, cost["fix"], parameter="controller")
    if cost["seconds"] > EXACT_SECONDS:
        raise ProblemError(
            f"{what} would take about {format_duration(cost['seconds'])} of rational arithmetic, more "
            f"than the {EXACT_SECONDS:g} s cpsmc allows itself; {cost['fix']}",
            parameter="controller",
        )
