"""Monte Carlo campaigns: many delay realizations per sweep point, on one machine or Dask.

A campaign spec (TOML, ``docs/campaigns.md``) names a base scenario, the controllers and
backends to compare, the runs per point, a master seed, and sweep axes over scenario keys
(``controller.N``, ``constraints.u_max``, ..) or derived quantities (``mismatch``,
``disturbance``, ``dropout_scale``, ``link.*``), as a grid or a list of points.

Every run has its own seed, an integer drawn from ``SeedSequence(master)`` (one child
per point, one grandchild per run; the same for every controller and backend, so they
meet the same delay realizations). The seed is recorded in each row, and the point's
scenario is written to ``points/``, so any run replays exactly with ``cpsmc simulate
POINT.toml --seed SEED``.

Work is split into chunks of runs; each chunk is a pure function of the spec and its
index, so serial, multi-process and Dask executions give bit-identical tables. Workers
return their rows and this process writes each finished chunk at once as one Parquet
file (:mod:`cpsmc.campaign_data`): an interrupted campaign loses at most the chunks in
progress, and ``--resume`` computes only the missing ones, after checking that the spec
is the one the dataset was made with (its fingerprint) and that every chunk on disk is
whole.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..._files import atomic_write_text
from ..._validation import read_text
from ..._version import __version__
from ...codegen.build import compiler
from ...codegen.c_loop import UNSUPPORTED_FEEDBACK
from ...control.controller import Controller
from ...errors import BackendNotFound, CPSMCError, CPSMCWarning
from ...io.output import SOLVER_PACKAGES, versions, write_json
from ...io.plotting import check_format
from ...io.scenario import SCHEMA, TOP_LEVEL, Scenario, paper_scenario_path, parse_scenario, to_toml
from ...network.constructors import lossy_link, scale_dropouts
from ...qp.backends import parse_backend
from ...qp.constraints import BoundViolation, ConstraintSet, bound_violations
from ...sim.batch import ENGINES, simulate_batch
from ...sim.records import Events, LoopOptions, SolverSummary
from .data import (
    METRIC_COLUMNS,
    CampaignError,
    check_chunk,
    chunk_path,
    digest,
    fingerprint_changes,
    load_table,
    write_chunk,
)
from .report import write_report

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["CampaignSpec", "CampaignError", "CampaignInterrupted", "load_spec", "parse_spec", "run_campaign",
           "load_table", "lossy_link", "DERIVED_AXES", "METRIC_COLUMNS"]

#: Axes that are not scenario keys (see :func:`apply_axis`).
DERIVED_AXES = ("mismatch", "disturbance", "dropout_scale", "u_limit", "du_limit",
                "link.tau_max", "link.rho_max", "link.p_arrive")
SPEC_KEYS = {"campaign": {"name", "scenario", "runs", "seed", "chunk", "controllers", "backends", "steps",
                          "engine"},
             "sweep": {"mode", "axes", "points"}, "link": {"tau_max", "rho_max", "p_arrive"}}
CONTROLLER_NAMES = ("PSMC", "#1", "#2")


class CampaignInterrupted(KeyboardInterrupt):
    """A campaign stopped by SIGINT (Ctrl-C) or SIGTERM; every finished chunk is on disk.

    Attributes
    ----------
    out : pathlib.Path
        The campaign folder.
    done, total : int
        Chunks on disk and chunks in the campaign.
    signal_number : int
        The signal that stopped it (the exit status is ``128 + signal_number``).
    """

    def __init__(self, out: Path, done: int, total: int, signal_number: int) -> None:
        super().__init__(f"campaign interrupted with {done} of {total} chunks done in {out}")
        self.out, self.done, self.total, self.signal_number = out, done, total, signal_number


def apply_axis(data: dict[str, Any], name: str, value: Any, link_defaults: dict[str, Any]) -> None:
    """Set one sweep axis on scenario data (in place).

    Derived axes: ``mismatch`` (``A_true = A (1 + m)``, ``B_true = B (1 - m)``),
    ``disturbance`` (Gaussian, that standard deviation on every state), ``dropout_scale``
    (both links' probabilities of entering a dropout state multiplied by it),
    ``u_limit`` / ``du_limit`` (symmetric input / rate limits), ``link.tau_max``,
    ``link.rho_max``, ``link.p_arrive`` (both links replaced by :func:`lossy_link`).
    Any other name is a scenario key ``table.key`` (or ``table.sub.key``).
    """
    if name == "mismatch":
        data["plant"]["A_true"] = (np.array(data["plant"]["A"]) * (1.0 + value)).tolist()
        data["plant"]["B_true"] = (np.array(data["plant"]["B"]) * (1.0 - value)).tolist()
    elif name == "disturbance":
        if value:
            data["plant"]["disturbance"] = {"kind": "gaussian", "scale": float(value)}
        else:
            data["plant"].pop("disturbance", None)
    elif name in ("u_limit", "du_limit"):  # symmetric limits on every input
        prefix = name.split("_")[0]
        data.setdefault("constraints", {})[f"{prefix}_min"] = -float(value)
        data["constraints"][f"{prefix}_max"] = float(value)
    elif name == "dropout_scale":
        for link in ("ca", "sc"):
            table = data["channel"][link]
            table["P"] = scale_dropouts(table["P"], table["tau_max"], float(value))
    elif name.startswith("link."):
        link_defaults[name.split(".", 1)[1]] = value
    else:
        table, key = name.split(".", 1)
        target = data.setdefault(table, {})
        if "." in key:  # channel.ca.P and the like
            sub, key = key.split(".", 1)
            target = target.setdefault(sub, {})
        target[key] = value


@dataclass(frozen=True, eq=False)
class CampaignSpec:
    """A validated campaign. Build with :func:`load_spec` or :func:`parse_spec`.

    The scenario of every point is validated once, when the spec is read; its data are
    kept with a designed ``[surface] poles`` replaced by the matrix ``C`` it gave, so a
    point's pole placement runs once per spec, not once per chunk.
    """

    name: str
    base: dict[str, Any]
    runs: int
    seed: int
    chunk: int
    controllers: tuple[str, ...]
    backends: tuple[str, ...]
    axes: tuple[str, ...]
    points: tuple[tuple[Any, ...], ...]
    link: dict[str, Any] = field(default_factory=dict)
    engine: str = "numpy"
    source: str = "<spec>"
    raw: dict[str, Any] = field(default_factory=dict)
    resolved: tuple[dict[str, Any], ...] = ()
    _scenarios: dict[int, Scenario] = field(default_factory=dict, init=False, repr=False)

    def __getstate__(self) -> dict[str, Any]:
        # workers rebuild scenarios from the resolved data (cheap); Scenario objects
        # hold solver-free data only, but need not travel with every chunk
        state = dict(self.__dict__)
        state["_scenarios"] = {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    def scenario_data(self, point: int) -> dict[str, Any]:
        """The scenario of one sweep point, as data (the spec's axes applied to the base)."""
        data = copy.deepcopy(self.base)
        link = dict(self.link)
        for name, value in zip(self.axes, self.points[point], strict=True):
            apply_axis(data, name, value, link)
        if link:
            for side in ("ca", "sc"):
                data.setdefault("channel", {})[side] = {
                    "tau_max": int(link["tau_max"]), "rho_max": int(link["rho_max"]),
                    "P": lossy_link(int(link["tau_max"]), int(link["rho_max"]), float(link["p_arrive"]))}
        return data

    def scenario(self, point: int) -> Scenario:
        """The validated scenario of one point (parsed once per process)."""
        cached = self._scenarios.get(point)
        if cached is None:
            data = self.resolved[point] if self.resolved else self.scenario_data(point)
            cached = parse_scenario(copy.deepcopy(data), source=f"{self.source} point {point}")
            self._scenarios[point] = cached
        return cached

    def seeds(self, point: int) -> np.ndarray:
        """The integer seed of every run of a point (``uint64`` drawn from the master)."""
        child = np.random.SeedSequence(self.seed).spawn(len(self.points))[point]
        return np.array([c.generate_state(1, dtype=np.uint64)[0] for c in child.spawn(self.runs)],
                        dtype=np.uint64)

    def chunks(self) -> list[tuple[int, str, str, int]]:
        """Every unit of work: ``(point, controller, backend, chunk index)``."""
        per_point = math.ceil(self.runs / self.chunk)
        return [(p, c, b, i) for p in range(len(self.points)) for c in self.controllers
                for b in self.backends for i in range(per_point)]

    def chunk_keys(self, key: tuple[int, str, str, int]) -> dict[str, np.ndarray]:
        """The key columns (:data:`~cpsmc.campaign_data.KEY_COLUMNS`) a chunk must hold."""
        point, controller, backend, index = key
        seeds = self.seeds(point)[index * self.chunk:(index + 1) * self.chunk]
        rows = len(seeds)
        return {"point": np.full(rows, point), "controller": np.array([controller] * rows),
                "backend": np.array([backend] * rows),
                "run": np.arange(index * self.chunk, index * self.chunk + rows), "seed": seeds}

    def fingerprint(self) -> dict[str, Any]:
        """Everything that determines the rows, as plain data: the package versions, runs,
        seed, chunk size, controllers, backends, the sweep, the link defaults, the engine
        of the closed form when it is not numpy (its rows differ by rounding) and a digest
        of the base scenario's content (the spec's name and file path do not count)."""
        return {"cpsmc": __version__, "numpy": np.__version__, "runs": self.runs, "seed": self.seed,
                "chunk": self.chunk, "controllers": list(self.controllers), "backends": list(self.backends),
                "axes": list(self.axes), "points": [list(map(_cell, p)) for p in self.points],
                "link": dict(self.link), "base_scenario": digest(self.base),
                **({"engine": self.engine} if self.engine != "numpy" else {})}


def _needs_error_feedback(scenario: Scenario) -> bool:
    """True when the scenario's law feeds a nonzero ``E(k)`` back (what the C engine lacks)."""
    plant, model = scenario.true_plant, scenario.plant
    mismatched = plant is not None and not (np.array_equal(plant.A, model.A) and np.array_equal(plant.B, model.B))
    return bool(np.any(scenario.H)) and (mismatched or scenario.disturbance is not None)


def _fail(source: str, message: str) -> CampaignError:
    return CampaignError(f"{source}: {message}")


def load_spec(path: str | os.PathLike[str]) -> CampaignSpec:
    """Read and validate a campaign spec (every check before any run)."""
    path = Path(path)
    text = read_text(path, "campaign spec", CampaignError)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{path}: invalid TOML: {exc}") from exc
    return parse_spec(data, source=str(path), root=path.parent)


def _base_scenario(name: Any, root: Path, source: str) -> dict[str, Any]:
    if not isinstance(name, str) or not name:
        raise _fail(source, f"[campaign] scenario = {name!r} but must be a file name or 'paper'")
    shipped = {"paper": paper_scenario_path(), "paper-constrained": paper_scenario_path(constrained=True)}
    path = shipped.get(name) or (root / name)
    where = f"[campaign] scenario = {name!r}"
    text = read_text(Path(path), f"{source}: {where}: scenario file", CampaignError)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _fail(source, f"{where}: {path} is not valid TOML: {exc}") from exc


def _check_axis(source: str, name: str, values: list[Any]) -> None:
    if not isinstance(values, list) or not values:
        raise _fail(source, f"sweep axis {name!r} has no values; give a non-empty list")
    if name in DERIVED_AXES:
        for value in values:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise _fail(source, f"sweep axis {name!r} needs numbers; got {value!r}")
    else:
        table, _, key = name.partition(".")
        if table not in TOP_LEVEL or not key:
            raise _fail(source, f"sweep axis {name!r} is not a scenario key (table.key) nor one of {DERIVED_AXES}")
        schema_table = table if "." not in key else f"{table}.{key.split('.')[0]}"
        leaf = key.split(".")[-1]
        if schema_table not in SCHEMA or leaf not in SCHEMA[schema_table]:
            raise _fail(source, f"sweep axis {name!r}: [{schema_table}] has no key {leaf!r}")
    seen: list[str] = []
    for value in values:  # a repeated value would run the same point twice
        text = json.dumps(value, sort_keys=True)
        if text in seen:
            raise _fail(source, f"sweep axis {name!r} lists {value!r} twice; give each value once")
        seen.append(text)


def _name_list(source: str, campaign: dict[str, Any], key: str, default: list[str]) -> tuple[str, ...]:
    value = campaign.get(key, default)
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise _fail(source, f"[campaign] {key} = {value!r} but must be a non-empty list of names, "
                            f"e.g. {key} = {json.dumps(default)}")
    duplicates = sorted({v for v in value if value.count(v) > 1})
    if duplicates:
        raise _fail(source, f"[campaign] {key} lists {duplicates[0]!r} twice; give each once")
    return tuple(value)


def parse_spec(data: dict[str, Any], source: str = "<spec>", root: Path | None = None) -> CampaignSpec:
    """Validate a campaign spec given as nested dicts; see :func:`load_spec`."""
    root = root or Path.cwd()
    unknown = sorted(set(data) - set(SPEC_KEYS))
    if unknown:
        raise _fail(source, f"unknown table {', '.join(f'[{u}]' for u in unknown)}; allowed: [campaign], [sweep], [link]")
    for table, allowed in SPEC_KEYS.items():
        if not isinstance(data.get(table, {}), dict):
            raise _fail(source, f"[{table}] must be a table")
        extra = sorted(set(data.get(table, {})) - allowed)
        if extra:
            raise _fail(source, f"unknown key {', '.join(repr(e) for e in extra)} in [{table}]; "
                                f"allowed: {', '.join(sorted(allowed))}")
    campaign = data.get("campaign")
    if campaign is None:
        raise _fail(source, "missing table [campaign]")
    for key in ("scenario", "runs", "seed"):
        if key not in campaign:
            raise _fail(source, f"[campaign] is missing required key {key}")
    runs, seed = campaign["runs"], campaign["seed"]
    for key, value, minimum in (("runs", runs, 1), ("seed", seed, 0), ("chunk", campaign.get("chunk", 250), 1),
                                ("steps", campaign.get("steps", 1), 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise _fail(source, f"[campaign] {key} = {value!r} but must be an integer >= {minimum}")
    controllers = _name_list(source, campaign, "controllers", ["PSMC"])
    for name in controllers:
        if name not in CONTROLLER_NAMES:
            raise _fail(source, f"[campaign] controllers: {name!r} is not one of {CONTROLLER_NAMES}")
    backends = _name_list(source, campaign, "backends", ["closed-form"])
    for name in backends:
        try:
            parse_backend(name)
        except CPSMCError as exc:
            raise _fail(source, f"[campaign] backends: {exc}") from exc
    engine = campaign.get("engine", "numpy")
    if engine not in ENGINES:
        raise _fail(source, f"[campaign] engine = {engine!r} but must be one of {ENGINES} (\"c\": the generated, "
                            "compiled loop)")
    if engine == "c":
        compiler()  # no compiler: say so now, not in the first chunk
    base = _base_scenario(campaign["scenario"], root, source)
    if "steps" in campaign:
        base.setdefault("simulation", {})["steps"] = campaign["steps"]
    sweep = data.get("sweep", {})
    mode = sweep.get("mode", "grid")
    if mode not in ("grid", "points"):
        raise _fail(source, f"[sweep] mode = {mode!r} but must be 'grid' or 'points'")
    axes: tuple[str, ...]
    if mode == "grid":
        table = sweep.get("axes", {})
        if not isinstance(table, dict):
            raise _fail(source, "[sweep] axes must be a table of axis = [values]")
        for name, values in table.items():
            _check_axis(source, name, values)
        axes = tuple(table)
        points = tuple(itertools.product(*table.values())) if axes else ((),)
    else:
        listed = sweep.get("points")
        if not isinstance(listed, list) or not listed:
            raise _fail(source, "[sweep] mode = 'points' needs a non-empty list points = [{axis = value}, ..]")
        axes = tuple(listed[0]) if isinstance(listed[0], dict) else ()
        seen: dict[str, int] = {}
        for i, point in enumerate(listed):
            if not isinstance(point, dict) or tuple(point) != axes:
                raise _fail(source, f"[sweep] points[{i}] must set the same axes {axes} as points[0]")
            for name, value in point.items():
                _check_axis(source, name, [value])
            text = json.dumps(point, sort_keys=True)
            if text in seen:
                raise _fail(source, f"[sweep] points[{i}] repeats points[{seen[text]}] {point}; give each point once")
            seen[text] = i
        points = tuple(tuple(p.values()) for p in listed)
    points = _uniform_types(points, len(axes))
    link = dict(data.get("link", {}))
    if any(a.startswith("link.") for a in axes) or link:
        link = {"tau_max": 2, "rho_max": 2, "p_arrive": 0.7, **link}
    spec = CampaignSpec(name=str(campaign.get("name", Path(source).stem)), base=base, runs=runs, seed=seed,
                        chunk=int(campaign.get("chunk", 250)), controllers=controllers, backends=backends,
                        axes=axes, points=points, link=link, engine=engine, source=source, raw=data)
    resolved = []
    for point in range(len(points)):  # every point must give a valid scenario, before any run
        try:
            scenario = parse_scenario(spec.scenario_data(point), source=f"{source} point {point}")
        except CPSMCError as exc:
            raise _fail(source, f"sweep point {point} {dict(zip(axes, points[point], strict=True))}: {exc}") from exc
        if scenario.network is None:
            raise _fail(source, f"sweep point {point}: the scenario has no [channel] table to sample delays from")
        for backend in backends:
            if backend != "closed-form" and scenario.constraints is None:
                raise _fail(source, f"backend {backend!r} needs [constraints] in the scenario (point {point})")
        if engine == "c" and "closed-form" in backends and _needs_error_feedback(scenario):
            raise _fail(source, f"[campaign] engine = \"c\", sweep point {point}: {UNSUPPORTED_FEEDBACK}")
        resolved.append(scenario)
    spec = replace(spec, resolved=tuple(scenario.to_dict() for scenario in resolved))
    spec._scenarios.update(enumerate(resolved))
    for backend in backends:  # a missing solver package or a bad option is reported now, not in a worker later
        if backend != "closed-form":
            try:
                spec.scenario(0).with_backend(backend).check_solver()
            except CPSMCError as exc:
                raise _fail(source, f"backend {backend!r}: {exc}") from exc
    return spec


def _uniform_types(points: tuple[tuple[Any, ...], ...], count: int) -> tuple[tuple[Any, ...], ...]:
    """Give every value of an axis one type (``[0, 0.05]`` becomes floats), so that every
    chunk file stores the axis column with the same type."""
    columns = [[p[i] for p in points] for i in range(count)]
    for i, values in enumerate(columns):
        numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        if numbers and any(isinstance(v, float) for v in values):
            columns[i] = [float(v) for v in values]
    return tuple(zip(*columns, strict=True)) if count else points


# ---- running ----------------------------------------------------------------------------

def _controller(scenario: Scenario, name: str, backend: str) -> Controller:
    if scenario.constraints is not None:
        scenario = scenario.with_backend(backend)
    return scenario.paper_controllers()[name]


def run_chunk(spec: CampaignSpec, point: int, controller_name: str, backend: str, index: int) -> dict[str, np.ndarray]:
    """The rows of one chunk: a pure function of the spec and the chunk's coordinates."""
    scenario = spec.scenario(point)
    keys = spec.chunk_keys((point, controller_name, backend, index))
    seeds = keys["seed"]
    metrics: list[Any] = []
    events: list[Events] = []
    solver: list[SolverSummary | None] = []
    violations: list[dict[str, BoundViolation]] = []
    if backend == "closed-form":
        # the closed form ignores the limits when planning: the batched engine, with the
        # actuator saturating at the scenario's limits, gives the same runs
        controller = scenario.paper_controllers()[controller_name]
        if controller.constraints is not None:
            controller = replace(controller, constraints=None, solver=None)
        batch = simulate_batch(controller, scenario.x0, seeds=[int(s) for s in seeds], network=scenario.network, steps=scenario.steps, engine=spec.engine, options=LoopOptions(plant=scenario.true_plant, disturbance=scenario.disturbance, actuator=scenario.constraints, u_prev0=scenario.u_prev0, x_tolerance=scenario.x_tolerance))
        metrics = batch.metrics
        events = [batch.events.run(r) for r in range(batch.runs)]
        solver = [None] * batch.runs
        violations = [bound_violations(batch.x[r], scenario.constraints) for r in range(batch.runs)]
    else:
        controller = _controller(scenario, controller_name, backend)
        for seed in seeds:
            result = scenario.simulate(controller, rng=int(seed))
            metrics.append(result.metrics)
            events.append(result.events)
            solver.append(result.solver)
            violations.append(result.violations)
    table: dict[str, Any] = dict(keys)
    for i, name in enumerate(spec.axes):
        value = spec.points[point][i]
        table[f"axis:{name}"] = np.array([_cell(value)] * len(seeds))
    for name in METRIC_COLUMNS:
        table[name] = np.array([getattr(m, name) for m in metrics], dtype=float)
    table["converged"] = np.isfinite(table["settling_time"])
    for key in ("hold_last", "diverged_at", "actuator_clipped", "rate_violations"):
        table[key] = np.array([getattr(e, key) or 0 for e in events], dtype=np.int64)
    table["fallbacks"] = np.array([s.fallbacks if s else 0 for s in solver], dtype=np.int64)
    table["fast_path"] = np.array([s.fast_path if s else 0 for s in solver], dtype=np.int64)
    table["solve_time_median"] = np.array([s.solve_time_median if s else 0.0 for s in solver], dtype=float)
    if isinstance(scenario.constraints, ConstraintSet) and scenario.constraints.bounds:
        # realized violations of the state and output bounds: the largest count and amount
        table["violation_steps"] = np.array([max((v.steps for v in r.values()), default=0) for r in violations],
                                            dtype=np.int64)
        table["violation_max"] = np.array([max((v.max for v in r.values()), default=0.0) for r in violations],
                                          dtype=float)
    return table


def _cell(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, (list, dict)) else value


def _job(args: tuple[CampaignSpec, tuple[int, str, str, int]]) -> tuple[tuple[int, str, str, int], dict[str, np.ndarray]]:
    """One chunk in a worker: its rows go back to the process that writes the dataset,
    so no worker needs the output folder (nor the same working directory)."""
    spec, key = args
    return key, run_chunk(spec, *key)


#: The spec of this pool worker, sent once when the worker starts (see :func:`_pool`).
_WORKER_SPEC: CampaignSpec | None = None


def _worker_init(parent: int, spec: CampaignSpec) -> None:
    """In a pool worker: keep the spec, leave Ctrl-C to the parent, and exit when the
    parent is gone (a SIGKILLed parent cannot stop its workers itself)."""
    global _WORKER_SPEC
    _WORKER_SPEC = spec
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.2)
        os._exit(1)

    threading.Thread(target=watch, name="cpsmc-parent-watch", daemon=True).start()


def _worker_job(key: tuple[int, str, str, int]) -> tuple[tuple[int, str, str, int], dict[str, np.ndarray]]:
    if _WORKER_SPEC is None:  # pragma: no cover - only if the initializer did not run
        raise CampaignError("a campaign worker has no spec")
    return key, run_chunk(_WORKER_SPEC, *key)


class _Progress:
    """A tqdm bar on a terminal, plain periodic lines otherwise. The rate counts only the
    chunks computed in this session (not those found on disk when resuming)."""

    def __init__(self, total: int, done: int, stream: Any = None) -> None:
        self.total, self.done, self.initial = total, done, done
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.last = 0.0
        self.bar = None
        if getattr(self.stream, "isatty", lambda: False)():
            from tqdm import tqdm

            # tqdm's rate is (n - initial) / elapsed: the chunks found on disk do not count
            self.bar = tqdm(total=total, initial=done, unit="chunk", file=self.stream)

    def step(self) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
            return
        now = time.perf_counter()
        if now - self.last > 5.0 or self.done == self.total:
            self.last = now
            rate = (self.done - self.initial) / max(now - self.start, 1e-9)
            eta = (self.total - self.done) / rate if rate > 0 else math.inf
            print(f"campaign: {self.done}/{self.total} chunks, {rate:.2f} chunks/s, eta {eta:.0f} s",
                  file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


@contextmanager
def _locked(out: Path) -> Iterator[None]:
    """Hold ``out/.lock`` so that two campaigns never write into one folder."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - no flock on Windows: no lock
        yield
        return
    handle = open(out / ".lock", "a+")  # noqa: SIM115 - held for the whole run
    try:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise CampaignError(f"another cpsmc campaign is writing into {out}; wait for it to finish, "
                                "or choose another out", parameter="out") from None
        yield
    finally:
        handle.close()


@contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into KeyboardInterrupt (main thread only), so both stop the campaign
    the same way: finished chunks kept, workers stopped."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        raise _Stop(signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class _Stop(KeyboardInterrupt):
    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signum)
        self.signum = signum


def _dask_client(address: str | Any) -> tuple[Any, bool]:
    """A Dask client (and whether this function made it), connected before anything is
    written; an unreachable or malformed address is a CampaignError."""
    try:
        from distributed import Client
    except ImportError as exc:
        raise BackendNotFound('dask.distributed is not installed: pip install "cpsmc[dask]"') from exc
    if isinstance(address, Client):
        return address, False
    if not isinstance(address, str) or "://" not in address and ":" not in address:
        raise CampaignError(f"dask {address!r} is not a scheduler address; give one such as "
                            "tcp://127.0.0.1:8786 (printed by `dask scheduler`)", parameter="dask")
    _probe_tcp(address)
    try:
        return Client(address, timeout=10), True
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        raise CampaignError(f"dask {address}: cannot connect to a Dask scheduler there "
                            f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); start one "
                            "with `dask scheduler` and give the address it prints", parameter="dask") from None


def _probe_tcp(address: str) -> None:
    """Fail at once on a TCP address where nothing listens (Dask itself retries for its
    whole timeout before it gives up)."""
    import socket

    rest = address[len("tcp://"):] if address.startswith("tcp://") else address
    if "://" in rest:
        return  # another transport (tls, ws, inproc): Dask checks it
    host, _, port = rest.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    if not port.isdigit():
        raise CampaignError(f"dask {address}: the port {port!r} is not a number; give e.g. tcp://127.0.0.1:8786",
                            parameter="dask")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as exc:
        raise CampaignError(f"dask {address}: no Dask scheduler answers there ({exc.strerror or exc}); start "
                            "one with `dask scheduler` and give the address it prints", parameter="dask") from None


def _prepare(spec: CampaignSpec, out: Path, resume: bool) -> list[tuple[int, str, str, int]]:
    """Check the folder against the spec, repair it, and return the chunks to compute.
    Nothing is written before every check has passed."""
    results = out / "results"
    existing = sorted(results.glob("*.parquet")) if results.exists() else []
    if existing and not resume:
        raise CampaignError(f"{out} already holds {len(existing)} chunk files; pass resume=True to finish it, "
                            "or choose another out", parameter="resume")
    fingerprint = spec.fingerprint()
    if existing:
        try:
            recorded = json.loads((out / "campaign.json").read_text(encoding="utf-8")).get("fingerprint")
        except (OSError, ValueError, AttributeError):
            recorded = None
        if not isinstance(recorded, dict):
            raise CampaignError(f"resume: {out}/campaign.json is missing or holds no fingerprint, so the "
                                "chunks on disk cannot be matched to this spec; run it into another out",
                                parameter="resume")
        changes = fingerprint_changes(recorded, fingerprint)
        if changes:
            raise CampaignError(f"resume: {out} was made with another spec: {'; '.join(changes)}. "
                                "Nothing was written; resume with the spec it was made with, or choose "
                                "another out", parameter="resume")
    for stray in results.glob("*.tmp") if results.exists() else []:
        stray.unlink()  # a chunk cut mid-write by a kill: never renamed, never counted
    every = spec.chunks()
    wanted = {chunk_path(out, key): key for key in every}
    for path in existing:
        key = wanted.get(path)
        problem = "is not a chunk of this spec" if key is None else check_chunk(path, spec.chunk_keys(key))
        if problem is not None:
            warnings.warn(f"{path.name} {problem}: removed{'' if key is None else ', recomputing it'}",
                          CPSMCWarning, stacklevel=3)
            path.unlink()
    return [key for key in every if not chunk_path(out, key).exists()]


def run_campaign(spec: CampaignSpec, out: str | os.PathLike[str], *, workers: int = 1,
                 dask: str | Any | None = None, resume: bool = False, report: bool = True,
                 stop_after: int | None = None, fmt: str = "png") -> Path:
    """Run every chunk of a campaign and write the dataset into ``out``.

    Parameters
    ----------
    spec : CampaignSpec
    out : path-like
        ``campaign.json`` (spec, versions, fingerprint), ``points/point_NNN.toml`` and
        ``results/*.parquet`` (one file per finished chunk).
    workers : int
        Processes (1: in this process). They stop when this process stops, however it
        stops.
    dask : str or distributed.Client, optional
        A Dask scheduler address (or a client) to run the chunks on instead; connected
        before anything is written.
    resume : bool
        Keep the chunks already written and compute only the missing ones; without it
        an existing dataset is an error (nothing is overwritten by accident). The spec
        must have the fingerprint recorded in the dataset; a chunk file that is cut,
        empty or foreign is removed and recomputed (with a :class:`CPSMCWarning`).
    report : bool
        Write the report (:func:`cpsmc.campaign_report.write_report`) at the end.
    stop_after : int, optional
        Stop after this many chunks (to test interruption and resume).
    fmt : {"png", "pdf", "svg"}
        Format of the report's figures.

    Returns
    -------
    pathlib.Path
        ``out``, made absolute.

    Raises
    ------
    CampaignError
        Before anything is written: an existing dataset without ``resume``, a spec that
        differs from the dataset's, a folder another campaign is writing into, an
        unreachable Dask scheduler.
    CampaignInterrupted
        On SIGINT or SIGTERM: in-flight chunks are dropped, finished ones are on disk.
    """
    check_format(fmt)
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise CampaignError(f"out {out} is an existing file; give a folder", parameter="out")
    client, own_client = _dask_client(dask) if dask is not None else (None, False)
    try:
        out.mkdir(parents=True, exist_ok=True)
        with _locked(out):
            todo = _prepare(spec, out, resume)
            write_json(out / "campaign.json", {"spec": spec.raw, "source": Path(spec.source).name,
                                               "axes": list(spec.axes),
                                               "points": [list(map(_cell, p)) for p in spec.points],
                                               "fingerprint": spec.fingerprint(),
                                               "versions": versions(SOLVER_PACKAGES)})
            (out / "points").mkdir(exist_ok=True)
            for point in range(len(spec.points)):
                atomic_write_text(out / "points" / f"point_{point:03d}.toml", to_toml(spec.resolved[point]))
            total = len(spec.chunks())
            progress = _Progress(total, total - len(todo))
            if stop_after is not None:
                todo = todo[:stop_after]
            try:
                with _sigterm_as_interrupt():
                    for key, table in _execute(spec, todo, workers, client):
                        write_chunk(chunk_path(out, key), table)
                        progress.step()
            except KeyboardInterrupt as exc:
                done = sum(chunk_path(out, key).exists() for key in spec.chunks())
                signum = exc.signum if isinstance(exc, _Stop) else signal.SIGINT
                raise CampaignInterrupted(out, done, total, int(signum)) from None
            finally:
                progress.close()
    finally:
        if own_client and client is not None:
            client.close()
    if report and stop_after is None:
        write_report(out, fmt)
    return out


def _execute(spec: CampaignSpec, todo: list[tuple[int, str, str, int]], workers: int,
             client: Any) -> Iterator[tuple[tuple[int, str, str, int], dict[str, np.ndarray]]]:
    """Compute the chunks, yielding each as it finishes (in any order)."""
    jobs = [(spec, key) for key in todo]
    if not jobs:
        return
    if client is not None:
        from distributed import as_completed

        futures = client.map(_job, jobs, pure=False)
        try:
            for future in as_completed(futures):
                yield future.result()
        finally:
            client.cancel(futures)
    elif workers > 1:
        yield from _pool(jobs, workers)
    else:
        for job in jobs:
            yield _job(job)


def _pool(jobs: list[Any], workers: int) -> Iterator[Any]:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    spec = jobs[0][0]
    # the spec goes to each worker once; a job is its 4-tuple key, so the queue to the
    # workers never fills a pipe that a stopped worker no longer reads (which would hang
    # this process at exit)
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), initializer=_worker_init,
                               initargs=(os.getpid(), spec))
    try:
        pending = {pool.submit(_worker_job, key) for _, key in jobs}
        while pending:
            # short waits keep this process responsive to Ctrl-C and SIGTERM
            finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
            for future in finished:
                yield future.result()
    except BaseException:
        _stop_pool(pool)
        raise
    pool.shutdown(wait=True)


def _stop_pool(pool: Any) -> None:
    """Cancel what is queued and end the workers now (not after their current chunk)."""
    pool.shutdown(wait=False, cancel_futures=True)
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
        return
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        if process.is_alive():
            process.terminate()
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        process.join(timeout=5)

