"""Campaign specs: what a Monte Carlo campaign runs, parsed and checked before any work.

A campaign spec (TOML, ``docs/campaigns.md``) names a base scenario, the controllers and
backends to compare, the runs per point, a master seed, and sweep axes over scenario keys
(``controller.N``, ``constraints.u_max``, ..) or derived quantities (``mismatch``,
``disturbance``, ``dropout_scale``, ``link.*``), as a grid or a list of points.

Every run has its own seed, an integer drawn from ``SeedSequence(master)`` (one child
per point, one grandchild per run; the same for every controller and backend, so they
meet the same delay realizations). The seed is recorded in each row, and the point's
scenario is written to ``points/``, so any run replays exactly with ``cpsmc simulate
POINT.toml --seed SEED``. Work is split into chunks of runs, each a pure function of
the spec and its index (:mod:`~cpsmc.studies.campaign.chunks`); :mod:`~cpsmc.studies.campaign.runner` runs them through
:mod:`~cpsmc.studies.campaign.executors` and stores them with :mod:`~cpsmc.studies.campaign.data`.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import os
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..._validation import check_memory, check_run_memory, parse_toml, read_text
from ..._version import __version__
from ...codegen.build import compiler
from ...codegen.c_loop import UNSUPPORTED_FEEDBACK
from ...errors import CPSMCError
from ...io.scenario import SCHEMA, TOP_LEVEL, Scenario, paper_scenario_path, parse_scenario
from ...network.constructors import lossy_link, scale_dropouts
from ...qp.backends import parse_backend
from ...realloop.ns3.spec import NetSpec
from ...sim.batch import ENGINES, Engine
from .data import (
    CampaignError,
    digest,
)
from .network_source import NETWORK_KEYS, NetworkSource, parse_network

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "CampaignSpec",
    "load_spec",
    "parse_spec",
    "apply_axis",
    "DERIVED_AXES",
    "SPEC_KEYS",
    "CONTROLLER_NAMES",
]

#: Axes that are not scenario keys (see :func:`apply_axis`).
DERIVED_AXES = (
    "mismatch",
    "disturbance",
    "dropout_scale",
    "u_limit",
    "du_limit",
    "link.tau_max",
    "link.rho_max",
    "link.p_arrive",
)
SPEC_KEYS = {
    "campaign": {
        "name",
        "scenario",
        "runs",
        "seed",
        "chunk",
        "controllers",
        "backends",
        "steps",
        "engine",
        "analysis",
    },
    "sweep": {"mode", "axes", "points"},
    "link": {"tau_max", "rho_max", "p_arrive"},
    "network": NETWORK_KEYS,
}
CONTROLLER_NAMES = ("PSMC", "#1", "#2", "PPC", "NPC")  # the paper's three and the NCS baselines


def _exact_int(value: Any, name: str) -> int:
    """An integer axis value as given: 2.5, 1.7 or "2" are refused, never truncated."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise CampaignError(f"{name} = {value!r} but must be an integer (it is never rounded)")
    return int(value)


def _flag(value: Any, source: str, name: str) -> bool:
    if not isinstance(value, bool):
        raise _fail(source, f"{name} = {value!r} but must be true or false")
    return value


