"""Figures of the RP arm of eq. (4) in the style of the paper's Fig. 8-9: the arm's links at
instants along the gripper's path on its workspace, and the joint coordinates against time.

Every function draws on axes it is given (or on a new `matplotlib.figure.Figure`) and
returns the Axes or the Figure; nothing here uses pyplot or changes the matplotlib
backend.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch

from jaxnav._errors import JaxnavError
from jaxnav.sim._config import SimConfig
from jaxnav.sim._workspace import Workspace
from jaxnav.viz._style import (
    as_dict,
    controller_style,
    episode_curves,
    episode_indices,
    new_axes,
    panel_and_pair,
    panel_grid,
    stacked_pair,
    valid_steps,
)
from jaxnav.viz._workspace import legend_handles, plot_path, plot_workspace

SINGULARITY_STYLE = dict(facecolor="#e6e0f5", edgecolor="slateblue", hatch="////", linewidth=1.0)
"""The arm's singularity disk (radius `r1` around the base), an artificial obstacle: hatched, unlike real ones."""

REVOLUTE_STYLE = dict(color="0.15", linewidth=3.6, solid_capstyle="round")
PRISMATIC_STYLE = dict(color="darkcyan", linewidth=2.2, solid_capstyle="round")
"""The two links: the revolute link of length `r1` from the base, the prismatic link of length `r` to the gripper."""


