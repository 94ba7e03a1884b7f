"""Every python block of README.md and docs/ runs verbatim, in order within its file.

Each file's blocks share one namespace (a page may build on its earlier blocks) and run
in a scratch folder, so the docs cannot drift from the code.
"""

import contextlib
import io
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# docs/generated is what the site build writes (the executed gallery), not a source page
SOURCES = sorted(p for p in (ROOT / "docs").rglob("*.md") if "generated" not in p.relative_to(ROOT).parts)
PAGES = [ROOT / "README.md", *SOURCES]
BLOCK = re.compile(r"^```python\n(.*?)^```", re.S | re.M)


def _pages_with_code():
    return [page for page in PAGES if BLOCK.search(page.read_text(encoding="utf-8"))]


@pytest.mark.parametrize("page", _pages_with_code(), ids=lambda p: str(p.relative_to(ROOT)))
@pytest.mark.slow
def test_every_python_block_runs(page, tmp_path, monkeypatch):
    from cpsmc.qp.backends import registry

    # a page may register a backend of its own: the registry is restored afterwards
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("CPSMC_CACHE", str(tmp_path / "cache"))  # compiled code stays in the test's folder
    namespace: dict = {"__name__": "__docs__"}
    for number, match in enumerate(BLOCK.finditer(page.read_text(encoding="utf-8")), start=1):
        code = match.group(1)
        line = page.read_text(encoding="utf-8")[: match.start()].count("\n") + 2
        with contextlib.redirect_stdout(io.StringIO()):
            try:
                exec(compile("\n" * (line - 1) + code, str(page), "exec"), namespace)
            except Exception as exc:
                raise AssertionError(
                    f"{page.relative_to(ROOT)}, block {number} (line {line}): {type(exc).__name__}: {exc}"
                ) from exc


def test_the_docs_have_code_to_run():
    # README, analysis, codegen, constrained, nonlinear, real-loop, scenario, architecture
    assert len(_pages_with_code()) >= 8


def _resolves(name: str) -> bool:
    import importlib

    parts = name.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for part in parts[i:]:
                obj = getattr(obj, part)
        except AttributeError:
            return False
        return True
    return False


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_cpsmc_name_the_docs_mention_exists(page):
    names = set(re.findall(r"\bcpsmc(?:\.[A-Za-z_][A-Za-z_0-9]*)+", page.read_text(encoding="utf-8")))
    missing = sorted(name for name in names if not _resolves(name))
    assert not missing, f"{page.relative_to(ROOT)} names what does not exist: {missing}"


def test_every_repository_path_in_the_docs_exists():
    """A file of the repository named in README.md or docs/ (cpsmc/..., benchmarks/...,
    tests/...) exists: a moved module leaves no stale command behind."""
    import re
    from pathlib import Path

    root = Path(__file__).parents[1]
    pattern = re.compile(r"(?<![\w/.-])((?:cpsmc|benchmarks|tests)/[\w./-]+\.(?:py|toml|c))\b")
    missing = []
    for page in PAGES:
        for path in pattern.findall(page.read_text(encoding="utf-8")):
            if not (root / path).exists():
                missing.append(f"{page.relative_to(root)}: {path}")
    assert not missing, missing


def _screenshots_of(site, out):
    """benchmarks/site_screenshots.py on the built site, where Chromium is installed:
    every page it looks at is in the site and gives a picture."""
    import importlib.util
    import struct

    path = Path(__file__).parents[1] / "benchmarks" / "site_screenshots.py"
    spec = importlib.util.spec_from_file_location("site_screenshots", path)
    shots = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(shots)
    for _, page, _ in shots.PAGES:
        assert (site / page).is_file(), page  # the script's pages exist, Chromium or not
    if shots.chromium() is None:
        return
    assert shots.main(["--site", str(site), "--out", str(out), "--only", "home", "api-sim", "network"]) == 0
    for name in ("home", "api-sim", "network"):
        data = (out / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n"
        width, height = struct.unpack(">II", data[16:24])
        assert width == 1300 and height > 1000, name


@pytest.mark.slow
def test_the_documentation_site_builds_strictly_and_a_broken_link_fails_it(tmp_path):
    """mkdocs build --strict (the API reference from the docstrings included) passes with
    no warning; the same site with one broken link does not."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    import pytest

    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    root = Path(__file__).parents[1]
    env = {**__import__("os").environ, "NO_MKDOCS_2_WARNING": "1"}
    build = [sys.executable, "-m", "mkdocs", "build", "--strict"]
    done = subprocess.run(
        [*build, "-f", str(root / "mkdocs.yml"), "-d", str(tmp_path / "site")],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=root,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    assert (tmp_path / "site" / "api" / "model" / "index.html").read_text().count("PSMCLaw") > 0
    # the docstrings' Sphinx roles are links: none is left as text, none half-converted
    links = 0
    for page in (tmp_path / "site" / "api").rglob("index.html"):
        html = page.read_text()
        text = re.sub(r"<[^>]+>", "", html)
        assert not re.search(r":(mod|class|func|meth|data|attr|exc|obj):`", text), page
        assert not re.search(r"\]\[cpsmc[\w.]*\]", text), page  # a reference Markdown did not read
        links += html.count('class="autorefs autorefs-internal"')
    assert links > 400  # about 560 when written
    sim = (tmp_path / "site" / "api" / "sim" / "index.html").read_text()
    assert 'id="cpsmc.sim.simulate.simulate"' in sim  # the loop's entry point is documented
    # no page shows an escaped pipe: inside a table's code span a pipe is written as is
    for page in (tmp_path / "site").rglob("*.html"):
        assert "\\|" not in re.sub(r"<[^>]+>", "", page.read_text(encoding="utf-8")), page
    _screenshots_of(tmp_path / "site", tmp_path / "shots")
    # the gallery ran: every example has its page with its own printed numbers and figure
    gallery = tmp_path / "site" / "generated" / "gallery"
    for script in sorted((root / "docs" / "examples").glob("plot_*.py")):
        page = (gallery / script.stem / "index.html").read_text()
        assert "mkd-glr-script-out" in page, script.name  # its printed output
        assert list((gallery / "images").glob(f"mkd_glr_{script.stem}_*.png")), script.name
    broken = tmp_path / "broken"
    shutil.copytree(root / "docs", broken / "docs")
    shutil.copy(root / "mkdocs.yml", broken / "mkdocs.yml")
    page = broken / "docs" / "security.md"
    page.write_text(
        page.read_text() + "\nSee [nowhere](no-such-page.md) and [`this`][cpsmc.no_such_object].\n"
    )
    failed = subprocess.run(
        [*build, "-f", str(broken / "mkdocs.yml"), "-d", str(tmp_path / "site2")],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=broken,  # the gallery's folders are relative to the configuration's
    )
    assert failed.returncode != 0 and "no-such-page.md" in failed.stderr
    assert "Could not find cross-reference target 'cpsmc.no_such_object'" in failed.stderr


def test_the_api_pages_turn_sphinx_roles_into_cross_references():
    """The Griffe extension of the API pages: a role becomes a link to where the pages
    show its target (the subpackage's export), an undocumented attribute links to what
    documents it, a name outside cpsmc is code, a bare name is resolved in scope."""
    import importlib.util
    from pathlib import Path

    griffe = pytest.importorskip("griffe")
    path = Path(__file__).parents[1] / "docs" / "hooks" / "sphinx_roles.py"
    spec = importlib.util.spec_from_file_location("sphinx_roles", path)
    hook = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hook)
    pkg = griffe.load("cpsmc")
    exported = hook._exports(pkg)
    scenario = pkg["io.scenario"]
    convert = lambda text, obj=scenario: hook.convert(text, obj, pkg, exported)  # noqa: E731
    assert convert(":func:`~cpsmc.io.scenario.load_scenario`") == "[`load_scenario`][cpsmc.io.load_scenario]"
    assert convert(":class:`cpsmc.model.law.PSMCLaw`") == "[`cpsmc.model.law.PSMCLaw`][cpsmc.model.PSMCLaw]"
    assert convert(":func:`scipy.signal.place_poles`") == "`scipy.signal.place_poles`"
    # a dataclass field has no entry of its own: its class documents it
    assert convert(":attr:`~cpsmc.sim.records.LoopOptions.u_prev0`") == "[`u_prev0`][cpsmc.sim.LoopOptions]"
    # a bare name, as Python finds it from the docstring's module (an import of it here)
    assert convert(":class:`Scenario`") == "[`Scenario`][cpsmc.io.Scenario]"
    assert convert("no role") == "no role"


def _commands():
    """(command path, its parser) for every command of ``cpsmc`` that takes arguments."""
    import argparse

    from cpsmc.cli.main import build_parser

    def walk(parser, path):
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if path and not subs:
            yield path, parser
        for sub in subs:
            for name, child in sub.choices.items():
                yield from walk(child, [*path, name])

    return list(walk(build_parser(), []))


def _flags(parser):
    return {o for a in parser._actions for o in a.option_strings if o.startswith("--") and o != "--help"}


def test_the_command_line_page_documents_every_option_of_every_command():
    """docs/cli.md against the parsers (what --help prints): every command has its section,
    every option is in it (or in the table of shared options, which names exactly the
    commands that take each), every choice of an option is written, and no section
    documents an option its command does not have."""
    text = (Path(__file__).parents[1] / "docs" / "cli.md").read_text()
    sections = {}
    for part in re.split(r"^## ", text, flags=re.M)[1:]:
        head = re.match(r"`cpsmc ([a-z-]+(?: [a-z][a-z-]*)?)", part)
        if head:
            sections[head.group(1)] = sections.get(head.group(1), "") + part
    table = text[text.index("<!-- common-options -->") :].split("\n\n")[0]
    shared, previous = {}, None
    for row in table.splitlines()[3:]:
        option, commands, _ = (cell.strip() for cell in row.strip("|").split(" | ", 2))
        flag = re.match(r"`(--[a-z-]+)", option).group(1)
        named = previous if commands == "the same" else set(re.findall(r"`([a-z][a-z -]*)`", commands))
        shared[flag], previous = (named, option), named
    commands = _commands()
    for flag, (named, _) in shared.items():
        takes = {" ".join(path) for path, parser in commands if flag in _flags(parser)}
        assert named == takes, f"{flag}: the table names {sorted(named)}, the parsers {sorted(takes)}"
    for path, parser in commands:
        name = " ".join(path)
        section = sections.get(name) or sections.get(path[0])
        assert section is not None, f"docs/cli.md has no section for cpsmc {name}"
        documented = set(re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", section)) - {"--help"}
        own = _flags(parser) - set(shared)
        assert own <= documented, f"cpsmc {name}: {sorted(own - documented)} not in docs/cli.md"
        assert documented <= _flags(parser), (
            f"cpsmc {name}: docs/cli.md has {sorted(documented - _flags(parser))}"
        )
        for action in parser._actions:
            if action.choices and action.option_strings and action.option_strings[-1] != "--help":
                where = section + shared.get(action.option_strings[-1], (set(), ""))[1]
                for choice in action.choices:
                    assert str(choice) in where, (
                        f"cpsmc {name} {action.option_strings[-1]}: {choice!r} not written"
                    )
