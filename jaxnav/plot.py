"""Figures in the style of the paper's Fig. 7: trajectories, speed and Lyapunov function.

Every function draws on axes it is given (or makes a new figure) and returns the
matplotlib Figure or Axes; nothing here calls `plt.show()`. Save figures with
`jaxnav.io.save_figure` (atomic). Matplotlib falls back to the Agg backend when
there is no display.

The two Fig. 7 scenarios are data, `FIG7`, so other code can reuse them
(`fig7_scenarios()` turns them into workspaces). Start and target are the
paper's; the paper does not give its obstacles, so these are ours, placed so
that the straight segment from start to target runs into at least one of them
(`tests/test_plot.py` checks this, and that the teacher still gets through):

=========  =============  ============  ==========================================
scenario   start          target        obstacles (x, y, radius)
=========  =============  ============  ==========================================
fig7a      (4, 19)        (28.5, 17)    (10, 18.3, 2.0), (17, 17.2, 1.6),
                                        (22.5, 19.2, 1.8), (13, 11, 2.5),
                                        (24, 8, 2.0), (7, 5, 1.5)
fig7b      (25, 22)       (7, 10.5)     (20, 18.2, 2.0), (14.8, 16.2, 1.8),
                                        (11.5, 12.6, 1.2), (6, 19, 2.2),
                                        (25, 10, 2.5), (16, 5, 1.8)
=========  =============  ============  ==========================================

Room is left for the arm's figure (`plot_arm`, Fig. 9) next to `plot_trajectories`.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping
from typing import NamedTuple

import matplotlib


def _headless() -> bool:
    """Linux without a display, nothing chosen by the user and pyplot not yet imported."""
    env = os.environ
    return (
        sys.platform.startswith("linux")
        and "matplotlib.pyplot" not in sys.modules
        and not any(env.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND"))
    )


if _headless():
    matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from jaxnav.config import SimConfig  # noqa: E402
from jaxnav.status import Status  # noqa: E402
from jaxnav.workspace import Workspace, make_workspaces  # noqa: E402

# --------------------------------------------------------------------------- scenarios

FIG7: dict[str, dict] = {
    "fig7a": dict(
        start=(4.0, 19.0),
        target=(28.5, 17.0),
        obstacles=(
            (10.0, 18.3, 2.0),
            (17.0, 17.2, 1.6),
            (22.5, 19.2, 1.8),
            (13.0, 11.0, 2.5),
            (24.0, 8.0, 2.0),
            (7.0, 5.0, 1.5),
        ),
        caption="(a) $(x(0), y(0)) = (4, 19)$; $(p_1, p_2) = (28.5, 17)$",
    ),
    "fig7b": dict(
        start=(25.0, 22.0),
        target=(7.0, 10.5),
        obstacles=(
            (20.0, 18.2, 2.0),
            (14.8, 16.2, 1.8),
            (11.5, 12.6, 1.2),
            (6.0, 19.0, 2.2),
            (25.0, 10.0, 2.5),
            (16.0, 5.0, 1.8),
        ),
        caption="(b) $(x(0), y(0)) = (25, 22)$; $(p_1, p_2) = (7, 10.5)$",
    ),
}
"""The Fig. 7 scenarios: start, target, obstacles `(x, y, r)` and a caption, in a 30 x 25 workspace."""

FIG7_SIZE = (30.0, 25.0)


class Scenario(NamedTuple):
    """A named single workspace (`B = 1`) with its source data."""

    name: str
    workspace: Workspace
    start: tuple[float, float]
    target: tuple[float, float]
    obstacles: tuple[tuple[float, float, float], ...]
    caption: str


def _scenario_workspace(names, cfg: SimConfig) -> Workspace:
    """The scenarios `names` as one validated batch, obstacles padded with a mask."""
    k = max(len(FIG7[n]["obstacles"]) for n in names)
    centers, radii, mask = np.zeros((len(names), k, 2)), np.ones((len(names), k)), np.zeros((len(names), k), bool)
    for i, n in enumerate(names):
        obs = np.asarray(FIG7[n]["obstacles"], float).reshape(-1, 3)
        centers[i, : len(obs)], radii[i, : len(obs)], mask[i, : len(obs)] = obs[:, :2], obs[:, 2], True
    return make_workspaces(
        [FIG7[n]["start"] for n in names],
        [FIG7[n]["target"] for n in names],
        centers,
        radii,
        mask,
        size=FIG7_SIZE,
        robot_radius=float(cfg.robot_radius),
        target_radius=float(cfg.target_radius),
    )


def fig7_scenarios(cfg: SimConfig | None = None) -> dict[str, Scenario]:
    """The two Fig. 7 scenarios as validated single workspaces, keyed `fig7a`, `fig7b`.

    Args:
        cfg: settings whose `robot_radius` and `target_radius` the workspaces are
            checked against (default `SimConfig()`).
    """
    cfg = cfg or SimConfig()
    return {
        name: Scenario(name, _scenario_workspace([name], cfg), s["start"], s["target"], s["obstacles"], s["caption"])
        for name, s in FIG7.items()
    }


def fig7_workspaces(cfg: SimConfig | None = None) -> Workspace:
    """Both Fig. 7 scenarios as one batch (`B = 2`, in the order of `FIG7`), for one rollout."""
    return _scenario_workspace(list(FIG7), cfg or SimConfig())


# --------------------------------------------------------------------------- styling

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


def _as_dict(outputs) -> dict:
    """A RolloutOutput or a mapping `label -> RolloutOutput` as a dict."""
    return dict(outputs) if isinstance(outputs, Mapping) else {"": outputs}


def _valid_steps(out, index: int) -> int:
    """Number of saved instants up to and including the one at which the episode ended."""
    times = np.asarray(out.times)
    t_end = float(np.asarray(out.time)[index])
    return int(min(len(times), np.searchsorted(times, t_end, side="left") + 1))


def speed_from_positions(positions, target, v0: float) -> np.ndarray:
    """`v = |v0| d^2 / d0^2` (eq. 2) along saved positions `[S, 2]`, `d0` from the first one."""
    d = np.linalg.norm(np.asarray(target)[None] - np.asarray(positions), axis=-1)
    return abs(float(v0)) * (d / d[0]) ** 2


# --------------------------------------------------------------------------- workspace and paths


def plot_workspace(ax, ws: Workspace, cfg: SimConfig, index: int = 0, *, legend_items: bool = True):
    """Draws workspace `index`: the rectangle, obstacles (filled, with a faint outline
    inflated by the robot radius), the target disk and the start marker."""
    w, h = np.asarray(ws.size)[index]
    ax.add_patch(Rectangle((0, 0), w, h, fill=False, edgecolor="black", linewidth=1.2))
    rt = float(cfg.robot_radius)
    mask = np.asarray(ws.mask)[index]
    for (x, y), r in zip(np.asarray(ws.centers)[index][mask], np.asarray(ws.radii)[index][mask]):
        ax.add_patch(Circle((x, y), r, facecolor="0.55", edgecolor="0.25", linewidth=0.8, zorder=2))
        ax.add_patch(Circle((x, y), r + rt, fill=False, edgecolor="0.45", linestyle=":", linewidth=0.7, zorder=2))
    tx, ty = np.asarray(ws.target)[index]
    ax.add_patch(Circle((tx, ty), float(cfg.target_radius), facecolor="gold", edgecolor="darkgoldenrod", zorder=3))
    sx, sy = np.asarray(ws.start)[index]
    ax.plot([sx], [sy], marker="^", color="black", markersize=8, linestyle="none", zorder=5)
    ax.set_xlim(-0.5, w + 0.5)
    ax.set_ylim(-0.5, h + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("$z_1$ (length units)")
    ax.set_ylabel("$z_2$ (length units)")
    return ax


def _workspace_legend_handles(cfg: SimConfig) -> list:
    return [
        Line2D([], [], marker="^", color="black", linestyle="none", label="start"),
        Line2D(
            [],
            [],
            marker="o",
            markersize=10,
            markerfacecolor="gold",
            markeredgecolor="darkgoldenrod",
            linestyle="none",
            label=f"target ($r_T$ = {float(cfg.target_radius):g})",
        ),
        Line2D(
            [],
            [],
            marker="o",
            markersize=10,
            markerfacecolor="0.55",
            markeredgecolor="0.25",
            linestyle="none",
            label=f"obstacle (dotted: + $r_t$ = {float(cfg.robot_radius):g})",
        ),
    ]


def plot_path(ax, out, index: int = 0, *, color="tab:blue", linestyle="-", label: str = ""):
    """Draws the saved path of episode `index` up to its end, with a status marker at the end."""
    n = _valid_steps(out, index)
    p = np.asarray(out.positions)[index, :n]
    status = Status(int(np.asarray(out.status)[index]))
    style = STATUS_STYLE[status]
    ax.plot(p[:, 0], p[:, 1], color=color, linestyle=linestyle, linewidth=1.6, zorder=4, label=label or None)
    ax.plot(
        p[-1:, 0],
        p[-1:, 1],
        marker=style["marker"],
        color=style["color"],
        markeredgecolor="black",
        markersize=8,
        linestyle="none",
        zorder=6,
    )
    return ax


def legend_handles(out, cfg: SimConfig, indices=(0,)) -> list:
    """Legend entries: start, target, obstacles, one line per controller (with its
    status when there is one episode) and one end marker per status that occurs."""
    handles = _workspace_legend_handles(cfg)
    statuses = set()
    indices = list(indices)
    for i, (label, o) in enumerate(_as_dict(out).items()):
        codes = [Status(int(np.asarray(o.status)[b])) for b in indices]
        statuses.update(codes)
        text = label or "path"
        if len(codes) == 1:
            text += f": {STATUS_STYLE[codes[0]]['label']}"
        handles.append(Line2D([], [], label=text, **controller_style(i)))
    for status in sorted(statuses):
        style = STATUS_STYLE[status]
        handles.append(
            Line2D(
                [],
                [],
                marker=style["marker"],
                color=style["color"],
                markeredgecolor="black",
                linestyle="none",
                label=f"end: {style['label']}",
            )
        )
    return handles


def plot_trajectories(ws: Workspace, out, cfg: SimConfig, ax=None, *, index: int = 0, legend: bool = True):
    """Fig. 7-style panel: workspace `index` and the path of every controller on it.

    Args:
        ws: the workspace batch the rollouts ran on.
        out: a `RolloutOutput`, or a mapping `label -> RolloutOutput` to compare
            several controllers on the same workspaces.
        cfg: the `SimConfig` of the rollouts (radii for drawing).
        ax: axes to draw on; a new figure is made if None.
        index: which episode of the batch.
        legend: add a legend (start, target, obstacles, controllers, statuses).

    Returns:
        The axes.
    """
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 5.4), layout="constrained")
    plot_workspace(ax, ws, cfg, index)
    for i, (label, o) in enumerate(_as_dict(out).items()):
        plot_path(ax, o, index, label=label, **controller_style(i))
    if legend:
        ax.legend(handles=legend_handles(out, cfg, [index]), loc="best", fontsize="x-small", framealpha=0.85)
    return ax


# --------------------------------------------------------------------------- speed and Lyapunov


def plot_speed_lyapunov(ws: Workspace, out, cfg: SimConfig, axes=None, *, index=0, reference: bool = True):
    """Speed `v(t)` and Lyapunov function `L(t) = v^2/2` of episode(s) `index`.

    `v = |v0| d^2 / d0^2` is computed from the saved positions (eq. 2), up to the
    end of each episode, and drawn on logarithmic axes. With `reference`, the obstacle-free law
    `v(t) = |v0| / (1 + |v0| t / d0)^2` is drawn dashed for comparison.

    Args:
        ws, out, cfg: as for `plot_trajectories`.
        axes: two axes `(ax_v, ax_L)`; a new figure is made if None.
        index: an episode index or a list of them (drawn with the same colour per controller).
        reference: draw the obstacle-free curve of the first episode.

    Returns:
        The two axes.
    """
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(5.0, 5.4), sharex=True, layout="constrained")
    ax_v, ax_l = axes
    indices = [index] if np.ndim(index) == 0 else list(index)
    v0 = float(cfg.v0)
    for i, (label, o) in enumerate(_as_dict(out).items()):
        style = controller_style(i)
        for j, b in enumerate(indices):
            n = _valid_steps(o, b)
            t = np.asarray(o.times)[:n]
            v = speed_from_positions(np.asarray(o.positions)[b, :n], np.asarray(ws.target)[b], v0)
            lab = (label or "from path") if j == 0 else None
            ax_v.plot(t, v, linewidth=1.4, label=lab, **style)
            ax_l.plot(t, 0.5 * v**2, linewidth=1.4, label=lab, **style)
    if reference:
        b = indices[0]
        d0 = float(np.linalg.norm(np.asarray(ws.target)[b] - np.asarray(ws.start)[b]))
        t_end = max(float(np.asarray(o.times)[_valid_steps(o, b) - 1]) for o in _as_dict(out).values())
        t = np.linspace(0.0, max(t_end, 1e-9), 200)
        v_free = v0 / (1.0 + v0 * t / d0) ** 2
        ax_v.plot(t, v_free, color="0.35", linestyle=":", linewidth=1.3, label="obstacle-free")
        ax_l.plot(t, 0.5 * v_free**2, color="0.35", linestyle=":", linewidth=1.3, label="obstacle-free")
    ax_v.set_ylabel("speed $v$ (length/s)")
    ax_l.set_ylabel("$L = v^2/2$ (length$^2$/s$^2$)")
    ax_l.set_xlabel("time $t$ (s)")
    for ax in axes:
        ax.set_yscale("log")  # the decay is hyperbolic: a log axis shows the whole of it
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(fontsize="x-small", loc="upper right")
    return ax_v, ax_l


# --------------------------------------------------------------------------- whole figures


def scenario_figure(ws: Workspace, out, cfg: SimConfig, *, index: int = 0, title: str = "") -> Figure:
    """One workspace: trajectories on the left, `v(t)` and `L(t)` stacked on the right."""
    fig = plt.figure(figsize=(11.0, 5.6), layout="constrained")
    gs = fig.add_gridspec(2, 2, width_ratios=(1.45, 1.0))
    ax_traj = fig.add_subplot(gs[:, 0])
    ax_v = fig.add_subplot(gs[0, 1])
    ax_l = fig.add_subplot(gs[1, 1], sharex=ax_v)
    plot_trajectories(ws, out, cfg, ax_traj, index=index)
    plot_speed_lyapunov(ws, out, cfg, (ax_v, ax_l), index=index)
    if title:
        fig.suptitle(title)
    return fig


def grid_figure(ws: Workspace, out, cfg: SimConfig, *, indices=None, title: str = "") -> Figure:
    """Several workspaces: one trajectory panel each, then `v(t)` and `L(t)` of all of them."""
    indices = list(range(ws.batch_size)) if indices is None else list(indices)
    cols = int(np.ceil(np.sqrt(len(indices))))
    rows = -(-len(indices) // cols)
    fig = plt.figure(figsize=(4.0 * cols + 2.6, 3.5 * rows + 3.0), layout="constrained")
    gs = fig.add_gridspec(rows + 1, 2 * cols, height_ratios=(1.0,) * rows + (0.85,))
    for k, b in enumerate(indices):
        r, c = divmod(k, cols)
        ax = fig.add_subplot(gs[r, 2 * c : 2 * c + 2])
        plot_trajectories(ws, out, cfg, ax, index=b, legend=False)
        ax.set_title(f"workspace {b}", fontsize="small")
    ax_v = fig.add_subplot(gs[rows, :cols])
    ax_l = fig.add_subplot(gs[rows, cols:])
    plot_speed_lyapunov(ws, out, cfg, (ax_v, ax_l), index=indices, reference=False)
    ax_v.set_xlabel("time $t$ (s)")
    fig.legend(handles=legend_handles(out, cfg, indices), loc="outside right upper", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig
