"""`jaxnav sweep`: a grid of settings x controllers, compiled once per controller type and
resumable; writes DIR/sweep.csv, sweep.json and plots."""

from __future__ import annotations

import argparse
import dataclasses

import jax

from jaxnav._errors import JaxnavError
from jaxnav.cli import _options as opt
from jaxnav.cli._common import (
    EPISODE_BYTES,
    check_horizon_bound,
    check_params,
    check_sampling_memory,
    holds_outputs,
    info,
    make_controller,
    make_robot,
    num,
    open_results,
    pct,
    warn_step_length,
)
from jaxnav.sim._config import SimConfig
from jaxnav.sim._robots import RPArm
from jaxnav.sim._workspace import WorkspaceConfig

SWEEP_AXES = (
    # (argument, grid key, flag, numeric): the grid's axes in the order they vary (the last fastest)
    ("obstacles", "n_obstacles", "--obstacles", True),
    ("radius_ranges", "radius_range", "--radius-ranges", False),
    ("v0", "v0", "--v0", True),
    ("d_max", "d_max", "--d-max", True),
    ("eps_max", "eps_max", "--eps-max", True),
    ("dt", "dt", "--dt", True),
)
_AXIS_NAMES = {name: key for arg, key, flag, numeric in SWEEP_AXES if numeric for name in (arg, key, flag[2:])}
_DT, _V0, _D_MAX = (opt.field_default(SimConfig, f) for f in opt.GRID_FIELDS)


def heatmap_axes(text: str) -> tuple[str, str]:
    """`X,Y`: two numeric sweep axes, named as flags or grid keys (d-max or d_max, obstacles, ...)."""
    parts = [t.strip() for t in text.split(",")]
    known = ", ".join(key for _, key, _, numeric in SWEEP_AXES if numeric)
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected X,Y (two of {known}), got {text!r}")
    keys = []
    for part in parts:
        if part not in _AXIS_NAMES:
            raise argparse.ArgumentTypeError(f"unknown axis {part!r} (choose from {known})")
        keys.append(_AXIS_NAMES[part])
    if keys[0] == keys[1]:
        raise argparse.ArgumentTypeError(f"the two axes must differ, got {text!r}")
    return keys[0], keys[1]


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep",
        help="evaluate a grid of settings x controllers (compiled once per controller type, resumable)",
        description="Evaluates every configuration of a grid on --n workspaces each and writes\n"
        "DIR/sweep.csv (one row per configuration: its values and every summary field),\n"
        "DIR/sweep.json, DIR/success_vs_obstacles.png (when --obstacles has several values) and\n"
        "DIR/heatmap_<controller>_<x>_<y>.png (success rate over two axes, --heatmap; by default\n"
        "the first two numeric axes with several values; other axes at their first value).\n\n"
        "Only the axis flags given are swept; each takes comma-separated values. Swept values are\n"
        "traced, obstacle counts padded and one horizon shared, so the sweep compiles once per\n"
        "controller type. Every configuration sees the same workspaces for the same obstacle\n"
        "settings (common random numbers). Finished configurations and chunks are kept in DIR:\n"
        "rerunning the same command skips them. Prints the compilation count and one line per\n"
        "configuration; progress per configuration and chunk goes to stderr.",
        epilog="example:\n  jaxnav sweep --controllers teacher,apf --v0 2,3 --d-max 1,2,3 --eps-max 1.0,1.5707 \\\n"
        "      --obstacles 2,4,8,16 --n 500 --seed 0 --out runs/sweep --heatmap d_max,v0",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--controllers",
        type=opt.controller_list,
        default=["teacher"],
        metavar="NAME[,NAME...]",
        help=f"controllers, from {', '.join(opt.CONTROLLERS)} (default teacher); a grid axis",
    )
    opt.add_params_option(p)
    g = p.add_argument_group(
        "grid axes besides --v0, --d-max and --dt (comma-separated values; only given flags are swept)"
    )
    n_obstacles, radius_range = (opt.field_default(WorkspaceConfig, f) for f in ("n_obstacles", "radius_range"))
    g.add_argument(
        "--obstacles",
        type=opt.list_of(opt.int_at_least(0), "integers >= 0"),
        default=None,
        metavar="K[,K...]",
        help=f"obstacle counts: every workspace of a configuration has exactly K (default {n_obstacles[0]}, not swept)",
    )
    g.add_argument(
        "--radius-ranges",
        type=opt.list_of(opt.float_range, "A:B ranges"),
        default=None,
        metavar="A:B[,A:B...]",
        help=f"obstacle radius ranges (default {opt.show(radius_range)}, not swept)",
    )
    g.add_argument(
        "--eps-max",
        type=opt.list_of(opt.eps_max, "angles in [0, pi/2]"),
        default=None,
        metavar="E[,E...]",
        help="the controllers' largest turn, radians, in [0, pi/2] (default theirs, not swept)",
    )
    opt.add_sim_options(p, grid=True)
    opt.add_robot_options(p)
    s = p.add_argument_group("episodes")
    s.add_argument(
        "--n", type=opt.int_at_least(1), default=500, metavar="N", help="episodes per configuration (default 500)"
    )
    s.add_argument("--seed", type=opt.seed, default=0, metavar="S", help="random seed, jax.random.key(S) (default 0)")
    opt.add_chunk_option(s, 4096)
    p.add_argument(
        "--heatmap",
        type=heatmap_axes,
        default=None,
        metavar="X,Y",
        help="the two axes of the heatmaps, e.g. d_max,v0 (default: the first two swept numeric axes)",
    )
    opt.add_out_option(p, "output directory (created; reruns resume)")
    opt.add_quiet_option(p)
    p.set_defaults(func=run)


