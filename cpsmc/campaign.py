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
index, so serial, multi-process and Dask executions give bit-identical tables. Each
finished chunk is written at once as one Parquet file: an interrupted campaign loses at
most the chunks in progress, and ``--resume`` computes only the missing ones.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import CPSMCError, ScenarioError
from .scenario import SCHEMA, TOP_LEVEL, Scenario, paper_scenario_path, parse_scenario, to_toml

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = ["CampaignSpec", "load_spec", "parse_spec", "run_campaign", "load_table", "lossy_link",
           "DERIVED_AXES", "METRIC_COLUMNS"]

#: Axes that are not scenario keys (see :func:`apply_axis`).
DERIVED_AXES = ("mismatch", "disturbance", "dropout_scale", "u_limit", "du_limit",
                "link.tau_max", "link.rho_max", "link.p_arrive")
METRIC_COLUMNS = ("reach_time", "settling_time", "iae_x", "tv_u", "s_band_amplitude", "s_tail_amplitude",
                  "max_abs_u", "final_x_norm", "delay_invariance")
SPEC_KEYS = {"campaign": {"name", "scenario", "runs", "seed", "chunk", "controllers", "backends", "steps"},
             "sweep": {"mode", "axes", "points"}, "link": {"tau_max", "rho_max", "p_arrive"}}
CONTROLLER_NAMES = ("PSMC", "#1", "#2")


class CampaignError(ScenarioError):
    """A campaign spec is invalid (raised before any run starts)."""


def lossy_link(tau_max: int, rho_max: int, p_arrive: float) -> list[list[float]]:
    """A one-parameter link for sweeps over the bounds: each step a fresh packet arrives on
    time with probability ``p_arrive`` (state 0); otherwise the held packet ages by one
    (``i + 1``), and from the last state a delayed packet arrives (``tau_max``).

    The matrix has the structure of paper (5) for any bounds.
    """
    n = tau_max + rho_max + 1
    P = np.zeros((n, n))
    for i in range(n):
        P[i, 0] = p_arrive
        P[i, i + 1 if i + 1 < n else tau_max] += 1.0 - p_arrive
    return P.tolist()


def _scale_dropouts(P: list[list[float]], tau_max: int, factor: float) -> list[list[float]]:
    """Multiply the probabilities of entering a dropout state (``i -> i+1 > tau_max``) by
    ``factor`` (capped at 1) and rescale the rest of each row to keep it stochastic."""
    M = np.array(P, dtype=float)
    for i in range(M.shape[0] - 1):
        if i + 1 > tau_max and M[i, i + 1] > 0:
            new = min(1.0, M[i, i + 1] * factor)
            rest = 1.0 - M[i, i + 1]
            others = np.arange(M.shape[0]) != i + 1
            M[i, others] *= (1.0 - new) / rest if rest > 0 else 0.0
            M[i, i + 1] = new
    return M.tolist()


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
            table["P"] = _scale_dropouts(table["P"], table["tau_max"], float(value))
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
    """A validated campaign. Build with :func:`load_spec` or :func:`parse_spec`."""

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
    source: str = "<spec>"
    raw: dict[str, Any] = field(default_factory=dict)

    def scenario_data(self, point: int) -> dict[str, Any]:
        """The scenario of one sweep point, as data."""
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
        return parse_scenario(self.scenario_data(point), source=f"{self.source} point {point}")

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


def _fail(source: str, message: str) -> CampaignError:
    return CampaignError(f"{source}: {message}")


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and validate a campaign spec (every check before any run)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise CampaignError(f"cannot read campaign spec {path}: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{path}: invalid TOML: {exc}") from exc
    return parse_spec(data, source=str(path), root=path.parent)


def _base_scenario(name: str, root: Path, source: str) -> dict[str, Any]:
    shipped = {"paper": paper_scenario_path(), "paper-constrained": paper_scenario_path(constrained=True)}
    path = shipped.get(name) or (root / name)
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise _fail(source, f"[campaign] scenario = {name!r}: cannot read {path}: {exc.strerror}") from exc


