"""The benchmark code runs on tiny problems and writes well-formed output (never a time)."""

import json
import math

import numpy as np
import pytest

from cpsmc.cli.main import main
from cpsmc.studies.bench import render_markdown, run_solver_benchmark, shifted_geometric_mean


def test_shifted_geometric_mean():
    assert shifted_geometric_mean(np.array([1e-6, 1e-6])) == pytest.approx(1e-6)
    # with a 10 us shift a 1 us and a 100 us solve average near 20 us, not 10 us
    value = shifted_geometric_mean(np.array([1e-6, 100e-6]))
    assert value == pytest.approx(math.sqrt(11e-6 * 110e-6) - 10e-6)


@pytest.mark.requires("daqp")
@pytest.mark.slow
def test_quick_benchmark_output_is_well_formed(tmp_path):
    out = tmp_path / "bench"
    results = run_solver_benchmark(
        out, quick=True, backends=["daqp", "osqp", "closed-form-clip"], peers=False, report=lambda line: None
    )
    data = json.loads((out / "results.json").read_text())
    assert data["reference_backend"] in ("daqp", "qpsolvers:quadprog", "casadi:qpoases")
    assert {"machine", "versions", "settings", "families", "rows", "loop"} <= set(data)
    families = {f["name"] for f in data["families"]}
    assert "paper, unconstrained" in families and any(name.startswith("horizon") for name in families)
    for row in data["rows"]:
        assert row["qps"] > 0 and 0.0 <= row["success_rate"] <= 1.0
        assert {"time_median", "time_p90", "time_p99", "sgm", "max_error_U", "max_error_u0"} <= set(row)
    exact = [r for r in data["rows"] if r["backend"] == "daqp"]
    assert all(r["success_rate"] == 1.0 and r["max_error_U"] < 1e-8 for r in exact)
    # the clipped closed form is not the QP: it fails the KKT check where limits are active
    clip = [r for r in data["rows"] if r["backend"] == "closed-form-clip" and "10" in r["family"]]
    assert clip and clip[0]["max_error_U"] > 1e-3
    markdown = (out / "results.md").read_text()
    assert markdown == render_markdown(results)
    assert "| daqp | warm |" in markdown and "The control loop" in markdown
    assert (out / "time_vs_variables.png").stat().st_size > 0


@pytest.mark.requires("daqp")
@pytest.mark.slow
def test_bench_command(tmp_path, capsys):
    assert (
        main(
            ["bench", "solvers", "--quick", "--no-peers", "--backends", "daqp", "--out", str(tmp_path / "b")]
        )
        == 0
    )
    assert "results in" in capsys.readouterr().out
