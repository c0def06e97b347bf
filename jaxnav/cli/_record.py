"""`jaxnav record`: steer the robot with a slider and record the demonstrations (the paper's Fig. 6)."""

from __future__ import annotations

import math
import sys

import jax

from jaxnav._errors import JaxnavError
from jaxnav.cli import _options as opt
from jaxnav.cli._common import holds_outputs, open_result_file


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "record",
        help="steer the robot with a slider and record the demonstrations (the paper's Fig. 6)",
        description="Opens an interactive window: a timer moves the robot at low speed and the slider sets the "
        "turn eps (slider right = turn right = eps < 0). Samples are saved in the `jaxnav teach` format.",
    )
    p.add_argument("--out", required=True, help="dataset file (.npz)")
    p.add_argument("--n-workspaces", type=opt.int_at_least(1), default=10, help="workspaces to drive (default 10)")
    p.add_argument("--seed", type=opt.seed, default=0, help="random seed (default 0)")
    p.add_argument("--eps-max", type=opt.positive, default=math.pi / 2, help="slider's full deflection, rad")
    p.add_argument("--step-dt", type=opt.positive, default=None, help="simulated s per tick (default dt/2)")
    p.add_argument("--interval-ms", type=opt.int_at_least(1), default=50, help="ms between ticks (default 50)")
    p.add_argument("--keep-failed", action="store_true", help="also keep episodes that failed")
    opt.add_sim_options(p, horizon=False)
    opt.add_workspace_options(p.add_argument_group("sampled workspaces"), ("n_obstacles",))
    p.set_defaults(func=run)


@holds_outputs
def run(args) -> int:
    """The `record` handler."""
    import matplotlib

    from jaxnav.learn._record import NONINTERACTIVE_BACKENDS, SliderRecorder
    from jaxnav.sim._workspace import sample_workspaces

    open_result_file(args, args.out, "--out")
    backend = matplotlib.get_backend().lower()
    if backend in NONINTERACTIVE_BACKENDS:
        raise JaxnavError(
            f"record: needs an interactive matplotlib backend and a display, got {backend!r} "
            "(set MPLBACKEND, e.g. TkAgg or QtAgg)"
        )
    cfg = opt.sim_config(args)
    ws = sample_workspaces(jax.random.key(args.seed), args.n_workspaces, opt.workspace_config(args))
    rec = SliderRecorder(
        ws,
        cfg,
        out=args.out,
        eps_max=args.eps_max,
        dt=args.step_dt,
        interval_ms=args.interval_ms,
        keep_failed=args.keep_failed,
    )
    rec.show()
    ds = rec.dataset()
    print(f"jaxnav: recorded {ds.n:,} samples ({rec.summary_text()}) -> {args.out}", file=sys.stderr)
    return 0
