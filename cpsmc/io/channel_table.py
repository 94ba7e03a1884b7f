"""A fitted link as the ``[channel.ca]`` or ``[channel.sc]`` table of a scenario, with
its uncertainty as TOML comments (so the text still loads)."""

from __future__ import annotations

import numpy as np

from ..network.channel import ChainEstimate, allowed_transitions

__all__ = ["chain_table"]


def chain_table(link: str, estimate: ChainEstimate, source: str) -> str:
    """The TOML table of a fitted chain, in full precision, with comments that give each
    row's visits and each allowed entry's credible interval.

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
        f"# uncertainty: Dirichlet posterior of each row (prior {estimate.prior:g} on each allowed "
        f"entry); {estimate.level:.0%} credible interval of each allowed entry j"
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
