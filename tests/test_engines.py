"""One meaning of the loop: a reaching law a user defines on the public base class runs
identically in every engine, or that engine refuses it naming what it lacks.

The engines are the step loop (:func:`cpsmc.simulate`), the batched numpy engine, the
compiled engine (generated C), and the linearized analysis. The real loop's nodes run
the same :meth:`PSMCLaw.sequence` as the step loop, on scenario files, whose reaching
laws are the built-in ones.
"""

import shutil
from dataclasses import dataclass

import numpy as np
import pytest

from cpsmc import Controller, PredictionModel, ProblemError, PSMCLaw, ReachingLaw, simulate
from cpsmc.analysis import analyze
from cpsmc.model.reaching import ChatteringFreeReachingLaw, ReachingRecursion
from cpsmc.sim import simulate_batch

from .conftest import X0

SEEDS = [3, 4, 5, 6]
needs_compiler = pytest.mark.skipif(
    shutil.which("cc") is None and shutil.which("gcc") is None, reason="no C compiler"
)


@pytest.fixture(autouse=True)
def private_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CPSMC_CACHE", str(tmp_path_factory.getbasetemp() / "cpsmc-cache"))


@dataclass(frozen=True)
class SoftenedLaw(ReachingLaw):
    """The chattering-free law with half its inner gain: only step() is defined."""

    def step(self, s):
        s = np.asarray(s, dtype=float)
        eta = self.eta
        if np.max(np.abs(s)) > eta:
            return self.decay * s - self.eps * self.T * np.sign(s)
        return -0.5 * (self.eps * self.T / eta) * np.abs(s) * s


@dataclass(frozen=True)
class DescribedSoftenedLaw(SoftenedLaw):
    """The same law, described as a recursion: the C generator and the analysis read it."""

    def recursion(self):
        return ReachingRecursion(
            self.decay, self.eps * self.T, self.eta, -0.5 * (self.eps * self.T / self.eta)
        )


@dataclass(frozen=True)
class WrongDescription(SoftenedLaw):
    """A recursion that does not say what step() does."""

    def recursion(self):
        return ChatteringFreeReachingLaw(self.q, self.eps, self.T).recursion()


@dataclass(frozen=True)
class NoStep(ReachingLaw):
    """Neither step() nor recursion()."""


def controller(surface, network, reaching_class, compensation="psmc"):
    law = PSMCLaw(PredictionModel(surface, 12, 9), reaching_class(8.0, 0.5, 0.01))
    return Controller(law, compensation, reaching_class.__name__)


@pytest.mark.parametrize("reaching_class", [SoftenedLaw, DescribedSoftenedLaw])
@pytest.mark.parametrize("compensation", ["psmc", "hold"])
def test_a_users_law_gives_the_same_loop_in_the_step_loop_and_the_batched_engine(
    surface, network, reaching_class, compensation
):
    ctrl = controller(surface, network, reaching_class, compensation)
    batch = simulate_batch(ctrl, X0, seeds=SEEDS, network=network, steps=200)
    for r, seed in enumerate(SEEDS):
        run = simulate(ctrl, X0, network=network, steps=200, rng=seed)
        np.testing.assert_allclose(batch.x[r], run.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.u[r], run.u, rtol=0, atol=1e-12)
    # the law is really another one: it changes the inputs inside the band
    reference = simulate(
        Controller(
            PSMCLaw(PredictionModel(surface, 12, 9), ChatteringFreeReachingLaw(8.0, 0.5, 0.01)), compensation
        ),
        X0,
        network=network,
        steps=200,
        rng=SEEDS[0],
    )
    run = simulate(ctrl, X0, network=network, steps=200, rng=SEEDS[0])
    assert np.max(np.abs(run.u - reference.u)) > 1e-6


@needs_compiler
def test_a_described_law_runs_in_generated_c_as_in_numpy(surface, network):
    ctrl = controller(surface, network, DescribedSoftenedLaw)
    numpy_engine = simulate_batch(ctrl, X0, seeds=SEEDS, network=network, steps=200)
    compiled = simulate_batch(ctrl, X0, seeds=SEEDS, network=network, steps=200, engine="c")
    scale = np.max(np.abs(numpy_engine.u))
    np.testing.assert_allclose(compiled.u, numpy_engine.u, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(
        compiled.x, numpy_engine.x, rtol=0, atol=1e-12 * np.max(np.abs(numpy_engine.x))
    )


def test_an_undescribed_law_is_refused_by_the_compiled_engine_and_the_analysis(surface, network):
    ctrl = controller(surface, network, SoftenedLaw)
    with pytest.raises(
        ProblemError,
        match=r"^the reaching law SoftenedLaw has no recursion\(\) \(a ReachingRecursion\): "
        "the generated code needs",
    ):
        simulate_batch(ctrl, X0, seeds=SEEDS, network=network, steps=20, engine="c")
    with pytest.raises(
        ProblemError,
        match=r"^the reaching law SoftenedLaw has no recursion\(\) \(a ReachingRecursion\): "
        "the analysis needs",
    ):
        analyze(ctrl, network, X0, steps=10)


def test_a_described_law_is_analysed_by_its_linearization(surface, network):
    # inside the band both laws are quadratic in s: the same linearized loop
    mine = analyze(controller(surface, network, DescribedSoftenedLaw), network, X0, steps=20)
    builtin = analyze(controller(surface, network, ChatteringFreeReachingLaw), network, X0, steps=20)
    np.testing.assert_allclose(mine.second_moment, builtin.second_moment, rtol=1e-12)


def test_a_law_whose_recursion_disagrees_with_its_step_is_refused(surface):
    with pytest.raises(
        ProblemError, match=r"^the reaching law WrongDescription: step\(s\) and recursion\(\) disagree"
    ):
        PSMCLaw(PredictionModel(surface, 12, 9), WrongDescription(8.0, 0.5, 0.01))


def test_a_law_without_step_is_refused_when_the_law_is_built(surface):
    with pytest.raises(
        ProblemError, match=r"^the reaching law NoStep defines neither step\(s\) nor recursion\(\)"
    ):
        PSMCLaw(PredictionModel(surface, 12, 9), NoStep(8.0, 0.5, 0.01))


def test_the_batched_reference_of_a_users_law_equals_the_per_run_one():
    law = SoftenedLaw(8.0, 0.5, 0.01)
    S = np.random.default_rng(0).normal(scale=0.01, size=(7, 2))
    batched = law.reference_batch(S, 12)
    for r in range(S.shape[0]):
        np.testing.assert_array_equal(batched[r], law.reference_stacked(S[r], 12))


def test_what_is_not_a_reaching_law_is_refused_by_name(surface):
    with pytest.raises(ProblemError, match=r"^reaching is a str but must be a ReachingLaw"):
        PSMCLaw(PredictionModel(surface, 12, 9), "chattering-free")