def _number(value: Any, name: str) -> float:
    """A finite numeric axis value (NaN and text are refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise CampaignError(f"{name} = {value!r} but must be a number")
    if not np.isfinite(value):
        raise CampaignError(f"{name} = {value!r} but must be a finite number")
    return float(value)


def apply_axis(data: dict[str, Any], name: str, value: Any, link_defaults: dict[str, Any]) -> None:
    """Set one sweep axis on scenario data (in place).

    Derived axes: ``mismatch`` (``A_true = A (1 + m)``, ``B_true = B (1 - m)``),
    ``disturbance`` (Gaussian, that standard deviation on every state), ``dropout_scale``
    (both links' probabilities of entering a dropout state multiplied by it),
    ``u_limit`` / ``du_limit`` (symmetric input / rate limits), ``link.tau_max``,
    ``link.rho_max``, ``link.p_arrive`` (both links replaced by :func:`lossy_link`).
    ``network.KEY`` axes change the ``[network]`` NETSPEC, not the scenario. Any other
    name is a scenario key ``table.key`` (or ``table.sub.key``).

    Parameters
    ----------
    data : dict
        Scenario data, changed in place.
    name : str
        The axis.
    value : object
        Its value at this point.
    link_defaults : dict
        Defaults of the ``link.*`` axes.
    """
    if name in ("mismatch", "disturbance", "u_limit", "du_limit", "dropout_scale", "link.p_arrive"):
        value = _number(value, name)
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
    elif name.startswith("network."):
        pass  # a key of the campaign's NETSPEC, not of the scenario (CampaignSpec.netspec)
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

    Parameters
    ----------
    name : str
        The campaign's name.
    base : dict
        The base scenario's data.
    runs : int
        Runs per point.
    seed : int
        Master seed.
    chunk : int
        Runs per chunk.
    controllers : tuple of str
        The paper controllers to run.
    backends : tuple of str
        The QP backends to run.
    axes : tuple of str
        The sweep axes.
    points : tuple of tuple
        One value per axis at each point.
    link : dict
        Defaults of the ``link.*`` axes.
    engine : {"numpy", "c"}
        The batched engine of the closed-form runs.
    network : NetworkSource, optional
        Where each run's delays come from instead of the scenario's chains
        (``[network]``: ns-3, or the posterior of fitted chains).
    analysis : bool
        Also write ``analysis.csv``: the mean-square radii of every point's controllers
        (:func:`~cpsmc.studies.campaign.report.write_analysis_table`).
    source : str
        Where it came from.
    raw : dict
        The spec as given (recorded in ``campaign.json``).
    resolved : tuple of dict
        Each point's scenario data.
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
    engine: Engine = "numpy"
    network: NetworkSource | None = None
    source: str = "<spec>"
    raw: dict[str, Any] = field(default_factory=dict)
    analysis: bool = False
    resolved: tuple[dict[str, Any], ...] = ()
    _scenarios: dict[int, Scenario] = field(default_factory=dict, init=False, repr=False)
    _seeds: dict[int, np.ndarray] = field(default_factory=dict, init=False, repr=False)

    def __getstate__(self) -> dict[str, Any]:
        # workers rebuild scenarios from the resolved data (cheap); Scenario objects
        # hold solver-free data only, but need not travel with every chunk
        state = dict(self.__dict__)
        state["_scenarios"] = {}
        state["_seeds"] = {}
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
            tau_max, rho_max = (
                _exact_int(link["tau_max"], "link.tau_max"),
                _exact_int(link["rho_max"], "link.rho_max"),
            )
            p_arrive = _number(link["p_arrive"], "link.p_arrive")
            for side in ("ca", "sc"):
                data.setdefault("channel", {})[side] = {
                    "tau_max": tau_max,
                    "rho_max": rho_max,
                    "P": lossy_link(tau_max, rho_max, p_arrive),
                }
        return data

    def scenario(self, point: int) -> Scenario:
        """The validated scenario of one point (parsed once per process)."""
        cached = self._scenarios.get(point)
        if cached is None:
            data = self.resolved[point] if self.resolved else self.scenario_data(point)
            cached = parse_scenario(
                copy.deepcopy(data), source=f"{self.source} point {point}", need_channel=self.network is None
            )
            self._scenarios[point] = cached
        return cached

    def netspec(self, point: int) -> NetSpec | None:
        """The NETSPEC of one point (``[network] source = "ns3"``), its axes applied."""
        if self.network is None:
            return None
        return self.network.netspec_at(self.axes, self.points[point])

    def seeds(self, point: int) -> np.ndarray:
        """The integer seed of every run of a point (``uint64`` drawn from the master;
        computed once per point and process)."""
        cached = self._seeds.get(point)
        if cached is None:
            child = np.random.SeedSequence(self.seed).spawn(len(self.points))[point]
            cached = np.array(
                [c.generate_state(1, dtype=np.uint64)[0] for c in child.spawn(self.runs)], dtype=np.uint64
            )
            cached.setflags(write=False)
            self._seeds[point] = cached
        return cached

    def chunks(self) -> list[tuple[int, str, str, int]]:
        """Every unit of work: ``(point, controller, backend, chunk index)``."""
        per_point = math.ceil(self.runs / self.chunk)
        return [
            (p, c, b, i)
            for p in range(len(self.points))
            for c in self.controllers
            for b in self.backends
            for i in range(per_point)
        ]

    def chunk_keys(self, key: tuple[int, str, str, int]) -> dict[str, np.ndarray]:
        """The key columns (:data:`~cpsmc.studies.campaign.data.KEY_COLUMNS`) a chunk must hold."""
        point, controller, backend, index = key
        seeds = self.seeds(point)[index * self.chunk : (index + 1) * self.chunk]
        rows = len(seeds)
        return {
            "point": np.full(rows, point),
            "controller": np.array([controller] * rows),
            "backend": np.array([backend] * rows),
            "run": np.arange(index * self.chunk, index * self.chunk + rows),
            "seed": seeds,
        }

    def chunk_record(self, key: tuple[int, str, str, int]) -> dict[str, str]:
        """What a chunk's file must say of itself (its Parquet metadata): the digest of the
        spec's fingerprint, of its point's resolved scenario, its coordinates and the
        digest of its key columns."""
        from .data import digest

        point, controller, backend, index = key
        return {
            "spec": digest(self.fingerprint()),
            "point": digest(self.resolved[point] if self.resolved else self.scenario_data(point)),
            "chunk": f"{point}/{controller}/{backend}/{index}",
            "keys": digest({name: values.tolist() for name, values in self.chunk_keys(key).items()}),
        }

    def fingerprint(self) -> dict[str, Any]:
        """Everything that determines the rows, as plain data: the package versions, runs,
        seed, chunk size, controllers, backends, the sweep, the link defaults, the engine
        of the closed form when it is not numpy (its rows differ by rounding) and a digest
        of the base scenario's content (the spec's name and file path do not count)."""
        return {
            "cpsmc": __version__,
            "numpy": np.__version__,
            "runs": self.runs,
            "seed": self.seed,
            "chunk": self.chunk,
            "controllers": list(self.controllers),
            "backends": list(self.backends),
            "axes": list(self.axes),
            "points": [list(map(cell, p)) for p in self.points],
            "link": dict(self.link),
            "base_scenario": digest(self.base),
            **({"network": self.network.record} if self.network is not None else {}),
            **({"engine": self.engine} if self.engine != "numpy" else {}),
        }


def _needs_error_feedback(scenario: Scenario) -> bool:
    """True when the scenario's law feeds a nonzero ``E(k)`` back (what the C engine lacks)."""
    plant, model = scenario.true_plant, scenario.plant
    mismatched = plant is not None and not (
        np.array_equal(plant.A, model.A) and np.array_equal(plant.B, model.B)
    )
    return bool(np.any(scenario.H)) and (mismatched or scenario.disturbance is not None)


