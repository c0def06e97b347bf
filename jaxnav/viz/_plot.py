"""Figures in the style of the paper's Fig. 7: trajectories, speed and Lyapunov function.

Every function draws on axes it is given (or makes a new figure) and returns the
matplotlib Figure or Axes; nothing here calls `plt.show()`. Save figures with
`jaxnav.runs._io.save_figure` (atomic). Matplotlib falls back to the Agg backend when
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

The arm's figure (`plot_arm`, `plot_joints`, `arm_figure`; the paper's Fig. 8-9)
draws the RP arm of eq. (4) on its workspace. The three Fig. 9 scenarios, `FIG9`,
use the paper's arm anchored at the corner origin, `base = (0, 0)`, `r1 = 5`,
`r_max = 30` (the default `RPArm()`); the paper gives neither obstacles nor
positions, so these are ours. In each the straight gripper path collides (with the
singularity disk in fig9a, with real obstacles in fig9b and fig9c) and the target
lies in the arm's reach, `5 < |target| < 35` (`tests/test_plot_arm.py` checks
that the teacher reaches it and a non-turning controller collides):

=========  =============  ============  ==========================================
scenario   start          target        obstacles (x, y, radius)
=========  =============  ============  ==========================================
fig9a      (6, 0.6)       (0.8, 6.2)    (11, 4, 1.6), (13, 12, 2.2),
                                        (6, 17, 1.8), (21, 19, 2.0)
fig9b      (27, 3)        (4, 20)       (16, 11, 2.5), (9.5, 16, 1.6),
                                        (22, 6.5, 1.4), (11, 6, 1.8),
                                        (20, 18, 2.0), (25, 13, 1.5)
fig9c      (3, 22)        (26, 8)       (9.5, 18.5, 1.8), (15, 14.8, 2.4),
                                        (21, 11.2, 1.5), (24, 18.5, 2.0),
                                        (13, 6, 2.0), (6, 11, 1.4)
=========  =============  ============  ==========================================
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

from jaxnav.sim._config import SimConfig  # noqa: E402
from jaxnav.sim._status import Status  # noqa: E402
from jaxnav.sim._workspace import Workspace, make_workspaces, validate_arm  # noqa: E402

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


def _scenario_workspace(names, cfg: SimConfig, table: Mapping | None = None) -> Workspace:
    """The scenarios `names` of `table` (default `FIG7`) as one validated batch, obstacles padded with a mask."""
    table = FIG7 if table is None else table
    k = max(len(table[n]["obstacles"]) for n in names)
    centers, radii, mask = np.zeros((len(names), k, 2)), np.ones((len(names), k)), np.zeros((len(names), k), bool)
    for i, n in enumerate(names):
        obs = np.asarray(table[n]["obstacles"], float).reshape(-1, 3)
        centers[i, : len(obs)], radii[i, : len(obs)], mask[i, : len(obs)] = obs[:, :2], obs[:, 2], True
    return make_workspaces(
        [table[n]["start"] for n in names],
        [table[n]["target"] for n in names],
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


FIG9_ARM = dict(r1=5.0, r_max=30.0, base=(0.0, 0.0))
"""The arm of the Fig. 9 scenarios: anchored at the workspace's corner origin, as in the paper."""

FIG9: dict[str, dict] = {
    "fig9a": dict(
        start=(6.0, 0.6),
        target=(0.8, 6.2),
        obstacles=((11.0, 4.0, 1.6), (13.0, 12.0, 2.2), (6.0, 17.0, 1.8), (21.0, 19.0, 2.0)),
        caption="(a) around the singularity disk: $(x(0), y(0)) = (6, 0.6)$; $(p_1, p_2) = (0.8, 6.2)$",
    ),
    "fig9b": dict(
        start=(27.0, 3.0),
        target=(4.0, 20.0),
        obstacles=(
            (16.0, 11.0, 2.5),
            (9.5, 16.0, 1.6),
            (22.0, 6.5, 1.4),
            (11.0, 6.0, 1.8),
            (20.0, 18.0, 2.0),
            (25.0, 13.0, 1.5),
        ),
        caption="(b) $(x(0), y(0)) = (27, 3)$; $(p_1, p_2) = (4, 20)$",
    ),
    "fig9c": dict(
        start=(3.0, 22.0),
        target=(26.0, 8.0),
        obstacles=(
            (9.5, 18.5, 1.8),
            (15.0, 14.8, 2.4),
            (21.0, 11.2, 1.5),
            (24.0, 18.5, 2.0),
            (13.0, 6.0, 2.0),
            (6.0, 11.0, 1.4),
        ),
        caption="(c) $(x(0), y(0)) = (3, 22)$; $(p_1, p_2) = (26, 8)$",
    ),
}
"""The Fig. 9 arm scenarios: gripper start, target, obstacles `(x, y, r)` and a caption (30 x 25 workspace)."""


def fig9_arm():
    """The `RPArm` of the Fig. 9 scenarios (`FIG9_ARM`)."""
    from jaxnav.sim._robots import RPArm

    return RPArm(**FIG9_ARM)


