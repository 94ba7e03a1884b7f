"""Bad input of every kind gets one clean error line (exit 2) before any work, through the
command line and through the Python API: a table of input -> exact message."""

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