def arm_points(arm, joints) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward kinematics of eq. (4): base, elbow and gripper `[..., 2]` of joints `[..., 2] = (r, psi)`.

    The elbow (the prismatic joint) is at `base + r1 (cos psi, sin psi)`, the gripper at
    `base + (r1 + r) (cos psi, sin psi)`.
    """
    joints = np.asarray(joints, float)
    base = np.asarray(arm.base, float)
    u = np.stack([np.cos(joints[..., 1]), np.sin(joints[..., 1])], axis=-1)
    elbow = base + float(arm.r1) * u
    gripper = base + (float(arm.r1) + joints[..., :1]) * u
    return np.broadcast_to(base, elbow.shape), elbow, gripper


def arm_instants(out, index: int = 0, instants: int = 6) -> list[int]:
    """The saved instants at which `plot_arm` draws the links: `instants` of them, from the
    start to the end of episode `index`, equally spaced along the gripper's path.

    Spacing by path length, not time: under eq. (2) the speed decays hyperbolically, so
    equal times would crowd the drawings at the target.
    """
    n = valid_steps(out, index)
    if instants < 1 or n == 1:
        return [0] if instants >= 1 else []
    p = np.asarray(out.positions)[index, :n]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    if instants == 1 or s[-1] <= 0:
        return [n - 1]
    ks = np.searchsorted(s, np.linspace(0.0, s[-1], instants), side="left")
    ks[0], ks[-1] = 0, n - 1
    return list(dict.fromkeys(int(k) for k in np.clip(ks, 0, n - 1)))


def _alphas(count: int) -> np.ndarray:
    """Fading alpha of the drawn instants: faint at the start, opaque at the end."""
    return np.linspace(0.22, 1.0, count) if count > 1 else np.ones(count)


def _require_joints(out, who: str = "plot_arm"):
    if out.joints is None:
        raise JaxnavError(f"{who}: the rollout has no joints; run it with robot=jaxnav.RPArm(...)")
    return np.asarray(out.joints)


def _arm_legend_handles(arm, cfg: SimConfig) -> list:
    return [
        Patch(**SINGULARITY_STYLE, label=f"singularity disk ($r_1$ = {float(arm.r1):g})"),
        Line2D([], [], label="revolute link ($r_1$)", **REVOLUTE_STYLE),
        Line2D([], [], label="prismatic link ($r$)", **PRISMATIC_STYLE),
        Line2D([], [], marker="s", color="black", linestyle="none", label="base"),
        Line2D(
            [],
            [],
            color="0.35",
            linestyle="--",
            linewidth=0.9,
            label=f"reach $r_1 + r_{{max}}$ = {float(arm.r1) + float(arm.r_max):g}",
        ),
    ]


def plot_arm_workspace(ax, ws: Workspace, arm, cfg: SimConfig, index: int = 0):
    """The workspace of `plot_workspace` plus the arm's base, its singularity disk (hatched:
    an artificial obstacle, with the dotted outline inflated by `rt`) and its reach."""
    plot_workspace(ax, ws, cfg, index)
    base = np.asarray(arm.base, float)
    r1, reach = float(arm.r1), float(arm.r1) + float(arm.r_max)
    ax.add_patch(Circle(base, r1, zorder=2, gid="arm-singularity", **SINGULARITY_STYLE))
    ax.add_patch(
        Circle(
            base,
            r1 + float(cfg.robot_radius),
            fill=False,
            edgecolor="slateblue",
            linestyle=":",
            linewidth=0.7,
            zorder=2,
        )
    )
    ax.add_patch(
        Circle(base, reach, fill=False, edgecolor="0.35", linestyle="--", linewidth=0.9, zorder=1, gid="arm-reach")
    )
    ax.plot([base[0]], [base[1]], marker="s", color="black", markersize=8, linestyle="none", zorder=9, clip_on=False)
    w, h = np.asarray(ws.size)[index]
    ax.set_xlim(min(-0.5, base[0] - 1.0), max(w + 0.5, base[0] + 1.0))
    ax.set_ylim(min(-0.5, base[1] - 1.0), max(h + 0.5, base[1] + 1.0))
    return ax


def plot_arm(
    ws: Workspace,
    out,
    arm,
    cfg: SimConfig,
    index: int = 0,
    instants: int = 6,
    ax=None,
    *,
    legend: bool = True,
    times: bool = True,
):
    """Fig. 9-style panel of the RP arm of eq. (4) on workspace `index`.

    Draws the workspace and obstacles, the singularity disk of radius `r1` around the
    base (hatched: the artificial obstacle the gripper must avoid), the reach
    `r1 + r_max`, the target, the gripper's path (of every controller, if `out` is a
    mapping) and, at `instants` instants along the path (`arm_instants`), the two
    links of the first rollout, computed from its saved joints `(r, psi)` by forward
    kinematics: the revolute link from the base to the elbow (length `r1`), the
    prismatic link from the elbow to the gripper (length `r`). Earlier instants are
    fainter. As in the paper (Assumption 1) only the gripper is kept clear of the
    obstacles; the links may pass over them.

    Each link is a `Line2D` with gid `arm-revolute-K` or `arm-prismatic-K`, `K` the saved instant.

    Args:
        ws: the workspace batch the arm ran on.
        out: the arm's `RolloutOutput` (with `joints`), or a mapping `label -> RolloutOutput`.
        arm: the `RPArm` of the rollout.
        cfg: its `SimConfig` (radii for drawing).
        index: which episode of the batch.
        instants: how many arm poses to draw (start and end included).
        ax: axes to draw on; a new figure is made if None.
        legend: add a legend.
        times: label each drawn pose with its time.

    Returns:
        The axes.
    """
    if ax is None:
        ax = new_axes((7.0, 5.8))
    outs = as_dict(out)
    first = next(iter(outs.values()))
    joints = _require_joints(first)
    plot_arm_workspace(ax, ws, arm, cfg, index)
    for i, (label, o) in enumerate(outs.items()):
        plot_path(ax, o, index, label=label, **controller_style(i))
    ks = arm_instants(first, index, instants)
    base, elbow, grip = arm_points(arm, joints[index, ks])
    t = np.asarray(first.times)
    for a, k, b, e, g in zip(_alphas(len(ks)), ks, base, elbow, grip):
        ax.plot([b[0], e[0]], [b[1], e[1]], alpha=a, zorder=7, gid=f"arm-revolute-{k}", **REVOLUTE_STYLE)
        ax.plot([e[0], g[0]], [e[1], g[1]], alpha=a, zorder=7, gid=f"arm-prismatic-{k}", **PRISMATIC_STYLE)
        ax.plot(
            [e[0]],
            [e[1]],
            marker="o",
            markersize=5.5,
            markerfacecolor="white",
            markeredgecolor="0.15",
            alpha=a,
            linestyle="none",
            zorder=8,
        )
        ax.plot([g[0]], [g[1]], marker="o", markersize=3.5, color="darkcyan", alpha=a, linestyle="none", zorder=8)
        if times:
            ax.annotate(
                f"t = {t[k]:.3g}",
                g,
                xytext=(4, 4),
                textcoords="offset points",
                fontsize=6.5,
                alpha=a,
                zorder=9,
                color="0.1",
            )
    if legend:
        handles = _arm_legend_handles(arm, cfg) + legend_handles(out, cfg, [index])
        ax.legend(handles=handles, loc="upper right", fontsize="x-small", framealpha=0.9)
    return ax


def plot_joints(out, index=0, axes=None, *, arm=None, instants: int = 6):
    """The joint coordinates of the arm against time: `r(t)` and `psi(t)` panels.

    Read from `out.joints` and `out.times` up to the end of each episode. With `arm`,
    the prismatic joint's limits `0` and `r_max` are drawn dashed; with `instants`,
    the poses that `plot_arm` draws are marked on the first rollout's curves.

    Args:
        out: the arm's `RolloutOutput`, or a mapping `label -> RolloutOutput`.
        index: an episode index or a list of them.
        axes: two axes `(ax_r, ax_psi)`; a new figure is made if None.
        arm: the `RPArm`, for its joint limits.
        instants: as for `plot_arm` (0: no marks).

    Returns:
        The two axes.
    """
    ax_r, ax_p = axes = stacked_pair(axes)
    indices = episode_indices(index)
    for i, o, b, n, t, lab, style in episode_curves(out, indices, "arm"):
        joints = _require_joints(o, "plot_joints")
        ax_r.plot(t, joints[b, :n, 0], linewidth=1.5, label=lab, **style)
        ax_p.plot(t, joints[b, :n, 1], linewidth=1.5, label=lab, **style)
        if len(indices) > 1:  # which curve is which workspace
            for ax, c in ((ax_r, 0), (ax_p, 1)):
                ax.annotate(
                    f"{b}",
                    (t[-1], joints[b, n - 1, c]),
                    xytext=(3, 0),
                    textcoords="offset points",
                    fontsize=7,
                    color=style["color"],
                    va="center",
                )
        if i == 0 and instants and len(indices) == 1:
            ks = arm_instants(o, b, instants)
            for a, k in zip(_alphas(len(ks)), ks):
                for ax, c in ((ax_r, 0), (ax_p, 1)):
                    ax.plot(
                        [t[k]],
                        [joints[b, k, c]],
                        marker="o",
                        markersize=5,
                        color="darkcyan",
                        alpha=a,
                        markeredgecolor="0.15",
                        linestyle="none",
                        zorder=5,
                    )
    if arm is not None:
        # The stroke's limits, dashed; r_max only where it does not flatten the curves to nothing.
        r_max = float(arm.r_max)
        top = max((float(np.nanmax(_require_joints(o)[indices, :, 0])) for o in as_dict(out).values()), default=0.0)
        shown = r_max <= 2.0 * max(top, 1e-9)
        label = "joint limits $0, r_{max}$" if shown else f"joint limit 0 ($r_{{max}}$ = {r_max:g} off scale)"
        ax_r.axhline(0.0, color="tab:brown", linestyle="--", linewidth=1.0, label=label)
        if shown:
            ax_r.axhline(r_max, color="tab:brown", linestyle="--", linewidth=1.0)
    ax_r.set_ylabel("prismatic length $r$ (length units)")
    ax_p.set_ylabel(r"joint angle $\psi$ (rad)")
    ax_p.set_xlabel("time $t$ (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="x-small", loc="best")
    return ax_r, ax_p


def arm_figure(
    ws: Workspace, out, arm, cfg: SimConfig, *, index: int = 0, instants: int = 6, title: str = ""
) -> Figure:
    """One arm episode: the Fig. 9-style panel (`plot_arm`) on the left, `r(t)` and `psi(t)` on the right."""
    fig, ax_arm, (ax_r, ax_p) = panel_and_pair((12.0, 6.8), 1.5)
    plot_arm(ws, out, arm, cfg, index, instants, ax_arm, legend=False)
    plot_joints(out, index, (ax_r, ax_p), arm=arm, instants=instants)
    handles = _arm_legend_handles(arm, cfg) + legend_handles(out, cfg, [index])
    fig.legend(handles=handles, loc="outside lower center", ncols=5, fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


def arm_grid_figure(
    ws: Workspace, out, arm, cfg: SimConfig, *, indices=None, instants: int = 4, title: str = ""
) -> Figure:
    """Several arm episodes: one `plot_arm` panel each, then `r(t)` and `psi(t)` of all of them."""
    indices = list(range(ws.batch_size)) if indices is None else list(indices)
    fig, panels, (ax_r, ax_p) = panel_grid(len(indices), (4.2, 3.6), (2.8, 3.0))
    for ax, b in zip(panels, indices):
        plot_arm(ws, out, arm, cfg, b, instants, ax, legend=False, times=False)
        ax.set_title(f"workspace {b}", fontsize="small")
    plot_joints(out, indices, (ax_r, ax_p), arm=arm, instants=0)
    ax_r.set_xlabel("time $t$ (s)")
    handles = _arm_legend_handles(arm, cfg) + legend_handles(out, cfg, indices)
    fig.legend(handles=handles, loc="outside right upper", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig
