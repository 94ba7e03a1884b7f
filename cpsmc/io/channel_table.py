"""A fitted link as the ``[channel.ca]`` or ``[channel.sc]`` table of a scenario, with
its uncertainty as TOML comments (so the text still loads)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .._validation import parse_toml, read_text
from ..errors import ProblemError
from ..network.channel import ChainEstimate, allowed_transitions, fit_segments

__all__ = ["chain_table", "load_fits"]

_DELAY = re.compile(r"[0-9]{1,18}")


def chain_table(link: str, estimate: ChainEstimate, source: str) -> str:
    """The TOML table of a fitted chain, in full precision, with comments that give each
    row's visits and each allowed entry's interval in the chain's simultaneous credible
    set (:attr:`~cpsmc.network.channel.ChainEstimate.lower`).

    Parameters
    ----------
    link : {"ca", "sc"}
        The table's link.
    estimate : ChainEstimate
        From :func:`~cpsmc.network.channel.fit_delay_chain`.
    source : str
        What the trace was, for the first comment.

    Returns
    -------
    str
        The table, ending in a newline.
    """
    chain = estimate.chain
    mask = allowed_transitions(chain.tau_max, chain.rho_max)
    lower, upper, visits = estimate.lower, estimate.upper, estimate.visits
    lines = [f"[channel.{link}]", f"# estimated from {int(visits.sum()) + 1} samples of {source}"]
    lines.append(
        f"# uncertainty: Dirichlet posterior of each row (prior {estimate.prior:g} on each allowed entry)"
    )
    lines.append(
        f"# a simultaneous {estimate.level:.0%} credible set: the whole matrix lies in these intervals at once "
        f"with posterior probability >= {estimate.level:g} (Bonferroni over its {estimate.free_entries} free "
        f"entries, each at {estimate.entry_level:.4g})"
    )
    for i in range(chain.n_states):
        entries = "  ".join(f"{j}: {lower[i, j]:.3f}-{upper[i, j]:.3f}" for j in np.flatnonzero(mask[i]))
        lines.append(f"#   row {i} ({int(visits[i])} visits): {entries}")
    if estimate.unvisited:
        lines.append(
            f"# states never visited (rows set uniform over allowed moves): {list(estimate.unvisited)}"
        )
    if estimate.few_visits:
        lines.append(
            f"# rows left fewer than {estimate.few} times (poorly known): {list(estimate.few_visits)}"
        )
    # every digit (repr): rounded rows would no longer sum to 1 and the loader would refuse them
    rows = ",\n     ".join("[" + ", ".join(repr(float(p)) for p in row) + "]" for row in estimate.P)
    lines.append(f"tau_max = {chain.tau_max}\nrho_max = {chain.rho_max}\nP = [{rows}]")
    return "\n".join(lines) + "\n"


def load_fits(
    folder: Path, what: str, error: type[ProblemError] = ProblemError
) -> tuple[dict[str, ChainEstimate], dict[str, tuple[int, int]]]:
    """Both links' chains fitted to a folder's traces (what ``cpsmc network`` writes):
    ``delays_ca.txt``, ``delays_sc.txt`` and the bounds of ``channel.toml``.

    Parameters
    ----------
    folder : pathlib.Path
        The folder.
    what : str
        Its name in error messages (``--posterior``, ``[network] traces``).
    error : type
        The error raised.

    Returns
    -------
    dict
        ``{"ca": ChainEstimate, "sc": ChainEstimate}``; transitions beyond the bounds
        are not counted (:func:`~cpsmc.network.channel.fit_segments`).
    dict
        ``{"ca": (tau_max, rho_max), "sc": ..}``.
    """
    toml = folder / "channel.toml"
    channel = parse_toml(read_text(toml, f"{what}: the bounds file", error), f"{what}: {toml}", error)
    fits, bounds = {}, {}
    for link in ("ca", "sc"):
        table = channel.get("channel", {}).get(link)
        if not isinstance(table, dict) or not all(
            isinstance(table.get(key), int) and not isinstance(table.get(key), bool)
            for key in ("tau_max", "rho_max")
        ):
            raise error(f"{what}: {toml} has no [channel.{link}] with integer tau_max and rho_max")
        path = folder / f"delays_{link}.txt"
        words = read_text(path, f"{what}: the trace", error).split()
        # ASCII digits only (str.isdigit takes "²" and "٣"), and no delay past int64
        if len(words) < 2 or not all(_DELAY.fullmatch(word) for word in words):
            raise error(
                f"{what}: {path} must hold at least 2 delays, one integer >= 0 of at most 18 ASCII digits per line"
            )
        trace = np.array([int(word) for word in words], dtype=np.int64)
        bounds[link] = (int(table["tau_max"]), int(table["rho_max"]))
        fits[link], _ = fit_segments(trace, *bounds[link])
    return fits, bounds
