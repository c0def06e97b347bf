"""The figure of a stall before the target: the paths near the target, and the distance, the
Lyapunov function and the turn along them. The world itself is data in `jaxnav.paper`.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from jaxnav.sim._config import SimConfig
from jaxnav.sim._status import Status
from jaxnav.sim._workspace import Workspace
from jaxnav.viz._style import STATUS_STYLE, as_dict, controller_style, valid_steps
from jaxnav.viz._workspace import legend_handles, plot_path, plot_workspace


def stall_figure(ws: Workspace, out, cfg: SimConfig, *, index: int = 0, title: str = "") -> Figure:
    """A stall before the target: paths, distance `d(t)`, `L(t) = v^2/2` and the turn `|eps(t)|`.

    Drawn on a `matplotlib.figure.Figure` (no pyplot). Top: the workspace cropped
    around the paths, with an inset zoom on the target and, dashed, the clearance
    `R = d_max` around each disk, inside which Rule 2 turns. Bottom, left to right, each
    up to the end of its episode: the distance to the target centre `d(t)` with
    the target radius `rT`; `L(t) = v^2/2` with `v = |v0| d^2 / d0^2` (eq. 2) and the
    value of `L` on the target boundary `d = rT`, under which `L` must fall to
    reach the target; the turn `|eps(t)|` with `pi/2`. `d` and `L` use log axes.

    Args:
        ws: the workspace batch the rollouts ran on.
        out: a mapping `label -> RolloutOutput` (or one `RolloutOutput`) with saved
            positions and turns (`save_every > 0`).
        cfg: the `SimConfig` of the rollouts (`v0` and the radii).
        index: which episode of the batch.
        title: the figure's title.

    Returns:
        The `Figure`.
    """
    runs = as_dict(out)
    fig = Figure(figsize=(12.0, 8.0), layout="constrained")
    gs = fig.add_gridspec(2, 3, height_ratios=(1.15, 1.0))
    ax_ws = fig.add_subplot(gs[0, :])
    ax_d = fig.add_subplot(gs[1, 0])
    ax_l = fig.add_subplot(gs[1, 1], sharex=ax_d)
    ax_e = fig.add_subplot(gs[1, 2], sharex=ax_d)
    target = np.asarray(ws.target)[index]
    d0 = float(np.linalg.norm(target - np.asarray(ws.start)[index]))
    v0, r_t = abs(float(cfg.v0)), float(cfg.target_radius)
    plot_workspace(ax_ws, ws, cfg, index)
    zoom = ax_ws.inset_axes((0.30, 0.52, 0.22, 0.46))
    plot_workspace(zoom, ws, cfg, index)
    pts = [np.asarray(o.positions)[index, : valid_steps(o, index)] for o in runs.values()]
    for i, (label, o) in enumerate(runs.items()):
        for ax in (ax_ws, zoom):
            plot_path(ax, o, index, label=label, **controller_style(i))
        n = valid_steps(o, index)
        t = np.asarray(o.times)[:n]
        d = np.linalg.norm(target[None] - pts[i], axis=-1)
        v = v0 * (d / d0) ** 2
        status = STATUS_STYLE[Status(int(np.asarray(o.status)[index]))]["label"]
        style = dict(linewidth=1.6, label=f"{label}: {status}", **controller_style(i))
        ax_d.plot(t, d, **style)
        ax_l.plot(t, 0.5 * v**2, **style)
        ax_e.plot(t, np.abs(np.asarray(o.eps)[index, :n]), **style)
    allp = np.concatenate(pts + [target[None], np.asarray(ws.start)[index][None]])
    mask = np.asarray(ws.mask)[index]
    for (x, y), r in zip(np.asarray(ws.centers)[index][mask], np.asarray(ws.radii)[index][mask]):
        allp = np.concatenate([allp, [[x - r, y - r], [x + r, y + r]]])
    lo, hi = allp.min(axis=0) - 2.0, allp.max(axis=0) + 2.0
    lo[1], hi[1] = lo[1] - 2.0, hi[1] + 2.0
    ax_ws.set_xlim(lo[0], hi[0])
    ax_ws.set_ylim(lo[1], hi[1])
    half = 2.5 * r_t
    zoom.set_xlim(target[0] - half, target[0] + half)
    zoom.set_ylim(target[1] - half, target[1] + half)
    zoom.set_xlabel("")
    zoom.set_ylabel("")
    zoom.tick_params(labelsize="x-small")
    zoom.set_title("near the target", fontsize="x-small")
    ax_ws.indicate_inset_zoom(zoom, edgecolor="0.3")
    reach = float(cfg.robot_radius) + float(cfg.d_max)
    ring = dict(fill=False, edgecolor="tab:gray", linestyle="--", linewidth=0.9, zorder=2)
    for (x, y), r in zip(np.asarray(ws.centers)[index][mask], np.asarray(ws.radii)[index][mask]):
        for ax in (ax_ws, zoom):
            ax.add_patch(Circle((x, y), r + reach, **ring))
    handles = legend_handles(runs, cfg, [index])
    handles.insert(3, Line2D([], [], color="tab:gray", linestyle="--", linewidth=0.9, label="clearance $R = d_{max}$"))
    ax_ws.legend(handles=handles, loc="upper left", fontsize="x-small", framealpha=0.85)
    ax_d.axhline(r_t, color="darkgoldenrod", linestyle=":", linewidth=1.3, label=f"target radius $r_T$ = {r_t:g}")
    ax_d.set_ylabel("distance to target $d$")
    l_edge = 0.5 * (v0 * (r_t / d0) ** 2) ** 2
    ax_l.axhline(l_edge, color="darkgoldenrod", linestyle=":", linewidth=1.3, label="$L$ at $d = r_T$")
    ax_l.set_ylabel("$L = v^2/2$ (length$^2$/s$^2$)")
    ax_e.axhline(np.pi / 2, color="0.35", linestyle=":", linewidth=1.3, label=r"$\pi/2$")
    ax_e.set_ylabel(r"turn $|\varepsilon|$ (rad)")
    for ax in (ax_d, ax_l, ax_e):
        ax.set_xlabel("time $t$ (s)")
    for ax in (ax_d, ax_l):
        ax.set_yscale("log")
    for ax in (ax_d, ax_l, ax_e):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="x-small", loc="best")
    if title:
        fig.suptitle(title)
    return fig
