import copy
import sys

import numpy as np
import pytest

from cpsmc import ScenarioError, load_scenario, paper_scenario_path, parse_scenario

if sys.version_info >= (3, 11):
    import tomllib
else:
    import tomli as tomllib

PAPER = tomllib.loads(paper_scenario_path().read_text())


def test_shipped_paper_scenario():
    scenario = load_scenario(paper_scenario_path())
    assert (scenario.N, scenario.M, scenario.law, scenario.kind) == (12, 9, "chattering-free", "psmc")
    assert scenario.network.bound == 8 and scenario.M == scenario.network.bound + 1
    np.testing.assert_array_equal(scenario.x0, [1.2, 0.6, -0.8])
    assert list(scenario.paper_controllers()) == ["PSMC", "#1", "#2"]


def test_round_trip_through_to_dict():
    scenario = load_scenario(paper_scenario_path())
    again = parse_scenario(scenario.to_dict())
    np.testing.assert_array_equal(again.surface.C, scenario.surface.C)
    np.testing.assert_array_equal(again.network.ca.P, scenario.network.ca.P)
    assert again.to_dict() == scenario.to_dict()


def edit(path, value):
    """The paper scenario with one key set (value None deletes it)."""
    data = copy.deepcopy(PAPER)
    *tables, key = path.split(".")
    target = data
    for table in tables:
        target = target[table]
    if value is None:
        del target[key]
    else:
        target[key] = value
    return data


BAD = [
    ("plant.Ax", [[1.0]], r"unknown key 'Ax' in \[plant\]; allowed: A, B, x0, T"),
    ("gain", {}, r"unknown table \[gain\]"),
    ("plant.A", None, r"\[plant\] is missing required key A"),
    ("surface", None, r"missing table \[surface\]"),
    ("plant.A", [[1.0, 2.0]], r"\[plant\] A, B: A has shape \(1, 2\) but must be square"),
    ("plant.x0", [1.0, 2.0], r"\[plant\] x0: x0 has length 2 but must have length 3"),
    ("plant.T", -1, r"\[plant\] T: T = -1 but must be a finite number > 0"),
    ("surface.C", [[1.0, 0.0, 0.0]], r"\[surface\] C: C has shape \(1, 3\) but must be \(m, n\) = \(2, 3\)"),
    ("surface.poles", [-0.5], r"\[surface\] needs exactly one of C or poles"),
    ("reaching.law", "gao", r"\[reaching\] law = 'gao' but must be one of"),
    ("reaching.q", 200.0, r"\[reaching\]: 1 - q T = -1"),
    ("controller.kind", "none", r"\[controller\] kind = 'none' but must be one of \('psmc', 'hold'\)"),
    ("controller.N", 0, r"\[controller\] N: N = 0 but must be >= 1"),
    ("controller.Q", [1.0, 2.0], r"\[controller\]: Q has 2 entries but a diagonal needs 12"),
    ("controller.M", 13, r"\[controller\]: Psi' Q Psi \+ R is not positive definite"),
    ("channel.compose", "max", r"\[channel\] compose = 'max' but must be one of"),
    (
        "channel.ca.P",
        [[0, 0, 0, 0, 1.0]] * 5,
        r"\[channel.ca\]: P\[0, 4\] = 1 but the delay grows by at most one step per sample",
    ),
    (
        "channel.sc.P",
        [[0.7, 0.2, 0, 0, 0]] + PAPER["channel"]["sc"]["P"][1:],
        r"\[channel.sc\]: row 0 of P sums to 0.9; each row must sum to 1",
    ),
    ("channel.sc.tau_max", 3, r"\[channel.sc\]: P has shape \(5, 5\) but must be \(6, 6\)"),
    ("channel.ca.foo", 1, r"unknown key 'foo' in \[channel.ca\]"),
    ("simulation.steps", 0, r"\[simulation\] steps: steps = 0 but must be >= 1"),
    ("simulation.seed", -3, r"\[simulation\] seed = -3 but must be an integer >= 0"),
    (
        "plant.disturbance",
        {"kind": "gaussian", "scale": [1.0, 2.0]},
        r"\[plant.disturbance\]: scale has 2 entries but n = 3",
    ),
    ("plant.disturbance", {"kind": "gaussian"}, r"\[plant.disturbance\] is missing required key scale"),
    ("plant.B_true", [[1.0, 0.0]], r"\[plant\] A_true, B_true: B has shape \(1, 2\) but must be \(3, \?\)"),
]


@pytest.mark.parametrize(("path", "value", "message"), BAD, ids=[b[0] for b in BAD])
def test_bad_scenarios_name_file_table_and_key(path, value, message):
    with pytest.raises(ScenarioError, match=message) as info:
        parse_scenario(edit(path, value), source="my.toml")
    assert str(info.value).startswith("my.toml: ")


def test_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        load_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\nA = 1")
    with pytest.raises(ScenarioError, match=r"bad.toml: invalid TOML"):
        load_scenario(bad)


def test_channel_optional_when_a_trace_is_given():
    data = edit("channel", None)
    with pytest.raises(ScenarioError, match=r"missing table \[channel\]"):
        parse_scenario(data)
    assert parse_scenario(data, need_channel=False).network is None


def test_defaults_and_designed_surface():
    data = edit("surface.C", None)
    data["surface"]["poles"] = [-0.5]
    del data["simulation"]
    del data["controller"]["Q"]
    scenario = parse_scenario(data)
    np.testing.assert_allclose(scenario.surface.sliding_poles(), [-0.5], atol=1e-10)
    assert scenario.steps == 300 and scenario.seed is None


def test_mismatch_and_continuous_plant():
    data = edit("plant.A_true", (np.array(PAPER["plant"]["A"]) * 1.01).tolist())
    scenario = parse_scenario(data)
    np.testing.assert_allclose(scenario.true_plant.A, np.array(PAPER["plant"]["A"]) * 1.01)
    np.testing.assert_array_equal(scenario.true_plant.B, scenario.plant.B)
    cont = edit("plant.continuous", True)
    assert not np.allclose(parse_scenario(cont).plant.A, scenario.plant.A)


def test_overrides_revalidate():
    scenario = load_scenario(paper_scenario_path())
    assert scenario.with_overrides(N=9, M=9).controller().law.prediction.Psi.shape == (18, 18)
    with pytest.raises(ScenarioError, match="not positive definite"):
        scenario.with_overrides(N=3)


CONSTRAINED = tomllib.loads(paper_scenario_path(constrained=True).read_text())


def edit_constrained(path, value):
    data = copy.deepcopy(CONSTRAINED)
    table, key = path.split(".")
    if value is None:
        del data[table][key]
    else:
        data[table][key] = value
    return data


def test_shipped_constrained_scenario():
    scenario = load_scenario(paper_scenario_path(constrained=True))
    np.testing.assert_array_equal(scenario.constraints.u_max, [40, 40])
    np.testing.assert_array_equal(scenario.constraints.du_min, [-20, -20])
    np.testing.assert_array_equal(scenario.u_prev0, [0, 0])
    assert scenario.solver.backend == "daqp" and scenario.solver.fallback == "previous"
    controller = scenario.controller()
    assert controller.constraints is scenario.constraints and controller.solver is scenario.solver
    again = parse_scenario(scenario.to_dict())
    assert again.solver == scenario.solver
    np.testing.assert_array_equal(again.constraints.u_min, scenario.constraints.u_min)