def _check_fig9(ws: Workspace, cfg: SimConfig) -> Workspace:
    a = FIG9_ARM
    validate_arm(ws, r1=a["r1"], r_max=a["r_max"], base=a["base"], robot_radius=float(cfg.robot_radius))
    return ws


def fig9_scenarios(cfg: SimConfig | None = None) -> dict[str, Scenario]:
    """The three Fig. 9 arm scenarios as validated single workspaces, keyed `fig9a`, `fig9b`, `fig9c`.

    Each is checked against the arm `fig9_arm()` too (start and target in its reach,
    start clear of the singularity disk). Run them with `robot=fig9_arm()`.
    """
    cfg = cfg or SimConfig()
    return {
        name: Scenario(
            name,
            _check_fig9(_scenario_workspace([name], cfg, FIG9), cfg),
            s["start"],
            s["target"],
            s["obstacles"],
            s["caption"],
        )
        for name, s in FIG9.items()
    }


def fig9_workspaces(cfg: SimConfig | None = None) -> Workspace:
    """All Fig. 9 scenarios as one batch (`B = 3`, in the order of `FIG9`), for one arm rollout."""
    cfg = cfg or SimConfig()
    return _check_fig9(_scenario_workspace(list(FIG9), cfg, FIG9), cfg)


SCENARIOS = {**FIG7, **FIG9}
"""Every named scenario: the point-mass ones of Fig. 7 and the arm ones of Fig. 9."""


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
        ws: the workspace batch the rollouts ran on, as for `plot_trajectories`.
        out: a `RolloutOutput` or a mapping `label -> RolloutOutput`, as for `plot_trajectories`.
        cfg: the `SimConfig` of the rollouts, as for `plot_trajectories`.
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


# --------------------------------------------------------------------------- the RP arm (Fig. 8-9)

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
    n = _valid_steps(out, index)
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
        from jaxnav._errors import JaxnavError

        raise JaxnavError(f"{who}: the rollout has no joints; run it with robot=jaxnav.RPArm(...)")
    return np.asarray(out.joints)


def _arm_legend_handles(arm, cfg: SimConfig) -> list:
    from matplotlib.patches import Patch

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
        _, ax = plt.subplots(figsize=(7.0, 5.8), layout="constrained")
    outs = _as_dict(out)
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
    if axes is None:
        _, axes = plt.subplots(2, 1, figsize=(5.0, 5.4), sharex=True, layout="constrained")
    ax_r, ax_p = axes
    indices = [index] if np.ndim(index) == 0 else list(index)
    for i, (label, o) in enumerate(_as_dict(out).items()):
        joints = _require_joints(o, "plot_joints")
        style = controller_style(i)
        for j, b in enumerate(indices):
            n = _valid_steps(o, b)
            t = np.asarray(o.times)[:n]
            lab = (label or "arm") if j == 0 else None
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
        top = max((float(np.nanmax(_require_joints(o)[indices, :, 0])) for o in _as_dict(out).values()), default=0.0)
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
    fig = plt.figure(figsize=(12.0, 6.8), layout="constrained")
    gs = fig.add_gridspec(2, 2, width_ratios=(1.5, 1.0))
    ax_arm = fig.add_subplot(gs[:, 0])
    ax_r = fig.add_subplot(gs[0, 1])
    ax_p = fig.add_subplot(gs[1, 1], sharex=ax_r)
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
    cols = int(np.ceil(np.sqrt(len(indices))))
    rows = -(-len(indices) // cols)
    fig = plt.figure(figsize=(4.2 * cols + 2.8, 3.6 * rows + 3.0), layout="constrained")
    gs = fig.add_gridspec(rows + 1, 2 * cols, height_ratios=(1.0,) * rows + (0.85,))
    for k, b in enumerate(indices):
        r, c = divmod(k, cols)
        ax = fig.add_subplot(gs[r, 2 * c : 2 * c + 2])
        plot_arm(ws, out, arm, cfg, b, instants, ax, legend=False, times=False)
        ax.set_title(f"workspace {b}", fontsize="small")
    ax_r = fig.add_subplot(gs[rows, :cols])
    ax_p = fig.add_subplot(gs[rows, cols:])
    plot_joints(out, indices, (ax_r, ax_p), arm=arm, instants=0)
    ax_r.set_xlabel("time $t$ (s)")
    handles = _arm_legend_handles(arm, cfg) + legend_handles(out, cfg, indices)
    fig.legend(handles=handles, loc="outside right upper", fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


# --------------------------------------------------------------------------- where the rules stall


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
    runs = _as_dict(out)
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
    pts = [np.asarray(o.positions)[index, : _valid_steps(o, index)] for o in runs.values()]
    for i, (label, o) in enumerate(runs.items()):
        for ax in (ax_ws, zoom):
            plot_path(ax, o, index, label=label, **controller_style(i))
        n = _valid_steps(o, index)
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
