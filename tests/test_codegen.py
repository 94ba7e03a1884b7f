"""The generated C of the PSMC loop: it compiles cleanly as strict C99 without a heap,
and the sequence, the closed loop, the actuator and the compiled batch engine equal the
Python ones."""

import ctypes
import re
import subprocess
from dataclasses import replace

import numpy as np
import pytest

from cpsmc import (
    Controller,
    DelayChain,
    Network,
    Plant,
    design_surface,
    paper_controllers,
)
from cpsmc.codegen.build import compiler
from cpsmc.codegen.c_loop import generate
from cpsmc.codegen.compiled import build
from cpsmc.control.compensator import Compensator, Selection
from cpsmc.errors import BackendNotFound, ProblemError
from cpsmc.network.channel import DelayTrace
from cpsmc.qp.problem import InputConstraints
from cpsmc.sim import LoopOptions
from cpsmc.sim.batch import simulate_batch
from cpsmc.sim.simulate import simulate

from .conftest import DELTA, PI, X0, A, B, make_law
from .reference.codegen_cases import daqp_run, engine_cases, engine_run

RTOL = 1e-12


@pytest.fixture(autouse=True)
def private_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CPSMC_CACHE", str(tmp_path_factory.getbasetemp() / "cpsmc-cache"))


CASES = engine_cases()


def harsh_trace(rng, steps, bound):
    """Delays that climb one step at a time to ``bound`` (past M - 1) and recover at once."""
    d = np.zeros(steps, dtype=np.int64)
    for k in range(1, steps):
        d[k] = min(d[k - 1] + 1, bound, k) if rng.random() < 0.85 else rng.integers(0, d[k - 1] + 1)
    return d


def _library(controller, plant=None):
    model = controller.law.prediction
    return build(generate(controller, plant), model.plant.n_states, model.m)


def _double_p(a):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def test_the_code_is_strict_c99_without_a_heap(tmp_path):
    controller = paper_controllers(make_law(design_surface(Plant(A, B, 0.01), [0.6])))["PSMC"]
    code = generate(controller, prefix="ctl")
    code.write(tmp_path)
    assert set(re.findall(r"#include <([^>]+)>", code.header + code.source)) <= {
        "math.h",
        "string.h",
        "stdint.h",
        "stddef.h",
    }
    assert not re.search(r"\b(malloc|calloc|realloc|free)\b", code.source)
    for name in (
        "CTL_N_STATES",
        "CTL_N_INPUTS",
        "CTL_N",
        "CTL_M",
        "ctl_sequence",
        "ctl_simulate",
        "ctl_actuator_init",
        "ctl_actuator_receive",
        "ctl_actuator_output",
    ):
        assert name in code.header
    done = subprocess.run(
        [
            compiler(),
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-pedantic",
            "-O2",
            "-c",
            str(tmp_path / "ctl.c"),
            "-o",
            str(tmp_path / "ctl.o"),
        ],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert (tmp_path / "README.md").read_text().count("gcc -std=c99") == 1


@pytest.mark.parametrize("name, controller, plant", CASES, ids=[c[0] for c in CASES])
@pytest.mark.slow
def test_the_sequence_and_the_closed_loop_equal_python(name, controller, plant):
    library = _library(controller, plant)._library
    model = controller.law.prediction
    n, m, M = model.plant.n_states, model.m, model.M
    rng = np.random.default_rng(7)
    for scale in (1e-6, 1e-2, 1.0, 30.0):  # inside and outside the band
        x = scale * rng.standard_normal(n)
        U = np.empty(M * m)
        library.psmc_sequence(_double_p(np.ascontiguousarray(x)), _double_p(U))
        np.testing.assert_allclose(U.reshape(M, m), controller.law.sequence(x), rtol=RTOL, atol=1e-300)
    x0 = X0 if n == 3 else np.linspace(1.0, -1.0, n)
    for trial in range(3):  # harsh traces: long delays, beyond M - 1, sudden recoveries
        delays = harsh_trace(rng, 250, 12 if trial else 3)
        reference = simulate(
            controller,
            x0,
            trace=DelayTrace.from_lumped(delays),
            options=LoopOptions(plant=plant, delay_free_reference=False),
        )
        x_out, u_out = np.empty((251, n)), np.empty((250, m))
        code = library.psmc_simulate(
            _double_p(np.ascontiguousarray(x0, dtype=float)),
            np.ascontiguousarray(delays, dtype=np.intc).ctypes.data_as(ctypes.POINTER(ctypes.c_int)),
            250,
            _double_p(x_out),
            _double_p(u_out),
        )
        assert code == 0
        scale_x, scale_u = np.max(np.abs(reference.x)), np.max(np.abs(reference.u))
        np.testing.assert_allclose(x_out, reference.x, rtol=RTOL, atol=RTOL * scale_x)
        np.testing.assert_allclose(u_out, reference.u, rtol=RTOL, atol=RTOL * scale_u)


def test_an_inadmissible_trace_returns_its_code():
    controller = CASES[0][1]
    library = _library(controller)._library
    x_out, u_out = np.zeros((7, 3)), np.zeros((6, 2))
    for delays, code in (
        ([0, 1, -1, 0, 0, 0], 1),
        ([0, 0, 0, 0, 2, 0], 3),
        ([1, 0, 0, 0, 0, 0], 2),
        ([0, 0, 1, 2, 3, 4], 0),
    ):
        d = np.array(delays, dtype=np.intc)
        assert (
            library.psmc_simulate(
                _double_p(np.ascontiguousarray(X0)),
                d.ctypes.data_as(ctypes.POINTER(ctypes.c_int)),
                6,
                _double_p(x_out),
                _double_p(u_out),
            )
            == code
        )
    assert (
        library.psmc_simulate(
            _double_p(np.ascontiguousarray(X0)), None, 0, _double_p(x_out), _double_p(u_out)
        )
        == 4
    )


@pytest.mark.parametrize("mode", ["psmc", "hold"])
def test_the_actuator_equals_the_compensator_on_random_packet_orders(mode):
    controller = paper_controllers(make_law(design_surface(Plant(A, B, 0.01), [0.6])))[
        "PSMC" if mode == "psmc" else "#1"
    ]
    library = _library(controller)._library
    M, m = controller.law.prediction.M, controller.law.prediction.m

    class Actuator(ctypes.Structure):
        _fields_ = [("stamp", ctypes.c_int64), ("U", ctypes.c_double * (M * m))]

    actuator = Actuator()
    library.psmc_actuator_init(ctypes.byref(actuator))
    python = Compensator(M, m, mode)
    rng = np.random.default_rng(11)
    codes = {Selection.ENTRY: 0, Selection.HOLD_LAST: 1, Selection.ZERO: 2}
    for k in range(400):
        for _ in range(rng.integers(0, 3)):  # late, duplicated and reordered packets
            stamp = int(k - rng.integers(0, 15))
            if stamp < 0:
                continue
            U = rng.standard_normal((M, m))
            taken = library.psmc_actuator_receive(ctypes.byref(actuator), ctypes.c_int64(stamp), _double_p(U))
            assert bool(taken) == python.receive(stamp, U.copy())
        u = np.empty(m)
        code = library.psmc_actuator_output(ctypes.byref(actuator), ctypes.c_int64(k), _double_p(u))
        expected, selection = python.output(k)
        assert code == codes[selection]
        np.testing.assert_array_equal(u, expected)  # copies: bit for bit


@pytest.mark.parametrize("name, controller, plant", CASES, ids=[c[0] for c in CASES])
def test_the_compiled_engine_equals_the_numpy_engine(name, controller, plant):
    options = engine_run(controller, plant)
    x0, loop = options.pop("x0"), options["options"]
    if controller.law.uses_error_feedback:
        with pytest.raises(
            ProblemError, match="engine='c': \\[controller\\] H: the generated code has no error"
        ):
            simulate_batch(controller, x0, engine="c", **options)
        options["options"] = replace(loop, disturbance=None)  # perfect model, no disturbance: E = 0
    numpy_run = simulate_batch(controller, x0, **options)
    compiled = simulate_batch(controller, x0, engine="c", **options)
    for field in ("x", "u", "s", "u_delay_free"):
        a, b = getattr(compiled, field), getattr(numpy_run, field)
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=RTOL * np.nanmax(np.abs(b)), err_msg=field)
    for key, value in numpy_run.events.to_dict().items():
        np.testing.assert_array_equal(compiled.events.to_dict()[key], value, err_msg=key)
    assert [m.settling_time for m in compiled.metrics] == [m.settling_time for m in numpy_run.metrics]


@pytest.mark.slow
def test_a_diverging_run_is_nan_from_there_on_in_both_engines():
    law = make_law(design_surface(Plant(A, B, 0.01), [0.6]), H=0.0)
    controller = paper_controllers(law)["#1"]
    unstable = Plant(A * 1.6, B, 0.01)
    lossy = Network(DelayChain(2, 2, PI), DelayChain(2, 2, DELTA))
    options = dict(
        seeds=list(range(6)),
        network=lossy,
        steps=3000,
        metrics=False,
        options=LoopOptions(plant=unstable, delay_free_reference=False),
    )
    with np.errstate(over="ignore", invalid="ignore"):
        numpy_run = simulate_batch(controller, X0, **options)
        compiled = simulate_batch(controller, X0, engine="c", **options)
    assert np.all(numpy_run.events.diverged_at > 0)
    np.testing.assert_array_equal(compiled.events.diverged_at, numpy_run.events.diverged_at)
    np.testing.assert_array_equal(np.isnan(compiled.x), np.isnan(numpy_run.x))


def test_what_the_generator_and_the_engine_refuse(monkeypatch):
    law = make_law(design_surface(Plant(A, B, 0.01), [0.6]))
    controller = paper_controllers(law)["PSMC"]
    with pytest.raises(ProblemError, match="\\[controller\\] H: the generated code has no error feedback"):
        generate(controller, Plant(A * 1.1, B, 0.01))
    with pytest.raises(ProblemError, match="\\[constraints\\]: the generated closed form has no limits"):
        generate(Controller(law, constraints=InputConstraints(2, u_min=-1.0, u_max=1.0)))
    with pytest.raises(ProblemError, match="prefix = '1x' is not a C identifier"):
        generate(controller, prefix="1x")
    with pytest.raises(ProblemError, match="engine = 'fortran' but must be one of"):
        simulate_batch(
            controller,
            X0,
            seeds=[1],
            network=Network(DelayChain(2, 2, PI), DelayChain(2, 2, DELTA)),
            steps=5,
            engine="fortran",
        )
    monkeypatch.setenv("CC", "no-such-compiler-cpsmc")
    with pytest.raises(BackendNotFound, match="needs a C compiler and none was found.*install gcc"):
        compiler()


@pytest.mark.parametrize("solver", ["active-set", "osqp"])
@pytest.mark.parametrize("scenario_file", ["paper-constrained", "state-bounds"])
@pytest.mark.slow
def test_the_embedded_qp_matches_daqp(scenario_file, solver):
    """The generated step (the dual active-set method, or OSQP's generated solver with
    cpsmc's glue) on the states and previous inputs of a DAQP run of the constrained
    example (and with the hard state bound x3 <= 4): the active-set step is exact, OSQP's
    within its tolerance."""
    from cpsmc.codegen.active_set import ITERATION_FACTOR
    from cpsmc.codegen.embedded import build_embedded
    from cpsmc.qp.problem import Status

    controller, run, planner = daqp_run(scenario_file)
    embedded = build_embedded(controller, solver=solver)
    # the library is the solver asked for (OSQP's generated code exports osqp_solve)
    assert hasattr(embedded.library, "osqp_solve") == (solver == "osqp")
    qp = planner.qp
    cap = ITERATION_FACTOR * (qp.n_variables + qp.A.shape[0]) if solver == "active-set" else 4000
    worst, statuses, most = 0.0, set(), 0
    for k in range(run.u.shape[0]):
        u_prev = run.u[k - 1] if k else np.zeros(2)
        reference = planner.solve(run.x[k], None, u_prev).U
        U, status, iterations = embedded.step(run.x[k], u_prev)
        worst = max(worst, float(np.max(np.abs(U - reference))))
        statuses.add(status)
        most = max(most, iterations)
    assert most <= cap
    embedded.reset()  # a new run: the first step again, from a cold start
    assert np.allclose(
        embedded.step(run.x[0], np.zeros(2))[0], planner.solve(run.x[0], None, np.zeros(2)).U, atol=1e-6
    )
    if solver == "active-set":
        assert worst <= 1e-9 and statuses == {Status.SOLVED} and most > 0  # constraints were active
        U, status, _ = embedded.step(np.array([np.nan, 0.0, 0.0]), np.zeros(2))
        assert status is Status.ERROR and np.isnan(U).all()
        assert np.array_equal(embedded.step(run.x[5], run.u[4])[0], embedded.step(run.x[5], run.u[4])[0])
    else:
        assert worst <= 1e-6
        assert Status.SOLVED in statuses and statuses <= {Status.SOLVED, Status.INACCURATE}


@pytest.mark.parametrize("solver", ["active-set", "osqp"])
def test_an_extreme_step_is_refused_and_changes_nothing_after_it(solver):
    """x = +-DBL_MAX (and r = +-DBL_MAX about a reference) overflows the problem data: the
    step is refused (never "solved" with a NaN sequence); a failed step (infeasible from
    u_prev = -1e6, the iteration cap from x = 1e15) restores the whole solver, so the
    finite steps after it, and after a reset, are bit for bit those of a fresh solver."""
    import cpsmc
    from cpsmc import Reference, load_scenario, paper_scenario_path
    from cpsmc.codegen.embedded import build_embedded
    from cpsmc.qp.problem import Status

    if solver == "osqp":
        pytest.importorskip("osqp")
    scenario = load_scenario(paper_scenario_path(constrained=True))
    controller = scenario.controller()
    ref = Reference(controller.law.prediction.plant, [0.5, -0.2], C_r=np.eye(3)[:2])
    controller = replace(controller, reference=ref, solver=cpsmc.SolverConfig("osqp"))
    embedded = build_embedded(controller, solver=solver)
    rng = np.random.default_rng(7)
    states = [(rng.uniform(-0.5, 0.5, 3), rng.uniform(-1.0, 1.0, 2)) for _ in range(12)]

    def run():
        return [embedded.step(x, u_prev) for x, u_prev in states]

    def assert_same(a, b):
        for (U, status, iterations), (V, other, count) in zip(a, b, strict=True):
            assert status is other and iterations == count
            np.testing.assert_array_equal(U, V)

    embedded.reset()
    fresh = run()
    assert Status.SOLVED in {status for _, status, _ in fresh}
    big = np.finfo(float).max
    extremes = [
        (np.array([big, 0.0, 0.0]), np.zeros(2), None),
        (np.array([-big, 0.0, 0.0]), np.zeros(2), None),
        (scenario.x0, np.zeros(2), np.array([big, 0.0])),
        (scenario.x0, np.zeros(2), np.array([0.0, -big])),
        (scenario.x0, np.full(2, 1e25), None),  # a shifted rate bound past the data limit
        (scenario.x0, np.full(2, -1e6), None),  # infeasible: no input reaches the limits
        (np.array([1e15, 0.0, 0.0]), np.zeros(2), None),
    ]
    outcomes = []
    for x, u_prev, r in extremes:
        embedded.reset()
        U, status, _ = embedded.step(x, u_prev, r)
        outcomes.append(status)
        assert status is not Status.SOLVED and np.isnan(U).all()
        assert_same(run(), fresh)  # no reset: a refused or failed step leaves nothing behind
        embedded.step(x, u_prev, r)
        embedded.reset()
        assert_same(run(), fresh)
    assert outcomes[:5] == [Status.ERROR] * 5  # refused before any iteration
    assert outcomes[5] is Status.INFEASIBLE


def test_the_active_set_step_says_when_the_limits_cannot_be_met():
    from cpsmc import InputConstraints, SolverConfig, load_scenario, paper_scenario_path
    from cpsmc.codegen.embedded import build_embedded
    from cpsmc.qp.problem import Status

    scenario = load_scenario(paper_scenario_path(constrained=True))
    limits = InputConstraints(2, -40.0, 40.0, -1.0, 1.0)  # from u_prev = 50 no input reaches 40
    controller = scenario.with_overrides(constraints=limits, solver=SolverConfig("daqp")).controller()
    embedded = build_embedded(controller)
    U, status, _ = embedded.step(scenario.x0, np.full(2, 50.0))
    assert status is Status.INFEASIBLE and np.isnan(U).all()
    assert not controller.planner().qp.feasible(np.full(2, 50.0))
    U, status, _ = embedded.step(scenario.x0, np.zeros(2))  # the next step is unaffected
    assert status is Status.SOLVED
    np.testing.assert_allclose(U, controller.planner().solve(scenario.x0, None, np.zeros(2)).U, atol=1e-9)


@pytest.mark.parametrize("solver", ["active-set", "osqp"])
def test_the_embedded_glue_is_strict_c99(tmp_path, solver):
    from cpsmc import load_scenario, paper_scenario_path
    from cpsmc.codegen.embedded import build_inputs, write_embedded

    controller = load_scenario(paper_scenario_path(constrained=True)).controller()
    write_embedded(controller, tmp_path, prefix="ctl", solver=solver)
    _, includes = build_inputs(tmp_path, "ctl")
    done = subprocess.run(
        [
            compiler(),
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-pedantic",
            "-O2",
            *includes,
            "-c",
            str(tmp_path / "ctl_qp.c"),
            "-o",
            str(tmp_path / "ctl_qp.o"),
        ],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert not re.search(r"\b(malloc|calloc|realloc|free)\b", (tmp_path / "ctl_qp.c").read_text())
    # one README, for both files, with the strict builds (the closed form's is not written over it)
    readme = (tmp_path / "README.md").read_text()
    assert "ctl_qp_step" in readme
    assert readme.count("gcc -std=c99 -Wall -Wextra -Werror -pedantic") == 1
    assert readme.count("clang -std=c99 -Weverything") == 1 and "ctl.c ctl_qp.c" in readme
    with pytest.raises(ProblemError, match="the embedded QP needs a controller with constraints"):
        write_embedded(
            paper_controllers(make_law(design_surface(Plant(A, B, 0.01), [0.6])))["PSMC"], tmp_path
        )


def test_cpsmc_codegen_writes_the_code_and_names_what_it_refuses(tmp_path, capsys):
    from cpsmc import paper_scenario_path
    from cpsmc.cli.main import main

    assert (
        main(["codegen", str(paper_scenario_path()), "--out", str(tmp_path / "c"), "--prefix", "plant1"]) == 0
    )
    assert {p.name for p in (tmp_path / "c").iterdir()} == {"plant1.h", "plant1.c", "README.md"}
    assert "#define PLANT1_M 9" in (tmp_path / "c" / "plant1.h").read_text()
    constrained = str(paper_scenario_path(constrained=True))
    assert main(["codegen", constrained, "--out", str(tmp_path / "d")]) == 2
    assert "[constraints]: the generated closed form has no limits; pass --qp" in capsys.readouterr().err
    assert main(["codegen", str(paper_scenario_path()), "--qp", "--out", str(tmp_path / "e")]) == 2
    assert "--qp: " in capsys.readouterr().err


@pytest.mark.slow
def test_a_campaign_on_the_compiled_engine(tmp_path):
    from cpsmc.studies.campaign import CampaignError, load_table, parse_spec, run_campaign

    spec = {
        "campaign": {
            "scenario": "paper",
            "runs": 6,
            "seed": 7,
            "chunk": 3,
            "controllers": ["PSMC", "#1"],
            "steps": 60,
        },
        "sweep": {"axes": {"controller.N": [9, 12], "disturbance": [0.0, 1e-3]}},
    }
    with pytest.raises(CampaignError, match='engine = "c", sweep point 1: \\[controller\\] H'):
        parse_spec({**spec, "campaign": {**spec["campaign"], "engine": "c"}})  # H = 1 with a disturbance
    with pytest.raises(CampaignError, match="engine = 'fortran' but must be one of"):
        parse_spec({**spec, "campaign": {**spec["campaign"], "engine": "fortran"}})
    spec["sweep"]["axes"]["controller.H"] = [0.0]
    run_campaign(parse_spec(spec), tmp_path / "numpy", report=False)
    compiled_spec = parse_spec({**spec, "campaign": {**spec["campaign"], "engine": "c"}})
    assert compiled_spec.fingerprint()["engine"] == "c"  # a resume cannot mix the engines' rows
    run_campaign(compiled_spec, tmp_path / "c", report=False, workers=2)  # two workers build at once
    a, b = load_table(tmp_path / "numpy"), load_table(tmp_path / "c")
    assert set(a) == set(b)
    for key in a:
        if a[key].dtype.kind == "f":
            np.testing.assert_allclose(b[key], a[key], rtol=1e-9, atol=1e-12, err_msg=key)
        else:
            assert np.array_equal(a[key], b[key]), key


@pytest.mark.slow
def test_cpsmc_codegen_writes_the_real_loops_c_nodes(tmp_path, capsys):
    from cpsmc import paper_scenario_path
    from cpsmc.cli.main import main

    out = tmp_path / "nodes"
    assert main(["codegen", str(paper_scenario_path()), "--nodes", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir()} == {"psmc.h", "psmc.c", "node_plant.h", "c_node.c", "README.md"}
    built = subprocess.run(
        [compiler(), "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-o", str(out / "node"),
         str(out / "c_node.c"), str(out / "psmc.c"), "-lcrypto", "-lm"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert built.returncode == 0, built.stderr
    # a configuration it cannot take is refused with status 4, before it prints "ready"
    refused = subprocess.run(
        [str(out / "node")], input="garbage\n", capture_output=True, text=True, timeout=10
    )
    assert refused.returncode == 4 and refused.stdout == ""
    constrained = paper_scenario_path(constrained=True)
    assert main(["codegen", str(constrained), "--nodes", "--out", str(tmp_path / "refused")]) == 2
    assert "--nodes c runs the closed form" in capsys.readouterr().err


def test_the_c_templates_hold_exactly_the_placeholders_the_generator_fills():
    """The C lives in .c/.h files under cpsmc/codegen/templates: every file is declared,
    and each declares the placeholders it really holds (read from the file)."""
    from pathlib import Path

    from cpsmc.codegen import template

    folder = Path(template.__file__).parent / "templates"
    assert {p.name for p in folder.iterdir() if p.suffix in {".c", ".h"}} == set(template.TEMPLATES)
    for name, declared in template.TEMPLATES.items():
        assert template.placeholders(name) == declared, name
        text = (folder / name).read_text()
        assert "{{" not in text.replace("{{0", "")  # no leftover str.format escapes


def test_a_template_refuses_a_missing_or_an_unexpected_value():
    from cpsmc.codegen.template import render

    with pytest.raises(KeyError, match=r"missing \['U', 'p'\]"):
        render("loop_reference.h", P="psmc")
    with pytest.raises(KeyError, match=r"unexpected \['Q'\]"):
        render("loop_sampled.h", P="psmc", Q=1)
    assert "psmc_batch_sampled" in render("loop_sampled.h", P="psmc")
