"""The paper's scenarios and hand-built worlds, kept as data, and the validated workspaces built
from them. `jaxnav.viz` draws them; it takes the workspaces as arguments and holds none.

The two Fig. 7 scenarios are `FIG7` (`fig7_scenarios()` turns them into workspaces).
Start and target are the paper's; the paper does not give its obstacles, so these are
ours, placed so that the straight segment from start to target runs into at least one
of them (`tests/test_plot.py` checks this, and that the teacher still gets through):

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

The three Fig. 9 scenarios, `FIG9`, use the paper's arm anchored at the corner origin,
`base = (0, 0)`, `r1 = 5`, `r_max = 30` (the default `RPArm()`); the paper gives neither
obstacles nor positions, so these are ours. In each the straight gripper path collides
(with the singularity disk in fig9a, with real obstacles in fig9b and fig9c) and the
target lies in the arm's reach, `5 < |target| < 35` (`tests/test_plot_arm.py` checks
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

Hand-built worlds that show where the paper's rules fail, kept as data.

`STALL` is a world where the paper's rules fail: one 30 x 25 workspace with a single disk just beyond the target, on
the straight line from the start:

=========  =============  ============  =====================  ====  ====  ====
scenario   start          target        obstacle (x, y, r)     rt    rT    v0
=========  =============  ============  =====================  ====  ====  ====
stall      (5, 12.5)      (20, 12.5)    (23, 12.5, 1.5)        0.2   0.5   4
=========  =============  ============  =====================  ====  ====  ====

Simulated for `horizon_steps(ws, cfg, factor=2)` RK4 steps of `SimConfig().dt`.
The paper's rules (`TeacherController()`) end in TIMEOUT about 0.70 from the
target centre: Rule 2 keeps turning the robot away from the disk beyond the
target, the turn tends to pi/2 and the approach rate `v cos(eps)` to zero, so
`L = v^2/2` stops falling while still above zero. The target-aware rules
(`TeacherController(target_aware=True)`) do not turn for an obstacle farther
than the target and reach it. Lengths are in workspace units, speeds in units
per second.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import numpy as np

from jaxnav.sim._config import SimConfig, horizon_steps
from jaxnav.sim._robots import ARM_BASE, ARM_R1, ARM_R_MAX, RPArm
from jaxnav.sim._workspace import Workspace, make_workspaces, validate_arm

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


FIG9_ARM = dict(r1=ARM_R1, r_max=ARM_R_MAX, base=ARM_BASE)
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


def fig9_arm() -> RPArm:
    """The `RPArm` of the Fig. 9 scenarios (`FIG9_ARM`)."""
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


STALL: dict = dict(
    start=(5.0, 12.5),
    target=(20.0, 12.5),
    obstacles=((23.0, 12.5, 1.5),),
    size=(30.0, 25.0),
    robot_radius=0.2,
    target_radius=0.5,
    v0=4.0,
    horizon_factor=2.0,
    caption="start (5, 12.5), target (20, 12.5) of radius 0.5, one disk (23, 12.5) of radius 1.5 beyond it",
)
"""The stall world: start, target, obstacles `(x, y, r)`, size `(W, H)`, `rt`, `rT`, `v0`, horizon factor."""


def stall_world(save_every: int = 10, base: SimConfig | None = None) -> tuple[Workspace, SimConfig]:
    """The `STALL` world as a validated batch of one and the `SimConfig` to simulate it with.

    Args:
        save_every: keep the position every this many steps (the horizon is rounded up to a multiple of it).
        base: the `SimConfig` whose `dt`, `d_max` and `walls` are used (default `SimConfig()`);
            `robot_radius`, `target_radius`, `v0`, `steps` and `save_every` come from `STALL`.

    Returns:
        `(ws, cfg)`: `ws` with `B = 1`, `K = 1`; `cfg.steps = horizon_steps(ws, cfg, STALL["horizon_factor"])`.
    """
    s = STALL
    cfg = (base or SimConfig()).replace(
        robot_radius=s["robot_radius"], target_radius=s["target_radius"], v0=s["v0"], save_every=save_every
    )
    obs = [o[:2] for o in s["obstacles"]]
    radii = [o[2] for o in s["obstacles"]]
    ws = make_workspaces(
        s["start"],
        s["target"],
        obs,
        radii,
        size=s["size"],
        robot_radius=s["robot_radius"],
        target_radius=s["target_radius"],
    )
    return ws, cfg.replace(steps=horizon_steps(ws, cfg, s["horizon_factor"]))
