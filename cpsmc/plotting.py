"""Figures of the paper's Sec. IV (Figs. 3-10) from simulation results.

matplotlib is imported here only, with the non-interactive Agg backend, so that
``import cpsmc`` stays light and figures render on machines without a display.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .channel import Network
from .simulate import SimulationResult

__all__ = ["plot_delays", "plot_signal", "plot_modes", "PAPER_FIGURES"]

#: Figure number -> (signal, component, y label), as in the paper.
PAPER_FIGURES: dict[int, tuple[str, int, str]] = {
    4: ("x", 0, r"$x_1(k)$"),
    5: ("x", 1, r"$x_2(k)$"),
    6: ("x", 2, r"$x_3(k)$"),
    7: ("u", 0, r"$u_1(k)$"),
    8: ("u", 1, r"$u_2(k)$"),
    9: ("s", 0, r"$s_1(k)$"),
    10: ("s", 1, r"$s_2(k)$"),
}
_STYLES = {"PSMC": dict(color="C0", lw=1.6), "#1": dict(color="C3", lw=1.0, ls="--"),
           "#2": dict(color="C2", lw=1.0, ls="-.")}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_delays(result: SimulationResult, network: Network | None, path: Path) -> Path:
    """Fig. 3: ``tau_sc(k)``, ``tau_ca(k)`` and the lumped ``tau(k)``, as time series
    and as empirical distributions (against the chains' stationary distributions)."""
    plt = _pyplot()
    t = result.t[:-1]
    rows: list[tuple[str, Any, Any]] = []
    if result.delay_sc is not None:
        rows.append((r"$\hat\tau_{sc}(k)$", result.delay_sc, network.sc if network else None))
        rows.append((r"$\hat\tau_{ca}(k)$", result.delay_ca, network.ca if network else None))
    rows.append((r"$\hat\tau(k)$ lumped", result.delay_lumped, None))
    rows.append((r"applied (logic ZOH)", result.delay_applied, None))
    fig, axes = plt.subplots(len(rows), 2, figsize=(10, 2.0 * len(rows)), squeeze=False,
                             gridspec_kw={"width_ratios": [3, 1]})
    for (label, values, chain), (ax_t, ax_h) in zip(rows, axes, strict=True):
        ax_t.step(t, values, where="post", lw=0.8)
        ax_t.set_ylabel(label)
        ax_t.set_ylim(-0.5, max(int(values.max()), 1) + 0.5)
        counts = np.bincount(values) / values.size
        ax_h.bar(np.arange(counts.size), counts, color="C0", alpha=0.7, label="observed")
        if chain is not None:
            ax_h.plot(np.arange(chain.n_states), chain.stationary_distribution(), "kx",
                      label="stationary")
            ax_h.legend(fontsize=7)
        ax_h.set_xlabel("delay (samples)")
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle("Fig. 3: equivalent delays of the S-C and C-A links and the lumped delay")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_signal(results: Mapping[str, SimulationResult], figure: int, path: Path,
                title: str | None = None) -> Path:
    """One of Figs. 4-10: a signal of every controller overlaid."""
    plt = _pyplot()
    signal, component, label = PAPER_FIGURES[figure]
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for name, result in results.items():
        values = getattr(result, signal)[:, component]
        t = result.t if signal != "u" else result.t[:-1]
        kwargs = _STYLES.get(name, {})
        if signal == "u":
            ax.step(t, values, where="post", label=name, **kwargs)
        else:
            ax.plot(t, values, label=name, **kwargs)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(label)
    ax.legend(ncol=len(results), loc="lower right", bbox_to_anchor=(1.0, 1.0), frameon=False)
    ax.set_title(title or f"Fig. {figure}: {label} for different controllers", loc="left")
    # the claims are about the residual band around 0 (chattering): zoom on the tail,
    # scaled to the compensated controllers (#1 may be far off)
    inset = ax.inset_axes([0.45, 0.35, 0.52, 0.5])
    tails = {}
    for name, result in results.items():
        values = getattr(result, signal)[:, component]
        k0 = values.shape[0] // 3
        tails[name] = values[k0:]
        inset.plot(result.t[k0:k0 + values[k0:].size], values[k0:], **_STYLES.get(name, {}))
    scaled = [v for name, v in tails.items() if name != "#1"] or list(tails.values())
    limit = max(float(np.nanmax(np.abs(v))) for v in scaled)
    if np.isfinite(limit) and limit > 0:
        inset.set_ylim(-1.3 * limit, 1.3 * limit)
    inset.set_title(f"zoom, t > {result.t[k0]:.1f} s", fontsize=7)
    inset.tick_params(labelsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


_MODE_STYLES = {"closed-form": dict(color="C7", lw=1.0, ls="--"),
                "closed-form-clip": dict(color="C1", lw=1.0, ls="-."),
                "qp": dict(color="C0", lw=1.5)}


def plot_modes(results: Mapping[str, Mapping[str, SimulationResult]], signal: str, component: int,
               path: Path, limits: tuple[float, float] | None = None, title: str = "") -> Path:
    """One panel per controller, the planning modes overlaid (``reproduce --constrained``).

    ``results[controller][mode]``; ``limits`` draws the input limits on input plots.
    """
    plt = _pyplot()
    names = list(results)
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.4 * len(names)), sharex=True, squeeze=False)
    for ax, name in zip(axes[:, 0], names, strict=True):
        for mode, result in results[name].items():
            values = getattr(result, signal)[:, component]
            t = result.t[:values.size]
            style = _MODE_STYLES.get(mode if mode.startswith("closed") else "qp", {})
            if signal == "u":
                ax.step(t, values, where="post", label=mode, **style)
            else:
                ax.plot(t, values, label=mode, **style)
        if limits is not None and signal == "u":
            for bound in limits:
                ax.axhline(bound, color="k", lw=0.6, ls=":")
        ax.axhline(0.0, color="k", lw=0.4)
        ax.set_ylabel(f"{name}\n${signal}_{component + 1}$")
    axes[0, 0].legend(ncol=3, loc="upper right", fontsize=8)
    fig.suptitle(title, fontsize=10)
    axes[-1, 0].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
