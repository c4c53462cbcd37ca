"""Figures of predicted against true trajectories (needs the ``plot`` extra: matplotlib).

matplotlib is imported only inside these functions, with the non-interactive Agg
backend, so importing this module costs nothing and works without a display.
Files are written atomically: a reader sees the old file or the whole new one.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InvalidInputError

PLOT_SUFFIXES = (".png", ".pdf", ".svg")
DPI = 110


def pyplot():
    """matplotlib.pyplot on the Agg backend, or a clear error if matplotlib is missing."""
    try:
        import matplotlib
    except ImportError:
        raise InvalidInputError("plotting needs matplotlib: install phctl[plot] (pip install 'phctl[plot]')") from None
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | os.PathLike, *, dpi: int = DPI) -> None:
    """Write ``fig`` to ``path`` (format from the suffix) atomically, and close it."""
    from .atomic import atomic_path

    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if f".{fmt}" not in PLOT_SUFFIXES:
        raise InvalidInputError(f"{path}: a figure must end in {', '.join(PLOT_SUFFIXES)}")
    plt = pyplot()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=fmt, dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)


def component_labels(n: int, groups: list[int] | None = None) -> list[str]:
    """'x1[0]', 'x1[1]', 'x2[0]', ... for subsystems of sizes ``groups``; 'x[0]', ... for one system."""
    groups = list(groups) if groups and sum(groups) == n else [n]
    if len(groups) == 1:
        return [f"x[{c}]" for c in range(n)]
    return [f"x{i + 1}[{c}]" for i, g in enumerate(groups) for c in range(g)]


def draw_trajectory(ax, t, true, predicted, labels, *, colors=None, band=None) -> None:
    """True components in black, predicted ones dashed in colour, on one axes; ``band``
    (lower, upper), shaped like ``predicted``, is shaded in each component's colour."""
    colors = colors or [f"C{c}" for c in range(len(labels))]
    if band is not None:
        for c in range(len(labels)):
            ax.fill_between(t, band[0][:, c], band[1][:, c], color=colors[c % len(colors)], alpha=0.2, lw=0)
    for c, label in enumerate(labels):
        ax.plot(t, true[:, c], color="black", lw=1.6, alpha=0.8, label="true" if c == 0 else None)
        ax.plot(t, predicted[:, c], color=colors[c % len(colors)], lw=1.4, ls="--", label=f"predicted {label}")


