"""Figures follow the scenario's dimensions, come in vector formats, and are readable."""

import numpy as np
import pytest

from cpsmc.cli.main import main
from cpsmc.io.scenario import to_toml
from cpsmc.studies.campaign.report import series_label

CHANNEL = {
    "ca": {"tau_max": 1, "rho_max": 1, "P": [[0.7, 0.3, 0.0], [0.5, 0.4, 0.1], [0.6, 0.4, 0.0]]},
    "sc": {"tau_max": 1, "rho_max": 0, "P": [[0.8, 0.2], [0.7, 0.3]]},
}


def four_state_scenario(path):
    A = np.eye(4) * 0.95 + np.diag([0.05] * 3, 1)
    data = {
        "plant": {"A": A.tolist(), "B": [[0.0], [0.0], [0.0], [0.1]], "x0": [1.0, 0.0, -0.5, 0.2], "T": 0.01},
        "surface": {"poles": [0.5, 0.4, 0.3]},
        "reaching": {"q": 8.0, "eps": 0.5},
        "controller": {"N": 4, "M": 4},
        "channel": CHANNEL,
        "simulation": {"steps": 60, "seed": 1},
    }
    path.write_text(to_toml(data))
    return path


@pytest.mark.slow
def test_reproduce_draws_every_signal_of_any_plant(tmp_path):
    scenario = four_state_scenario(tmp_path / "four.toml")
    out = tmp_path / "out"
    assert main(["reproduce", "--scenario", str(scenario), "--out", str(out), "--format", "svg"]) == 0
    names = sorted(p.name for p in out.glob("fig*.svg"))
    assert names == [
        "fig03_delays.svg",
        "fig04_x1.svg",
        "fig05_x2.svg",
        "fig06_x3.svg",
        "fig07_x4.svg",
        "fig08_u1.svg",
        "fig09_s1.svg",
    ]
    assert (out / "summary.json").exists()


@pytest.mark.slow
def test_reproduce_in_pdf_and_psmc_drawn_on_top(tmp_path):
    out = tmp_path / "paper"
    assert main(["reproduce", "--out", str(out), "--steps", "60", "--format", "pdf"]) == 0
    assert (out / "fig07_u1.pdf").read_bytes().startswith(b"%PDF")
    svg = tmp_path / "svg"
    assert main(["reproduce", "--out", str(svg), "--steps", "60", "--format", "svg"]) == 0
    text = (svg / "fig04_x1.svg").read_text()
    # SVG keeps the drawing order: #1, then #2, then PSMC over both
    assert text.index('id="line-c1"') < text.index('id="line-c2"') < text.index('id="line-PSMC"')


def test_campaign_legends_name_every_axis():
    assert (
        series_label(("PSMC", "closed-form", 12, 0.05), ["controller.N", "mismatch"])
        == "PSMC, closed-form, controller.N = 12, mismatch = 0.05"
    )


@pytest.mark.slow
def test_campaign_report_in_svg(tmp_path):
    spec = tmp_path / "c.toml"
    spec.write_text(
        '[campaign]\nscenario = "paper"\nruns = 2\nseed = 3\nsteps = 20\n'
        '[sweep]\naxes = { "controller.N" = [9, 12], mismatch = [0.0, 0.01] }\n'
    )
    assert main(["campaign", str(spec), "--out", str(tmp_path / "run"), "--format", "svg"]) == 0
    text = (tmp_path / "run" / "metrics_vs_axis.svg").read_text()
    assert "mismatch = 0.01" in text and "x axis: controller.N" in text


@pytest.mark.slow
def test_dpi_sets_the_resolution_of_png_figures(tmp_path, capsys):
    import struct

    def width(path):
        with open(path, "rb") as handle:
            return struct.unpack(">I", handle.read(24)[16:20])[0]  # the PNG header's width

    from cpsmc import paper_scenario_path

    sizes = {}
    for dpi in (60, 240):
        out = tmp_path / f"d{dpi}"
        args = ["simulate", str(paper_scenario_path()), "--steps", "30", "--plot", "--dpi", str(dpi)]
        assert main([*args, "--out", str(out)]) == 0
        sizes[dpi] = width(next(out.glob("*.png")))
    assert sizes[240] == 4 * sizes[60]
    assert (
        main(["simulate", str(paper_scenario_path()), "--plot", "--dpi", "5", "--out", str(tmp_path / "x")])
        == 2
    )
    assert "--dpi = 5 but must be an integer from 30 to 1200" in capsys.readouterr().err


@pytest.mark.slow
def test_campaign_distributions_are_labelled_by_axis_values_and_intervals_stay_positive(tmp_path):
    from cpsmc.studies.campaign.report import _statistics

    # a skewed positive sample: the normal interval of its mean would reach below 0
    stats = _statistics(np.array([0.0] * 9 + [1000.0]))
    assert stats["ci_low"] == 0.0 and stats["ci_high"] > stats["mean"]
    assert _statistics(np.array([-5.0, 1.0, 2.0]))["ci_low"] < 0  # signed values keep theirs
    spec = tmp_path / "c.toml"
    spec.write_text(
        '[campaign]\nscenario = "paper"\nruns = 2\nseed = 3\nsteps = 20\n[sweep]\naxes = { "controller.N" = [9, 12] }\n'
    )
    assert main(["campaign", str(spec), "--out", str(tmp_path / "run"), "--format", "svg"]) == 0
    text = (tmp_path / "run" / "distributions.svg").read_text()
    assert "controller.N = 12: PSMC closed-form" in text and "p1 PSMC" not in text


@pytest.mark.slow
def test_simulate_plot_draws_the_limits_and_state_bounds(tmp_path):
    """The dotted limits are there: the same run drawn with the scenario's limits has more
    lines than without (two per input, one for the x3 <= 4 box)."""
    from cpsmc import load_scenario
    from cpsmc.io.plotting import plot_run
    from cpsmc.studies import study_path

    scenario = load_scenario(study_path("state-bounds").with_name("state-bounds-scenario.toml"))
    result = scenario.with_overrides(steps=30).simulate(rng=1, delay_free_reference=False)
    bare = plot_run(result, tmp_path / "bare.svg").read_text()
    bounded = plot_run(result, tmp_path / "bounded.svg", limits=scenario.constraints).read_text()
    assert bounded.count("<path") - bare.count("<path") >= 2 * 2 + 1
