"""Bad input of every kind gets one clean error line (exit 2) before any work, through the
command line and through the Python API: a table of input -> exact message."""

import os
import re

import numpy as np
import pytest

from cpsmc import (
    DelayChain,
    Disturbance,
    InputConstraints,
    Plant,
    PredictionModel,
    ProblemError,
    PSMCLaw,
    SlidingSurface,
    design_surface,
    make_reaching_law,
    paper_scenario_path,
)
from cpsmc.cli.main import main

PAPER = paper_scenario_path().read_text()


def scenario_text(constrained=False, **edits):
    """The shipped scenario with ``table__key = value`` edits, as TOML text."""
    import tomllib

    from cpsmc.io.scenario import to_toml

    data = tomllib.loads(paper_scenario_path(constrained=constrained).read_text())
    for path, value in edits.items():
        table, key = path.split("__")
        target = (
            data.setdefault(table, {}) if "_" not in table else data[table.split("_")[0]][table.split("_")[1]]
        )
        if value is None:
            target.pop(key)
        else:
            target[key] = value
    return to_toml(data)


def options(backend, **values):
    return scenario_text(True, solver__backend=backend, solver__options=values)


def matrix_with_string(table, key):
    import tomllib

    data = tomllib.loads(PAPER)
    matrix = data[table.split("_")[0]][table.split("_")[1]][key] if "_" in table else data[table][key]
    matrix = [list(row) for row in matrix]
    matrix[0][0] = str(matrix[0][0])
    return matrix


SCENARIOS = [
    ("T string", scenario_text(plant__T="0.01"), r"\[plant\] T: T must be a positive number; got '0.01'"),
    ("q string", scenario_text(reaching__q="8"), r"\[reaching\]: q must be a positive number; got '8'"),
    (
        "eps string",
        scenario_text(reaching__eps="0.5"),
        r"\[reaching\]: eps must be a positive number; got '0.5'",
    ),
    ("N string", scenario_text(controller__N="12"), r"\[controller\] N: N must be an integer >= 1; got '12'"),
    (
        "x_tolerance string",
        scenario_text(simulation__x_tolerance="0.01"),
        r"\[simulation\] x_tolerance: x_tolerance must be a positive number; got '0.01'",
    ),
    (
        "A strings",
        scenario_text(plant__A=matrix_with_string("plant", "A")),
        r"\[plant\] A, B: A must be a matrix of numbers",
    ),
    (
        "P strings",
        scenario_text(channel_ca__P=matrix_with_string("channel_ca", "P")),
        r"\[channel.ca\]: P must be a matrix of numbers",
    ),
    (
        "u_max string",
        scenario_text(True, constraints__u_max="40"),
        r"\[constraints\]: u_max must be a number or 2 numbers; got '40'",
    ),
    (
        "wrong number of poles",
        scenario_text(surface__C=None, surface__poles=[0.5, 0.4]),
        r"\[surface\] poles: poles has 2 entries but the sliding motion has n - m = 1",
    ),
    (
        "x_max length",
        scenario_text(True, constraints__x_max=[1.0, 2.0]),
        r"\[constraints\] x_min, x_max: x_max has 2 entries but the plant has n = 3 states",
    ),
    (
        "x_min above x_max",
        scenario_text(True, constraints__x_min=[0.0, 0.0, 5.0], constraints__x_max=[1.0, 1.0, 4.0]),
        r"\[constraints\] x_min, x_max: x_min\[2\] = 5 > x_max\[2\] = 4",
    ),
    (
        "x_max NaN",
        scenario_text(True, constraints__x_max=[1.0, float("nan"), 4.0]),
        r"\[constraints\] x_min, x_max: x_max\[1\] is NaN",
    ),
    (
        "negative soft weight",
        scenario_text(
            True,
            constraints__x_max=[9.0, 9.0, 4.0],
            constraints__soft=True,
            constraints__soft_l1=-1.0,
            constraints__soft_l2=10.0,
        ),
        r"\[constraints\] soft_l1, soft_l2: soft_l1 = -1.0 but must be a finite number >= 0",
    ),
    (
        "soft_l2 = 0 with daqp",
        scenario_text(
            True, constraints__x_max=[9.0, 9.0, 4.0], constraints__soft=True, constraints__soft_l1=10.0
        ),
        r"\[constraints\]: soft_l2 = 0 but backend 'daqp' needs a strictly convex QP: set soft_l2 > 0",
    ),
    (
        "soft without a bound",
        scenario_text(True, constraints__soft=True, constraints__soft_l1=10.0),
        r"\[constraints\] soft = true but there is no state or output bound to soften",
    ),
    (
        "y_max without y_C",
        scenario_text(True, constraints__y_max=[1.0]),
        r"\[constraints\] y_min / y_max need y_C, the output matrix",
    ),
    (
        "y_C of the wrong width",
        scenario_text(True, constraints__y_C=[[1.0, 0.0]], constraints__y_max=[1.0]),
        r"\[constraints\] y_C, y_min, y_max: y_C has shape \(1, 2\) but must be \(p, n\) with n = 3",
    ),
    (
        "osqp unknown option",
        options("osqp", eps_abss=1e-9),
        r"\[solver\]: options: OSQP has no setting 'eps_abss'; did you mean 'eps_abs'",
    ),
    (
        "osqp option type",
        options("osqp", max_iter="many"),
        r"\[solver\]: options: OSQP setting max_iter = 'many' must be an integer",
    ),
    (
        "daqp unknown option",
        options("daqp", iter_limt=5),
        r"\[solver\]: options: DAQP has no setting 'iter_limt'; did you mean 'iter_limit'",
    ),
    (
        "daqp option type",
        options("daqp", iter_limit=2.5),
        r"\[solver\]: options: DAQP setting iter_limit = 2.5 must be an integer",
    ),
    (
        "qpsolvers option",
        options("qpsolvers:quadprog", tolerance=1),
        r"\[solver\]: options: qpsolvers' quadprog rejected \{'tolerance': 1\}: .*unexpected keyword argument",
    ),
    (
        "casadi option",
        options("casadi:qpoases", no_such_option=1),
        r"\[solver\]: options: CasADi's qpoases rejected .*Unknown option: no_such_option",
    ),
]