def _value(v) -> str:
    if isinstance(v, (list, tuple)):
        return ":".join(_value(x) for x in v)
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def sweep_table(rows: list, keys: list, *, arm: bool = False) -> str:
    """One line per configuration: its grid values, then success (with its 95 % interval),
    the other outcome rates (%), the median time ratio and the smallest clearance."""
    rates = ["collision", "out_of_bounds"] + (["joint_limit"] if arm else []) + ["timeout"]
    head = list(keys) + ["success % [95% CI]"] + [f"{r.replace('_', ' ')} %" for r in rates]
    head += ["time ratio", "min clear"]
    body = []
    for r in rows:
        lo, hi = r["success_ci95"]
        line = [_value(r[k]) for k in keys]
        line.append(f"{pct(r['success_rate'])} [{pct(lo)}, {pct(hi)}]")
        line += [pct(r[f"{name}_rate"]) for name in rates]
        line += [num(r["time_ratio_median"]), num(r["min_clearance_min"])]
        body.append(line)
    widths = [max(len(x) for x in col) for col in zip(head, *body)]
    fmt = "  ".join(f"{{:<{w}}}" if j < len(keys) else f"{{:>{w}}}" for j, w in enumerate(widths))
    return "\n".join(fmt.format(*line) for line in [head, *body])


def _heatmap(grid: dict, axes: tuple[str, str] | None) -> tuple[str, str] | None:
    """The heatmap axes: `axes` (each must be swept), else the first two numeric axes with several values."""
    if axes is not None:
        for key in axes:
            if key not in grid:
                flag = next(f for _, k, f, _ in SWEEP_AXES if k == key)
                raise JaxnavError(f"--heatmap: {key} is not swept (give {flag} with several values)")
        return axes
    several = [key for _, key, _, numeric in SWEEP_AXES if numeric and key in grid and len(grid[key]) > 1]
    return tuple(several[:2]) if len(several) >= 2 else None


@holds_outputs
def run(args) -> int:
    """The `sweep` handler."""
    from jaxnav.runs._sweep import check_grid, sweep
    from jaxnav.viz import plot_heatmap, plot_success_vs

    check_params(args.params, args.controllers)
    out_dir = args.out
    robot = make_robot(args.robot, r1=args.r1, r_max=args.r_max, base=args.base)
    # --dt, --v0 and --d-max are grid axes here: the base config keeps SimConfig's defaults.
    base = opt.sim_config(args, dt=_DT, v0=_V0, d_max=_D_MAX, steps=args.steps or 1, save_every=0)
    wbase = opt.workspace_config(args, check=False)
    grid = {"controller": list(args.controllers)}
    for arg, key, _, _ in SWEEP_AXES:
        if getattr(args, arg) is not None:
            grid[key] = list(getattr(args, arg))
    # every obstacle setting must be drawable, before any work
    check_grid(grid, wbase, names={"n_obstacles": "--obstacles", "radius_range": "--radius-ranges"})
    axes = _heatmap(grid, args.heatmap)
    # Controllers without --eps-max (a grid axis here): their own defaults.
    controllers = {name: make_controller(name, params=args.params) for name in args.controllers}
    # One horizon serves the whole grid: that of the smallest dt and v0 (the sweep rounds it to 64).
    check_horizon_bound(
        wbase,
        base.replace(dt=min(grid.get("dt", [_DT])), v0=min(grid.get("v0", [_V0]))),
        steps=args.steps,
        horizon_factor=args.horizon_factor,
        multiple=64,
        warn=False,
    )
    # The longest step of the grid (largest dt and v0) against its smallest obstacles.
    smallest = min((r[0] for r in grid.get("radius_range", [wbase.radius_range])), default=wbase.radius_range[0])
    warn_step_length(
        dataclasses.replace(wbase, radius_range=(smallest, wbase.radius_range[1])),
        base.replace(dt=max(grid.get("dt", [_DT])), v0=max(grid.get("v0", [_V0]))),
    )
    settings = len(grid.get("n_obstacles", [None])) * len(grid.get("radius_range", [None]))
    k = max(grid.get("n_obstacles", [wbase.n_obstacles[1]]))
    check_sampling_memory(
        settings * args.n, k, f"--n {args.n:,} workspaces for each of {settings} obstacle setting(s)", EPISODE_BYTES
    )
    results = open_results(args, out_dir)
    result = sweep(
        grid,
        controllers,
        n=args.n,
        key=jax.random.key(args.seed),
        cfg=base,
        ws_config=wbase,
        robot=robot,
        steps=args.steps,
        horizon_factor=args.horizon_factor,
        chunk_size=args.chunk_size,
        out_dir=results,
        progress=not args.quiet,
    )
    if len(grid.get("n_obstacles", [])) > 1:
        plot_success_vs(result.rows, "n_obstacles", path=results.stage / "success_vs_obstacles.png")
    if axes is not None:
        for name in args.controllers:
            plot_heatmap(
                result.rows, axes[0], axes[1], name, path=results.stage / f"heatmap_{name}_{axes[0]}_{axes[1]}.png"
            )
    else:
        info(args.quiet, "no heatmap: fewer than two numeric axes have several values (see --heatmap)")
    written = results.publish()
    types = len({type(c) for c in controllers.values()})
    print(
        f"sweep: {len(result.rows)} configurations x {args.n:,} episodes, {result.steps:,} RK4 steps, "
        f"{result.compilations} compilation{'s' * (result.compilations != 1)} "
        f"({types} controller type{'s' * (types != 1)}), {result.seconds:.1f} s"
    )
    print(sweep_table(result.rows, list(grid), arm=isinstance(robot, RPArm)))
    info(args.quiet, "wrote " + ", ".join(str(p) for p in written))
    return 0