BAD_CONSTRAINTS = [
    ("constraints.u_max", -50.0, r"\[constraints\]: u_min\[0\] = -40 > u_max\[0\] = -50"),
    (
        "constraints.du_min",
        [1.0, -1.0],
        r"\[constraints\]: du_min\[0\] = 1, du_max\[0\] = 20: the rate range must contain 0",
    ),
    (
        "constraints.u_min",
        [1.0, 2.0, 3.0],
        r"\[constraints\]: u_min has 3 entries but there are m = 2 inputs",
    ),
    ("constraints.u_prev0", [1.0, 2.0, 3.0], r"\[constraints\] u_prev0: u_prev0 has 3 entries"),
    ("constraints.u_prev0", float("inf"), r"\[constraints\] u_prev0: u_prev0\[0\] = inf is not finite"),
    (
        "constraints.umax",
        1.0,
        r"unknown key 'umax' in \[constraints\]; allowed: u_min, u_max, du_min, du_max, u_prev0",
    ),
    ("solver.backend", "gurobi", r"\[solver\]: backend = 'gurobi': unknown family"),
    ("solver.backend", "qpsolvers", r"\[solver\]: backend = 'qpsolvers' needs a solver after the colon"),
    ("solver.fallback", "retry", r"\[solver\]: fallback = 'retry' but must be one of"),
    ("solver.options", "tight", r"\[solver\]: options must be a table of solver settings"),
    ("solver.fast_path", "yes", r"\[solver\]: fast_path must be true or false"),
    ("solver.tolerance", 1e-3, r"unknown key 'tolerance' in \[solver\]"),
]


@pytest.mark.parametrize(("path", "value", "message"), BAD_CONSTRAINTS, ids=[b[0] for b in BAD_CONSTRAINTS])
def test_bad_constraint_and_solver_keys(path, value, message):
    with pytest.raises(ScenarioError, match=message) as info:
        parse_scenario(edit_constrained(path, value), source="c.toml")
    assert str(info.value).startswith("c.toml: ")


def test_solver_needs_constraints():
    data = copy.deepcopy(CONSTRAINED)
    del data["constraints"]
    with pytest.raises(ScenarioError, match=r"\[solver\] needs a \[constraints\] table"):
        parse_scenario(data)


def test_infinite_limits_are_written_as_toml_inf():
    data = edit_constrained("constraints.du_max", float("inf"))
    data["constraints"]["du_min"] = -float("inf")
    scenario = parse_scenario(data)
    assert not scenario.constraints.has_rate_limits


def test_with_backend_keeps_the_other_solver_settings():
    scenario = load_scenario(paper_scenario_path(constrained=True)).with_backend("osqp")
    assert scenario.solver.backend == "osqp" and scenario.solver.fallback == "previous"
    with pytest.raises(ScenarioError, match=r"\[solver\] backend: backend = 'nope'"):
        scenario.with_backend("nope")


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(steps=-5), r"\[simulation\]: steps = -5 but must be >= 1"),
        (dict(steps=2.5), r"\[simulation\]: steps must be an integer >= 1; got 2.5"),
        (dict(seed="abc"), r"\[simulation\] seed = 'abc' but must be an integer >= 0"),
        (dict(seed=-5), r"\[simulation\] seed = -5 but must be an integer >= 0"),
        (dict(x_tolerance=-1), r"\[simulation\]: x_tolerance = -1 but must be a finite number > 0"),
        (dict(kind="fast"), r"\[controller\] kind = 'fast' but must be one of \('psmc', 'hold'\)"),
        (dict(law="smooth"), r"\[reaching\] law = 'smooth' but must be one of"),
        (dict(x0=[1.0, 2.0]), r"\[plant\] x0: x0 has"),
        (dict(network="paper"), r"network must be a Network or None; got str"),
        (dict(N=0), r"\[controller\]"),
        (dict(bogus=1), r"^'bogus' is not a scenario field; fields: H, M, N"),
    ],
)
def test_with_overrides_validates_every_change(change, message):
    scenario = load_scenario(paper_scenario_path())
    with pytest.raises(ScenarioError, match=message):
        scenario.with_overrides(**change)