def run_bad(capsys, args, out):
    code = main(args)
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cpsmc: error: "), err
    assert "Traceback" not in err
    assert not out.exists()  # no work was done
    return lines[0]


@pytest.mark.parametrize(("name", "text", "message"), SCENARIOS, ids=[s[0] for s in SCENARIOS])
def test_bad_scenario_files(tmp_path, capsys, name, text, message):
    from .conftest import skip_unless_installed

    needs = {"osqp": "osqp", "daqp": "daqp", "qpsolvers": "quadprog", "casadi": "casadi"}
    first = name.split()[0]
    if name.endswith(("option", "option type")) and first in needs:
        skip_unless_installed(needs[first], *(["qpsolvers"] if first == "qpsolvers" else []))
    path = tmp_path / "s.toml"
    path.write_text(text)
    line = run_bad(capsys, ["simulate", str(path), "--out", str(tmp_path / "out")], tmp_path / "out")
    assert str(path) in line
    assert re.search(message, line), line


def test_files_that_are_not_text(tmp_path, capsys):
    scenario = tmp_path / "s.toml"
    scenario.write_bytes(b"[plant]\nA = \xff\xfe\n")
    line = run_bad(capsys, ["simulate", str(scenario), "--out", str(tmp_path / "out")], tmp_path / "out")
    assert re.search(r"scenario file .*s.toml is not UTF-8 text \(byte 12 is 0xff\)", line), line
    good = tmp_path / "g.toml"
    good.write_text(PAPER)
    delays = tmp_path / "d.txt"
    delays.write_bytes(b"0\n\x81\n")
    line = run_bad(
        capsys,
        ["simulate", str(good), "--delays", str(delays), "--out", str(tmp_path / "out")],
        tmp_path / "out",
    )
    assert re.search(r"--delays: delay file .*d.txt is not UTF-8 text", line), line


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("0\n1_0\n", r"line 2: '1_0' is not an integer \(digits only\)"),
        ("0\n1.0\n", r"line 2: '1.0' is not an integer"),
        ("0\n0x1\n", r"line 2: '0x1' is not an integer"),
    ],
)
def test_delay_files_take_digits_only(tmp_path, capsys, content, message):
    scenario = tmp_path / "s.toml"
    scenario.write_text(PAPER)
    delays = tmp_path / "d.txt"
    delays.write_text(content)
    line = run_bad(
        capsys,
        ["simulate", str(scenario), "--delays", str(delays), "--out", str(tmp_path / "o")],
        tmp_path / "o",
    )
    assert re.search(message, line), line


