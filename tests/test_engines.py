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
@pytest.mark.slow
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


@pytest.mark.slow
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


# ---- every engine refuses the same bad inputs with the same message -------------------

BAD_INPUTS = {
    # name: (what is changed, the message every engine gives)
    "sampling time": ({"plant_T": 0.02}, "plant has T = 0.02 but the controller's model has T = 0.01"),
    "plant size": ({"plant_n": 2}, r"plant has \(n, m\) = \(2, 2\) but the controller's model has \(3, 2\)"),
    "x0 length": ({"x0": [1.0, 2.0]}, "x0 has length 2 but must have length 3"),
    "x0 not finite": ({"x0": [1.0, np.nan, 0.0]}, "x0"),
    "steps": ({"steps": 0}, "steps = 0"),
    "steps against the trace": ({"steps": 7, "trace": 5}, "steps = 7 but the delay trace has 5 samples"),
    "actuator size": ({"actuator_m": 1}, "actuator has m = 1 but the plant has m = 2 inputs"),
    "settling tolerance": ({"x_tolerance": -1.0}, "x_tolerance = -1"),
    "options": ({"options": "fast"}, "options must be a LoopOptions; got str"),
}

#: Where an engine cannot take the input at all (its API has no such argument), and why.
NOT_AN_INPUT = {
    ("analyze", "actuator size"): "the analysis takes the unconstrained law: no actuator",
    ("analyze", "settling tolerance"): "the analysis computes moments, not settling",
    ("analyze", "options"): "the analysis takes the plant as an argument",
    ("analyze", "steps against the trace"): "the analysis takes no trace",
    ("real loop", "sampling time"): "the real loop's plant is the scenario's",
    ("real loop", "plant size"): "the real loop's plant is the scenario's",
    ("real loop", "x0 length"): "the real loop's x0 is the scenario's (checked by the parser)",
    ("real loop", "x0 not finite"): "the real loop's x0 is the scenario's (checked by the parser)",
    ("real loop", "actuator size"): "the real loop's limits are the scenario's",
    ("real loop", "settling tolerance"): "the real loop's tolerance is the scenario's",
    ("real loop", "options"): "the real loop takes a scenario, not LoopOptions",
}

ENGINE_NAMES = ["simulate", "batch numpy", "batch c", "analyze", "real loop"]


def test_the_table_of_inputs_an_engine_lacks_names_real_engines_and_inputs():
    assert {engine for engine, _ in NOT_AN_INPUT} <= set(ENGINE_NAMES)
    assert {bad for _, bad in NOT_AN_INPUT} <= set(BAD_INPUTS)


def _call(engine, law, network, change, tmp_path):
    from cpsmc import InputConstraints, LoopOptions, Plant
    from cpsmc.network.channel import DelayTrace

    model = law.prediction.plant
    plant = None
    if "plant_T" in change:
        plant = Plant(model.A, model.B, T=change["plant_T"])
    if "plant_n" in change:
        plant = Plant(model.A[:2, :2], model.B[:2], T=model.T)
    actuator = None
    if "actuator_m" in change:
        actuator = InputConstraints(change["actuator_m"], u_min=-1.0, u_max=1.0)
    options = change.get(
        "options", LoopOptions(plant=plant, actuator=actuator, x_tolerance=change.get("x_tolerance", 1e-3))
    )
    x0 = np.array(change.get("x0", X0), dtype=float)
    steps = change.get("steps", 5)
    trace = DelayTrace.delay_free(change["trace"]) if "trace" in change else None
    controller = Controller(law, "psmc")
    if engine == "simulate":
        if trace is None:
            return simulate(controller, x0, network=network, steps=steps, rng=1, options=options)
        return simulate(controller, x0, trace=trace, steps=steps, options=options)
    if engine.startswith("batch"):
        kind = engine.split()[1]
        if trace is None:
            return simulate_batch(
                controller, x0, seeds=[1, 2], network=network, steps=steps, engine=kind, options=options
            )
        return simulate_batch(
            controller, x0, traces=[trace, trace], steps=steps, engine=kind, options=options
        )
    if engine == "analyze":
        return analyze(controller, network, x0, steps, plant=plant)
    from cpsmc import load_scenario, paper_scenario_path
    from cpsmc.realloop import run_loop

    scenario = load_scenario(paper_scenario_path())
    delays = None if trace is None else np.zeros(change["trace"], dtype=int)
    return run_loop(scenario, tmp_path / "loop", delays=delays, steps=steps)


@pytest.mark.parametrize(
    "engine, bad", [(e, b) for e in ENGINE_NAMES for b in sorted(BAD_INPUTS) if (e, b) not in NOT_AN_INPUT]
)
def test_every_engine_refuses_the_same_bad_input_with_the_same_message(engine, bad, law, network, tmp_path):
    """One table for all engines: a bad input is refused before any work, with the message
    of :mod:`cpsmc.sim.inputs`, whichever engine gets it (the sampling time included:
    the batch once ran such a plant at the model's T)."""
    change, message = BAD_INPUTS[bad]
    with pytest.raises(ProblemError, match=message):
        _call(engine, law, network, change, tmp_path)
    assert not (tmp_path / "loop").exists()  # refused before anything was written
