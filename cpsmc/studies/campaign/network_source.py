"""Where a campaign's delays come from when not from the scenario's chains: an ns-3
network simulated for every run inside the workers, or chains drawn for every run from
the posterior of chains fitted to measured traces.

``[network]`` of a campaign spec (docs/campaigns.md):

- ``source = "ns3"``, ``netspec = "wifi.toml"``: each run's two links are an ns-3 run of
  that NETSPEC (``cpsmc network``) seeded with the run's seed (mod 2**31 - 1); the
  ``network.KEY`` sweep axes change a key of the NETSPEC (``network.stations``,
  ``network.cross_load``, ``network.distance_m``, ``network.phase_c``, ..).
- ``source = "posterior"``, ``traces = "folder"`` (written by ``cpsmc network``, or any
  folder with ``delays_ca.txt``, ``delays_sc.txt`` and ``channel.toml``): the chains are
  fitted to the folder's traces with the bounds of its ``channel.toml``, and each run
  draws both transition matrices from their Dirichlet posterior
  (:meth:`~cpsmc.network.channel.ChainEstimate.sample_posterior`), then its delays from
  them, all from ``default_rng(seed)``: the spread of the results includes what the
  trace leaves unknown about the chains.

``compose`` (default ``"timestamp"``, as the packets do) composes the links.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import CPSMCError
from ...io.channel_table import load_fits
from ...io.scenario import Scenario
from ...network.channel import COMPOSITIONS, ChainEstimate, Composition, DelayTrace, Network
from ...realloop.ns3.spec import KEYS, TOP_KEYS, NetSpec, load_netspec
from .data import CampaignError, digest

__all__ = ["NetworkSource", "NETWORK_KEYS", "SOURCES", "parse_network"]

NETWORK_KEYS = {"source", "netspec", "traces", "compose"}
SOURCES = ("ns3", "posterior")

#: ns-3's run numbers: a run's uint64 seed is taken modulo this.
NS3_SEEDS = 2**31 - 1


@dataclass(frozen=True, eq=False)
class NetworkSource:
    """A campaign's source of delays (``[network]``).

    Parameters
    ----------
    source : {"ns3", "posterior"}
        Where each run's delays come from.
    compose : {"timestamp", "sum"}
        How the two links compose.
    netspec : NetSpec, optional
        The network of ``"ns3"``.
    fits : dict, optional
        ``{"ca": ChainEstimate, "sc": ChainEstimate}`` of ``"posterior"``.
    record : dict
        What determines the rows, for the campaign's fingerprint.
    """

    source: str
    compose: Composition
    netspec: NetSpec | None = None
    fits: dict[str, ChainEstimate] | None = None
    record: dict[str, Any] | None = None

    def check_axis(self, name: str) -> None:
        """Refuse a ``network.KEY`` axis this source has no such key for.

        Parameters
        ----------
        name : str
            The axis, ``network.KEY``.
        """
        key = name.split(".", 1)[1]
        if self.netspec is None:
            raise CampaignError(f"sweep axis {name!r} needs [network] source = 'ns3' and a netspec")
        allowed = set(KEYS[self.netspec.kind]) | (set(TOP_KEYS) - {"kind", "seed"})
        if key not in allowed:
            raise CampaignError(
                f"sweep axis {name!r}: the {self.netspec.kind} NETSPEC has no key {key!r}; "
                f"its keys are {', '.join(sorted(allowed))}"
            )

    def netspec_at(self, axes: tuple[str, ...], values: tuple[Any, ...]) -> NetSpec | None:
        """The NETSPEC of one sweep point (its ``network.*`` axes applied), validated.

        Parameters
        ----------
        axes : tuple of str
            The sweep axes.
        values : tuple
            Their values at the point.
        """
        if self.netspec is None:
            return None
        options, top = dict(self.netspec.options), dict(self.netspec.top)
        for name, value in zip(axes, values, strict=True):
            if name.startswith("network."):
                key = name.split(".", 1)[1]
                (options if key in options else top)[key] = value
        return NetSpec(self.netspec.kind, options, top)

    def traces(self, scenario: Scenario, netspec: NetSpec | None, seeds: np.ndarray) -> list[DelayTrace]:
        """Each run's delays, one per seed.

        Parameters
        ----------
        scenario : Scenario
            The point's scenario (its ``T``, sizes and ``steps``).
        netspec : NetSpec or None
            The point's NETSPEC (``"ns3"``).
        seeds : numpy.ndarray
            The runs' seeds.
        """
        traces = []
        for seed in seeds.tolist():
            if self.source == "ns3":
                from ...realloop.ns3.run import simulate_network

                assert netspec is not None
                run = simulate_network(scenario, netspec.with_seed(int(seed) % NS3_SEEDS), scenario.steps)
                traces.append(run.trace(self.compose))
            else:
                assert self.fits is not None
                rng = np.random.default_rng(int(seed))
                ca = self.fits["ca"].sample_posterior(1, rng)[0]
                sc = self.fits["sc"].sample_posterior(1, rng)[0]
                traces.append(Network(ca=ca, sc=sc, compose=self.compose).sample(scenario.steps, rng))
        return traces


def parse_network(table: dict[str, Any], root: Path, source: str) -> NetworkSource:
    """Validate ``[network]`` (its files are read now, before any run).

    Parameters
    ----------
    table : dict
        The table.
    root : pathlib.Path
        The folder its relative paths start from.
    source : str
        The spec's name in error messages.
    """
    where = f"{source}: [network]"
    kind = table.get("source", "ns3")
    if kind not in SOURCES:
        raise CampaignError(f"{where} source = {kind!r} but must be one of {', '.join(map(repr, SOURCES))}")
    compose = table.get("compose", "timestamp")
    if compose not in COMPOSITIONS:
        raise CampaignError(f"{where} compose = {compose!r} but must be one of {COMPOSITIONS}")
    if kind == "ns3":
        if "netspec" not in table or "traces" in table:
            raise CampaignError(f"{where} source = 'ns3' needs netspec = \"FILE\" (and no traces)")
        try:
            netspec = load_netspec(root / str(table["netspec"]))
        except CPSMCError as exc:
            raise CampaignError(f"{where}: {exc}") from None
        from ...realloop.ns3.build import program_digest

        # without ns-3, say what to install now, not in the first chunk; the simulator's
        # version and program are part of what determines the rows
        record = {
            "source": kind,
            "compose": compose,
            "netspec": netspec.to_dict(),
            "simulator": program_digest(),
        }
        return NetworkSource(kind, compose, netspec=netspec, record=record)
    if "traces" not in table or "netspec" in table:
        raise CampaignError(f"{where} source = 'posterior' needs traces = \"FOLDER\" (and no netspec)")
    folder = root / str(table["traces"])
    fits, bounds = load_fits(folder, f"{where} traces", CampaignError)
    fitted = {
        link: {"bounds": list(bounds[link]), "counts": digest(fits[link].counts.tolist())} for link in fits
    }
    return NetworkSource(kind, compose, fits=fits, record={"source": kind, "compose": compose, **fitted})