def rollout_figure(
    true: np.ndarray,
    predicted: np.ndarray,
    dt,
    *,
    groups: list[int] | None = None,
    title: str | None = None,
    coordinates: list[str] | None = None,
    band: tuple[np.ndarray, np.ndarray] | None = None,
):
    """One axes per subsystem (one per component for a single system): every state
    component over time, true (black) and predicted (dashed). Returns the figure.

    ``dt`` is the time step, or each state's sample time, shape (T+1,).

    ``coordinates`` (the coordinates' names, one per component: ``part.coordinate`` or the
    data file's) label the components, title each part's axes and label the y axis of a
    single component's; without them components are x1[0], x1[1], ...
    ``band`` (lower, upper), each (T+1, n), is shaded (an ensemble's 90% band).
    """
    true, predicted = np.asarray(true), np.asarray(predicted)
    if true.shape != predicted.shape or true.ndim != 2:
        raise InvalidInputError(
            f"true {true.shape} and predicted {predicted.shape} trajectories must be (T+1, n) alike"
        )
    n = true.shape[1]
    groups = list(groups) if groups and sum(groups) == n and len(groups) > 1 else None
    named = coordinates is not None and len(coordinates) == n
    labels = list(coordinates) if coordinates is not None and named else component_labels(n, groups)
    panels = (
        [list(range(o, o + g)) for o, g in zip(np.cumsum([0, *groups[:-1]]), groups)]
        if groups
        else [[c] for c in range(n)]
    )
    titles = [f"subsystem {i + 1}" for i in range(len(panels))] if groups else labels
    if named and groups:
        titles = [labels[idx[0]].split(".")[0] for idx in panels]
    cols = 1 if len(panels) <= 4 else 2
    rows = -(-len(panels) // cols)
    plt = pyplot()
    fig, axes = plt.subplots(rows, cols, figsize=(7.5 * cols, 1.9 * rows + 0.9), sharex=True, squeeze=False)
    t = np.asarray(dt, float) if np.ndim(dt) == 1 else np.arange(true.shape[0]) * dt
    for ax, idx, name in zip(axes.flat, panels, titles):
        draw_trajectory(
            ax,
            t,
            true[:, idx],
            predicted[:, idx],
            [labels[c] for c in idx],
            colors=[f"C{c % 10}" for c in idx],
            band=None if band is None else (np.asarray(band[0])[:, idx], np.asarray(band[1])[:, idx]),
        )
        ax.set_title(name, fontsize=9, loc="left")
        if len(idx) == 1:
            ax.set_ylabel(labels[idx[0]], fontsize=8)
        ax.legend(fontsize=7, loc="best", ncol=len(idx) + 1)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(panels) :]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def plot_rollout(  # noqa: PLR0913 - the figure's own arguments, and where to write it
    path, true, predicted, dt, *, groups=None, title=None, coordinates=None, band=None, dpi: int = DPI
) -> None:
    """Write the figure of :func:`rollout_figure` to ``path``."""
    figure = rollout_figure(true, predicted, dt, groups=groups, title=title, coordinates=coordinates, band=band)
    save_figure(figure, path, dpi=dpi)


def plot_closed_loop(  # noqa: PLR0913 - the figure's own arguments, and where to write it
    path,
    states,
    inputs,
    dt: float,
    target,
    weights,
    coordinates: list[str],
    *,
    inputs_named: list[str] | None = None,
    title: str | None = None,
    dpi: int = DPI,
) -> None:
    """A closed loop: each state coordinate over time (targeted ones with their target dotted)
    above the inputs, as steps held over each sample. ``coordinates`` and ``inputs_named`` (one
    name per input; None: u[0], u[1], ...) label the lines; ``title`` heads the figure."""
    save_figure(
        closed_loop_figure(states, inputs, dt, target, weights, coordinates, inputs_named, title), path, dpi=dpi
    )


def closed_loop_figure(  # noqa: PLR0913 - the figure's own arguments
    states, inputs, dt: float, target, weights, coordinates: list[str], inputs_named=None, title=None
):
    """The figure :func:`plot_closed_loop` writes."""
    states, inputs = np.asarray(states), np.asarray(inputs)
    names = list(inputs_named) if inputs_named is not None and len(inputs_named) == inputs.shape[1] else None
    plt = pyplot()
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(7.5, 5.5), sharex=True, height_ratios=[2, 1])
    t = np.arange(states.shape[0]) * dt
    for c, label in enumerate(coordinates):
        top.plot(t, states[:, c], color=f"C{c % 10}", lw=1.4, label=label)
        if weights[c] > 0:
            top.axhline(target[c], color=f"C{c % 10}", ls=":", lw=1.0)
    top.set_title("states (dotted: targets)", fontsize=9, loc="left")
    top.legend(fontsize=7, loc="best", ncol=min(len(coordinates), 4))
    top.grid(alpha=0.3)
    top.set_ylabel(coordinates[0] if len(coordinates) == 1 else "state")
    for c in range(inputs.shape[1]):
        bottom.step(t[:-1], inputs[:, c], where="post", lw=1.2, label=names[c] if names else f"u[{c}]")
    bottom.set_title("inputs", fontsize=9, loc="left")
    bottom.legend(fontsize=7, loc="best")
    bottom.grid(alpha=0.3)
    bottom.set_ylabel(names[0] if names and len(names) == 1 else "input")
    bottom.set_xlabel("time (s)")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig
