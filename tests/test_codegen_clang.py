"""Every rendering of the generated C is clean under ``clang -Weverything``, minus the
short documented list of :data:`cpsmc.codegen.build.CLANG_EXCEPTIONS` (and gcc's strict
C99 build stays clean too: test_codegen.py). Skipped where clang is not installed."""

import shutil
import subprocess
from dataclasses import replace
from importlib import resources

import numpy as np
import pytest

import cpsmc
from cpsmc import Reference, load_scenario, paper_scenario_path
from cpsmc.codegen.build import CLANG_EXCEPTIONS, CLANG_STRICT
from cpsmc.codegen.c_loop import generate

pytestmark = pytest.mark.skipif(shutil.which("clang") is None, reason="clang is not installed")


def _clang(path, *includes):
    done = subprocess.run(
        ["clang", *CLANG_STRICT, "-Werror", "-fsyntax-only", *includes, str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0 and "warning" not in done.stderr, done.stderr


def _closed_forms():
    paper = load_scenario(paper_scenario_path())
    law = paper.controller().law
    reference = Reference(law.prediction.plant, [0.3, -0.2], C_r=np.eye(3)[:2])
    yield "paper", generate(paper.controller(), paper.true_plant)
    yield "paper, chains drawn in C", generate(paper.controller(), paper.true_plant, network=paper.network)
    yield "paper with a reference", generate(cpsmc.Controller(law, reference=reference))
    hold = paper.paper_controllers()["#1"]
    yield "hold (#1)", generate(hold)


@pytest.mark.parametrize("name, code", list(_closed_forms()), ids=lambda v: v if isinstance(v, str) else "")
def test_the_closed_form_is_clean_under_clang_weverything(tmp_path, name, code):
    code.write(tmp_path)
    _clang(tmp_path / f"{code.prefix}.c")


@pytest.mark.parametrize("solver", ["active-set", "osqp"])
@pytest.mark.parametrize("bounds", ["input limits", "state rows", "with a reference"])
def test_the_embedded_qp_is_clean_under_clang_weverything(tmp_path, solver, bounds):
    if solver == "osqp":
        pytest.importorskip("osqp")
    from cpsmc.codegen.embedded import build_inputs, write_embedded

    if bounds == "state rows":
        path = resources.files("cpsmc.studies.specs") / "state-bounds-scenario.toml"
        controller = load_scenario(path).controller()
    else:
        controller = load_scenario(paper_scenario_path(constrained=True)).controller()
    if bounds == "with a reference":
        plant = controller.law.prediction.plant
        controller = replace(controller, reference=Reference(plant, [0.5, -0.2], C_r=np.eye(3)[:2]))
    write_embedded(controller, tmp_path, prefix="ctl", solver=solver)
    _, includes = build_inputs(tmp_path, "ctl")
    # OSQP's own headers are its code, not ours: read as system headers
    includes = ["-isystem" + flag[2:] if "osqp" in flag else flag for flag in includes]
    for source in ("ctl.c", "ctl_qp.c"):
        _clang(tmp_path / source, *includes)


def test_the_c_nodes_are_clean_under_clang_weverything(tmp_path):
    from cpsmc.realloop.c_nodes import write_c_nodes

    write_c_nodes(load_scenario(paper_scenario_path()), tmp_path)
    _clang(tmp_path / "c_node.c", f"-I{tmp_path}")


def test_the_exceptions_are_the_documented_ones():
    assert CLANG_EXCEPTIONS == ("-Wno-padded",)  # docs/codegen.md explains each
    assert set(CLANG_EXCEPTIONS) <= set(CLANG_STRICT)
