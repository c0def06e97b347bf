"""`jaxnav teach`: teacher demonstrations (ANN1/ANN2 training data) in random workspaces."""

from __future__ import annotations

import math
import time

import jax

from jaxnav._checks import check_memory
from jaxnav._errors import JaxnavError
from jaxnav.cli import _options as opt
from jaxnav.cli._common import check_horizon_bound, holds_outputs, info, open_result_file

# Bytes that teach holds per workspace and recorded instant while it labels a chunk: the
# rollout's position and turn angle, the eight label and feature columns, the
# selection of the steps before the end and its copies (float32 throughout).
TEACH_BYTES_PER_INSTANT = 16 * 4


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "teach",
        help="record teacher demonstrations (ANN1/ANN2 training data) in random workspaces",
        description="Rolls the rule-based teacher out in random workspaces and saves, for every step, "
        "the inputs (R, phi, theta), (R, sin delta, cos delta) and the labels direction in {-1,0,1} and "
        "|eps|/eps_max. --n-workspaces 10 mirrors the paper's ten recorded data sets.",
    )
    p.add_argument(
        "--n-workspaces", type=opt.int_at_least(1), default=10, help="random workspaces (default 10, the paper)"
    )
    p.add_argument("--seed", type=opt.seed, default=0, help="random seed (default 0)")
    p.add_argument("--out", required=True, help="dataset file (.npz)")
    p.add_argument(
        "--no-turn-share",
        type=opt.share,
        default=0.5,
        help="keep every turning sample and this share of no-turn samples (default 0.5)",
    )
    p.add_argument("--keep-all", action="store_true", help="no class balancing: keep every sample")
    p.add_argument("--stride", type=opt.int_at_least(1), default=1, help="record every N-th step (default 1)")
    opt.add_horizon_options(p, steps_help="fixed horizon in steps (overrides --horizon-factor)", factor=1.5)
    p.add_argument(
        "--chunk", type=opt.int_at_least(1), default=None, help="workspaces per compiled call (default <= 512)"
    )
    p.add_argument(
        "--eps-max",
        type=opt.eps_max,
        default=math.pi / 2,
        metavar="E",
        help="teacher's largest turn, radians, in [0, pi/2] (default pi/2)",
    )
    opt.add_sim_options(p, horizon=False)
    opt.add_workspace_options(p.add_argument_group("sampled workspaces"), ("n_obstacles",))
    opt.add_quiet_option(p, "no information on stderr")
    p.set_defaults(func=run)


@holds_outputs
def run(args) -> int:
    """The `teach` handler."""
    from jaxnav.learn._data import label_stats, save_dataset, teacher_demonstrations
    from jaxnav.sim._controllers import TeacherController

    cfg = opt.sim_config(args)
    if args.steps is not None:
        if args.steps % args.stride:
            raise JaxnavError(f"--steps: {args.steps} is not a multiple of --stride {args.stride}")
        cfg = cfg.replace(steps=args.steps)
    wcfg = opt.workspace_config(args)
    steps = check_horizon_bound(
        wcfg,
        cfg,
        steps=args.steps,
        horizon_factor=args.horizon_factor,
        multiple=args.stride,
    )
    chunk = min(512, args.n_workspaces) if args.chunk is None else args.chunk
    check_memory(
        chunk * (steps // args.stride + 1) * TEACH_BYTES_PER_INSTANT,
        f"teach: {chunk:,} workspaces per call x {steps:,} steps recorded every {args.stride}",
        hint="take a smaller --chunk, a larger --stride or fewer --steps",
    )
    open_result_file(args, args.out, "--out")
    t0 = time.perf_counter()
    ds = teacher_demonstrations(
        jax.random.key(args.seed),
        args.n_workspaces,
        ws_config=wcfg,
        cfg=cfg,
        horizon_factor=None if args.steps is not None else args.horizon_factor,
        stride=args.stride,
        no_turn_share=None if args.keep_all else args.no_turn_share,
        teacher=TeacherController(eps_max=args.eps_max),
        chunk=args.chunk,
    )
    stats = label_stats(ds)
    lo, hi = wcfg.n_obstacles
    meta = dict(
        source="teacher",
        n_workspaces=args.n_workspaces,
        seed=args.seed,
        no_turn_share=None if args.keep_all else args.no_turn_share,
        stride=args.stride,
        horizon_factor=args.horizon_factor,
        eps_max=args.eps_max,
        d_max=args.d_max,
        dt=args.dt,
        v0=args.v0,
        robot_radius=args.robot_radius,
        target_radius=args.target_radius,
        obstacles=lo if lo == hi else [lo, hi],  # a fixed count is one integer
        walls=bool(args.walls),
    )
    save_dataset(args.out, ds, meta)
    info(
        args.quiet,
        f"{stats['n']:,} samples from {args.n_workspaces} workspaces in {time.perf_counter() - t0:.1f} s "
        f"(left {stats['left']:,}, none {stats['none']:,}, right {stats['right']:,}) -> {args.out}",
    )
    return 0
