"""The README's library tour runs as written and prints what it says."""

import contextlib
import io
import re
from pathlib import Path

import pytest

README = (Path(__file__).parents[1] / "README.md").read_text()


def test_readme_opens_with_the_two_setup_commands():
    commands = re.findall(r"```bash\n(.*?)\n```", README, re.S)[:2]
    assert "pip install ." in commands[0] and "cpsmc reproduce" in commands[0]
    assert 'pip install -e ".[test]"' in commands[1] and "pytest" in commands[1]
    ci = (Path(__file__).parents[1] / ".ci" / "run").read_text()
    assert commands[1] in ci  # CI runs exactly the README's test command


def test_tour_runs():
    code = re.search(r"## A short tour\n\n```python\n(.*?)```", README, re.S).group(1)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, "README.md", "exec"), {})
    text = out.getvalue()
    assert "[ 77.0097" in text and "(26, 36)" in text
    assert text.count("PSMC") == 1 and "#1" in text and "#2" in text


@pytest.mark.slow
def test_constrained_tour_runs():
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    tour, constrained = blocks[0], blocks[1]
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(tour + constrained, "README.md", "exec"), {})
    assert "[20. 20.]" in out.getvalue()


@pytest.mark.slow
def test_constraint_layer_tour_runs():
    blocks = re.findall(r"```python\n(.*?)```", README, re.S)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(blocks[0] + blocks[1] + blocks[2], "README.md", "exec"), {})
    last = out.getvalue().strip().splitlines()[-1]
    assert last.startswith("4.000") and "x_max[3]" in last
