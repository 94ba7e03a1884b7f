"""Shared fixtures: the paper's example (Sec. IV) as library objects."""

import numpy as np
import pytest

from cpsmc import (
    DelayChain,
    Network,
    Plant,
    PredictionModel,
    PSMCLaw,
    SlidingSurface,
    make_reaching_law,
)

A = np.array([[-0.8641, 0.1491, -0.01559], [-0.0073, 0.9445, -0.00532], [0.4759, -0.08775, 0.5990]])
B = np.array([[0.01935, 0.00468], [0.01731, 0.01059], [0.1853, -0.0959]])
C = np.array([[0.5028, 1.0, 0.0], [24.5525, 0.0, 1.0]])
X0 = np.array([1.2, 0.6, -0.8])
PI = [
    [0.8, 0.2, 0, 0, 0],
    [0.6, 0.3, 0.1, 0, 0],
    [0.4, 0.3, 0.2, 0.1, 0],
    [0.3, 0.3, 0.3, 0, 0.1],
    [0.5, 0.4, 0.1, 0, 0],
]
DELTA = [
    [0.7, 0.3, 0, 0, 0],
    [0.5, 0.4, 0.1, 0, 0],
    [0.3, 0.3, 0.2, 0.2, 0],
    [0.4, 0.2, 0.2, 0, 0.2],
    [0.4, 0.4, 0.2, 0, 0],
]


@pytest.fixture
def plant():
    return Plant(A, B, 0.01)


@pytest.fixture
def surface(plant):
    return SlidingSurface(C, plant)


def make_law(surface, N=12, M=9, law="chattering-free", **weights):
    reaching = make_reaching_law(law, 8.0, 0.5, surface.plant.T)
    return PSMCLaw(PredictionModel(surface, N, M), reaching, **weights)


@pytest.fixture
def law(surface):
    return make_law(surface)


@pytest.fixture
def network():
    return Network(DelayChain(2, 2, PI, "Pi"), DelayChain(2, 2, DELTA, "Delta"))


def random_admissible_trace(rng, steps, bound):
    """A lumped trace with d(k) <= min(k, bound) and d(k+1) <= d(k) + 1."""
    d = np.zeros(steps, dtype=np.int64)
    for k in range(1, steps):
        d[k] = rng.integers(0, min(d[k - 1] + 1, bound) + 1)
    return d


def skip_unless_checked(summary, checked, what):
    """The end of a real-loop test whose strict property (``what``) holds only when the run
    itself says so (every deadline kept, or replayable): when this run did not let any of
    it be checked, skip with the run's own reason, so that the test never passes without
    checking it. The weaker properties the test asserted before still hold."""
    if not checked:
        replay = summary.get("replay") or {}
        pytest.skip(
            f"{what} not checked: this run missed {summary.get('deadline_misses')} deadlines, "
            f"{(summary.get('events') or {}).get('zero_input')} steps had no input yet, and it is "
            f"{'' if summary.get('replayable') else 'not '}replayable ({replay.get('why', 'no reason recorded')})"
        )


# ---- optional packages: a test that needs one that is absent skips, saying which -------


def _absent(name):
    import importlib.util

    try:
        return importlib.util.find_spec(name) is None
    except (ImportError, ValueError):
        return True


def _missing_package(error):
    """The optional package whose absence raised ``error`` (None when it is not that)."""
    import re

    from cpsmc.errors import BackendNotFound

    chain, seen = error, set()
    while chain is not None and id(chain) not in seen:  # the error and its causes
        seen.add(id(chain))
        if isinstance(chain, ModuleNotFoundError) and chain.name:
            top = chain.name.split(".")[0]
            if top != "cpsmc" and _absent(top):
                return top
        if isinstance(chain, BackendNotFound):
            found = re.search(r"the (\S+) package is not installed", str(chain))
            if found and _absent(found.group(1)):
                return found.group(1)
        chain = chain.__cause__ or chain.__context__
    return None


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """A test that fails because an optional package is not installed (a cpsmc
    BackendNotFound or an import of it) is reported as skipped, naming the package: only
    when that package is really absent, so a wrong BackendNotFound still fails."""
    report = yield
    if report.failed and call.excinfo is not None:
        package = _missing_package(call.excinfo.value)
        if package is not None:
            report.outcome = "skipped"
            report.longrepr = (
                str(item.path),
                item.location[1] or 0,
                f"Skipped: needs {package}, which is not installed",
            )
    return report


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "requires(*packages): skip, naming them, unless these optional packages are installed"
    )


def installed(*packages):
    """Whether every one of ``packages`` can be imported."""
    return not any(_absent(name) for name in packages)


def skip_unless_installed(*packages):
    """Skip the calling test, naming them, unless ``packages`` are installed."""
    absent = [name for name in packages if _absent(name)]
    if absent:
        pytest.skip(f"needs {', '.join(absent)}, which {'is' if len(absent) == 1 else 'are'} not installed")


def pytest_runtest_setup(item):
    for marker in item.iter_markers("requires"):
        skip_unless_installed(*marker.args)


def assert_written_as(data, record_path):
    """``data`` (a written JSON file) has exactly the keys of the record at ``record_path``
    (``module.Class``), in its order; fields the record omits when empty may be absent."""
    import dataclasses
    import importlib

    module, _, name = record_path.rpartition(".")
    fields = dataclasses.fields(getattr(importlib.import_module(module), name))
    required = [f.name for f in fields if not f.metadata.get("omit_empty")]
    assert [k for k in data if k in required] == required, f"{record_path}: keys or their order differ"
    assert set(data) <= {f.name for f in fields}, (
        f"{record_path}: unknown keys {set(data) - {f.name for f in fields}}"
    )
