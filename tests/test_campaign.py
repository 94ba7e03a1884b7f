"""Campaigns: determinism across executors, resume, bad specs, aggregation, replay."""

import math

import numpy as np
import pytest

from cpsmc import load_scenario, simulate
from cpsmc.cli.main import main
from cpsmc.network import lossy_link
from cpsmc.network.channel import DelayChain
from cpsmc.sim import LoopOptions
from cpsmc.studies import STUDIES, study_path
from cpsmc.studies.campaign import CampaignError, load_spec, load_table, parse_spec, run_campaign
from cpsmc.studies.campaign.report import aggregate, wilson_interval

SMALL = {
    "campaign": {
        "scenario": "paper",
        "runs": 6,
        "seed": 7,
        "chunk": 3,
        "controllers": ["PSMC", "#1"],
        "steps": 40,
    },
    "sweep": {"axes": {"controller.N": [9, 12], "mismatch": [0.0, 0.02]}},
}


def same_tables(a, b):
    assert set(a) == set(b)
    for key in a:
        if a[key].dtype.kind == "f":
            np.testing.assert_array_equal(a[key], b[key])  # NaN == NaN here
        else:
            assert np.array_equal(a[key], b[key]), key


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    run_campaign(parse_spec(SMALL), out)
    return out, load_table(out)


@pytest.mark.slow
def test_serial_processes_and_dask_are_bit_identical(serial, tmp_path):
    pytest.importorskip("distributed", reason="dask.distributed is an optional dependency")
    from distributed import Client, LocalCluster

    _, reference = serial
    run_campaign(parse_spec(SMALL), tmp_path / "processes", workers=2, report=False)
    same_tables(reference, load_table(tmp_path / "processes"))
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        # by scheduler address, as `cpsmc campaign --dask ADDRESS` does
        run_campaign(parse_spec(SMALL), tmp_path / "dask", dask=cluster.scheduler_address, report=False)
        with Client(cluster) as client:  # or with a client of one's own
            run_campaign(parse_spec(SMALL), tmp_path / "client", dask=client, report=False)
    same_tables(reference, load_table(tmp_path / "dask"))
    same_tables(reference, load_table(tmp_path / "client"))


@pytest.mark.slow
def test_resume_after_an_interruption_gives_the_same_table(serial, tmp_path):
    _, reference = serial
    out = tmp_path / "interrupted"
    run_campaign(parse_spec(SMALL), out, stop_after=5)  # as if killed after 5 chunks
    assert len(list((out / "results").glob("*.parquet"))) == 5
    with pytest.raises(CampaignError, match="already holds 5 chunk files; pass resume=True"):
        run_campaign(parse_spec(SMALL), out)
    run_campaign(parse_spec(SMALL), out, resume=True)
    same_tables(reference, load_table(out))


@pytest.mark.slow
def test_rows_record_seeds_that_replay_with_simulate(serial):
    out, table = serial
    row = int(np.flatnonzero((table["controller"] == "#1") & (table["point"] == 3))[4])
    scenario = load_scenario(out / "points" / "point_003.toml")
    result = simulate(
        scenario.paper_controllers()["#1"],
        scenario.x0,
        steps=scenario.steps,
        network=scenario.network,
        rng=int(table["seed"][row]),
        options=LoopOptions(plant=scenario.true_plant),
    )
    assert result.metrics.iae_x == table["iae_x"][row]
    assert result.metrics.tv_u == table["tv_u"][row]
    # the same realizations for every controller of a point (common random numbers)
    psmc = table["seed"][(table["controller"] == "PSMC") & (table["point"] == 3)]
    np.testing.assert_array_equal(psmc, table["seed"][(table["controller"] == "#1") & (table["point"] == 3)])
    assert len(set(table["seed"].tolist())) == 4 * 6  # different across points and runs


def test_a_row_replays_with_cpsmc_simulate(serial, tmp_path):
    import json

    out, table = serial
    row = int(np.flatnonzero((table["controller"] == "#1") & (table["point"] == 1))[2])
    assert (
        main(
            [
                "simulate",
                str(out / "points" / "point_001.toml"),
                "--controller",
                "hold",
                "--law",
                "chattering-free",
                "--seed",
                str(int(table["seed"][row])),
                "--out",
                str(tmp_path / "r"),
            ]
        )
        == 0
    )
    metrics = json.loads((tmp_path / "r" / "summary.json").read_text())["metrics"]
    assert metrics["iae_x"] == table["iae_x"][row] and metrics["tv_u"] == table["tv_u"][row]


def test_report_files(serial):
    out, _ = serial
    text = (out / "summary.md").read_text()
    assert text.startswith("| point | controller.N | mismatch | controller |")
    assert (out / "metrics_vs_axis.png").stat().st_size > 0 and (out / "distributions.png").exists()


BAD = [
    (
        {"campaign": {"scenario": "paper", "runs": 5, "seed": 1, "color": "red"}},
        r"unknown key 'color' in \[campaign\]",
    ),
    (
        {"campaign": {"scenario": "paper", "runs": 0, "seed": 1}},
        r"\[campaign\] runs = 0 but must be an integer >= 1",
    ),
    ({"campaign": {"scenario": "paper", "seed": 1}}, r"\[campaign\] is missing required key runs"),
    (
        {"campaign": {"scenario": "paper", "runs": 5, "seed": 1}, "sweep": {"axes": {"controller.N": []}}},
        r"sweep axis 'controller.N' has no values",
    ),
    (
        {"campaign": {"scenario": "paper", "runs": 5, "seed": 1}, "sweep": {"axes": {"mismatch": ["big"]}}},
        r"sweep axis 'mismatch' needs numbers; got 'big'",
    ),
    (
        {"campaign": {"scenario": "paper", "runs": 5, "seed": 1}, "sweep": {"axes": {"controller.X": [1]}}},
        r"sweep axis 'controller.X': \[controller\] has no key 'X'",
    ),
    (
        {
            "campaign": {"scenario": "paper", "runs": 5, "seed": 1},
            "sweep": {"axes": {"controller.N": ["twelve"]}},
        },
        r"sweep point 0 \{'controller.N': 'twelve'\}: .*N must be an integer",
    ),
    (
        {"campaign": {"scenario": "paper", "runs": 5, "seed": 1, "controllers": ["MPC"]}},
        r"controllers: 'MPC' is not one of",
    ),
    (
        {"campaign": {"scenario": "paper", "runs": 5, "seed": 1, "backends": ["daqp"]}},
        r"backend 'daqp' needs \[constraints\] in the scenario",
    ),
    ({"campaign": {"scenario": "nowhere.toml", "runs": 5, "seed": 1}}, r"cannot read"),
    (
        {"campaign": {"scenario": "paper", "runs": 5, "seed": 1}, "sweep": {"mode": "points", "points": []}},
        r"needs a non-empty list points",
    ),
    ({"campaign": {"scenario": "paper", "runs": 5, "seed": 1}, "sweep": {"mode": "cube"}}, r"mode = 'cube'"),
    ({"campaign": {"scenario": "paper", "runs": 5, "seed": 1}, "grid": {}}, r"unknown table \[grid\]"),
]


@pytest.mark.parametrize(("spec", "message"), BAD)
def test_bad_specs_fail_before_any_run(spec, message, tmp_path):
    with pytest.raises(CampaignError, match=message):
        parse_spec(spec, source="s.toml", root=tmp_path)
    assert not any(tmp_path.iterdir())


def test_aggregation_on_a_hand_made_table():
    settle = np.array([1.0, 2.0, 3.0, 4.0, np.nan])
    table = {
        "point": np.zeros(5, dtype=int),
        "controller": np.array(["PSMC"] * 5),
        "backend": np.array(["x"] * 5),
        "run": np.arange(5),
        "axis:mismatch": np.full(5, 0.1),
        "converged": np.isfinite(settle),
        "settling_time": settle,
    }
    for name in (
        "reach_time",
        "iae_x",
        "tv_u",
        "s_band_amplitude",
        "s_tail_amplitude",
        "max_abs_u",
        "final_x_norm",
        "delay_invariance",
    ):
        table[name] = np.array([2.0, 4.0, 4.0, 4.0, 6.0])
    (record,) = aggregate(table)
    assert record["runs"] == 5 and record["mismatch"] == 0.1
    assert record["p_nonconvergence"] == pytest.approx(0.2)
    # Wilson 95% for 1 of 5, by hand: (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)
    z, n, p = 1.959963984540054, 5, 0.2
    centre, half = (
        (p + z * z / (2 * n)) / (1 + z * z / n),
        z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n),
    )
    assert record["p_nonconvergence_low"] == pytest.approx(centre - half)
    assert record["p_nonconvergence_high"] == pytest.approx(centre + half)
    assert record["settling_time:n"] == 4 and record["settling_time:mean"] == pytest.approx(2.5)
    assert record["settling_time:median"] == pytest.approx(2.5)
    assert record["tv_u:mean"] == pytest.approx(4.0) and record["tv_u:median"] == pytest.approx(4.0)
    sd = np.std([2, 4, 4, 4, 6], ddof=1)
    assert record["tv_u:ci_high"] - record["tv_u:mean"] == pytest.approx(z * sd / math.sqrt(5))
    assert record["tv_u:q05"] == pytest.approx(np.quantile([2, 4, 4, 4, 6], 0.05))
    assert wilson_interval(0, 10)[0] == 0.0 and wilson_interval(10, 10)[1] == pytest.approx(1.0)


def test_lossy_link_has_the_paper_structure():
    for tau, rho in ((1, 0), (2, 2), (4, 4)):
        DelayChain(tau, rho, lossy_link(tau, rho, 0.6))  # validated structure


def test_shipped_studies_are_valid():
    for name in STUDIES:
        spec = load_spec(study_path(name))
        assert spec.runs >= 100 and spec.points


@pytest.mark.slow
def test_campaign_cli(tmp_path, capsys):
    spec = tmp_path / "c.toml"
    spec.write_text(
        '[campaign]\nscenario = "paper"\nruns = 2\nseed = 3\nsteps = 20\n'
        "[sweep]\naxes = { dropout_scale = [1.0, 2.0] }\n"
    )
    assert main(["campaign", str(spec), "--out", str(tmp_path / "run")]) == 0
    assert "results in" in capsys.readouterr().out
    assert main(["campaign", "report", str(tmp_path / "run")]) == 0
    assert main(["campaign", str(spec), "--out", str(tmp_path / "run")]) == 2
    assert "pass --resume" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text('[campaign]\nscenario = "paper"\nruns = 2\nseed = 3\n[sweep]\naxes = { mismatch = [] }\n')
    assert main(["campaign", str(bad), "--out", str(tmp_path / "never")]) == 2
    assert not (tmp_path / "never").exists()
    assert main(["study", "nope", "--out", str(tmp_path / "x")]) == 2


def test_a_missing_solver_is_reported_before_any_run(monkeypatch, tmp_path):
    import sys

    monkeypatch.setitem(sys.modules, "osqp", None)  # as if it were not installed
    spec = {"campaign": {"scenario": "paper-constrained", "runs": 2, "seed": 1, "backends": ["osqp"]}}
    with pytest.raises(
        CampaignError,
        match=r'backend \'osqp\': the osqp package is not installed: pip install "cpsmc\[osqp\]"',
    ):
        parse_spec(spec, source="s.toml", root=tmp_path)


def test_mixed_int_and_float_axis_values_share_one_column_type(tmp_path):
    spec = parse_spec(
        {
            "campaign": {"scenario": "paper", "runs": 2, "seed": 1, "chunk": 1, "steps": 10},
            "sweep": {"axes": {"mismatch": [0, 0.05]}},
        }
    )
    assert [type(p[0]) for p in spec.points] == [float, float]
    run_campaign(spec, tmp_path / "mixed", report=False)
    assert load_table(tmp_path / "mixed")["axis:mismatch"].tolist() == [0.0, 0.0, 0.05, 0.05]