@pytest.mark.slow
def test_state_and_input_names_label_the_files_and_round_trip(tmp_path, capsys):
    import json

    from cpsmc import load_scenario, paper_scenario_path
    from cpsmc.cli.main import main

    text = (
        paper_scenario_path()
        .read_text()
        .replace(
            "T = 0.01\n",
            'T = 0.01\nstate_names = ["n_L", "n_H", "p_3"]\nstate_units = ["%", "%", "%"]\ninput_names = ["m_f", "A_8"]\n',
            1,
        )
    )
    path = tmp_path / "named.toml"
    path.write_text(text)
    scenario = load_scenario(path)
    assert scenario.signal_names.state_label(0) == "n_L (%)" and scenario.signal_names.input_label(1) == "A_8"
    assert (
        main(
            [
                "simulate",
                str(path),
                "--steps",
                "20",
                "--plot",
                "--log",
                "--format",
                "svg",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 0
    )
    header = (tmp_path / "o" / "trajectory.csv").read_text().splitlines()[0]
    assert header == "k,t,n_L,n_H,p_3,s1,s2,m_f,A_8,delay_lumped,delay_applied"
    figure = (tmp_path / "o" / "trajectory.svg").read_text()
    assert "n_L (%)" in figure and "m_f" in figure
    recorded = json.loads((tmp_path / "o" / "summary.json").read_text())["scenario"]["plant"]
    assert recorded["state_names"] == ["n_L", "n_H", "p_3"] and recorded["input_units"] == ["", ""]
    # a scenario without names keeps x1 .. and u1 ..
    assert load_scenario(paper_scenario_path()).signal_names.states == ("x1", "x2", "x3")
    path.write_text(text.replace('input_names = ["m_f", "A_8"]', 'input_names = ["m_f"]'))
    assert main(["simulate", str(path), "--out", str(tmp_path / "bad")]) == 2
    assert "input_names has 1 entries but must have 2" in capsys.readouterr().err


# ---- the one declaration of the keys (cpsmc.io.schema) ---------------------------------


def test_docs_scenario_key_tables_are_generated_from_the_declaration():
    """docs/scenario.md's key tables are what cpsmc.io.schema renders (regenerate with
    ``python -c "import cpsmc.io.schema as s; s.write_page('docs/scenario.md')"``)."""
    from pathlib import Path

    from cpsmc.io import schema

    page = (Path(__file__).resolve().parent.parent / "docs" / "scenario.md").read_text()
    assert schema.update_page(page) == page, "docs/scenario.md is stale: regenerate its key tables"
    shown = schema.page_tables(page)
    assert sorted(shown) == sorted(t.name for t in schema.TABLES if t.name != "channel.sc")
    assert schema.table("channel.ca").keys == schema.table("channel.sc").keys  # one block shows both


def test_the_parser_takes_its_defaults_from_the_declaration(tmp_path):
    """A file that leaves every optional key out gets the declared defaults."""
    import dataclasses

    from cpsmc.io import schema
    from cpsmc.qp import SolverConfig
    from cpsmc.sim import DEFAULT_X_TOLERANCE

    data = {
        "plant": {"A": [[1.0, 0.01], [0.0, 1.0]], "B": [[5e-5], [0.01]], "x0": [1.0, 0.0], "T": 0.01},
        "surface": {"poles": [0.9]},
        "reaching": {"q": 8.0, "eps": 0.5},
        "controller": {"N": 12, "M": 9},
        "simulation": {},
        "constraints": {"u_max": 10.0},
        "solver": {},
    }
    scenario = parse_scenario(data, need_channel=False)
    d = schema.default
    assert (scenario.law, scenario.kind) == (d("reaching", "law"), d("controller", "kind"))
    assert (scenario.Q, scenario.R, scenario.H) == (
        d("controller", "Q"),
        d("controller", "R"),
        d("controller", "H"),
    )
    assert (scenario.steps, scenario.x_tolerance) == (
        d("simulation", "steps"),
        d("simulation", "x_tolerance"),
    )
    assert d("simulation", "x_tolerance") == DEFAULT_X_TOLERANCE
    assert scenario.u_prev0.tolist() == [d("constraints", "u_prev0")]
    solver = scenario.solver
    for field in dataclasses.fields(SolverConfig):
        if field.name in schema.SCHEMA["solver"]:
            assert getattr(solver, field.name) == d("solver", field.name), field.name
    with_channel = {**data, "channel": {"ca": {"tau_max": 0, "rho_max": 0, "P": [[1.0]]},
                                        "sc": {"tau_max": 0, "rho_max": 0, "P": [[1.0]]}}}  # fmt: skip
    assert parse_scenario(with_channel).network.compose == d("channel", "compose")


@pytest.mark.parametrize("plant", ["paper", "double-integrator"])
def test_the_starter_writes_every_declared_key_with_its_description(plant):
    import re

    from cpsmc.io import schema
    from cpsmc.io.starter import starter_scenario

    text = starter_scenario(plant)
    for declared in schema.TABLES:
        if declared.name == "plant.disturbance":
            continue  # inline: the value of [plant] disturbance
        section = re.search(rf"^(# )?\[{re.escape(declared.name)}\]\n(.*?)(?=^(# )?\[|\Z)", text, re.M | re.S)
        assert section, declared.name
        for key in declared.keys:
            if f"{declared.name}.{key.name}" in {t.name for t in schema.TABLES}:
                continue  # a sub-table
            if declared.name == "constraints" and key.name in {
                "x_min",
                "y_C",
                "y_min",
                "y_max",
                "soft_l1",
                "soft_l2",
            }:
                continue  # left to docs/constrained.md: the starter shows one bound of each kind
            if declared.name == "solver" and key.name not in {"backend", "fallback"}:
                continue
            line = re.search(rf"^(# )?{re.escape(key.name)} = [^#]*?# (.*)$", section.group(2), re.M)
            assert line, f"[{declared.name}] {key.name}"
            assert line.group(2).startswith(key.doc), f"[{declared.name}] {key.name}"
    assert load_scenario_text(text)


def load_scenario_text(text):
    import tomllib

    return parse_scenario(tomllib.loads(text))


def test_check_lists_the_keys_a_file_leaves_to_their_defaults(tmp_path, capsys):
    import json

    from cpsmc.cli.main import main

    path = tmp_path / "s.toml"
    text = paper_scenario_path().read_text().replace('law = "chattering-free"\n', "")
    path.write_text(text)
    assert main(["check", "--json", str(path)]) == 0
    defaults = json.loads(capsys.readouterr().out)["defaults"]
    assert defaults["reaching"] == {"law": '"chattering-free"'}
    # not latency_in_model, which means nothing without a latency
    assert defaults["plant"] == {"continuous": "false", "input_latency": "0.0", "held_inputs": "0"}


def test_the_paper_starter_is_the_paper_example():
    """`cpsmc init --plant paper` is the shipped example: the paper's surface matrix C
    (not a pole design that would give another C), hence the paper's gains and loop."""
    from cpsmc.io.starter import starter_scenario

    starter = load_scenario_text(starter_scenario("paper"))
    paper = load_scenario(paper_scenario_path())
    np.testing.assert_array_equal(starter.surface.C, [[0.5028, 1, 0], [24.5525, 0, 1]])
    gain = starter.controller().law.stacked_gain
    np.testing.assert_array_equal(gain, paper.controller().law.stacked_gain)
    np.testing.assert_array_equal(starter.plant.A, paper.plant.A)
    for link in ("ca", "sc"):
        np.testing.assert_array_equal(getattr(starter.network, link).P, getattr(paper.network, link).P)
    assert starter.network.compose == paper.network.compose