def _fail(source: str, message: str) -> CampaignError:
    return CampaignError(f"{source}: {message}")


def load_spec(path: str | os.PathLike[str]) -> CampaignSpec:
    """Read and validate a campaign spec (every check before any run).

    Parameters
    ----------
    path : path-like
        The TOML spec.
    """
    path = Path(path)
    text = read_text(path, "campaign spec", CampaignError)
    data = parse_toml(text, str(path), CampaignError)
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
    except RecursionError:
        raise _fail(source, f"{where}: {path} is nested too deeply to read; flatten it") from None


def _check_axis(source: str, name: str, values: list[Any]) -> None:
    if not isinstance(values, list) or not values:
        raise _fail(source, f"sweep axis {name!r} has no values; give a non-empty list")
    if name.startswith("network."):
        pass  # checked against the NETSPEC's keys once [network] is read
    elif name in DERIVED_AXES:
        for value in values:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise _fail(source, f"sweep axis {name!r} needs numbers; got {value!r}")
    else:
        table, _, key = name.partition(".")
        if table not in TOP_LEVEL or not key:
            raise _fail(
                source, f"sweep axis {name!r} is not a scenario key (table.key) nor one of {DERIVED_AXES}"
            )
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
        raise _fail(
            source,
            f"[campaign] {key} = {value!r} but must be a non-empty list of names, "
            f"e.g. {key} = {json.dumps(default)}",
        )
    duplicates = sorted({v for v in value if value.count(v) > 1})
    if duplicates:
        raise _fail(source, f"[campaign] {key} lists {duplicates[0]!r} twice; give each once")
    return tuple(value)


