"""Figures in the style of the paper's Fig. 7: the workspace, the paths of one or more
controllers on it, and the speed and Lyapunov function along them.

Every function draws on axes it is given (or on a new `matplotlib.figure.Figure`) and
returns the Axes or the Figure; nothing here uses pyplot or changes the matplotlib
backend. Save figures with `jaxnav._files.save_figure` (atomic). The paper's scenarios
are data in `jaxnav.paper`; the functions here take the workspaces as arguments.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Rectangle

from jaxnav.sim._config import SimConfig
from jaxnav.sim._status import Status
from jaxnav.sim._workspace import Workspace
from jaxnav.viz._style import (
    STATUS_STYLE,
    as_dict,
    controller_style,
    disk_handle,
    episode_curves,
    episode_indices,
    new_axes,
    panel_and_pair,
    panel_grid,
    speed_from_positions,
    stacked_pair,
    valid_steps,
)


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
        disk_handle("gold", "darkgoldenrod", f"target ($r_T$ = {float(cfg.target_radius):g})"),
        disk_handle("0.55", "0.25", f"obstacle (dotted: + $r_t$ = {float(cfg.robot_radius):g})"),
    ]


def plot_path(ax, out, index: int = 0, *, color="tab:blue", linestyle="-", label: str = ""):
    """Draws the saved path of episode `index` up to its end, with a status marker at the end."""
    n = valid_steps(out, index)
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
    for i, (label, o) in enumerate(as_dict(out).items()):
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
        ax = new_axes((6.4, 5.4))
    plot_workspace(ax, ws, cfg, index)
    for i, (label, o) in enumerate(as_dict(out).items()):
        plot_path(ax, o, index, label=label, **controller_style(i))
    if legend:
        ax.legend(handles=legend_handles(out, cfg, [index]), loc="best", fontsize="x-small", framealpha=0.85)
    return ax


def plot_speed_lyapunov(ws: Workspace, out, cfg: SimConfig, axes=None, *, index=0, reference: bool = True):
    """Speed `v(t)` and Lyapunov function `L(t) = v^2/2` of episode(s) `index`.

    `v = |v0| d^2 / d0^2` is computed from the saved positions (eq. 2), up to the
    end of each episode, and drawn on logarithmic axes. With `reference`, the obstacle-free law
    `v(t) = |v0| / (1 + |v0| t / d0)^2` is drawn dashed for comparison.

    Args:
        ws: the workspace batch the rollouts ran on, as for `plot_trajectories`.
        out: a `RolloutOutput` or a mapping `label -> RolloutOutput`, as for `plot_trajectories`.
        cfg: the `SimConfig` of the rollouts, as for `plot_trajectories`.
        axes: two axes `(ax_v, ax_L)`; a new figure is made if None.
        index: an episode index or a list of them (drawn with the same colour per controller).
        reference: draw the obstacle-free curve of the first episode.

    Returns:
        The two axes.
    """
    ax_v, ax_l = axes = stacked_pair(axes)
    indices = episode_indices(index)
    v0 = float(cfg.v0)
    for _, o, b, n, t, lab, style in episode_curves(out, indices, "from path"):
        v = speed_from_positions(np.asarray(o.positions)[b, :n], np.asarray(ws.target)[b], v0)
        ax_v.plot(t, v, linewidth=1.4, label=lab, **style)
        ax_l.plot(t, 0.5 * v**2, linewidth=1.4, label=lab, **style)
    if reference:
        b = indices[0]
        d0 = float(np.linalg.norm(np.asarray(ws.target)[b] - np.asarray(ws.start)[b]))
        t_end = max(float(np.asarray(o.times)[valid_steps(o, b) - 1]) for o in as_dict(out).values())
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


def scenario_figure(ws: Workspace, out, cfg: SimConfig, *, index: int = 0, title: str = "") -> Figure:
    """One workspace: trajectories on the left, `v(t)` and `L(t)` stacked on the right."""
    fig, ax_traj, (ax_v, ax_l) = panel_and_pair((11.0, 5.6), 1.45)
    plot_trajectories(ws, out, cfg, ax_traj, index=index)
    plot_speed_lyapunov(ws, out, cfg, (ax_v, ax_l), index=index)
    if title:
        fig.suptitle(title)
    return fig


def grid_figure(ws: Workspace, out, cfg: SimConfig, *, indices=None, title: str = "") -> Figure:
    """Several workspaces: one trajectory panel each, then `v(t)` and `L(t)` of all of them."""
    indices = list(range(ws.batch_size)) if indices is None else list(indices)
    fig, panels, (ax_v, ax_l) = panel_grid(len(indices), (4.0, 3.5), (2.6, 3.0))
    for ax, b in zip(panels, indices):
        plot_trajectories(ws, out, cfg, ax, index=b, legend=False)
        ax.set_title(f"workspace {b}", fontsize="small")
    plot_speed_lyapunov(ws, out, cfg, (ax_v, ax_l), index=indices, reference=False)
    ax_v.set_xlabel("time $t$ (s)")
    fig.legend(handles=legend_handles(out, cfg, indices), loc="outside right upper", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig
