"""Setpoints and schedules ([reference]): the steady state, every engine about it, tracking
table, the analysis about the equilibrium, and the offset of a constant load."""

import ctypes
import json
import subprocess
from dataclasses import replace

import numpy as np
import pytest

import cpsmc
from cpsmc import DelayTrace, LoopOptions, Reference, load_scenario, paper_scenario_path, simulate
from cpsmc.analysis import analyze
from cpsmc.codegen.c_loop import generate
from cpsmc.errors import ProblemError, ScenarioError
from cpsmc.io.scenario import parse_scenario
from cpsmc.sim.tracking import tracking_metrics

from .conftest import skip_unless_checked


@pytest.fixture(scope="module")
def paper():
    return load_scenario(paper_scenario_path())


@pytest.fixture(scope="module")
def trace(paper):
    return paper.network.sample(200, 3)


def _double_integrator(T=0.01, H=1.0, poles=(0.9,)):
    plant = cpsmc.Plant.from_continuous([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], T)
    law = cpsmc.PSMCLaw(
        cpsmc.PredictionModel(cpsmc.design_surface(plant, list(poles)), 12, 9),
        cpsmc.make_reaching_law("chattering-free", 8.0, 0.5, T),
        H=H,
    )
    return plant, law


def test_the_steady_state_holds_the_reference_and_an_unholdable_one_is_refused(paper):
    plant = paper.plant
    ref = Reference(plant, [[1.0, -0.5], [0.2, 0.3]], times=[0.0, 1.0], C_r=np.eye(3)[:2])
    for xs, us, r in zip(ref.x_s, ref.u_s, ref.values, strict=True):
        np.testing.assert_allclose(plant.A @ xs + plant.B @ us, xs, atol=1e-9)
        np.testing.assert_allclose(ref.C_r @ xs, r, atol=1e-12)
    with pytest.raises(ProblemError, match=r"reference value \[1.0, 2.0, 3.0\] \(row 0.*cannot be held"):
        Reference(plant, [1.0, 2.0, 3.0])  # every state of a 3-state, 2-input plant
    with pytest.raises(ProblemError, match="must start at 0 and increase strictly"):
        Reference(plant, [[1.0], [2.0]], times=[0.0, 0.0], C_r=[[1, 0, 0]])
    with pytest.raises(ProblemError, match="C_r tracks p = 1"):
        Reference(plant, [1.0, 2.0], C_r=[[1, 0, 0]])
    with pytest.raises(ProblemError, match=r"value\[0, 0\] = nan is not finite"):
        Reference(plant, [np.nan], C_r=[[1, 0, 0]])


def test_a_row_is_in_force_from_the_first_step_at_its_time():
    plant = cpsmc.Plant([[1.0]], [[1.0]], 0.1)
    ref = Reference(plant, [[0.0], [1.0], [2.0]], times=[0.0, 1.5, 0.3 * 10])
    rows = ref.row_at(40)
    assert np.flatnonzero(rows == 1)[0] == 15 and np.flatnonzero(rows == 2)[0] == 30


def test_a_setpoint_is_a_change_of_coordinates(paper, trace):
    """About (x_s, u_s) the loop from x0 is the loop about 0 from x0 - x_s: every sample."""
    law = paper.controller().law
    ref = Reference(law.prediction.plant, [0.4, -0.3], C_r=np.eye(3)[:2])
    x_s, u_s = ref.x_s[0], ref.u_s[0]
    shifted = simulate(cpsmc.Controller(law, reference=ref), paper.x0, trace=trace)
    plain = simulate(cpsmc.Controller(law), paper.x0 - x_s, trace=trace)
    np.testing.assert_allclose(shifted.x - x_s, plain.x, rtol=0, atol=1e-9 * np.abs(x_s).max())
    np.testing.assert_allclose(shifted.u - u_s, plain.u, rtol=0, atol=1e-9 * np.abs(u_s).max())
    np.testing.assert_allclose(shifted.s, plain.s, rtol=0, atol=1e-8)
    assert shifted.metrics.settling_time == plain.metrics.settling_time
    np.testing.assert_array_equal(shifted.r, np.tile([0.4, -0.3], (201, 1)))