def parse_spec(data: dict[str, Any], source: str = "<spec>", root: Path | None = None) -> CampaignSpec:
    """Validate a campaign spec given as nested dicts; see :func:`load_spec`.

    Parameters
    ----------
    data : dict
        The spec.
    source : str
        Its name in error messages.
    root : pathlib.Path, optional
        The folder a relative base scenario is read from.
    """
    root = root or Path.cwd()
    unknown = sorted(set(data) - set(SPEC_KEYS))
    if unknown:
        raise _fail(
            source,
            f"unknown table {', '.join(f'[{u}]' for u in unknown)}; allowed: [campaign], [sweep], [link], "
            "[network]",
        )
    for table, allowed in SPEC_KEYS.items():
        if not isinstance(data.get(table, {}), dict):
            raise _fail(source, f"[{table}] must be a table")
        extra = sorted(set(data.get(table, {})) - allowed)
        if extra:
            raise _fail(
                source,
                f"unknown key {', '.join(repr(e) for e in extra)} in [{table}]; "
                f"allowed: {', '.join(sorted(allowed))}",
            )
    campaign = data.get("campaign")
    if campaign is None:
        raise _fail(source, "missing table [campaign]")
    for key in ("scenario", "runs", "seed"):
        if key not in campaign:
            raise _fail(source, f"[campaign] is missing required key {key}")
    runs, seed = campaign["runs"], campaign["seed"]
    for key, value, minimum in (
        ("runs", runs, 1),
        ("seed", seed, 0),
        ("chunk", campaign.get("chunk", 250), 1),
        ("steps", campaign.get("steps", 1), 1),
    ):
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
        raise _fail(
            source,
            f'[campaign] engine = {engine!r} but must be one of {tuple(ENGINES)} ("c": the generated, '
            "compiled loop)",
        )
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
            raise _fail(
                source, "[sweep] mode = 'points' needs a non-empty list points = [{axis = value}, ..]"
            )
        axes = tuple(listed[0]) if isinstance(listed[0], dict) else ()
        seen: dict[str, int] = {}
        for i, point in enumerate(listed):
            if not isinstance(point, dict) or tuple(point) != axes:
                raise _fail(source, f"[sweep] points[{i}] must set the same axes {axes} as points[0]")
            for name, value in point.items():
                _check_axis(source, name, [value])
            text = json.dumps(point, sort_keys=True)
            if text in seen:
                raise _fail(
                    source, f"[sweep] points[{i}] repeats points[{seen[text]}] {point}; give each point once"
                )
            seen[text] = i
        points = tuple(tuple(p.values()) for p in listed)
    points = _uniform_types(points, len(axes))
    link = dict(data.get("link", {}))
    if any(a.startswith("link.") for a in axes) or link:
        link = {"tau_max": 2, "rho_max": 2, "p_arrive": 0.7, **link}
    network = parse_network(data["network"], root, source) if "network" in data else None
    for name in axes:
        if name.startswith("network."):
            if network is None:
                raise _fail(source, f"sweep axis {name!r} needs a [network] table with a netspec")
            try:
                network.check_axis(name)
            except CampaignError as exc:
                raise _fail(source, str(exc)) from None
    spec = CampaignSpec(
        name=str(campaign.get("name", Path(source).stem)),
        base=base,
        runs=runs,
        seed=seed,
        chunk=_exact_int(campaign.get("chunk", 250), "[campaign] chunk"),
        controllers=controllers,
        backends=backends,
        axes=axes,
        points=points,
        link=link,
        engine=engine,
        network=network,
        source=source,
        raw=data,
        analysis=_flag(campaign.get("analysis", False), source, "[campaign] analysis"),
    )
    if spec.chunk < 1:
        raise _fail(source, f"[campaign] chunk = {spec.chunk} but must be >= 1")
    try:  # the seeds of every run, and one chunk of runs at a time, must fit in memory
        check_memory(
            16.0 * runs * len(points), f"runs = {runs} over {len(points)} point(s)", "use fewer runs"
        )
    except CPSMCError as exc:
        raise _fail(source, str(exc)) from None
    resolved = []
    for point in range(len(points)):  # every point must give a valid scenario, before any run
        try:
            scenario = parse_scenario(
                spec.scenario_data(point), source=f"{source} point {point}", need_channel=network is None
            )
            spec.netspec(point)  # every point's NETSPEC is valid too
        except CPSMCError as exc:
            raise _fail(
                source, f"sweep point {point} {dict(zip(axes, points[point], strict=True))}: {exc}"
            ) from exc
        if scenario.network is None and network is None:
            raise _fail(
                source, f"sweep point {point}: the scenario has no [channel] table to sample delays from"
            )
        try:
            check_run_memory(
                scenario.steps, scenario.plant.n_states, scenario.plant.n_inputs, runs=min(spec.chunk, runs)
            )
        except CPSMCError as exc:
            raise _fail(
                source, f"sweep point {point}: {exc} (a chunk runs {min(spec.chunk, runs)} at once)"
            ) from None
        for backend in backends:
            if backend != "closed-form" and scenario.constraints is None:
                raise _fail(
                    source, f"backend {backend!r} needs [constraints] in the scenario (point {point})"
                )
        if engine == "c" and "closed-form" in backends and _needs_error_feedback(scenario):
            raise _fail(source, f'[campaign] engine = "c", sweep point {point}: {UNSUPPORTED_FEEDBACK}')
        resolved.append(scenario)
    spec = replace(spec, resolved=tuple(scenario.to_dict() for scenario in resolved))
    spec._scenarios.update(enumerate(resolved))
    for (
        backend
    ) in backends:  # a missing solver package or a bad option is reported now, not in a worker later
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


def cell(value: Any) -> Any:
    """A sweep value as a table cell (lists and tables as JSON)."""
    return json.dumps(value) if isinstance(value, (list, dict)) else value
