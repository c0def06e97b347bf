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
