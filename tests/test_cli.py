"""The command line end to end, in temporary folders."""

import csv
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from cpsmc import paper_scenario_path
from cpsmc.cli.main import main

SMALL = """
[plant]
A = [[-0.8641, 0.1491, -0.01559], [-0.0073, 0.9445, -0.00532], [0.4759, -0.08775, 0.5990]]
B = [[0.01935, 0.00468], [0.01731, 0.01059], [0.1853, -0.0959]]
x0 = [1.2, 0.6, -0.8]
T = 0.01
[surface]
C = [[0.5028, 1.0, 0.0], [24.5525, 0.0, 1.0]]
[reaching]
q = 8.0
eps = 0.5
[controller]
N = 6
M = 5
"""
CHANNEL = """
[channel.ca]
tau_max = 2
rho_max = 2
P = [[0.8, 0.2, 0, 0, 0], [0.6, 0.3, 0.1, 0, 0], [0.4, 0.3, 0.2, 0.1, 0], [0.3, 0.3, 0.3, 0, 0.1], [0.5, 0.4, 0.1, 0, 0]]
[channel.sc]
tau_max = 1
rho_max = 1
P = [[0.7, 0.3, 0], [0.5, 0.4, 0.1], [0.6, 0.4, 0]]
[simulation]
steps = 40
seed = 5
"""


@pytest.fixture
def small(tmp_path):
    path = tmp_path / "small.toml"
    path.write_text(SMALL + CHANNEL)
    return path


def test_simulate_writes_npz_csv_and_summary(small, tmp_path):
    out = tmp_path / "run"
    assert main(["simulate", str(small), "--out", str(out)]) == 0
    data = np.load(out / "trajectory.npz")
    assert data["x"].shape == (41, 3) and data["u"].shape == (40, 2) and data["s"].shape == (41, 2)
    assert data["t"].shape == (41,) and data["delay_lumped"].shape == data["delay_applied"].shape == (40,)
    rows = list(csv.reader((out / "trajectory.csv").open()))
    assert rows[0][:5] == ["k", "t", "x1", "x2", "x3"] and len(rows) == 42
    np.testing.assert_allclose([float(v) for v in rows[1][2:5]], data["x"][0])
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 5 and summary["controller"] == "PSMC"
    assert summary["scenario"]["controller"]["N"] == 6
    assert set(summary["metrics"]) >= {"settling_time", "iae_x", "tv_u", "delay_invariance"}
    assert "numpy" in summary["versions"]
    # the same seed again: the same trajectory, bit for bit
    assert main(["simulate", str(small), "--out", str(tmp_path / "again")]) == 0
    np.testing.assert_array_equal(np.load(tmp_path / "again" / "trajectory.npz")["x"], data["x"])


def test_overrides(small, tmp_path):
    out = tmp_path / "hold"
    assert (
        main(
            [
                "simulate",
                str(small),
                "--controller",
                "hold",
                "--law",
                "classic",
                "--seed",
                "9",
                "--steps",
                "25",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 9 and summary["scenario"]["controller"]["kind"] == "hold"
    assert summary["scenario"]["reaching"]["law"] == "classic"
    assert np.load(out / "trajectory.npz")["u"].shape == (25, 2)


def test_delays_file_replaces_the_channel(tmp_path):
    scenario = tmp_path / "nochannel.toml"
    scenario.write_text(SMALL)
    delays = tmp_path / "d.txt"
    delays.write_text("# lumped delay per step\n0\n1\n2\n3\n4\n0\n1\n\n2\n")
    out = tmp_path / "trace"
    assert main(["simulate", str(scenario), "--delays", str(delays), "--out", str(out)]) == 0
    data = np.load(out / "trajectory.npz")
    np.testing.assert_array_equal(data["delay_lumped"], [0, 1, 2, 3, 4, 0, 1, 2])
    assert data["u"].shape == (8, 2)
    # N = 6, M = 5 and delays <= 4: invariance is not exact (N > M), but finite
    summary = json.loads((out / "summary.json").read_text())
    assert summary["delays"].startswith("file")


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (
            "0\n1\n0\n2\n",
            "delays .*d.txt\\[3\\] = 2 but .*\\[2\\] = 0: the logic ZOH lets the delay grow by at most one",
        ),
        ("0\n-1\n", "is negative"),
        ("1\n", "> k = 0"),
        ("0\nabc\n", "line 2: 'abc' is not an integer"),
        ("# nothing\n", "holds no delay"),
    ],
)
def test_bad_delays_file(tmp_path, capsys, content, message):
    scenario = tmp_path / "s.toml"
    scenario.write_text(SMALL)
    delays = tmp_path / "d.txt"
    delays.write_text(content)
    out = tmp_path / "never"
    assert main(["simulate", str(scenario), "--delays", str(delays), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cpsmc: error: ")
    assert re.search(message, err), err
    assert not out.exists()  # nothing ran


def test_bad_scenario_reports_before_running(tmp_path, capsys):
    scenario = tmp_path / "s.toml"
    scenario.write_text(SMALL + CHANNEL + "\n[extra]\n")
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "x")]) == 2
    assert "unknown table [extra]" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
    nochannel = tmp_path / "n.toml"
    nochannel.write_text(SMALL)
    assert main(["simulate", str(nochannel), "--out", str(tmp_path / "y")]) == 2
    assert "missing table [channel]" in capsys.readouterr().err


def test_steps_and_delays_must_agree(tmp_path, capsys):
    scenario = tmp_path / "s.toml"
    scenario.write_text(SMALL)
    delays = tmp_path / "d.txt"
    delays.write_text("0\n1\n")
    assert (
        main(
            ["simulate", str(scenario), "--delays", str(delays), "--steps", "5", "--out", str(tmp_path / "o")]
        )
        == 2
    )
    assert "--steps 5 but --delays" in capsys.readouterr().err


@pytest.mark.slow
def test_reproduce_small(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["reproduce", "--out", str(out), "--steps", "80", "--seed", "3"]) == 0
    for name in [
        "fig03_delays.png",
        "fig04_x1.png",
        "fig05_x2.png",
        "fig06_x3.png",
        "fig07_u1.png",
        "fig08_u2.png",
        "fig09_s1.png",
        "fig10_s2.png",
        "metrics.md",
        "metrics.csv",
        "verdicts.md",
        "delay_invariance.md",
        "summary.json",
    ]:
        assert (out / name).stat().st_size > 0, name
    summary = json.loads((out / "summary.json").read_text())
    from .conftest import assert_written_as

    assert_written_as(summary, "cpsmc.studies.reproduce.ReproductionSummary")
    assert summary["seed"] == 3 and set(summary["metrics"]) == {"PSMC", "#1", "#2"}
    exact = [row for row in summary["delay_invariance"] if row["N"] == row["M"]]
    assert exact and all(row["error"] < 1e-9 for row in exact)
    table = (out / "metrics.md").read_text().splitlines()
    assert table[0].startswith("| controller |") and len(table) == 5
    assert "verdict" in (out / "verdicts.md").read_text()
    assert "holds" in capsys.readouterr().out


@pytest.mark.slow
def test_reproduce_matches_simulate_for_the_same_seed(tmp_path):
    assert main(["reproduce", "--out", str(tmp_path / "r"), "--steps", "50", "--seed", "8"]) == 0
    assert (
        main(
            [
                "simulate",
                str(paper_scenario_path()),
                "--steps",
                "50",
                "--seed",
                "8",
                "--out",
                str(tmp_path / "s"),
            ]
        )
        == 0
    )
    a = np.load(tmp_path / "r" / "trajectory_psmc.npz")
    b = np.load(tmp_path / "s" / "trajectory.npz")
    np.testing.assert_array_equal(a["x"], b["x"])


def test_fit_channel(tmp_path, capsys):
    from cpsmc import DelayChain

    from .conftest import PI

    trace = tmp_path / "ca.txt"
    trace.write_text("\n".join(map(str, DelayChain(2, 2, PI).sample(20000, rng=1))))
    assert main(["fit-channel", str(trace), "--tau-max", "2", "--rho-max", "2"]) == 0
    out = capsys.readouterr().out
    assert "P = [[0.8" in out or "P = [[0.79" in out or "P = [[0.80" in out


