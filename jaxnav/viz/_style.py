"""Shared styling of the figures: end-of-path markers per status, controller colours and line
styles, and the small helpers every drawing module uses (new axes on a `Figure`, the saved
instants of an episode).

Nothing here touches pyplot or the global matplotlib backend: new figures are
`matplotlib.figure.Figure` objects, which draw under any backend, or without one.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from jaxnav.sim._status import Status

STATUS_STYLE = {
    Status.REACHED: dict(marker="o", color="tab:green", label="reached"),
    Status.COLLIDED: dict(marker="X", color="tab:red", label="collided"),
    Status.OUT_OF_BOUNDS: dict(marker="s", color="tab:purple", label="out of bounds"),
    Status.JOINT_LIMIT: dict(marker="P", color="tab:brown", label="joint limit"),
    Status.TIMEOUT: dict(marker="D", color="tab:orange", label="timeout"),
    Status.NUMERICAL: dict(marker="*", color="black", label="numerical"),
}
"""End-of-path marker and colour per episode status."""

CONTROLLER_COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:brown", "tab:pink")
CONTROLLER_LINES = ("-", "--", "-.", ":")
"""Colour and line style of the i-th controller drawn, so overlapping paths stay visible."""


def controller_style(i: int) -> dict:
    """Line colour and style of the `i`-th controller of a comparison."""
    return dict(
        color=CONTROLLER_COLORS[i % len(CONTROLLER_COLORS)], linestyle=CONTROLLER_LINES[i % len(CONTROLLER_LINES)]
    )


def as_dict(outputs) -> dict:
    """A RolloutOutput or a mapping `label -> RolloutOutput` as a dict."""
    return dict(outputs) if isinstance(outputs, Mapping) else {"": outputs}


def valid_steps(out, index: int) -> int:
    """Number of saved instants up to and including the one at which the episode ended."""
    times = np.asarray(out.times)
    t_end = float(np.asarray(out.time)[index])
    return int(min(len(times), np.searchsorted(times, t_end, side="left") + 1))


def speed_from_positions(positions, target, v0: float) -> np.ndarray:
    """`v = |v0| d^2 / d0^2` (eq. 2) along saved positions `[S, 2]`, `d0` from the first one."""
    d = np.linalg.norm(np.asarray(target)[None] - np.asarray(positions), axis=-1)
    return abs(float(v0)) * (d / d[0]) ** 2


def new_axes(figsize: tuple[float, float], nrows: int = 1, ncols: int = 1, **subplots_kwargs):
    """Axes on a new `Figure` with the constrained layout (no pyplot).

    Args:
        figsize: `(width, height)` in inches.
        nrows: rows of axes.
        ncols: columns of axes.
        **subplots_kwargs: passed on to `Figure.subplots` (`sharex`, ...).

    Returns:
        One `Axes` for a 1 x 1 grid, else the array of them, as `Figure.subplots` returns.
    """
    return Figure(figsize=figsize, layout="constrained").subplots(nrows, ncols, **subplots_kwargs)


def disk_handle(facecolor, edgecolor, label: str) -> Line2D:
    """A legend entry for a disk: a round marker with the disk's fill and outline colours."""
    return Line2D(
        [],
        [],
        marker="o",
        markersize=10,
        markerfacecolor=facecolor,
        markeredgecolor=edgecolor,
        linestyle="none",
        label=label,
    )


def panel_and_pair(figsize: tuple[float, float], width_ratio: float):
    """A new `Figure` with one tall panel on the left and two stacked axes on the right.

    Args:
        figsize: `(width, height)` in inches.
        width_ratio: the left panel's width over the right column's.

    Returns:
        `(fig, ax_left, (ax_top, ax_bottom))`; the bottom axes share the top one's x axis.
    """
    fig = Figure(figsize=figsize, layout="constrained")
    gs = fig.add_gridspec(2, 2, width_ratios=(width_ratio, 1.0))
    left = fig.add_subplot(gs[:, 0])
    top = fig.add_subplot(gs[0, 1])
    bottom = fig.add_subplot(gs[1, 1], sharex=top)
    return fig, left, (top, bottom)


def panel_grid(count: int, panel: tuple[float, float], margin: tuple[float, float]):
    """A new `Figure` with `count` panels in a near-square grid and two wide axes below them.

    Args:
        count: the number of panels, filled row by row.
        panel: `(width, height)` of one panel, inches.
        margin: `(width, height)` added for the bottom row and the legend, inches.

    Returns:
        `(fig, panels, (ax_left, ax_right))`: the `count` panel axes in order, and the
        two axes that share the bottom row.
    """
    cols = int(np.ceil(np.sqrt(count)))
    rows = -(-count // cols)
    fig = Figure(figsize=(panel[0] * cols + margin[0], panel[1] * rows + margin[1]), layout="constrained")
    gs = fig.add_gridspec(rows + 1, 2 * cols, height_ratios=(1.0,) * rows + (0.85,))
    panels = []
    for k in range(count):
        r, c = divmod(k, cols)
        panels.append(fig.add_subplot(gs[r, 2 * c : 2 * c + 2]))
    return fig, panels, (fig.add_subplot(gs[rows, :cols]), fig.add_subplot(gs[rows, cols:]))


def stacked_pair(axes=None):
    """`axes` if given, else two stacked axes sharing x on a new 5 x 5.4 inch `Figure`."""
    return new_axes((5.0, 5.4), 2, 1, sharex=True) if axes is None else axes


def episode_indices(index) -> list:
    """An episode index or a sequence of them, as a list."""
    return [index] if np.ndim(index) == 0 else list(index)


def episode_curves(out, indices, default_label: str):
    """The curves to draw for every controller and episode, up to each episode's end.

    Args:
        out: a `RolloutOutput` or a mapping `label -> RolloutOutput`.
        indices: the episodes, each drawn once per controller.
        default_label: the legend label of an unnamed controller.

    Yields:
        `(i, o, b, n, t, label, style)`: the controller's position `i` and output `o`,
        the episode `b`, its saved instants `n`, their times `t [n]` (seconds), the
        legend label (on the controller's first episode only, else None) and its line style.
    """
    for i, (label, o) in enumerate(as_dict(out).items()):
        style = controller_style(i)
        for j, b in enumerate(indices):
            n = valid_steps(o, b)
            yield i, o, b, n, np.asarray(o.times)[:n], (label or default_label) if j == 0 else None, style
