"""Result files are complete or absent: atomic writes, summary.json last, bounded memory."""

import json
import os
import tracemalloc

import numpy as np
import pytest

from cpsmc import load_scenario, paper_scenario_path
from cpsmc._files import atomic_write_text
from cpsmc.cli.main import main


def test_an_interrupted_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "summary.json"
    atomic_write_text(path, "old")

    def killed(self, target):
        raise KeyboardInterrupt  # as if the process were stopped between write and rename

    monkeypatch.setattr(type(path), "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        atomic_write_text(path, "new")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_summary_is_written_last_and_an_old_one_is_dropped_first(tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    scenario = str(paper_scenario_path())
    assert main(["simulate", scenario, "--steps", "30", "--out", str(out)]) == 0
    wrote = [line.split()[-1] for line in capsys.readouterr().err.splitlines() if line.startswith("wrote")]
    assert os.path.basename(wrote[-1]) == "summary.json"
    import cpsmc.io.output

    def cut(*args, **kwargs):
        raise KeyboardInterrupt  # killed while writing the CSV of the second run

    monkeypatch.setattr(cpsmc.io.output, "atomic_write_text", cut)
    # the command stops as on Ctrl-C: exit 130 and one line, no traceback
    assert main(["simulate", scenario, "--steps", "40", "--out", str(out)]) == 130
    assert capsys.readouterr().err.strip().endswith("(written whole, then renamed)")
    # the first run's summary would now describe files of the second: it is gone
    assert not (out / "summary.json").exists()
    assert not [p for p in out.iterdir() if p.name.endswith(".tmp")]


@pytest.mark.slow
def test_memory_of_a_run_does_not_grow_with_held_sequences():
    scenario = load_scenario(paper_scenario_path())

    def peak(steps):
        tracemalloc.start()
        scenario.with_overrides(steps=steps).simulate(rng=1)
        value = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        return value

    per_step = (peak(5_000) - peak(2_500)) / 2_500
    # x, u, s, the delays and the delay-free rerun take ~210 bytes a step; keeping every
    # sequence of both loops took ~660
    assert per_step < 320, per_step


@pytest.mark.slow
def test_simulate_plot_in_every_format(tmp_path):
    for fmt, magic in (("png", b"\x89PNG"), ("pdf", b"%PDF"), ("svg", b"<?xml")):
        out = tmp_path / fmt
        assert (
            main(
                [
                    "simulate",
                    str(paper_scenario_path()),
                    "--steps",
                    "40",
                    "--plot",
                    "--format",
                    fmt,
                    "--out",
                    str(out),
                ]
            )
            == 0
        )
        assert (out / f"trajectory.{fmt}").read_bytes().startswith(magic)
    assert json.loads((tmp_path / "svg" / "summary.json").read_text())["metrics"]


def test_arrays_are_unchanged_by_the_atomic_writer(tmp_path):
    assert (
        main(["simulate", str(paper_scenario_path()), "--steps", "25", "--seed", "4", "--out", str(tmp_path)])
        == 0
    )
    data = np.load(tmp_path / "trajectory.npz")
    result = load_scenario(paper_scenario_path()).with_overrides(steps=25).simulate(rng=4)
    np.testing.assert_array_equal(data["x"], result.x)
    np.testing.assert_array_equal(data["u"], result.u)


# ---- one schema per file: the typed records the writers use ----------------------------

RECORD_PAGE_EXTRAS = {"analysis": {"reachable_second_moment", "stationary_covariance"}}


def _documented(path):
    import importlib

    from cpsmc._records import documented_fields

    module, _, name = path.rpartition(".")
    return [entry[0] for entry in documented_fields(getattr(importlib.import_module(module), name))]


def test_docs_outputs_is_generated_from_the_records_and_documents_every_field():
    import dataclasses
    import importlib
    import re
    from pathlib import Path

    from cpsmc._records import Record, update_record_blocks

    page = (Path(__file__).resolve().parent.parent / "docs" / "outputs.md").read_text()
    assert update_record_blocks(page) == page, "docs/outputs.md is stale: regenerate its record tables"
    for path in re.findall(r"<!-- record: ([\w.]+) -->", page):
        module, _, name = path.rpartition(".")
        record = getattr(importlib.import_module(module), name)
        assert issubclass(record, Record) and dataclasses.is_dataclass(record)
        assert sorted(_documented(path)) == sorted(f.name for f in dataclasses.fields(record)), path


def _schema_keys(path):
    import dataclasses
    import importlib

    module, _, name = path.rpartition(".")
    record = getattr(importlib.import_module(module), name)
    fields = dataclasses.fields(record)
    return {f.name for f in fields}, {f.name for f in fields if not f.metadata.get("omit_empty")}


def test_simulate_writes_exactly_the_run_summary_record(tmp_path):
    out = tmp_path / "run"
    assert main(["simulate", str(paper_scenario_path()), "--steps", "30", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    allowed, required = _schema_keys("cpsmc.io.summaries.RunSummary")
    assert required <= set(summary) <= allowed
    assert list(summary) == [
        k for k in _documented("cpsmc.io.summaries.RunSummary") if k in summary
    ]  # in order
    metrics, _ = _schema_keys("cpsmc.sim.metrics.Metrics")
    assert set(summary["metrics"]) == metrics
    events = _schema_keys("cpsmc.sim.records.Events")[0]
    assert events - {"actuator_clipped", "rate_violations"} <= set(summary["events"]) <= events  # no actuator


def test_analyze_writes_exactly_the_analysis_report_record(tmp_path):
    out = tmp_path / "an"
    code = main(
        ["analyze", str(paper_scenario_path()), "--steps", "10", "--runs", "20", "--out", str(out), "--quiet"]
    )
    assert code == 0
    data = json.loads((out / "analysis.json").read_text())
    report, required = _schema_keys("cpsmc.analysis.report.AnalysisReport")
    analysis, _ = _schema_keys("cpsmc.analysis.loop.MeanSquareAnalysis")
    allowed = (report - {"analysis"}) | analysis | RECORD_PAGE_EXTRAS["analysis"]
    assert (required - {"analysis"}) | {"second_moment", "spectral_radius", "methods"} <= set(data) <= allowed
    assert "stationary_covariance" not in data  # no disturbance: no stationary moment


def test_records_give_their_json_and_plain_data():
    import cpsmc

    scenario = load_scenario(paper_scenario_path())
    result = cpsmc.simulate(scenario.controller(), scenario.x0, network=scenario.network, steps=40, rng=1)
    plain = json.loads(result.metrics.to_json())
    assert plain["iae_x"] == pytest.approx(result.metrics.iae_x)
    assert all(plain[k] is None for k, v in result.metrics.to_dict().items() if not np.isfinite(v))
    assert result.events.to_dict() == result.events.as_dict()  # the earlier name still works
    assert json.loads(result.events.to_json()) == {k: int(v) for k, v in result.events.to_dict().items()}
