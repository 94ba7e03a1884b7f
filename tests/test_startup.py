"""The command line starts at once: ``import cpsmc`` and every ``--help`` import none of
the heavy packages (the library is loaded lazily), the parser built for one command prints
the same help as the full one, and every lazy name of the package resolves. The times are
measured by benchmarks/bench_startup.py (docs/benchmarks.md), not asserted here."""

import json
import os
import subprocess
import sys

import pytest

from cpsmc.cli.main import build_parser

HEAVY = ("numpy", "scipy", "matplotlib", "pyarrow", "flint", "tqdm")

COMMANDS = sorted(build_parser()._subparsers._group_actions[0].choices)


def _loaded(code):
    """The heavy top-level packages loaded after ``code`` runs in a fresh interpreter."""
    script = code + f"\nimport sys\nprint(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))"
    env = {k: v for k, v in os.environ.items() if k != "EAGER_IMPORT"}
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, env=env
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1].replace("'", '"'))


def test_importing_cpsmc_loads_no_heavy_package():
    assert _loaded("import cpsmc, cpsmc.io, cpsmc.errors") == []
    # a name loads what it needs, and only when asked for
    assert "numpy" in _loaded("import cpsmc\ncpsmc.Plant")


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_loads_no_heavy_package(command):
    argv = [command, "--help"] if command else ["--help"]
    code = f"from cpsmc.cli.main import main\ntry:\n    main({argv!r})\nexcept SystemExit:\n    pass"
    assert _loaded(code) == []


def test_the_parser_of_one_command_prints_the_full_parsers_help():
    """main() builds only the command being run; what any help prints is unchanged."""
    full = build_parser()
    assert build_parser("").format_help() == full.format_help()
    choices = full._subparsers._group_actions[0].choices
    for name in COMMANDS:
        one = build_parser(name)._subparsers._group_actions[0].choices
        assert one[name].format_help() == choices[name].format_help(), name
        others = [other for other in COMMANDS if other != name]
        assert all(one[other].format_help() != choices[other].format_help() for other in others[:1])


def test_every_lazy_name_resolves():
    """Every name of ``__all__`` of the package and of cpsmc.io is there, eagerly too."""
    import cpsmc
    import cpsmc.io

    for module in (cpsmc, cpsmc.io):
        for name in module.__all__:
            assert getattr(module, name) is not None, f"{module.__name__}.{name}"
        assert set(module.__all__) <= set(dir(module))
    env = {**os.environ, "EAGER_IMPORT": "1"}
    done = subprocess.run(
        [sys.executable, "-c", "import cpsmc, sys; print('cpsmc.sim.batch' in sys.modules)"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    assert done.returncode == 0 and done.stdout.strip() == "True", done.stderr


def test_version_is_read_when_asked(capsys):
    from cpsmc import __version__
    from cpsmc.cli.main import main

    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0 and capsys.readouterr().out == f"cpsmc {__version__}\n"
