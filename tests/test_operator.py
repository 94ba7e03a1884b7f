"""The second-moment operator itself, against its dense matrix built independently.

``L(X)_j = sum_i P[i, j] F_i X_i F_i'`` is, on row-major ``vec``, the matrix with blocks
``P[i, j] (F_i kron F_i)``: built here with ``np.kron`` from the mode matrices alone, it
checks the batched and delay-line steps on non-symmetric moments, the adjoint, the
prefix restriction, the exact lumping, and every spectral-radius method, on loops with
and without error feedback, inside the boundary layer and in the reaching phase.
"""

import numpy as np
import pytest

import cpsmc
from cpsmc.analysis import MarkovJumpSystem
from cpsmc.analysis.feedback import feedback_loop
from cpsmc.analysis.loop import linearized_loop
from cpsmc.analysis.lumping import lump
from cpsmc.analysis.mjls import DelayLine
from cpsmc.analysis.study import mismatched_plant

T = 0.01
PLANT = cpsmc.Plant.from_continuous([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], T)
CHAIN = [[0.7, 0.3, 0.0], [0.6, 0.3, 0.1], [0.8, 0.2, 0.0]]  # tau_max = rho_max = 1
SHORT = [[0.7, 0.3], [0.6, 0.4]]  # tau_max = 1, no dropout


def _law(N, M, H=0.0):
    return cpsmc.PSMCLaw(
        cpsmc.PredictionModel(cpsmc.design_surface(PLANT, [0.9]), N, M),
        cpsmc.make_reaching_law("chattering-free", 8.0, 0.5, T),
        H=H,
    )


def _plain(compose, phase, kind="psmc", lumped=True):
    network = cpsmc.Network(cpsmc.DelayChain(1, 1, CHAIN), cpsmc.DelayChain(1, 1, CHAIN), compose)
    return linearized_loop(cpsmc.Controller(_law(3, 2), kind), network, phase=phase, lumped=lumped).system


def _feedback(phase, sc=((1.0,),), N=2, M=2, lumped=True):
    network = cpsmc.Network(
        cpsmc.DelayChain(1, 0, SHORT), cpsmc.DelayChain(len(sc) - 1, 0, [list(r) for r in sc]), "timestamp"
    )
    controller = cpsmc.Controller(_law(N, M, H=1.0))
    return feedback_loop(controller, network, mismatched_plant(PLANT, 0.05), phase, lumped=lumped).system


def dense_operator(system):
    """The operator's matrix from the mode matrices and the transition matrix alone."""
    F = [np.asarray(f) for f in system.F]
    P = system.P.toarray() if hasattr(system.P, "toarray") else np.asarray(system.P)
    S, d = len(F), F[0].shape[0]
    matrix = np.zeros((S * d * d, S * d * d))
    for i in range(S):
        block = np.kron(F[i], F[i])
        for j in np.flatnonzero(P[i]):
            matrix[j * d * d : (j + 1) * d * d, i * d * d : (i + 1) * d * d] += P[i, j] * block
    return matrix


LOOPS = {
    "layer, sum": lambda **kw: _plain("sum", "layer", **kw),
    "reaching, sum": lambda **kw: _plain("sum", "reaching", **kw),
    "hold, timestamp": lambda **kw: _plain("timestamp", "layer", kind="hold", **kw),
    "reaching, timestamp": lambda **kw: _plain("timestamp", "reaching", **kw),
    "error feedback, layer": lambda **kw: _feedback("layer", **kw),
    "error feedback, reaching": lambda **kw: _feedback("reaching", **kw),
    "error feedback, two lossy links": lambda **kw: _feedback(
        "layer", sc=((0.8, 0.2), (0.5, 0.5)), N=1, M=1, **kw
    ),
}


@pytest.mark.parametrize("name", list(LOOPS))
def test_the_step_equals_the_dense_map_on_non_symmetric_moments(name):
    system = LOOPS[name](lumped=False)
    S, d = system.modes, system.dimension
    X = np.random.default_rng(1).standard_normal((S, d, d))  # not symmetric
    expected = (dense_operator(system) @ X.reshape(-1)).reshape(S, d, d)
    scale = np.abs(expected).max()
    np.testing.assert_allclose(system.step(X), expected, rtol=0, atol=1e-12 * scale)
    # the same matrices given in full, without the delay-line shortcut
    dense = MarkovJumpSystem([np.array(f) for f in system.F], system.P)
    np.testing.assert_allclose(dense.step(X), expected, rtol=0, atol=1e-12 * scale)
    # the adjoint: sum_i tr(P_i L(X)_i) = sum_i tr(L*(P)_i X_i)
    Pm = np.random.default_rng(2).standard_normal((S, d, d))
    assert np.sum(Pm * system.step(X)) == pytest.approx(np.sum(system.adjoint_step(Pm) * X), rel=1e-12)


@pytest.mark.parametrize("name", list(LOOPS))
def test_the_prefix_restriction_is_exact_on_what_it_keeps(name):
    system = LOOPS[name](lumped=False)
    prefix = system.prefix_operator()
    X = np.random.default_rng(3).standard_normal((system.modes, system.dimension, system.dimension))
    kept = prefix.restrict(X)
    full = system.step(prefix.expand(kept))
    np.testing.assert_allclose(
        prefix.step(kept), prefix.restrict(full), rtol=0, atol=1e-12 * np.abs(full).max()
    )
    # every mode keeps its x(k) and the columns its matrix reads
    assert np.all(prefix.sizes >= 2) and np.all(prefix.sizes <= system.dimension)


@pytest.mark.parametrize("name", list(LOOPS))
@pytest.mark.slow
def test_every_radius_equals_the_dense_eigendecomposition_of_the_full_operator(name):
    full = LOOPS[name](lumped=False)
    expected = float(np.max(np.abs(np.linalg.eigvals(dense_operator(full)))))
    lumped = LOOPS[name]()
    assert lumped.modes <= full.modes
    for system in (full, lumped):
        assert system.spectral_radius() == pytest.approx(expected, rel=1e-9)
        for method in ("dense", "arnoldi", "power"):
            found = system.radius(tol=1e-12, method=method)
            assert found.method == method and found.converged
            assert found.value == pytest.approx(expected, rel=1e-8), (method, found)
        assert system.radius(method="power", tol=1e-12).residual < 1e-4


@pytest.mark.slow
def test_the_double_integrators_reaching_phase_radius():
    """`cpsmc init --plant double-integrator` (pole 0.9, N = 12, M = 9, q = 8, the paper's
    channels): the reaching phase's radius is 0.843467; the step that transposed the
    delay line's lower-left block reported 0.924446 from a non-symmetric start."""
    scenario = cpsmc.load_scenario(cpsmc.paper_scenario_path()).with_overrides(H=0.0)
    data = scenario.to_dict()
    data["plant"] = {"A": [[1.0, 0.01], [0.0, 1.0]], "B": [[5e-05], [0.01]], "x0": [1.0, 0.0], "T": 0.01}
    data["surface"] = {"poles": [0.9]}
    from cpsmc.io.scenario import parse_scenario

    di = parse_scenario(data)
    reaching = linearized_loop(di.controller(), di.network, phase="reaching").system
    assert reaching.spectral_radius() == pytest.approx(0.843467, abs=1e-6)
    assert reaching.radius(method="power", tol=1e-12).value == pytest.approx(0.843467, abs=1e-6)


@pytest.mark.parametrize("name", list(LOOPS))
def test_the_lumped_loop_has_the_full_loops_moments(name):
    full, lumped = LOOPS[name](lumped=False), LOOPS[name]()
    d = full.dimension
    start = np.zeros((full.modes, d, d))
    start[0, :2, :2] = [[1.0, 0.3], [0.3, 0.5]]
    kept = np.zeros((lumped.modes, d, d))
    kept[0] = start[0]
    ours, theirs = lumped.second_moments(kept, 25), full.second_moments(start, 25)
    np.testing.assert_allclose(ours, theirs, rtol=1e-13, atol=1e-15 * np.abs(theirs).max())


def test_lumping_merges_only_what_is_exactly_lumpable():
    # modes 1 and 2 have the same key and move alike: merged; mode 3 moves otherwise
    transitions = [(0, 1, 0.5), (0, 2, 0.5), (1, 0, 1.0), (2, 0, 1.0), (3, 0, 0.5), (3, 3, 0.5)]
    grouping = lump(["a", "b", "b", "b"], transitions, 4)
    assert grouping.count == 3 and list(grouping.classes) == [0, 1, 1, 2]
    np.testing.assert_array_equal(grouping.P, [[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.5, 0.0, 0.5]])
    # a mode whose probability into a class differs in the last bit stays apart
    tiny = [
        (0, 1, 0.5),
        (0, 2, 0.5),
        (1, 0, 1.0),
        (2, 0, np.nextafter(1.0, 0.0)),
        (2, 1, 1.0 - np.nextafter(1.0, 0.0)),
    ]
    assert lump(["a", "b", "b"], tiny, 3).count == 3


@pytest.mark.slow
def test_the_papers_loop_with_error_feedback_lumps_to_4303_modes():
    scenario = cpsmc.load_scenario(cpsmc.paper_scenario_path())
    network = cpsmc.Network(scenario.network.ca, scenario.network.sc, "timestamp")
    loop = feedback_loop(scenario.controller(), network, mismatched_plant(scenario.plant, 0.05))
    assert loop.reachable_modes == 8268 and loop.system.modes == 4303
    plain = linearized_loop(scenario.with_overrides(H=0.0).controller(), network)
    assert plain.reachable_modes == 636 and plain.system.modes == 210


def test_a_delay_line_is_checked():
    with pytest.raises(cpsmc.ProblemError, match="must be \\(S, r, d\\) with 0 < r < d"):
        DelayLine(np.zeros((2, 3, 3)))
    with pytest.raises(cpsmc.ProblemError, match="the rows of every F from 1 on must be"):
        MarkovJumpSystem([np.eye(2)], [[1.0]], shift=1)


@pytest.mark.parametrize("method", ["arnoldi", "power"])
def test_the_memory_estimate_covers_what_the_radius_allocates(method):
    """numpy's allocations are traced by tracemalloc: the peak of a radius's computation is
    within its estimate (and the estimate is not wildly above it)."""
    import tracemalloc

    system = _feedback("layer", sc=((0.8, 0.2), (0.5, 0.5)), N=4, M=3)
    estimate = system.radius_memory(method)
    system.prefix_operator()  # built once, outside the measurement
    tracemalloc.start()
    try:
        system.radius(tol=1e-10, method=method)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak <= estimate and peak >= estimate / 8, (peak, estimate)


def test_the_analysis_says_how_each_number_was_computed():
    scenario = cpsmc.load_scenario(cpsmc.paper_scenario_path())
    result = cpsmc.analysis.analyze(scenario.controller(), scenario.network, scenario.x0, 5)
    data = result.to_dict()
    assert data["modes"] == 50 and data["lumped_modes"] == 50
    for phase in ("layer", "reaching", "reachable"):
        method = data["methods"][phase]
        assert method["method"] in ("dense", "arnoldi", "power") and method["converged"]
        assert method["residual"] < 1e-8 and method["value"] == pytest.approx(
            data["spectral_radius"] if phase != "reaching" else data["reaching_phase"]["spectral_radius"]
        )
    assert "lumped modes" in data["methods"]["moments"]
