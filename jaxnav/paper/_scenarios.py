"""Hand-built worlds that show where the paper's rules fail, kept as data.

`STALL` is one 30 x 25 workspace with a single disk just beyond the target, on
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

from jaxnav.sim._config import SimConfig, horizon_steps
from jaxnav.sim._workspace import Workspace, make_workspaces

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