def test_a_schedule_runs_the_same_in_every_engine(paper):
    law = paper.controller().law
    ref = Reference(law.prediction.plant, [[1.0], [-0.5], [0.25]], times=[0.0, 0.5, 1.2], C_r=[[1, 0, 0]])
    seeds = [1, 2, 3]
    for kind in ("psmc", "hold"):
        controller = cpsmc.Controller(law, kind, reference=ref)
        numpy = cpsmc.simulate_batch(controller, paper.x0, seeds=seeds, network=paper.network, steps=200)
        compiled = cpsmc.simulate_batch(
            controller, paper.x0, seeds=seeds, network=paper.network, steps=200, engine="c"
        )
        for i, seed in enumerate(seeds):
            single = simulate(controller, paper.x0, network=paper.network, steps=200, rng=seed)
            np.testing.assert_array_equal(numpy.x[i], single.x)  # bit for bit
            np.testing.assert_array_equal(numpy.u[i], single.u)
            np.testing.assert_array_equal(numpy.s[i], single.s)
            assert numpy.metrics[i] == single.metrics
            assert numpy.run(i).tracking == single.tracking
        scale = np.abs(numpy.u).max()
        np.testing.assert_allclose(compiled.u, numpy.u, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(compiled.x, numpy.x, rtol=0, atol=1e-12 * np.abs(numpy.x).max())
    # the schedule moves the loop: row 1's steady state is reached, row 0's is left
    single = simulate(cpsmc.Controller(law, reference=ref), paper.x0, network=paper.network, steps=200, rng=1)
    assert abs(single.x[119, 0] - (-0.5)) < 1e-2 and abs(single.x[-1, 0] - 0.25) < 1e-2


def test_the_qp_keeps_its_bounds_absolute_and_equals_the_closed_form_when_none_is_active(paper, trace):
    law = paper.controller().law
    ref = Reference(law.prediction.plant, [0.01], C_r=[[1, 0, 0]])
    x_s, u_s = ref.x_s[0], ref.u_s[0]
    wide = cpsmc.InputConstraints(2, -1e6, 1e6)
    free = cpsmc.Controller(law, reference=ref)
    qp = cpsmc.Controller(law, constraints=wide, solver=cpsmc.SolverConfig("osqp"), reference=ref)
    a, b = simulate(free, paper.x0, trace=trace), simulate(qp, paper.x0, trace=trace)
    np.testing.assert_array_equal(a.u, b.u)  # the fast path: the closed form about x_s itself
    # the limits are absolute: a bound between u_s and the origin is kept by the input
    low = float(np.min(u_s)) - 0.5
    limits = cpsmc.InputConstraints(2, low, 1e6)
    planner = cpsmc.Controller(
        law, constraints=limits, solver=cpsmc.SolverConfig("osqp"), reference=ref
    ).planner()
    result = planner.solve(paper.x0, None, np.full(2, low + 1.0), (x_s, u_s))
    assert result.status is cpsmc.Status.SOLVED
    assert result.U.min() >= low - 1e-6 and not result.fast_path
    run = simulate(
        cpsmc.Controller(law, constraints=limits, solver=cpsmc.SolverConfig("osqp"), reference=ref),
        paper.x0,
        trace=trace,
        options=LoopOptions(u_prev0=np.full(2, low + 1.0)),
    )
    assert np.all(run.u >= low - 1e-6)


def _compile(code, tmp_path):
    (tmp_path / "psmc.h").write_text(code.header)
    (tmp_path / "psmc.c").write_text(code.source)
    library = tmp_path / "libpsmc.so"
    subprocess.run(
        ["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-shared", "-fPIC",
         "-o", str(library), str(tmp_path / "psmc.c")],
        check=True, timeout=120,
    )  # fmt: skip
    return ctypes.CDLL(str(library))


def test_the_generated_sequence_takes_the_reference(paper, tmp_path):
    law = paper.controller().law
    ref = Reference(law.prediction.plant, [0.3, -0.2], C_r=np.eye(3)[:2])
    code = generate(cpsmc.Controller(law, reference=ref))
    assert "psmc_sequence_ref" in code.header and "PSMC_N_REFERENCE 2" in code.header
    assert "psmc_sequence_ref" not in generate(cpsmc.Controller(law)).header
    library = _compile(code, tmp_path)
    double_p = ctypes.POINTER(ctypes.c_double)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, r = rng.normal(size=3), rng.normal(size=2)
        U = np.empty(law.prediction.M * 2)
        library.psmc_sequence_ref(
            np.ascontiguousarray(x).ctypes.data_as(double_p),
            np.ascontiguousarray(r).ctypes.data_as(double_p),
            U.ctypes.data_as(double_p),
        )
        x_s, u_s = ref.steady_state(r)
        expected = law.sequence(x, None, (x_s, u_s)).reshape(-1)
        np.testing.assert_allclose(U, expected, rtol=0, atol=1e-11 * np.abs(expected).max())


def test_the_embedded_qp_takes_the_reference(tmp_path):
    pytest.importorskip("osqp")
    from cpsmc.codegen.embedded import build_embedded

    scenario = load_scenario(paper_scenario_path(constrained=True))
    controller = scenario.controller()
    ref = Reference(controller.law.prediction.plant, [0.5, -0.2], C_r=np.eye(3)[:2])
    controller = replace(controller, reference=ref, solver=cpsmc.SolverConfig("osqp"))
    embedded = build_embedded(controller)
    planner = controller.planner()
    x = scenario.x0
    for _ in range(3):
        U, status, _ = embedded.step(x, np.zeros(2), ref.values[0])
        exact = planner.solve(x, None, np.zeros(2), (ref.x_s[0], ref.u_s[0]))
        assert status is cpsmc.Status.SOLVED and exact.status is cpsmc.Status.SOLVED
        np.testing.assert_allclose(U, exact.U, rtol=0, atol=1e-6 * np.abs(exact.U).max())
        x = 0.5 * x
    U, status, _ = embedded.step(x, np.zeros(2), np.array([np.nan, 0.0]))
    assert status is cpsmc.Status.ERROR and np.isnan(U).all()  # refused, nothing solved


def test_tracking_metrics_of_a_known_response():
    plant = cpsmc.Plant([[1.0]], [[1.0]], 1.0)
    ref = Reference(plant, [[0.0], [2.0]], times=[0.0, 2.0])
    y = np.array([0.0, 0.0, 0.0, 1.0, 2.5, 2.2, 2.03, 2.01, 2.0, 2.0])
    rows = tracking_metrics(ref, y[:, None])
    first, second = rows
    assert first.row == 0 and first.settling_time == 0.0 and first.overshoot == 0.0
    assert second.start == 2.0 and second.step == 2.0
    assert second.overshoot == pytest.approx(25.0)  # 2.5 against 2: 0.5 of a step of 2
    assert second.settling_time == 4.0  # |e| <= 0.04 from y = 2.03 (k = 6), 4 steps after k = 2
    assert second.final_error == 0.0
    assert second.iae == pytest.approx(2 + 1 + 0.5 + 0.2 + 0.03 + 0.01)
    never = tracking_metrics(ref, np.r_[y[:-1], 2.5][:, None])[1]
    assert np.isnan(never.settling_time)


def test_the_reference_table_of_a_scenario(paper, tmp_path):
    data = paper.to_dict()
    data["reference"] = {"C_r": [[1, 0, 0]], "schedule": [[0.0, 1.0], [1.5, -0.5]]}
    scenario = parse_scenario(data)
    assert scenario.controller().reference is scenario.reference
    again = parse_scenario(scenario.to_dict())
    np.testing.assert_array_equal(again.simulate().x, scenario.simulate().x)
    (tmp_path / "ref.csv").write_text("t, r\n0, 1.0\n# the change\n1.5, -0.5\n")
    data["reference"] = {"C_r": [[1, 0, 0]], "file": "ref.csv"}
    from_file = parse_scenario(data, folder=tmp_path)
    np.testing.assert_array_equal(from_file.reference.values, scenario.reference.values)
    bad = {
        "exactly one of value, schedule or file; got value, schedule": {"value": [1.0], "schedule": [[0, 1]]},
        "exactly one of value, schedule or file; got none": {"C_r": [[1, 0, 0]]},
        r"\[reference\] schedule: schedule times \[0.5\] must start at 0": {
            "C_r": [[1, 0, 0]],
            "schedule": [[0.5, 1.0]],
        },
        "unknown key 'values' in \\[reference\\]": {"values": [1.0]},
        "cannot be held": {"value": [1.0, 2.0, 3.0]},
    }
    for message, table in bad.items():
        data["reference"] = table
        with pytest.raises(ScenarioError, match=message):
            parse_scenario(data)
    (tmp_path / "bad.csv").write_text("0, 1\n1.5, x\n")
    data["reference"] = {"C_r": [[1, 0, 0]], "file": "bad.csv"}
    with pytest.raises(ScenarioError, match="line 2 is not numbers"):
        parse_scenario(data, folder=tmp_path)


def test_the_analysis_is_about_the_steady_state(paper):
    law = paper.controller().law
    ref = Reference(law.prediction.plant, [0.4, -0.3], C_r=np.eye(3)[:2])
    about = analyze(cpsmc.Controller(law, reference=ref), paper.network, paper.x0, 30)
    plain = analyze(cpsmc.Controller(law), paper.network, paper.x0 - ref.x_s[0], 30)
    np.testing.assert_array_equal(about.second_moment, plain.second_moment)
    assert about.reference["x_s"] == ref.x_s[0].tolist() and about.reference["until_s"] is None
    mismatched = cpsmc.Plant(paper.plant.A * 1.05, paper.plant.B, paper.plant.T)
    with pytest.raises(ProblemError, match="not at rest at the model's steady state"):
        analyze(cpsmc.Controller(law, reference=ref), paper.network, paper.x0, 30, plant=mismatched)
    with pytest.raises(ProblemError, match="a constant disturbance is not white noise"):
        analyze(
            cpsmc.Controller(law), paper.network, paper.x0, 30, disturbance=cpsmc.Disturbance("constant", 0.1)
        )


def test_only_the_integral_action_removes_the_offset_of_a_constant_load():
    steps, r = 2000, 1.0
    load = np.array([1e-3, 0.0])  # on the position: unmatched
    plant, law = _double_integrator(H=1.0)
    setpoint = Reference(plant, [r], C_r=[[1.0, 0.0]])
    with_feedback = simulate(
        cpsmc.Controller(law, reference=setpoint),
        [0.0, 0.0],
        steps=steps,
        options=LoopOptions(disturbance=np.tile(load, (steps, 1))),
    )
    assert abs(with_feedback.x[-1, 0] - r) > 1e-3
    augmented = cpsmc.integral_augmentation(plant, [[1.0, 0.0]])
    _, integral_law = _double_integrator(H=0.0)
    integral_law = cpsmc.PSMCLaw(
        cpsmc.PredictionModel(cpsmc.design_surface(augmented, [0.95, 0.97]), 12, 9),
        integral_law.reaching,
        H=0.0,
    )
    integral = simulate(
        cpsmc.Controller(integral_law),
        [0.0, 0.0, 0.0],
        steps=steps,
        options=LoopOptions(disturbance=np.tile(np.r_[load, -r], (steps, 1))),
    )
    assert abs(integral.x[-1, 0] - r) < 1e-9


def test_a_constant_disturbance_draws_nothing(paper):
    constant = cpsmc.Disturbance("constant", [-0.01, 0.0, 0.02])
    np.testing.assert_array_equal(constant.sample(4, 3, 1), np.tile([-0.01, 0.0, 0.02], (4, 1)))
    loaded = replace(paper, disturbance=constant).simulate(rng=5, delay_free_reference=False)
    plain = paper.simulate(rng=5, delay_free_reference=False)
    np.testing.assert_array_equal(loaded.delay_applied, plain.delay_applied)  # the links' draws
    with pytest.raises(ProblemError, match="must be a number >= 0"):
        cpsmc.Disturbance("gaussian", -1.0)


@pytest.mark.slow
def test_simulate_and_check_on_the_command_line(tmp_path, capsys):
    from cpsmc.cli.main import main
    from cpsmc.io.scenario import to_toml

    scenario = load_scenario(paper_scenario_path())
    data = scenario.to_dict()
    data["reference"] = {"C_r": [[1, 0, 0]], "schedule": [[0.0, 0.5], [1.0, -0.5]]}
    path = tmp_path / "tracking.toml"
    path.write_text(to_toml(data))
    assert main(["simulate", str(path), "--steps", "200", "--plot", "--out", str(tmp_path / "run")]) == 0
    out = capsys.readouterr().out
    assert "reference row 1 (t = 1 s) output 1 -> -0.5" in out
    header = (tmp_path / "run" / "trajectory.csv").read_text().splitlines()[0]
    assert header.endswith(",r1")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert [row["value"] for row in summary["tracking"]] == [0.5, -0.5]
    assert (tmp_path / "run" / "tracking.csv").exists() and (tmp_path / "run" / "trajectory.png").exists()
    assert np.load(tmp_path / "run" / "trajectory.npz")["r"].shape == (201, 1)
    assert main(["check", str(path)]) == 0
    assert "reference from t = 1 s: r = [-0.5]" in capsys.readouterr().out
    assert main(["check", str(path), "--json"]) == 0
    design = json.loads(capsys.readouterr().out)
    assert len(design["reference"]["rows"]) == 2


@pytest.mark.slow
def test_the_real_loop_schedules_the_reference_at_the_controller(paper, tmp_path):
    from cpsmc.realloop import LoopSettings, run_loop

    data = paper.to_dict()
    data["reference"] = {"C_r": [[1, 0, 0]], "schedule": [[0.0, 0.5], [0.4, -0.5]]}
    scenario = parse_scenario(data)
    delays = scenario.simulate(rng=5, delay_free_reference=False).delay_applied[:80]
    summary = run_loop(scenario, tmp_path, delays=delays, settings=LoopSettings(period=0.01))
    run = np.load(tmp_path / "trajectory.npz")
    assert run["r"].shape == (81, 1) and len(summary["tracking"]) == 2
    # replay equality holds whatever the timing: what the run applied is the simulator's
    assert summary["replayable"] or summary["deadline_misses"] > 0 or summary["events"]["zero_input"] > 0
    if summary["replayable"]:
        replay = scenario.simulate(
            trace=DelayTrace.from_lumped(np.loadtxt(tmp_path / "delays.txt", dtype=int)),
            delay_free_reference=False,
        )
        np.testing.assert_allclose(run["x"], replay.x, rtol=0, atol=1e-9)
        assert abs(run["x"][-1, 0] - (-0.5)) < 0.05  # the second row was followed
    skip_unless_checked(summary, summary["replayable"], "the replay equality")


@pytest.mark.slow
def test_the_c_nodes_take_the_reference(paper, tmp_path):
    from cpsmc.realloop import LoopSettings, run_loop

    data = paper.to_dict()
    data["reference"] = {"C_r": [[1, 0, 0]], "schedule": [[0.0, 0.5], [0.4, -0.5]]}
    scenario = parse_scenario(data)
    delays = scenario.simulate(rng=5, delay_free_reference=False).delay_applied[:80]
    summary = run_loop(scenario, tmp_path, delays=delays, settings=LoopSettings(period=0.01, nodes="c"))
    run = np.load(tmp_path / "trajectory.npz")
    assert summary["node_programs"]["controller"] == "c" and len(summary["tracking"]) == 2
    exact = summary["deadline_misses"] == 0 or np.array_equal(run["delay_applied"], delays)
    if exact:
        simulated = scenario.simulate(trace=DelayTrace.from_lumped(delays), delay_free_reference=False)
        np.testing.assert_allclose(run["x"], simulated.x, rtol=0, atol=1e-12)
    skip_unless_checked(summary, exact, "equality with the simulator")


MOTOR = """
[plant]
A = [[0.0, 1.0], [0.0, -10.0]]
B = [[0.0], [20.0]]
continuous = true
x0 = [0.0, 0.0]
T = 0.01
[surface]
poles = [0.9]
[reaching]
q = 8.0
eps = 0.5
[controller]
N = 12
M = 9
[channel]
compose = "sum"
[channel.ca]
tau_max = 2
rho_max = 2
P = [[0.8, 0.2, 0.0, 0.0, 0.0], [0.6, 0.3, 0.1, 0.0, 0.0], [0.4, 0.3, 0.2, 0.1, 0.0],
     [0.3, 0.3, 0.3, 0.0, 0.1], [0.5, 0.4, 0.1, 0.0, 0.0]]
[channel.sc]
tau_max = 2
rho_max = 2
P = [[0.7, 0.3, 0.0, 0.0, 0.0], [0.5, 0.4, 0.1, 0.0, 0.0], [0.3, 0.3, 0.2, 0.2, 0.0],
     [0.4, 0.2, 0.2, 0.0, 0.2], [0.4, 0.4, 0.2, 0.0, 0.0]]
[simulation]
steps = 200
seed = 2019
[constraints]
u_min = -12.0
u_max = 12.0
du_min = -6.0
du_max = 6.0
[solver]
backend = "osqp"
[reference]
C_r = [[1.0, 0.0]]
schedule = [[0.0, 1.0], [1.0, -0.5]]
"""


@pytest.mark.slow
def test_a_qp_controller_meets_a_reference_change_without_importing_anything(tmp_path):
    """A DC motor with voltage and rate limits tracking a step change: the controller's
    first solve with an active limit comes after the change. Every node imports nothing
    once its step 0 began (the one-time costs are paid before the start time), whatever
    the machine's load; real QP solves happened; and when the run is replayable its
    trajectory is the simulator's and follows the second row."""
    pytest.importorskip("osqp")
    from cpsmc.realloop import LoopSettings, run_loop

    path = tmp_path / "motor.toml"
    path.write_text(MOTOR)
    scenario = load_scenario(path)
    delays = scenario.simulate(rng=3, delay_free_reference=False).delay_applied
    summary = run_loop(scenario, tmp_path / "run", delays=delays, settings=LoopSettings(period=0.01))
    assert summary["late_imports"] == {name: [] for name in summary["late_imports"]}
    counts = summary["qp_counts"]
    assert counts["calls"] > counts["fast_path"] > 0  # the limits were active at some solves
    if summary["replayable"]:
        run = np.load(tmp_path / "run" / "trajectory.npz")
        replay = scenario.simulate(
            trace=DelayTrace.from_lumped(np.loadtxt(tmp_path / "run" / "delays.txt", dtype=int)),
            delay_free_reference=False,
        )
        np.testing.assert_allclose(run["x"], replay.x, rtol=0, atol=1e-9)
        assert abs(run["x"][-1, 0] - (-0.5)) < 0.02
    skip_unless_checked(summary, summary["replayable"], "the replay equality")
