"""The generated C under AddressSanitizer and UndefinedBehaviorSanitizer: every public
function driven with random and extreme inputs (tests/c/drive_generated.c)."""

import shutil
import subprocess
from pathlib import Path

import pytest

from cpsmc import load_scenario, paper_scenario_path
from cpsmc.codegen.build import compiler
from cpsmc.codegen.embedded import build_inputs, write_embedded

DRIVER = Path(__file__).parent / "c" / "drive_generated.c"


@pytest.mark.parametrize("solver", ["active-set", "osqp"])
@pytest.mark.slow
def test_every_public_function_is_clean_under_the_sanitizers(tmp_path, solver):
    if solver == "osqp":
        pytest.importorskip("osqp")
    cc = compiler()
    if shutil.which(cc) is None:
        pytest.skip("no C compiler")
    scenario = load_scenario(paper_scenario_path(constrained=True))
    controller = scenario.controller()
    write_embedded(controller, tmp_path, prefix="ctl", solver=solver)
    run = scenario.simulate(controller, rng=1, delay_free_reference=False)  # states the QP meets

    def rows(array):
        return ",\n".join("{" + ", ".join(repr(float(v)) for v in row) + "}" for row in array)

    (tmp_path / "run_states.h").write_text(
        f"#define RUN_STEPS {run.u.shape[0]}\n"
        f"static const double RUN_X[][{run.x.shape[1]}] = {{{rows(run.x)}}};\n"
        f"static const double RUN_U[][{run.u.shape[1]}] = {{{rows(run.u)}}};\n"
    )
    sources, includes = build_inputs(tmp_path, "ctl")
    binary = tmp_path / "drive"
    build = subprocess.run(
        [
            cc,
            "-std=c99",
            "-g",
            "-O1",
            "-fsanitize=address,undefined",
            "-fno-sanitize-recover=all",
            "-fno-omit-frame-pointer",
            *includes,
            str(DRIVER),
            *sources,
            "-lm",
            "-o",
            str(binary),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    if build.returncode != 0 and "sanitize" in build.stderr and "cannot find" in build.stderr:
        pytest.skip(f"the sanitizer runtimes are not installed: {build.stderr.strip().splitlines()[-1]}")
    assert build.returncode == 0, build.stderr
    run = subprocess.run(
        [str(binary)],
        capture_output=True,
        text=True,
        timeout=300,
        env={"ASAN_OPTIONS": "detect_leaks=0", "UBSAN_OPTIONS": "print_stacktrace=1"},
    )
    assert "runtime error" not in run.stderr and "AddressSanitizer" not in run.stderr, run.stderr[-3000:]
    assert run.returncode == 0 and run.stdout.strip().endswith("0 failures"), (
        run.stdout[-3000:] + run.stderr[-2000:]
    )