def _check_axis(source: str, name: str, values: list[Any]) -> None:
    if not isinstance(values, list) or not values:
        raise _fail(source, f"sweep axis {name!r} has no values; give a non-empty list")
    if name in DERIVED_AXES:
        for value in values:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise _fail(source, f"sweep axis {name!r} needs numbers; got {value!r}")
        return
    table, _, key = name.partition(".")
    if table not in TOP_LEVEL or not key:
        raise _fail(source, f"sweep axis {name!r} is not a scenario key (table.key) nor one of {DERIVED_AXES}")
    schema_table = table if "." not in key else f"{table}.{key.split('.')[0]}"
    leaf = key.split(".")[-1]
    if schema_table not in SCHEMA or leaf not in SCHEMA[schema_table]:
        raise _fail(source, f"sweep axis {name!r}: [{schema_table}] has no key {leaf!r}")


def parse_spec(data: dict[str, Any], source: str = "<spec>", root: Path | None = None) -> CampaignSpec:
    """Validate a campaign spec given as nested dicts; see :func:`load_spec`."""
    root = root or Path.cwd()
    unknown = sorted(set(data) - set(SPEC_KEYS))
    if unknown:
        raise _fail(source, f"unknown table {', '.join(f'[{u}]' for u in unknown)}; allowed: [campaign], [sweep], [link]")
    for table, allowed in SPEC_KEYS.items():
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
    for key, value, minimum in (("runs", runs, 1), ("seed", seed, 0), ("chunk", campaign.get("chunk", 250), 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise _fail(source, f"[campaign] {key} = {value!r} but must be an integer >= {minimum}")
    controllers = tuple(campaign.get("controllers", ["PSMC"]))
    for name in controllers:
        if name not in CONTROLLER_NAMES:
            raise _fail(source, f"[campaign] controllers: {name!r} is not one of {CONTROLLER_NAMES}")
    backends = tuple(campaign.get("backends", ["closed-form"]))
    from .backends import parse_backend

    for name in backends:
        try:
            parse_backend(name)
        except CPSMCError as exc:
            raise _fail(source, f"[campaign] backends: {exc}") from exc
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
        axes = tuple(listed[0])
        for i, point in enumerate(listed):
            if not isinstance(point, dict) or tuple(point) != axes:
                raise _fail(source, f"[sweep] points[{i}] must set the same axes {axes} as points[0]")
            for name, value in point.items():
                _check_axis(source, name, [value])
        points = tuple(tuple(p.values()) for p in listed)
    points = _uniform_types(points, len(axes))
    link = dict(data.get("link", {}))
    if any(a.startswith("link.") for a in axes) or link:
        link = {"tau_max": 2, "rho_max": 2, "p_arrive": 0.7, **link}
    spec = CampaignSpec(name=str(campaign.get("name", Path(source).stem)), base=base, runs=runs, seed=seed,
                        chunk=int(campaign.get("chunk", 250)), controllers=controllers, backends=backends,
                        axes=axes, points=points, link=link, source=source, raw=data)
    for point in range(len(points)):  # every point must give a valid scenario, before any run
        try:
            scenario = spec.scenario(point)
        except CPSMCError as exc:
            raise _fail(source, f"sweep point {point} {dict(zip(axes, points[point], strict=True))}: {exc}") from exc
        if scenario.network is None:
            raise _fail(source, f"sweep point {point}: the scenario has no [channel] table to sample delays from")
        for backend in backends:
            if backend != "closed-form" and scenario.constraints is None:
                raise _fail(source, f"backend {backend!r} needs [constraints] in the scenario (point {point})")
    first = spec.scenario(0)
    for backend in backends:  # a missing solver package is reported now, not in a worker later
        if backend != "closed-form":
            try:
                first.with_backend(backend).controller().planner()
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

def _controller(scenario: Scenario, name: str, backend: str) -> Any:
    if scenario.constraints is not None:
        scenario = scenario.with_backend(backend)
    return scenario.paper_controllers()[name]


def run_chunk(spec: CampaignSpec, point: int, controller_name: str, backend: str, index: int) -> dict[str, np.ndarray]:
    """The rows of one chunk: a pure function of the spec and the chunk's coordinates."""
    from .batch import simulate_batch

    scenario = spec.scenario(point)
    seeds = spec.seeds(point)[index * spec.chunk:(index + 1) * spec.chunk]
    first_run = index * spec.chunk
    rows: dict[str, list[Any]] = {key: [] for key in ("point", "controller", "backend", "run", "seed")}
    metrics: list[Any] = []
    events: list[dict[str, Any]] = []
    solver: list[dict[str, Any]] = []
    if backend == "closed-form":
        # the closed form ignores the limits when planning: the batched engine, with the
        # actuator saturating at the scenario's limits, gives the same runs
        controller = scenario.paper_controllers()[controller_name]
        if controller.constraints is not None:
            from dataclasses import replace

            controller = replace(controller, constraints=None, solver=None)
        batch = simulate_batch(controller, scenario.x0, seeds=[int(s) for s in seeds], network=scenario.network,
                               steps=scenario.steps, plant=scenario.true_plant, disturbance=scenario.disturbance,
                               actuator=scenario.constraints, u_prev0=scenario.u_prev0,
                               x_tolerance=scenario.x_tolerance)
        metrics = batch.metrics
        events = [{k: int(v[r]) for k, v in batch.events.items()} for r in range(batch.runs)]
        solver = [{} for _ in range(batch.runs)]
    else:
        controller = _controller(scenario, controller_name, backend)
        for seed in seeds:
            result = scenario.simulate(controller, rng=int(seed))
            metrics.append(result.metrics)
            events.append(result.events)
            solver.append(result.solver or {})
    for r, seed in enumerate(seeds):
        rows["point"].append(point)
        rows["controller"].append(controller_name)
        rows["backend"].append(backend)
        rows["run"].append(first_run + r)
        rows["seed"].append(int(seed))
    table: dict[str, Any] = {k: np.array(v) for k, v in rows.items()}
    table["seed"] = np.array(rows["seed"], dtype=np.uint64)
    for i, name in enumerate(spec.axes):
        value = spec.points[point][i]
        table[f"axis:{name}"] = np.array([_cell(value)] * len(seeds))
    for name in METRIC_COLUMNS:
        table[name] = np.array([getattr(m, name) for m in metrics], dtype=float)
    table["converged"] = np.isfinite(table["settling_time"])
    for key in ("hold_last", "diverged_at", "actuator_clipped", "rate_violations"):
        table[key] = np.array([e.get(key, 0) for e in events], dtype=np.int64)
    table["fallbacks"] = np.array([s.get("fallbacks", 0) for s in solver], dtype=np.int64)
    table["fast_path"] = np.array([s.get("fast_path", 0) for s in solver], dtype=np.int64)
    table["solve_time_median"] = np.array([s.get("solve_time_median", 0.0) for s in solver], dtype=float)
    return table


def _cell(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, (list, dict)) else value


def _chunk_path(out: Path, key: tuple[int, str, str, int]) -> Path:
    point, controller, backend, index = key
    slug = controller.replace("#", "c")
    return out / "results" / f"p{point:03d}-{slug}-{backend.replace(':', '_')}-{index:04d}.parquet"


def _write_chunk(path: Path, table: dict[str, np.ndarray]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = path.with_suffix(".tmp")
    pq.write_table(pa.table(table), temporary)
    temporary.replace(path)  # atomic: a chunk file is complete or absent


def _work(args: tuple[CampaignSpec, tuple[int, str, str, int], str]) -> str:
    spec, key, out = args
    path = _chunk_path(Path(out), key)
    _write_chunk(path, run_chunk(spec, *key))
    return str(path)


class _Progress:
    """A tqdm bar on a terminal, plain periodic lines otherwise."""

    def __init__(self, total: int, done: int, stream: Any = None) -> None:
        self.total, self.done = total, done
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.last = 0.0
        self.bar = None
        if getattr(self.stream, "isatty", lambda: False)():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, unit="chunk", file=self.stream)

    def step(self) -> None:
        self.done += 1
        if self.bar is not None:
            self.bar.update(1)
            return
        now = time.perf_counter()
        if now - self.last > 5.0 or self.done == self.total:
            self.last = now
            rate = self.done / max(now - self.start, 1e-9)
            eta = (self.total - self.done) / rate if rate > 0 else math.inf
            print(f"campaign: {self.done}/{self.total} chunks, {rate:.2f} chunks/s, eta {eta:.0f} s",
                  file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_campaign(spec: CampaignSpec, out: Path, *, workers: int = 1, dask: str | Any | None = None,
                 resume: bool = False, report: bool = True, stop_after: int | None = None) -> Path:
    """Run every chunk of a campaign and write the dataset into ``out``.

    Parameters
    ----------
    spec : CampaignSpec
    out : pathlib.Path
        ``campaign.json`` (spec and versions), ``points/point_NNN.toml`` and
        ``results/*.parquet`` (one file per finished chunk).
    workers : int
        Processes (1: in this process).
    dask : str or distributed.Client, optional
        A Dask scheduler address (or a client) to run the chunks on instead.
    resume : bool
        Keep the chunks already written and compute only the missing ones; without it
        an existing dataset is an error (nothing is overwritten by accident).
    report : bool
        Write the report (:func:`cpsmc.campaign_report.write_report`) at the end.
    stop_after : int, optional
        Stop after this many chunks (to test interruption and resume).

    Returns
    -------
    pathlib.Path
        ``out``.
    """
    from .output import SOLVER_PACKAGES, versions, write_json

    results = out / "results"
    existing = sorted(results.glob("*.parquet")) if results.exists() else []
    if existing and not resume:
        raise CampaignError(f"{out} already holds {len(existing)} chunk files; pass --resume to finish it, "
                            "or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "campaign.json", {"spec": spec.raw, "source": spec.source, "axes": list(spec.axes),
                                       "points": [list(map(_cell, p)) for p in spec.points],
                                       "versions": versions(SOLVER_PACKAGES)})
    (out / "points").mkdir(exist_ok=True)
    for point in range(len(spec.points)):
        (out / "points" / f"point_{point:03d}.toml").write_text(to_toml(spec.scenario(point).to_dict()),
                                                                 encoding="utf-8")
    every = spec.chunks()
    todo = [key for key in every if not _chunk_path(out, key).exists()]
    progress = _Progress(len(every), len(every) - len(todo))
    if stop_after is not None:
        todo = todo[:stop_after]
    jobs = [(spec, key, str(out)) for key in todo]
    try:
        if dask is not None:
            for _ in _dask_map(dask, jobs):
                progress.step()
        elif workers > 1:
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(max_workers=workers) as pool:
                for future in as_completed([pool.submit(_work, job) for job in jobs]):
                    future.result()
                    progress.step()
        else:
            for job in jobs:
                _work(job)
                progress.step()
    finally:
        progress.close()
    if report and stop_after is None:
        from .campaign_report import write_report

        write_report(out)
    return out


def _dask_map(address: str | Any, jobs: list[Any]) -> Iterator[str]:
    try:
        from distributed import Client, as_completed
    except ImportError as exc:
        from .errors import BackendNotFound

        raise BackendNotFound('dask.distributed is not installed: pip install "cpsmc[dask]"') from exc
    client = address if isinstance(address, Client) else Client(address)
    try:
        for future in as_completed(client.map(_work, jobs, pure=False)):
            yield future.result()
    finally:
        if not isinstance(address, Client):
            client.close()


def load_table(out: Path) -> dict[str, np.ndarray]:
    """The whole dataset as columns, sorted by point, controller, backend and run."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((out / "results").glob("*.parquet"))
    if not files:
        raise CampaignError(f"{out} holds no results (results/*.parquet)")
    table = pa.concat_tables([pq.read_table(f) for f in files], promote_options="default")
    columns = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    order = np.lexsort((columns["run"], columns["backend"], columns["controller"], columns["point"]))
    return {name: values[order] for name, values in columns.items()}

