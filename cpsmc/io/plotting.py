"""Figures of the paper's Sec. IV (Figs. 3-10) and of any run, from simulation results.

matplotlib is imported here only, with the non-interactive Agg backend, so that
``import cpsmc`` stays light and figures render on machines without a display. Every
function writes the format of its path's suffix (:data:`FORMATS`: PNG, or PDF and SVG
as vector figures for papers).
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ProblemError
from ..network.channel import Network
from ..sim.simulate import SimulationResult
from .choices import FORMATS
from .names import SignalNames

__all__ = [
    "plot_delays",
    "plot_signal",
    "plot_modes",
    "plot_run",
    "plot_components",
    "signal_figures",
    "check_format",
    "save_figure",
    "pyplot",
    "figure_dpi",
    "DEFAULT_DPI",
    "FORMATS",
    "PAPER_FIGURES",
]


def check_format(value: str) -> str:
    """``value`` if it is one of :data:`FORMATS`, else a ProblemError naming the option.

    Parameters
    ----------
    value : str
        A figure format.
    """
    if value not in FORMATS:
        raise ProblemError(f"format {value!r} is not one of {', '.join(FORMATS)}", parameter="format")
    return value


def signal_figures(n_states: int, n_inputs: int) -> list[tuple[int, str, int, str]]:
    """``(figure number, signal, component, y label)`` of each signal figure: the states,
    then the inputs, then the sliding variables, numbered from 4 as in the paper (for its
    3-state, 2-input example these are its Figs. 4-10).

    Parameters
    ----------
    n_states : int
        ``n``.
    n_inputs : int
        ``m``.
    """
    rows = [("x", i) for i in range(n_states)] + [("u", i) for i in range(n_inputs)]
    rows += [("s", i) for i in range(n_inputs)]
    return [(4 + j, signal, i, f"${signal}_{{{i + 1}}}(k)$") for j, (signal, i) in enumerate(rows)]


#: The paper's example: figure number -> (signal, component, y label).
PAPER_FIGURES: dict[int, tuple[str, int, str]] = {
    number: (signal, i, label) for number, signal, i, label in signal_figures(3, 2)
}
# PSMC is drawn last and widest, so that it is never hidden under #2 where they agree
_STYLES = {
    "PSMC": dict(color="C0", lw=2.2, alpha=0.55, zorder=3),  # translucent: #2 shows where they coincide
    "#1": dict(color="C3", lw=1.0, ls="--", zorder=1),
    "#2": dict(color="C2", lw=1.0, ls=(0, (4, 1.5, 1, 1.5)), zorder=2),
}
_DRAW_ORDER = {"#1": 0, "#2": 1, "PSMC": 2}


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend, imported when the first figure is drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_delays(result: SimulationResult, network: Network | None, path: Path) -> Path:
    """Fig. 3: ``tau_sc(k)``, ``tau_ca(k)`` and the lumped ``tau(k)``, as time series
    and as empirical distributions (against the chains' stationary distributions).

    Parameters
    ----------
    result : SimulationResult
        A run with its delays.
    network : Network or None
        The links (their distributions are drawn beside the traces).
    path : pathlib.Path
        The figure file.
    """
    plt = pyplot()
    t = result.t[:-1]
    rows: list[tuple[str, Any, Any]] = []
    if result.delay_sc is not None:
        rows.append((r"$\hat\tau_{sc}(k)$", result.delay_sc, network.sc if network else None))
        rows.append((r"$\hat\tau_{ca}(k)$", result.delay_ca, network.ca if network else None))
    rows.append((r"$\hat\tau(k)$ lumped", result.delay_lumped, None))
    rows.append((r"applied (logic ZOH)", result.delay_applied, None))
    fig, axes = plt.subplots(
        len(rows), 2, figsize=(10, 2.0 * len(rows)), squeeze=False, gridspec_kw={"width_ratios": [3, 1]}
    )
    for (label, values, chain), (ax_t, ax_h) in zip(rows, axes, strict=True):
        ax_t.step(t, values, where="post", lw=0.8)
        ax_t.set_ylabel(label)
        ax_t.set_ylim(-0.5, max(int(values.max()), 1) + 0.5)
        counts = np.bincount(values) / values.size
        ax_h.bar(np.arange(counts.size), counts, color="C0", alpha=0.7, label="observed")
        if chain is not None:
            ax_h.plot(np.arange(chain.n_states), chain.stationary_distribution(), "kx", label="stationary")
            ax_h.legend(fontsize=7)
        ax_h.set_xlabel("delay (samples)")
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle("Fig. 3: equivalent delays of the S-C and C-A links and the lumped delay")
    fig.tight_layout()
    return save_figure(fig, path)


#: Resolution of raster figures (PNG), dots per inch; vector formats ignore it.
DEFAULT_DPI = 120
_DPI: contextvars.ContextVar[int] = contextvars.ContextVar("cpsmc_figure_dpi", default=DEFAULT_DPI)


@contextlib.contextmanager
def figure_dpi(dpi: int | None) -> Iterator[None]:
    """Within the block, raster figures are written at ``dpi`` (``cpsmc ... --dpi``).

    Parameters
    ----------
    dpi : int, optional
        Dots per inch, 30 to 1200 (None: the default, 120).
    """
    if dpi is None:
        yield
        return
    if isinstance(dpi, bool) or not isinstance(dpi, int) or not 30 <= dpi <= 1200:
        raise ProblemError(f"dpi = {dpi!r} but must be an integer from 30 to 1200", parameter="dpi")
    token = _DPI.set(dpi)
    try:
        yield
    finally:
        _DPI.reset(token)


def save_figure(fig: Any, path: Path) -> Path:
    """Save in the format of the path's suffix, atomically (a temporary name, renamed).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure (closed afterwards).
    path : pathlib.Path
        The file.
    """
    import io

    from .._files import atomic_write_bytes

    suffix = Path(path).suffix.lstrip(".").lower()
    check_format(suffix)
    buffer = io.BytesIO()
    fig.savefig(buffer, format=suffix, dpi=_DPI.get())
    pyplot().close(fig)
    return atomic_write_bytes(Path(path), buffer.getvalue())


def plot_signal(
    results: Mapping[str, SimulationResult],
    figure: int,
    path: Path,
    title: str | None = None,
    *,
    signal: str | None = None,
    component: int | None = None,
    label: str | None = None,
) -> Path:
    """One of Figs. 4-10 (or, with ``signal`` and ``component``, any signal figure): a
    signal of every controller overlaid, with a zoom on the tail.

    The zoom is scaled to the compensated controllers; a controller whose tail is far
    larger (#1 when it does not settle) is named in the zoom as off scale rather than
    flattening it.

    Parameters
    ----------
    results : mapping of str to SimulationResult
        The runs, by controller.
    figure : int
        The paper's figure number (4-10).
    path : pathlib.Path
        The figure file.
    title : str, optional
        Figure title.
    signal : {"x", "u", "s"}, optional
        With ``component``: any signal instead of the paper's figure.
    component : int, optional
        Which component of ``signal``.
    label : str, optional
        The y label (the scenario's name and unit of the signal; ``$x_i(k)$`` by default).
    """
    plt = pyplot()
    if signal is None or component is None:
        signal, component, default = PAPER_FIGURES[figure]
    else:
        default = f"${signal}_{{{component + 1}}}(k)$"
    label = default if label is None else label
    ordered = sorted(results.items(), key=lambda item: _DRAW_ORDER.get(item[0], -1))
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for name, result in ordered:
        values = getattr(result, signal)[:, component]
        t = result.t if signal != "u" else result.t[:-1]
        kwargs = {**_STYLES.get(name, {}), "gid": f"line-{name.replace('#', 'c')}"}
        if signal == "u":
            ax.step(t, values, where="post", label=name, **kwargs)
        else:
            ax.plot(t, values, label=name, **kwargs)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(label)
    handles, labels = ax.get_legend_handles_labels()
    order = sorted(range(len(labels)), key=lambda i: list(results).index(labels[i]))
    ax.legend(
        [handles[i] for i in order],
        [labels[i] for i in order],
        ncol=len(results),
        loc="lower right",
        bbox_to_anchor=(1.0, 1.0),
        frameon=False,
    )
    ax.set_title(title or f"Fig. {figure}: {label} for different controllers", loc="left")
    # the claims are about the residual band around 0 (chattering): zoom on the tail
    inset = ax.inset_axes([0.45, 0.35, 0.52, 0.5])
    tails = {}
    k0 = 0
    for name, result in results.items():
        values = getattr(result, signal)[:, component]
        k0 = values.shape[0] // 3
        tails[name] = values[k0:]
    scaled = [v for name, v in tails.items() if name != "#1"] or list(tails.values())
    limit = max(float(np.nanmax(np.abs(v))) if np.isfinite(v).any() else 0.0 for v in scaled)
    off_scale = []
    for name, result in ordered:
        tail = tails[name]
        size = float(np.nanmax(np.abs(tail))) if np.isfinite(tail).any() else np.inf
        if limit > 0 and size > 3.0 * limit:
            off_scale.append(f"{name} off scale (max {size:.3g})")
            continue
        limit = max(limit, size)
        inset.plot(result.t[k0 : k0 + tail.size], tail, **_STYLES.get(name, {}))
    if np.isfinite(limit) and limit > 0:
        inset.set_ylim(-1.3 * limit, 1.3 * limit)
    if off_scale:
        inset.text(0.02, 0.04, "; ".join(off_scale), transform=inset.transAxes, fontsize=7, color="C3")
    start = next(iter(results.values())).t[k0]
    inset.set_title(f"zoom, t > {start:.1f} s", fontsize=8)
    inset.tick_params(labelsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_run(
    result: SimulationResult,
    path: Path,
    title: str = "",
    *,
    names: SignalNames | None = None,
    log: bool = False,
    limits: Any = None,
    reference: Any = None,
) -> Path:
    """One run at a glance (``cpsmc simulate --plot``): one panel per state and per applied
    input, named with their units, then the sliding variables and the delays (lumped, and
    applied after the logic ZOH).

    Parameters
    ----------
    result : SimulationResult
        One run.
    path : pathlib.Path
        The figure file.
    title : str
        Figure title.
    names : SignalNames, optional
        Names and units of the states and inputs (``x1 ..``, ``u1 ..`` by default).
    log : bool
        Draw ``|x_i|`` and ``|s_i|`` on a log axis (a decay over orders of magnitude).
    limits : InputConstraints, optional
        The scenario's limits: input limits and state boxes are drawn dotted.
    reference : Reference, optional
        The run's reference (``result.r`` holds its values): a tracked output that is a
        state is drawn dashed on that state's panel, any other gets a panel of its own.
    """
    plt = pyplot()
    n, m = result.x.shape[1], result.u.shape[1]
    names = names or SignalNames.default(n, m)
    on_state, outputs = _tracked(reference)
    rows = n + len(outputs) + m + 2
    fig, axes = plt.subplots(rows, 1, figsize=(8, 1.45 * rows + 0.8), sharex=True)
    t = result.t
    for i in range(n):
        values = np.abs(result.x[:, i]) if log else result.x[:, i]
        axes[i].plot(t, values, lw=1.2, color="C0")
        axes[i].set_ylabel(("|" + names.state_label(i) + "|") if log else names.state_label(i), fontsize=8)
    if reference is not None and result.r is not None:
        for j, i in on_state.items():
            axes[i].step(t, result.r[:, j], where="post", lw=1.0, ls="--", color="C3", label="reference")
            axes[i].legend(fontsize=7, loc="upper right")
        for row, j in enumerate(outputs):
            ax = axes[n + row]
            ax.plot(t, reference.outputs(result.x)[:, j], lw=1.2, color="C0")
            ax.step(t, result.r[:, j], where="post", lw=1.0, ls="--", color="C3", label="reference")
            ax.set_ylabel(f"y_r{j + 1} = C_r x", fontsize=8)
            ax.legend(fontsize=7, loc="upper right")
            ax.tick_params(labelsize=7)
    axes = list(axes[:n]) + list(axes[n + len(outputs) :])  # the rest as without outputs
    for i in range(m):
        ax = axes[n + i]
        ax.step(t[:-1], result.u[:, i], where="post", lw=1.2, color="C1")
        ax.set_ylabel(names.input_label(i), fontsize=8)
    if limits is not None:
        for i in range(m):  # the input limits
            for bound in (limits.u_min[i], limits.u_max[i]):
                if np.isfinite(bound):
                    axes[n + i].axhline(bound, color="k", lw=0.7, ls=":")
        for box in getattr(limits, "bounds", ()):  # state boxes on the prediction
            lows, highs = getattr(box, "x_min", None), getattr(box, "x_max", None)
            if lows is None and highs is None or not hasattr(box, "x_max"):
                continue
            for side in (lows, highs):
                if side is None:
                    continue
                for i, bound in enumerate(np.broadcast_to(np.asarray(side, dtype=float), (n,))):
                    if np.isfinite(bound) and not (log and bound <= 0):
                        axes[i].axhline(abs(bound) if log else bound, color="C3", lw=0.8, ls=":")
    sliding = axes[n + m]
    for i in range(result.s.shape[1]):
        values = np.abs(result.s[:, i]) if log else result.s[:, i]
        sliding.plot(t, values, lw=1.2, label=f"$s_{{{i + 1}}}$")
    sliding.set_ylabel("|s(k)|" if log else "sliding s(k)", fontsize=8)
    sliding.legend(fontsize=7, ncol=6, loc="upper right")
    delays = axes[-1]
    delays.step(t[:-1], result.delay_lumped, where="post", lw=0.8, color="C7", label="lumped")
    delays.step(t[:-1], result.delay_applied, where="post", lw=1.2, color="C0", label="applied (logic ZOH)")
    delays.yaxis.get_major_locator().set_params(integer=True)
    delays.set_ylabel("delay (samples)", fontsize=8)
    delays.legend(fontsize=7, ncol=2, loc="upper right")
    for k, ax in enumerate(axes):
        if log and (k < n or k == n + m):
            ax.set_yscale("log")
        elif k < n + m + 1:
            ax.axhline(0.0, color="k", lw=0.4)
        ax.tick_params(labelsize=7)
    delays.set_xlabel("t (s)")
    fig.suptitle(title or f"{result.controller}: one run", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def _tracked(reference: Any) -> tuple[dict[int, int], list[int]]:
    """Which tracked outputs are states (``{output: state}``) and which are not."""
    if reference is None:
        return {}, []
    on_state: dict[int, int] = {}
    outputs: list[int] = []
    for j, row in enumerate(np.asarray(reference.C_r)):
        nonzero = np.flatnonzero(row)
        if nonzero.size == 1 and row[nonzero[0]] == 1.0:
            on_state[j] = int(nonzero[0])
        else:
            outputs.append(j)
    return on_state, outputs


_MODE_STYLES = {
    "closed-form": dict(color="C7", lw=1.0, ls="--"),
    "closed-form-clip": dict(color="C1", lw=1.0, ls="-."),
    "qp": dict(color="C0", lw=1.5),
    "hard": dict(color="C3", lw=1.3),
    "soft": dict(color="C2", lw=1.3, ls=(0, (5, 1.5))),
}


def _mode_style(mode: str) -> dict[str, Any]:
    if mode.startswith("closed"):
        return _MODE_STYLES[mode]
    for word in ("hard", "soft"):
        if mode.endswith(word):
            return _MODE_STYLES[word]
    return _MODE_STYLES["qp"]


def plot_modes(
    results: Mapping[str, Mapping[str, SimulationResult]],
    signal: str,
    component: int,
    path: Path,
    limits: tuple[float, float] | None = None,
    title: str = "",
    bound: float | None = None,
) -> Path:
    """One panel per controller, the planning modes overlaid (``reproduce --constrained``).

    ``results[controller][mode]``; ``limits`` draws the input limits on input plots,
    ``bound`` a state bound.

    Parameters
    ----------
    results : mapping of str to mapping of str to SimulationResult
        Controller -> planning mode -> run.
    signal : {"x", "u", "s"}
        What to draw.
    component : int
        Which component.
    path : pathlib.Path
        The figure file.
    limits : (float, float), optional
        Input limits drawn dotted.
    title : str
        Figure title.
    bound : float, optional
        A state bound drawn dotted.
    """
    plt = pyplot()
    names = list(results)
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.4 * len(names)), sharex=True, squeeze=False)
    for ax, name in zip(axes[:, 0], names, strict=True):
        for mode, result in results[name].items():
            values = getattr(result, signal)[:, component]
            t = result.t[: values.size]
            style = _mode_style(mode)
            if signal == "u":
                ax.step(t, values, where="post", label=mode, **style)
            else:
                ax.plot(t, values, label=mode, **style)
        if limits is not None and signal == "u":
            for limit in limits:
                ax.axhline(limit, color="k", lw=0.6, ls=":")
        if bound is not None:
            ax.axhline(bound, color="C3", lw=0.8, ls=":")
        ax.axhline(0.0, color="k", lw=0.4)
        ax.set_ylabel(f"{name}\n${signal}_{component + 1}$")
    axes[0, 0].legend(ncol=3, loc="upper right", fontsize=7)
    fig.suptitle(title, fontsize=10)
    axes[-1, 0].set_xlabel("t (s)")
    # fixed margins: tight_layout measured every label of the seven figures again and
    # took a third of the constrained study's time; these panels' labels never change size
    fig.subplots_adjust(
        left=0.11,
        right=0.98,
        bottom=0.55 / fig.get_figheight(),
        top=1 - 0.45 / fig.get_figheight(),
        hspace=0.12,
    )
    return save_figure(fig, path)


def plot_components(
    results: Mapping[str, SimulationResult],
    signal: str,
    path: Path,
    *,
    offset: np.ndarray | None = None,
    names: list[str] | None = None,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
    title: str = "",
    unit: str = "",
    references: Mapping[int, np.ndarray] | None = None,
) -> Path:
    """One panel per component of ``signal`` (``"x"`` or ``"u"``), the runs overlaid;
    ``offset`` is added (deviations -> absolute values), ``lower``/``upper`` drawn as
    dotted bounds (absolute, NaN or inf for none).

    Parameters
    ----------
    results : mapping of str to SimulationResult
        The runs, by label.
    signal : {"x", "u"}
        What to draw.
    path : pathlib.Path
        The figure file (its suffix is the format).
    offset : numpy.ndarray, optional
        Added to every component (deviation variables to absolute ones).
    names : list of str, optional
        Component names.
    lower, upper : numpy.ndarray, optional
        Bounds drawn dotted.
    title : str
        Figure title.
    unit : str
        Appended to each axis label.
    references : mapping of int to numpy.ndarray, optional
        Component -> its reference at each sample (``(steps + 1,)``, ``offset`` added),
        drawn dashed as steps.
    """
    plt = pyplot()
    first = next(iter(results.values()))
    count = getattr(first, signal).shape[1]
    offset = np.zeros(count) if offset is None else np.asarray(offset, dtype=float)
    fig, axes = plt.subplots(count, 1, figsize=(8, 2.0 * count + 0.6), sharex=True, squeeze=False)
    for i, ax in enumerate(axes[:, 0]):
        for index, (mode, result) in enumerate(results.items()):
            values = getattr(result, signal)[:, i] + offset[i]
            t = result.t[: values.size]
            style = {
                "lw": 1.6 if index == len(results) - 1 else 1.1,
                "ls": ("-", "--", "-.", ":", "-")[index % 5],
                "color": f"C{index}",
            }
            if signal == "u":
                ax.step(t, values, where="post", label=mode, **style)
            else:
                ax.plot(t, values, label=mode, **style)
        for bound in (lower, upper):
            if bound is not None and np.isfinite(bound[i]):
                ax.axhline(bound[i], color="k", lw=0.8, ls=":")
        if references is not None and i in references:
            r = np.asarray(references[i], dtype=float) + offset[i]
            ax.step(first.t[: r.size], r, where="post", color="C3", lw=1.0, ls="--", label="reference")
        ax.set_ylabel(f"{names[i] if names else f'{signal}{i + 1}'}{unit}")
    axes[0, 0].legend(fontsize=7, ncol=2, loc="best")
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)
