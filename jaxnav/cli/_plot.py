"""`jaxnav plot`: Fig. 7-style trajectories, speed and Lyapunov function to an image; with
`--robot arm`, the Fig. 9-style arm figure (links, r(t), psi(t))."""

from __future__ import annotations

import argparse

import numpy as np

from jaxnav import viz as plot
from jaxnav._errors import JaxnavError
from jaxnav.cli import _options as opt
from jaxnav.cli._common import (
    check_horizon_bound,
    check_params,
    check_trajectory_memory,
    choose_steps,
    holds_outputs,
    info,
    make_controller,
    make_out_dir,
    make_robot,
    open_result_file,
    sample,
)
from jaxnav.paper import _scenarios as scenarios
from jaxnav.runs import _io as io
from jaxnav.sim._config import SimConfig
from jaxnav.sim._integrate import rollout
from jaxnav.sim._robots import RPArm
from jaxnav.sim._status import Status
from jaxnav.sim._workspace import WorkspaceConfig

PLOT_SUFFIXES = (".png", ".pdf", ".svg")
MAX_PANELS = 16
PLOT_N = 4


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "plot",
        help="Fig. 7-style trajectories, v(t) and L(t) = v^2/2; Fig. 9-style arm figures",
        description="Draws the paths of one or more controllers on one of the paper's scenarios\n"
        "(--scenario) or on sampled workspaces (--seed, --n, --obstacles).\n\n"
        "Point mass (Fig. 7): the paths, with the speed v(t) and the Lyapunov function\n"
        "L(t) = v^2/2 computed from the saved positions.\n"
        "RP arm (--robot arm; the Fig. 9 scenarios imply it): the gripper paths, the arm's\n"
        "singularity disk (hatched) and its two links drawn at --instants poses along the path\n"
        "(fading from the start), with the joint coordinates r(t) and psi(t). The Fig. 9 scenarios\n"
        "are made for the default arm (base 0,0, --r1 5, --r-max 30).",
        epilog="examples:\n  jaxnav plot --scenario fig7a --controller teacher,apf --out fig7a.png\n"
        "  jaxnav plot --seed 3 --n 4 --obstacles 6:8 --out sampled.png\n"
        "  jaxnav plot --scenario fig9b --out fig9b.png\n"
        "  jaxnav plot --robot arm --seed 2 --n 4 --obstacles 4:6 --out arm.png",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--scenario",
        choices=sorted(scenarios.FIG7) + sorted(scenarios.FIG9),
        default=None,
        help="one of the paper's Fig. 7 (point mass) or Fig. 9 (arm) scenarios",
    )
    opt.add_controller_options(p, several=True)
    opt.add_sampling_options(p, seed_default=None, n_default=None, n_help=f" (default {PLOT_N} with --seed)")
    opt.add_sim_options(p)
    opt.add_robot_options(
        p, default=None, robot_help="point mass or RP arm (default: arm for the fig9 scenarios, else point)"
    )
    p.add_argument(
        "--save-every",
        type=opt.int_at_least(1),
        default=1,
        metavar="K",
        help="keep the position every K steps (default 1)",
    )
    p.add_argument(
        "--instants",
        type=opt.int_at_least(1),
        default=None,
        metavar="K",
        help="arm: poses drawn along each path (default 6, 4 per panel for several workspaces)",
    )
    p.add_argument("--title", default=None, help="figure title (default: describes the run)")
    opt.add_out_option(p, "image file (.png, .pdf or .svg)", metavar="FILE")
    opt.add_quiet_option(p, "no information on stderr")
    p.set_defaults(func=run)


def robot_kind(scenario: str | None, robot: str | None) -> str:
    """`--robot` for plot: a Fig. 9 scenario means the arm, and refuses the point mass."""
    fig9 = scenario in scenarios.FIG9
    if robot is None:
        return "arm" if fig9 else "point"
    if fig9 and robot != "arm":
        raise JaxnavError(f"--scenario {scenario}: a Fig. 9 scenario is for the arm (--robot arm)")
    return robot


def sampled_count(scenario: str | None, seed: int | None, n: int | None, n_obstacles) -> int | None:
    """Checks `--scenario` against `--seed`, `--n` and `--obstacles`; the panel count for `--seed`."""
    if (scenario is None) == (seed is None):
        raise JaxnavError("plot: give either --scenario NAME or --seed S (with --n and --obstacles)")
    if scenario is not None:
        if n is not None or n_obstacles is not None:
            raise JaxnavError("plot: --n and --obstacles go with --seed, not with --scenario")
        return None
    n = PLOT_N if n is None else n
    if n > MAX_PANELS:
        raise JaxnavError(f"--n: plot draws at most {MAX_PANELS} workspaces, got {n}")
    return n


def _workspaces(scenario, n, seed, wcfg: WorkspaceConfig, cfg: SimConfig, robot):
    """The workspaces to draw and a default title, from `scenario` or from `n` and `seed`."""
    if scenario is not None:
        if scenario in scenarios.FIG9:
            s = scenarios.fig9_scenarios(cfg)[scenario]
            return s.workspace, f"Fig. 9{s.caption}"
        s = scenarios.fig7_scenarios(cfg)[scenario]
        return s.workspace, f"Fig. 7{s.caption}"
    ws = sample(n, robot, wcfg, seed=seed)
    lo, hi = wcfg.n_obstacles
    arm = f", RP arm r1 = {robot.r1:g}, r_max = {robot.r_max:g}" if isinstance(robot, RPArm) else ""
    return ws, f"{n} sampled workspace{'s' * (n > 1)}, seed {seed}, {lo}:{hi} obstacles{arm}"


@holds_outputs
def run(args) -> int:
    """The `plot` handler."""
    out = args.out
    if out.suffix.lower() not in PLOT_SUFFIXES:
        raise JaxnavError(f"--out: the image must end in {', '.join(PLOT_SUFFIXES)}, got {out.name!r}")
    kind = robot_kind(args.scenario, args.robot)
    check_params(args.params, args.controller)
    if args.instants is not None and kind != "arm":
        raise JaxnavError("--instants: goes with the arm (--robot arm)")
    robot = make_robot(kind, r1=args.r1, r_max=args.r_max, base=args.base)
    arm = isinstance(robot, RPArm)
    cfg = opt.sim_config(args, steps=args.steps or args.save_every, save_every=args.save_every)
    n = sampled_count(args.scenario, args.seed, args.n, args.n_obstacles)
    wcfg = None
    if args.scenario is None:
        wcfg = opt.workspace_config(
            args, n_obstacles=args.n_obstacles or opt.field_default(WorkspaceConfig, "n_obstacles")
        )
        check_horizon_bound(
            wcfg,
            cfg,
            steps=args.steps,
            horizon_factor=args.horizon_factor,
        )
    if args.steps is not None:
        check_trajectory_memory(1 if n is None else n, cfg, arm, controllers=len(args.controller))
    controllers = {name: make_controller(name, eps_max=args.eps_max, params=args.params) for name in args.controller}
    open_result_file(args, out, "--out")
    ws, title = _workspaces(args.scenario, n, args.seed, wcfg, cfg, robot)
    robot.validate(ws, cfg)  # an arm that cannot reach the scenario fails here, before any message or work
    cfg = choose_steps(ws, cfg, steps=args.steps, horizon_factor=args.horizon_factor, quiet=args.quiet)
    check_trajectory_memory(ws.batch_size, cfg, arm, controllers=len(controllers))
    outputs = {name: rollout(ws, ctl, cfg, robot) for name, ctl in controllers.items()}
    for name, result in outputs.items():
        counts = np.bincount(np.asarray(result.status), minlength=len(Status))
        summary = ", ".join(f"{s.name.lower()} {counts[s]}" for s in Status if counts[s])
        info(args.quiet, f"{name}: {summary}")
    title = args.title if args.title is not None else title
    if arm:
        if ws.batch_size == 1:
            fig = plot.arm_figure(ws, outputs, robot, cfg, instants=args.instants or 6, title=title)
        else:
            fig = plot.arm_grid_figure(ws, outputs, robot, cfg, instants=args.instants or 4, title=title)
    elif ws.batch_size == 1:
        fig = plot.scenario_figure(ws, outputs, cfg, title=title)
    else:
        fig = plot.grid_figure(ws, outputs, cfg, title=title)
    make_out_dir(out.parent)
    io.save_figure(fig, out)
    info(args.quiet, f"wrote {out}")
    return 0