def test_fit_channel_names_its_own_argument(tmp_path, capsys):
    trace = tmp_path / "t.txt"
    trace.write_text("0\nx\n")
    assert main(["fit-channel", str(trace), "--tau-max", "2", "--rho-max", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cpsmc: error: trace: ") and "--delays" not in err


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (
            '[campaign]\nscenario = "base.toml"\nruns = 2\nseed = 1\n',
            r"\[campaign\] scenario = 'base.toml': .*base.toml is not valid TOML",
        ),
        (
            '[campaign]\nscenario = "paper"\nruns = 2\nseed = 1\ncontrollers = "PSMC"\n',
            r"\[campaign\] controllers = 'PSMC' but must be a non-empty list of names",
        ),
        (
            '[campaign]\nscenario = "paper"\nruns = 2\nseed = 1\n[sweep]\naxes = { "controller.N" = [12, 12] }\n',
            r"sweep axis 'controller.N' lists 12 twice",
        ),
    ],
)
def test_bad_campaign_specs(tmp_path, capsys, spec, message):
    (tmp_path / "base.toml").write_text("[plant\nA = 1\n")
    path = tmp_path / "c.toml"
    path.write_text(spec)
    line = run_bad(capsys, ["campaign", str(path), "--out", str(tmp_path / "out")], tmp_path / "out")
    assert re.search(message, line), line


@pytest.mark.requires("distributed")
def test_malformed_dask_addresses(tmp_path, capsys):
    path = tmp_path / "c.toml"
    path.write_text('[campaign]\nscenario = "paper"\nruns = 2\nseed = 1\n')
    line = run_bad(
        capsys,
        ["campaign", str(path), "--out", str(tmp_path / "out"), "--dask", "tcp://127.0.0.1:x"],
        tmp_path / "out",
    )
    assert "--dask tcp://127.0.0.1:x: the port 'x' is not a number" in line


def test_out_naming_a_file_is_refused_before_work(tmp_path, capsys, monkeypatch):
    import cpsmc.io.scenario

    file = tmp_path / "taken"
    file.write_text("mine")
    monkeypatch.setattr(cpsmc.io.scenario, "simulate", lambda *a, **k: pytest.fail("simulated anyway"))
    for args in (["simulate", str(paper_scenario_path())], ["reproduce"], ["bench", "solvers", "--quick"]):
        assert main([*args, "--out", str(file)]) == 2
        assert f"--out {file} is an existing file" in capsys.readouterr().err
    spec = tmp_path / "c.toml"
    spec.write_text('[campaign]\nscenario = "paper"\nruns = 2\nseed = 1\n')
    assert main(["campaign", str(spec), "--out", str(file)]) == 2
    assert "is an existing file" in capsys.readouterr().err
    assert file.read_text() == "mine"


# ---- the same checks through the Python API ---------------------------------------------


def paper_plant():
    return Plant(
        [[-0.8641, 0.1491, -0.01559], [-0.0073, 0.9445, -0.00532], [0.4759, -0.08775, 0.5990]],
        [[0.01935, 0.00468], [0.01731, 0.01059], [0.1853, -0.0959]],
        0.01,
    )


def four_state_plant():
    return Plant(np.eye(4) * 0.9 + np.diag([0.1] * 3, 1), [[0.0], [0.0], [0.0], [1.0]], 0.1)


API = [
    (lambda: Plant(np.eye(2), [[1.0], [0.0]], T="0.01"), r"T must be a positive number; got '0.01'"),
    (lambda: Plant(np.eye(2), [[1.0], [0.0]], T=True), r"T must be a positive number; got True"),
    (lambda: Plant([["1", 0], [0, 1]], [[1.0], [0.0]], 0.1), r"A must be a matrix of numbers"),
    (lambda: Plant([[1, 0], [0]], [[1.0], [0.0]], 0.1), r"A must be a matrix of numbers"),
    (
        lambda: make_reaching_law("chattering-free", q="8", eps=0.5, T=0.01),
        r"q must be a positive number; got '8'",
    ),
    (
        lambda: make_reaching_law("classic", q=8, eps="0.5", T=0.01),
        r"eps must be a positive number; got '0.5'",
    ),
    (lambda: InputConstraints(0, -1, 1), r"m = 0 but must be >= 1"),
    (lambda: InputConstraints(2.0, -1, 1), r"m must be an integer >= 1; got 2.0"),
    (lambda: InputConstraints(2, u_min="-1"), r"u_min must be a number or 2 numbers; got '-1'"),
    (lambda: Disturbance("gaussian", "0.1"), r"scale must be a number >= 0 or one per state; got '0.1'"),
    (lambda: DelayChain(1, 0, [["1", 0], [1, 0]]), r"P must be a matrix of numbers"),
    (
        lambda: design_surface(four_state_plant(), [0.5, 0.5, 0.2]),
        r"poles: 0.5 is repeated 2 times, but the sliding motion is steered through rank\(A12\) = 1 direction",
    ),
    (
        lambda: design_surface(four_state_plant(), [0.5 + 0.1j, 0.3, 0.2]),
        r"poles: \(0.5\+0.1j\) has no conjugate \(0.5-0.1j\); complex poles come in conjugate pairs",
    ),
    (
        lambda: PSMCLaw(
            PredictionModel(SlidingSurface([[0.5028, 1, 0], [24.5525, 0, 1]], paper_plant()), 12, 9),
            make_reaching_law("chattering-free", 8, 0.5, 0.01),
            Q="1",
        ),
        r"Q must be a number, a list or a matrix of numbers; got '1'",
    ),
]


def _paper():
    from cpsmc import load_scenario

    return load_scenario(paper_scenario_path())


def _constrained():
    from cpsmc import load_scenario

    return load_scenario(paper_scenario_path(constrained=True))


def _batch(**kwargs):
    from cpsmc import simulate_batch

    scenario = _paper()
    return simulate_batch(scenario.controller(), scenario.x0, network=scenario.network, steps=10, **kwargs)


def _analyze(scenario, steps):
    from cpsmc.analysis.loop import analyze

    return analyze(scenario.controller(), scenario.network, scenario.x0, steps)


API += [
    (
        lambda: _paper().simulate(disturbance=np.full((300, 3), np.nan)),
        r"disturbance\[0, 0\] = nan is not finite",
    ),
    (
        lambda: __import__("cpsmc").Network(None, _paper().network.sc),
        r"ca must be a DelayChain; got NoneType",
    ),
    (lambda: _paper().with_overrides(steps=-1), r"steps = -1 but must be >= 1"),
    (lambda: _paper().with_overrides(seed=-5), r"seed = -5 but must be an integer >= 0"),
    (lambda: _analyze(_paper(), 0), r"steps = 0 but must be >= 1"),
    (lambda: _analyze(_constrained(), 10), r"analyze takes the unconstrained law.*\[constraints\]"),
    (lambda: _batch(seeds=[]), r"seeds is empty; give at least one seed"),
    (lambda: _batch(seeds=[-1]), r"seeds\[0\] = -1 but a seed must be >= 0"),
    (
        lambda: _paper().simulate(rng="abc"),
        r"rng must be None, an integer >= 0, a SeedSequence or a numpy Generator",
    ),
    (lambda: _paper().simulate(rng=-1), r"rng = -1 but a seed must be >= 0"),
    (lambda: Plant(np.zeros((0, 0)), np.zeros((0, 0)), 0.1), r"a plant needs at least one state"),
    (lambda: __import__("cpsmc.qp.constraints").qp.constraints.StateBox(x_max=[]), r"x_max is empty"),
    (
        lambda: __import__("cpsmc.qp.constraints").qp.constraints.OutputBox(np.zeros((0, 3)), y_max=[1.0]),
        r"y_C has shape \(0, 3\); give at least one output row",
    ),
    (
        lambda: __import__("cpsmc.qp.constraints").qp.constraints.ConstraintSet(2, bounds=None),
        r"bounds must be a sequence of StateBox, OutputBox or LinearConstraint",
    ),
    (
        lambda: __import__("cpsmc.network.channel").network.channel.DelayTrace.from_lumped(["0"]),
        r"must hold integers; got '0'",
    ),
    (
        lambda: _paper().controller().law.sequence(np.zeros(2)),
        r"x has shape \(2,\) but the plant has n = 3 states",
    ),
    (
        lambda: __import__("cpsmc.codegen.c_loop").codegen.c_loop.generate(
            _paper().controller(), prefix=None
        ),
        r"prefix must be a string such as 'psmc'; got None",
    ),
    (
        lambda: __import__("cpsmc.io.scenario").io.scenario.parse_scenario(None),
        r"a scenario is a dict of tables \(parsed TOML\); got NoneType",
    ),
    (
        lambda: __import__("cpsmc.realloop").realloop.Faults(flood_rate=float("nan")),
        r"flood_rate = nan but must be a finite",
    ),
]


def test_a_nonlinear_plant_checks_the_state_it_is_stepped_from():
    pytest.importorskip("casadi")
    from cpsmc.model.systems.quadruple_tank import quadruple_tank

    with pytest.raises(ProblemError, match=r"x has shape \(2,\) but the plant has n = 4 states"):
        quadruple_tank().step([1.0, 2.0], [1.0, 1.0])


@pytest.mark.parametrize(("call", "message"), API)
def test_python_api_refuses_bad_values(call, message):
    with pytest.raises(ProblemError, match=message):
        call()


def test_good_values_still_work():
    design_surface(four_state_plant(), [0.5 + 0.1j, 0.5 - 0.1j, 0.2])  # a conjugate pair
    Plant(np.eye(2, dtype=int), [[1], [0]], 1)  # integers are numbers
    InputConstraints(np.int64(2), [-1, -2], 3)


def test_the_nonlinear_example_without_casadi_says_what_to_install(tmp_path, capsys, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "casadi", None)  # as in a base install
    line = run_bad(capsys, ["example", "quadruple-tank", "--out", str(tmp_path / "out")], tmp_path / "out")
    assert line == 'cpsmc: error: nonlinear plants need CasADi: pip install "cpsmc[casadi]"'


# ---- sizes, endless files, overflow, nesting, prefixes, unwritable folders ----------------

MEMORY = r"would take about .* of memory, more than the .* cpsmc allows itself here"


def _edited(tmp_path, pattern, replacement):
    path = tmp_path / "s.toml"
    path.write_text(re.sub(pattern, replacement, PAPER, count=1, flags=re.M))
    return str(path)


@pytest.mark.parametrize(
    ("make_args", "message"),
    [
        (
            lambda t: ["simulate", str(paper_scenario_path()), "--steps", "10000000000"],
            MEMORY + ".*fewer steps",
        ),
        (lambda t: ["simulate", _edited(t, r"^N = .*$", "N = 1000000000")], MEMORY + ".*shorter horizon"),
        (
            lambda t: ["simulate", _edited2(t, ("^N = .*$", "N = 50000"), ("^M = .*$", "M = 50000"))],
            MEMORY,
        ),
        (lambda t: ["simulate", _edited(t, r"^steps = .*$", "steps = 1000000000000")], MEMORY),
        (lambda t: ["loop", str(paper_scenario_path()), "--steps", "1000000000"], MEMORY),
        (lambda t: ["analyze", str(paper_scenario_path()), "--steps", "1000000000"], MEMORY),
        (lambda t: ["analyze", str(paper_scenario_path()), "--runs", "1000000000"], MEMORY + ".*or runs"),
        (
            lambda t: ["simulate", "/dev/zero"],
            r"cannot read scenario file /dev/zero: it is not a regular file \(a pipe, a socket or a device\)",
        ),
        (
            lambda t: ["simulate", str(paper_scenario_path()), "--delays", "/dev/zero"],
            r"--delays: delay file /dev/zero: it is not a regular file",
        ),
        (
            lambda t: ["loop", str(paper_scenario_path()), "--key", "/dev/zero", "--steps", "5"],
            r"--key: the key file /dev/zero: it is not a regular file",
        ),
        (lambda t: ["simulate", _deep(t)], r"nested too deeply to read; flatten them"),
        (
            lambda t: ["codegen", str(paper_scenario_path()), "--prefix", "a" * 300],
            r"--prefix has 300 characters",
        ),
        (
            lambda t: ["codegen", str(paper_scenario_path()), "--prefix", "_Bool"],
            r"starts with _, which C reserves",
        ),
        (lambda t: ["codegen", str(paper_scenario_path()), "--prefix", "while"], r"'while' is a C keyword"),
        (
            lambda t: ["stability-map", str(paper_scenario_path()), "--dropout", "nan,0.1"],
            r"--dropout = 'nan,0.1': give .* a list of finite numbers",
        ),
        (lambda t: ["simulate", _edited(t, r"^Q = .*$", "Q = inf")], r"Q\[0\] = inf is not finite"),
        (
            lambda t: ["loop", str(paper_scenario_path()), "--period", "1e6"],
            r"--period = 1e\+06 s but the real loop",
        ),
    ],
    ids=[
        "steps 1e10",
        "N 1e9",
        "N M 5e4",
        "[simulation] steps 1e12",
        "loop steps 1e9",
        "analyze steps 1e9",
        "analyze runs 1e9",
        "scenario /dev/zero",
        "delays /dev/zero",
        "key /dev/zero",
        "deep TOML",
        "long prefix",
        "reserved prefix",
        "keyword prefix",
        "NaN grid",
        "Q inf",
        "period 1e6",
    ],
)
def test_sizes_and_files_that_cannot_be_handled(tmp_path, capsys, make_args, message):
    import warnings

    out = tmp_path / "out"
    args = make_args(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no RuntimeWarning may come before the error line
        line = run_bad(capsys, [*args, "--out", str(out)], out)
    assert re.search(message, line), line


def _edited2(tmp_path, *edits):
    text = PAPER
    for pattern, replacement in edits:
        text = re.sub(pattern, replacement, text, count=1, flags=re.M)
    path = tmp_path / "s.toml"
    path.write_text(text)
    return str(path)


def _deep(tmp_path):
    path = tmp_path / "deep.toml"
    path.write_text("a = " + "[" * 3000 + "]" * 3000 + "\n")
    return str(path)


def test_delay_files_past_int64_and_a_huge_chain(tmp_path, capsys):
    delays = tmp_path / "d.txt"
    delays.write_text("0\n99999999999999999999999\n")
    line = run_bad(
        capsys,
        ["simulate", str(paper_scenario_path()), "--delays", str(delays), "--out", str(tmp_path / "o")],
        tmp_path / "o",
    )
    assert "line 2: '99999999999999999999999' is too large for a delay" in line
    trace = tmp_path / "t.txt"
    trace.write_text("0\n1\n")
    assert main(["fit-channel", str(trace), "--tau-max", "200000", "--rho-max", "2"]) == 2
    assert re.search(r"200003 states would take about .* use smaller bounds", capsys.readouterr().err)


@pytest.mark.parametrize(
    ("axis", "message"),
    [
        ('"link.tau_max" = [2.5]', r"link.tau_max = 2.5 but must be an integer \(it is never rounded\)"),
        ('"link.rho_max" = [1.7]', r"link.rho_max = 1.7 but must be an integer"),
        ('"dropout_scale" = [nan]', r"dropout_scale = nan but must be a finite number"),
    ],
)
def test_campaign_axes_are_never_truncated(tmp_path, capsys, axis, message):
    path = tmp_path / "c.toml"
    path.write_text(f'[campaign]\nscenario = "paper"\nruns = 2\nseed = 1\n[sweep]\naxes = {{ {axis} }}\n')
    line = run_bad(capsys, ["campaign", str(path), "--out", str(tmp_path / "out")], tmp_path / "out")
    assert re.search(message, line), line


def test_campaigns_too_big_for_memory_write_nothing(tmp_path, capsys):
    path = tmp_path / "c.toml"
    for body, message in (
        ("runs = 1000000000000\nseed = 1\n", r"runs = 1000000000000 over 1 point\(s\) would take about"),
        ("runs = 10\nseed = 1\nsteps = 1000000000\n", r"a run of steps = 1000000000 would take about"),
        (
            'runs = 2\nseed = 1\n[link]\ntau_max = "2"\n[sweep]\naxes = { "link.p_arrive" = [0.9] }\n',
            "link.tau_max = '2'",
        ),
    ):
        path.write_text(f'[campaign]\nscenario = "paper"\n{body}')
        line = run_bad(capsys, ["campaign", str(path), "--out", str(tmp_path / "out")], tmp_path / "out")
        assert re.search(message, line), line
        assert not list(tmp_path.glob("*.lock")) and not list(tmp_path.glob("out*"))


@pytest.mark.parametrize(
    "args",
    [
        ["simulate", str(paper_scenario_path())],
        ["simulate", str(paper_scenario_path()), "--plot"],
        ["reproduce"],
        ["analyze", str(paper_scenario_path())],
        ["stability-map", str(paper_scenario_path())],
        ["codegen", str(paper_scenario_path())],
        ["loop", str(paper_scenario_path()), "--steps", "5"],
        ["bench", "solvers", "--quick"],
        ["example", "quadruple-tank"],
    ],
    ids=lambda a: " ".join(a[:1] + a[2:3]),
)
def test_an_out_that_cannot_be_written_is_refused_before_work(tmp_path, capsys, args):
    """Below a file, and under /proc (read-only folders are only read-only for non-root)."""
    file = tmp_path / "file"
    file.write_text("mine")
    for out in (file / "sub", "/proc/cpsmc-out"):
        code = main([*args, "--out", str(out)])
        err = capsys.readouterr().err
        assert code == 2, err
        assert "Traceback" not in err and err.startswith("cpsmc: error: --out"), err
    assert file.read_text() == "mine" and not os.path.exists("/proc/cpsmc-out")


def test_fit_channel_prints_a_table_the_loader_takes_as_printed(tmp_path, capsys):
    """The printed [channel.ca] table replaces the example's and loads unchanged."""
    from cpsmc import load_scenario

    scenario = load_scenario(paper_scenario_path())
    trace = scenario.network.ca.sample(3000, np.random.default_rng(2))
    path = tmp_path / "t.txt"
    path.write_text("".join(f"{d}\n" for d in trace))
    assert main(["fit-channel", str(path), "--tau-max", "2", "--rho-max", "2"]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith("[channel.ca]\n")
    start, end = PAPER.index("[channel.ca]"), PAPER.index("[channel.sc]")
    edited = tmp_path / "fitted.toml"
    edited.write_text(PAPER[:start] + printed + "\n" + PAPER[end:])
    fitted = load_scenario(edited).network.ca.P
    assert np.allclose(fitted.sum(axis=1), 1.0, atol=1e-12)
    # the often-visited states (0 and 1) of 3000 samples of the same chain
    assert np.abs(fitted[:2] - scenario.network.ca.P[:2]).max() < 0.05


def test_an_out_that_fails_during_the_run_is_one_error_line(tmp_path, capsys, monkeypatch):
    """A write that fails mid-run (a full disk, a folder made read-only): no traceback."""
    import cpsmc._files

    def full(path, *args, **kwargs):
        raise OSError(28, "No space left on device", str(path))

    monkeypatch.setattr(cpsmc._files, "atomic_write_bytes", full)
    monkeypatch.setattr(cpsmc._files, "atomic_write_text", full)
    import cpsmc.io.output

    monkeypatch.setattr(cpsmc.io.output, "atomic_write_text", full, raising=False)
    code = main(["simulate", str(paper_scenario_path()), "--steps", "20", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    lines = err.strip().splitlines()
    assert lines[-1].startswith("cpsmc: error: ") and "No space left on device" in lines[-1], err


@pytest.mark.slow
def test_a_named_pipe_is_refused_instead_of_read(tmp_path):
    """A named pipe nobody writes, given where cpsmc reads a file, is refused at once (one
    line, exit 2) instead of blocking forever: the scenario, a NETSPEC, a [reference]
    file, a --link-delays trace, a posterior folder's channel.toml, a campaign spec and a
    campaign folder's campaign.json. Each command runs in its own process, bounded in time."""
    import os
    import subprocess
    import sys

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    paper = str(paper_scenario_path())
    with_reference = tmp_path / "ref.toml"
    with_reference.write_text(
        paper_scenario_path().read_text() + '\n[reference]\nC_r = [[1.0, 0.0, 0.0]]\nfile = "pipe"\n'
    )
    posterior = tmp_path / "posterior"
    posterior.mkdir()
    for link in ("ca", "sc"):
        (posterior / f"delays_{link}.txt").write_text("0\n1\n0\n")
    os.symlink(fifo, posterior / "channel.toml")
    campaign = tmp_path / "campaign"
    (campaign / "results").mkdir(parents=True)
    (campaign / "results" / "p000-PSMC-closed-form-0000.parquet").write_bytes(b"")
    os.symlink(fifo, campaign / "campaign.json")
    cases = [
        (["check", str(fifo)], "scenario file"),
        (["network", paper, "--net", str(fifo), "--out", str(tmp_path / "n")], "NETSPEC"),
        (["check", str(with_reference)], "[reference] file"),
        (
            ["simulate", paper, "--link-delays", str(fifo), str(fifo), "--out", str(tmp_path / "s")],
            "delay file",
        ),
        (["analyze", paper, "--posterior", str(posterior), "--out", str(tmp_path / "a")], "the bounds file"),
        (["campaign", str(fifo), "--out", str(tmp_path / "c")], "campaign spec"),
        (["campaign", "report", str(campaign)], "campaign.json"),
    ]
    for argv, what in cases:
        done = subprocess.run(
            [sys.executable, "-m", "cpsmc", *argv], capture_output=True, text=True, timeout=120, cwd=tmp_path
        )
        assert done.returncode == 2, (argv, done.stderr)
        assert what in done.stderr and "it is not a regular file" in done.stderr, (argv, done.stderr)
        assert len(done.stderr.strip().splitlines()) == 1, (argv, done.stderr)


@pytest.mark.parametrize("word", ["²", "٣", "1" * 30, "-1", "1.5"])
def test_a_posterior_trace_takes_ascii_digits_only(tmp_path, capsys, word):
    """str.isdigit takes "²" (then int() raises) and "٣" (read as 3): a trace holds
    integers of ASCII digits only, short enough for int64."""
    from cpsmc.cli.main import main

    folder = tmp_path / "traces"
    folder.mkdir()
    (folder / "channel.toml").write_text(
        "[channel.ca]\ntau_max = 1\nrho_max = 1\n[channel.sc]\ntau_max = 1\nrho_max = 1\n"
    )
    (folder / "delays_ca.txt").write_text(f"0\n1\n{word}\n0\n")
    (folder / "delays_sc.txt").write_text("0\n1\n0\n")
    argv = ["analyze", str(paper_scenario_path()), "--posterior", str(folder), "--out", str(tmp_path / "out")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert (
        "one integer >= 0 of at most 18 ASCII digits per line" in err and len(err.strip().splitlines()) == 1
    )
    assert not (tmp_path / "out" / "analysis.json").exists()


@pytest.mark.parametrize(
    ("netspec", "steps", "message"),
    [
        (
            'kind = "p2p"\ntau_max = 1000\nrho_max = 10000\n',
            "200",
            r"with chains of 11001 states \(tau_max \+ rho_max \+ 1\)",
        ),
        ('kind = "p2p"\n', "1000000000", r"the ns-3 run of 1000000000 steps would take about"),
    ],
    ids=["huge chains", "steps 1e9"],
)
def test_a_network_run_too_big_for_memory_is_refused_before_ns3(tmp_path, capsys, netspec, steps, message):
    pytest.importorskip("ns3")
    from cpsmc.cli.main import main

    net = tmp_path / "net.toml"
    net.write_text(netspec)
    argv = [
        "network",
        str(paper_scenario_path()),
        "--net",
        str(net),
        "--steps",
        steps,
        "--out",
        str(tmp_path / "o"),
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o" / "links.parquet").exists()


@pytest.mark.parametrize(
    ("netspec", "what"),
    [
        (
            'kind = "wifi"\n[wifi]\nstations = 1000\nbackground_pps = 1e5\n',
            "1e\\+08 background datagrams a second, 1000 stations",
        ),
        ('kind = "lte"\n[lte]\nstations = 1000\nbackground_pps = 1e5\n', "1000 stations"),
        (
            'kind = "lrwpan"\n[lrwpan]\nnodes = 1000\nbackground_pps = 1e5\n',
            "9.98e\\+07 background datagrams a second, 1000 nodes",
        ),
        (
            'kind = "p2p"\n[p2p]\nrate_bps = 1e12\ncross_load = 10\n',
            "1.25e\\+09 background datagrams a second",
        ),
    ],
    ids=["wifi", "lte", "lrwpan", "p2p"],
)
def test_a_network_run_that_would_take_hours_is_refused_with_the_estimate(
    tmp_path, capsys, monkeypatch, netspec, what
):
    """The NETSPEC maxima ran for days; now the estimate refuses them before ns-3 is built or run."""
    pytest.importorskip("ns3")
    from cpsmc.cli.main import main
    from cpsmc.realloop.ns3 import run

    monkeypatch.setattr(run, "build_program", lambda: pytest.fail("ns-3 built before the estimate"))
    net = tmp_path / "net.toml"
    net.write_text(netspec)
    argv = [
        "network",
        str(paper_scenario_path()),
        "--net",
        str(net),
        "--steps",
        "200",
        "--out",
        str(tmp_path / "o"),
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert re.search(
        r"the ns-3 run of 200 steps on \w+ would take about [0-9.]+ (h|days) \(an estimate: ", err
    ), err
    assert re.search(what, err) and "more than the 1 h cpsmc allows one run; simulate fewer steps" in err, err


def test_the_time_estimate_grows_with_what_ns3_simulates():
    from cpsmc.realloop.ns3.run import estimate_seconds
    from cpsmc.realloop.ns3.spec import parse_netspec

    def wifi(stations, pps):
        return estimate_seconds(
            parse_netspec({"kind": "wifi", "wifi": {"stations": stations, "background_pps": pps}}), 200, 0.01
        )

    assert wifi(10, 100) < wifi(20, 100) < wifi(20, 1000)
    assert estimate_seconds(parse_netspec({"kind": "p2p"}), 400, 0.01) > estimate_seconds(
        parse_netspec({"kind": "p2p"}), 200, 0.01
    )


def test_design_says_why_no_candidate_was_analysed(tmp_path, capsys):
    """design --steps 1e9 names the memory its runs would need, before the search (it
    said "no candidate has both spectral radii <= 0.9", hiding that none was analysed)."""
    from cpsmc.cli.main import main

    path = tmp_path / "di.toml"
    assert main(["init", str(path), "--plant", "double-integrator"]) == 0
    capsys.readouterr()
    assert main(["design", str(path), "--steps", "1000000000", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert "4096 runs of steps = 1000000000 would take about" in err and "use fewer steps or runs" in err