@pytest.mark.slow
def test_python_m_and_version():
    done = subprocess.run([sys.executable, "-m", "cpsmc", "--version"], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.startswith("cpsmc ")
    bad = subprocess.run(
        [sys.executable, "-m", "cpsmc", "simulate", "nowhere.toml", "--out", "x"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "cannot read scenario file nowhere.toml" in bad.stderr


@pytest.mark.slow
def test_reproduce_over_seeds(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["reproduce", "--out", str(out), "--steps", "60", "--seeds", "3"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    rows = summary["verdicts_over_seeds"]
    assert rows and all(row["seeds"] == 3 and 0 <= row["holds"] <= 3 for row in rows)
    exact = [row for row in summary["delay_invariance_over_seeds"] if row["N"] == row["M"]]
    assert exact[0]["max"] < 1e-9
    assert (out / "delay_invariance_over_seeds.md").exists()
    assert "/3]" in capsys.readouterr().out


def test_simulate_constrained_with_backend(tmp_path):
    out = tmp_path / "qp"
    assert (
        main(
            [
                "simulate",
                str(paper_scenario_path(constrained=True)),
                "--steps",
                "40",
                "--backend",
                "closed-form-clip",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["solver"]["backend"] == "closed-form-clip"
    assert summary["scenario"]["solver"]["backend"] == "closed-form-clip"
    assert set(summary["events"]) >= {"actuator_clipped", "rate_violations"}
    data = np.load(out / "trajectory.npz")
    assert data["qp_status"].shape == (40,) and np.all(np.abs(data["u"]) <= 40)


def test_backend_errors(tmp_path, capsys):
    assert (
        main(["simulate", str(paper_scenario_path()), "--backend", "daqp", "--out", str(tmp_path / "a")]) == 2
    )
    assert "has no [constraints] table to solve against" in capsys.readouterr().err
    assert (
        main(
            [
                "simulate",
                str(paper_scenario_path(constrained=True)),
                "--backend",
                "gurobi",
                "--out",
                str(tmp_path / "b"),
            ]
        )
        == 2
    )
    assert "unknown family 'gurobi'" in capsys.readouterr().err
    assert main(["reproduce", "--backend", "daqp", "--out", str(tmp_path / "c")]) == 2
    assert "--backend goes with --constrained" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_backends_command(capsys):
    assert main(["backends"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("backend") and "closed-form-clip" in out and "daqp" in out


@pytest.mark.requires("daqp")
@pytest.mark.slow
def test_reproduce_constrained_small(tmp_path, capsys):
    out = tmp_path / "con"
    assert main(["reproduce", "--constrained", "--out", str(out), "--steps", "60"]) == 0
    summary = json.loads((out / "constrained_summary.json").read_text())
    from .conftest import assert_written_as

    assert_written_as(summary, "cpsmc.studies.reproduce.ConstrainedSummary")
    first = summary["first_input_PSMC"]
    np.testing.assert_allclose(first["daqp"], [20, 20], atol=1e-9)
    np.testing.assert_allclose(first["closed-form-clip"], [20, -20], atol=1e-12)
    np.testing.assert_allclose(first["closed-form"], [40, -40])  # planned 77, -83: saturated
    assert len(summary["metrics"]) == 15  # 3 controllers x (closed form, clip, QP, QP + x3 bound hard, soft)
    assert summary["state_bound"] == "x3 <= 4"
    hard = summary["metrics"]["PSMC / daqp, x3 <= 4 hard"]
    free = summary["metrics"]["PSMC / closed-form"]
    assert free["max x3"] > 10 and free["steps breaking x3 <= 4"] > 0
    assert hard["max x3"] < 4.01  # the bound holds up to the delay's excess
    assert summary["metrics"]["PSMC / daqp, x3 <= 4 soft"]["steps breaking x3 <= 4"] <= 2
    for name in ("x1", "x2", "x3", "u1", "u2", "s1", "s2"):
        assert (out / f"constrained_{name}.png").stat().st_size > 0
    assert "| PSMC | daqp |" in (out / "constrained_metrics.md").read_text()


def test_library_errors_name_parameters_and_the_cli_names_flags():
    from cpsmc.cli.main import command_line_message
    from cpsmc.errors import CPSMCError

    assert (
        command_line_message(CPSMCError("out x is an existing file", parameter="out"))
        == "--out x is an existing file"
    )
    assert (
        command_line_message(
            CPSMCError("resume: x was made with another spec. Choose another out", parameter="resume")
        )
        == "--resume: x was made with another spec. Choose another --out"
    )
    assert (
        command_line_message(
            CPSMCError("x holds 5 chunk files; pass resume=True to finish it", parameter="resume")
        )
        == "x holds 5 chunk files; pass --resume to finish it"
    )
    # without a parameter the message is the library's, word for word
    assert (
        command_line_message(CPSMCError("backend = 'x': unknown family")) == "backend = 'x': unknown family"
    )


def test_every_command_has_a_description_and_no_doubled_percent(capsys):
    """--help of each command describes it, and prints 10%, never 10%%."""
    from cpsmc.cli.main import build_parser

    parser = build_parser()
    commands = parser._subparsers._group_actions[0].choices  # argparse keeps them here
    for name, sub in commands.items():
        assert sub.description, f"cpsmc {name} --help has no description"
        assert "%%" not in sub.format_help(), name


@pytest.mark.slow
def test_init_writes_starters_that_load_and_check_prints_their_design(tmp_path, capsys):
    import json

    from cpsmc import load_scenario
    from cpsmc._validation import parse_toml
    from cpsmc.cli.main import main

    plants = ["paper", "double-integrator"]
    try:
        import casadi  # noqa: F401

        plants.append("quadruple-tank")
    except ImportError:
        pass
    for plant in plants:
        path = tmp_path / f"{plant}.toml"
        assert main(["init", str(path), "--plant", plant]) == 0
        text = path.read_text()
        assert "z-plane" in text and "# [constraints]" in text and "# [analysis]" in text
        scenario = load_scenario(path)  # loads as written
        # every optional table is there, commented: uncommented it loads too
        opened = (
            text.replace("# [constraints]", "[constraints]")
            .replace("# u_min", "u_min")
            .replace("# u_max", "u_max")
        )
        parse_toml(opened, "opened")
        capsys.readouterr()
        assert main(["check", str(path), "--json"]) == 0
        design = json.loads(capsys.readouterr().out)
        assert design["plant"]["n"] == scenario.plant.n_states
        assert design["sliding_pole_radius"] < 1.0 and design["mean_square"]["spectral_radius"] > 0
    assert main(["init", str(tmp_path / "paper.toml")]) == 2
    assert "exists; give another file, or --force" in capsys.readouterr().err
    assert main(["init", str(tmp_path / "paper.toml"), "--force", "--plant", "double-integrator"]) == 0
    assert "A = [[1.0, 0.01]" in (tmp_path / "paper.toml").read_text()


@pytest.mark.slow
def test_check_agrees_with_the_analysis_and_refuses_bad_files(tmp_path, capsys):
    import json

    from cpsmc import load_scenario, paper_scenario_path
    from cpsmc.analysis import analyze
    from cpsmc.cli.main import main

    assert main(["check", str(paper_scenario_path()), "--json"]) == 0
    design = json.loads(capsys.readouterr().out)
    scenario = load_scenario(paper_scenario_path())
    result = analyze(scenario.controller(), scenario.network, scenario.x0, 1)
    assert design["mean_square"]["spectral_radius"] == result.spectral_radius
    assert design["invariance_exact"] is False and design["invariance_residuals"]["0"] == 0.0
    assert design["reaching"]["band"] == scenario.controller().law.reaching.eta
    assert main(["check", str(paper_scenario_path())]) == 0
    text = capsys.readouterr().out
    assert "sliding poles (z-plane): 0.08714" in text and "spectral radius 0.568768" in text
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\nA = 1\n")
    assert main(["check", str(bad)]) == 2
    assert capsys.readouterr().err.startswith("cpsmc: error: ")


def test_check_says_when_the_exact_residuals_are_too_long_and_keeps_the_rest(monkeypatch, capsys):
    from cpsmc.analysis import invariance

    monkeypatch.setattr(invariance, "EXACT_SECONDS", 0.0)
    assert main(["check", str(paper_scenario_path())]) == 0
    text = capsys.readouterr().out
    assert "sliding poles (z-plane): 0.08714" in text  # the rest of the design is there
    assert "invariance not computed (the exact powers A_cl^a up to the largest applied delay a = 8" in text
    assert "more than the 0 s cpsmc allows itself; analyze shorter delay and dropout bounds" in text
    assert "mean square: not analyzed (the exact powers" in text


def test_an_allocation_that_fails_is_one_line(monkeypatch, capsys):
    from cpsmc.cli import check

    def exhausted(args):
        raise MemoryError

    monkeypatch.setattr(check, "run", exhausted)
    assert main(["check", str(paper_scenario_path())]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cpsmc: error: out of memory; every file written before it is complete")
    assert err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.slow
def test_json_prints_the_summary_on_stdout_and_messages_on_stderr(tmp_path, capsys):
    import json

    from cpsmc import paper_scenario_path
    from cpsmc.cli.main import main

    scenario = str(paper_scenario_path())
    for args, name in (
        (["simulate", scenario, "--steps", "20"], "summary.json"),
        (["analyze", scenario, "--steps", "5", "--runs", "20"], "analysis.json"),
        (["loop", scenario, "--steps", "5", "--period", "0.01"], "summary.json"),
    ):
        out = tmp_path / args[0]
        capsys.readouterr()
        assert main([*args, "--json", "--out", str(out)]) == 0
        captured = capsys.readouterr()
        assert json.loads(captured.out) == json.loads((out / name).read_text())  # stdout is the JSON alone
        assert "wrote" in captured.err


def test_progress_draws_only_on_a_terminal_and_not_when_quiet(monkeypatch, capsys):
    import io

    from cpsmc._progress import progress, quiet

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    terminal = Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    assert list(progress(range(5), what="work")) == list(range(5))
    assert "work" in terminal.getvalue()  # a bar on a terminal
    drawn = terminal.getvalue()
    with quiet():
        assert list(progress(range(5), what="again")) == list(range(5))
    assert terminal.getvalue() == drawn  # --quiet: nothing more
    monkeypatch.setattr("sys.stderr", io.StringIO())  # a pipe or a log
    items = [1, 2]
    assert progress(items) is items


def test_simulate_link_delays_composes_as_the_scenario_says_and_counts_what_the_links_held(tmp_path, capsys):
    """--link-delays composes by the scenario's [channel] compose unless --compose says
    otherwise, and summary.json counts each link's steps without a new packet, its dropout
    steps (above the scenario's tau_max) and the steps the actuator held an older entry."""
    import json

    import numpy as np

    from cpsmc import paper_scenario_path
    from cpsmc.cli.main import main

    rng = np.random.default_rng(3)
    traces = {}
    for link in ("ca", "sc"):  # a logic-ZOH trace: 0 <= tau(k) <= k, growing by at most one
        tau = [0]
        for _ in range(199):
            tau.append(
                tau[-1] + 1
                if rng.random() < 0.4 and tau[-1] < 4
                else int(rng.integers(0, min(tau[-1] + 1, 2) + 1))
            )
        traces[link] = np.array(tau)
        (tmp_path / f"{link}.txt").write_text("\n".join(map(str, tau)) + "\n")
    base = [
        "simulate",
        str(paper_scenario_path()),
        "--link-delays",
        str(tmp_path / "ca.txt"),
        str(tmp_path / "sc.txt"),
    ]
    assert main([*base, "--out", str(tmp_path / "a")]) == 0
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    links = summary["links"]
    assert links["compose"] == "sum" and "composed by sum" in summary["delays"]  # the paper's [channel]
    for link in ("ca", "sc"):
        tau = traces[link]
        assert links[link]["steps_without_a_new_packet"] == int(np.sum(np.diff(tau) == 1))
        assert links[link]["tau_max"] == 2 and links[link]["dropout_steps"] == int(np.sum(tau > 2))
        assert links[link]["fraction_without_a_new_packet"] == pytest.approx(np.sum(np.diff(tau) == 1) / 200)
        runs = "".join("1" if grew else "0" for grew in np.diff(tau) == 1).split("0")
        assert links[link]["longest_run_without_a_new_packet"] == max(map(len, runs))
    assert links["actuator_held_steps"] > 0
    assert links["hold_last_steps"] == summary["events"]["hold_last"]
    assert summary["seed"] is None  # the files gave the delays and no disturbance was drawn
    line = capsys.readouterr().out.splitlines()[1]
    ca = links["ca"]
    assert line.startswith(f"  C-A {ca['steps_without_a_new_packet']} of 200 steps without a new packet, ")
    assert f"the last entry held on {summary['events']['hold_last']} of 200 steps" in line
    assert main([*base, "--compose", "timestamp", "--out", str(tmp_path / "b")]) == 0
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["links"]["compose"] == "timestamp"


def test_check_separates_a_well_formed_file_from_a_sound_design(tmp_path, capsys):
    """A well-formed scenario whose design is not sound exits 1 with its findings first
    (and as a list in --json); each finding is made exactly when its condition holds."""
    import json

    from cpsmc.analysis.summary import FINDINGS
    from cpsmc.io.starter import starter_scenario

    def check(text, *extra):
        path = tmp_path / "s.toml"
        path.write_text(text)
        status = main(["check", str(path), *extra])
        return status, capsys.readouterr().out

    base = starter_scenario("double-integrator")
    assert check(base) == (0, check(base)[1]) and "no finding on the design" in check(base)[1]
    status, out = check(base, "--json")
    assert status == 0 and json.loads(out)["findings"] == []

    unstable = base.replace("poles = [0.9]", "poles = [1.2]")
    status, out = check(unstable)
    assert status == 1
    assert out.splitlines()[0].endswith("well-formed, but the design is NOT sound (3 findings):")
    assert out.splitlines()[1].startswith(
        "  sliding-motion-unstable: the largest sliding pole has |z| = 1.2 >= 1"
    )
    status, out = check(unstable, "--json")
    design = json.loads(out)
    codes = [f["code"] for f in design["findings"]]
    assert status == 1 and set(codes) <= set(FINDINGS)
    ms = design["mean_square"]
    # one mean-square finding per phase whose radius is >= 1, computed independently here
    assert codes.count("mean-square-unstable") == (ms["spectral_radius"] >= 1) + (
        ms["reaching_phase_spectral_radius"] >= 1
    )

    short = base.replace("N = 12", "N = 6").replace("R = 0.0 ", "R = 0.01")
    status, out = check(short, "--json")
    assert status == 1 and [f["code"] for f in json.loads(out)["findings"]] == [
        "horizon-shorter-than-control"
    ]

    limited = base.replace("# [constraints]", "[constraints]").replace("# u_min = -50.0", "u_min = 1.0")
    limited = limited.replace("# u_max = 50.0", "u_max = 50.0")
    status, out = check(limited, "--json")
    findings = json.loads(out)["findings"]
    assert status == 1 and [f["code"] for f in findings] == ["limits-cannot-hold-steady-state"]
    assert "u_s = [0.0], outside [u_min, u_max] at u1" in findings[0]["message"]
    status, out = check(limited.replace("u_min = 1.0", "u_min = -1.0"), "--json")
    assert status == 0 and json.loads(out)["mean_square"]["of"] == "the law without its limits"
    boxed = limited.replace("u_min = 1.0", "u_min = -1.0").replace(
        "# x_max = [inf, inf]", "x_max = [-0.5, inf]"
    )
    status, out = check(boxed, "--json")
    findings = json.loads(out)["findings"]
    assert status == 1 and [f["code"] for f in findings] == ["limits-cannot-hold-steady-state"]
    assert "outside the state bounds at x1" in findings[0]["message"]


def test_a_step_without_a_count_says_when_it_starts_and_ends(monkeypatch, tmp_path):
    """working(): one line at the start and one with the duration on a log; a ticking
    line on a terminal; nothing within quiet(). A build says it only when it compiles."""
    import io

    from cpsmc import _progress
    from cpsmc._progress import quiet, working
    from cpsmc.codegen.build import build_library, cache_key

    log = io.StringIO()
    monkeypatch.setattr("sys.stderr", log)
    with working("compiling X"):
        pass
    lines = log.getvalue().splitlines()
    assert lines[0] == "cpsmc: compiling X ..." and re.fullmatch(
        r"cpsmc: compiling X: done in \d+\.\d s", lines[1]
    )
    with quiet(), working("hidden"):
        pass
    assert "hidden" not in log.getvalue()

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    terminal = Terminal()
    monkeypatch.setattr("sys.stderr", terminal)
    monkeypatch.setattr(_progress, "TICK", 0.01)
    with working("ticking"):
        import time

        time.sleep(0.05)
    assert "cpsmc: ticking ... 00:00" in terminal.getvalue() and "ticking: done in" in terminal.getvalue()

    monkeypatch.setenv("CPSMC_CACHE", str(tmp_path / "cache"))
    log = io.StringIO()
    monkeypatch.setattr("sys.stderr", log)

    def sources(folder):
        (folder / "one.c").write_text("int one(void) { return 1; }\n")
        return [str(folder / "one.c")]

    key = cache_key("a test library", str(tmp_path))
    first = build_library("libone.so", key, sources, ["-shared", "-fPIC"], what="a test library")
    assert f"cpsmc: compiling a test library (first use, cached in {first.parent}) ..." in log.getvalue()
    said = log.getvalue()
    assert build_library("libone.so", key, sources, ["-shared", "-fPIC"], what="a test library") == first
    assert log.getvalue() == said  # cached: nothing compiled, nothing said
