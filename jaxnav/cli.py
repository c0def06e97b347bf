"""The `jaxnav` command line (also `python -m jaxnav`).

Commands:
    jaxnav evaluate   Monte Carlo evaluation of a controller on sampled workspaces;
                      writes DIR/summary.json and DIR/episodes.npz, prints a table.
    jaxnav plot       Fig. 7-style trajectories, speed and Lyapunov function to an image.

Bad arguments, and any `JaxnavError` from the library, print one line
`jaxnav: error: <message>` on stderr and exit with status 2, no traceback.

Adding a command: write `_add_<name>(subparsers)` (which builds its parser and
calls `set_defaults(func=_cmd_<name>)`) and `_cmd_<name>(args) -> int`, and list
`_add_<name>` in `COMMANDS`. Shared option groups are the `_add_*_args`
helpers; controllers come from `make_controller`, robots from `make_robot`.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import platform
import sys
import time
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np

import jaxnav
from jaxnav import io, plot
from jaxnav.config import SimConfig, horizon_steps, obstacle_free_time
from jaxnav.controllers import APFController, TeacherController
from jaxnav.errors import JaxnavError
from jaxnav.evaluate import evaluate
from jaxnav.integrate import rollout
from jaxnav.robots import PointMass, RPArm
from jaxnav.workspace import WorkspaceConfig, sample_workspaces

PROG = "jaxnav"
CONTROLLERS = ("teacher", "apf")
ROBOTS = ("point", "arm")
_SIM = SimConfig()
_WS = WorkspaceConfig()


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line, `jaxnav: error: ...`, exit 2."""

    def error(self, message):
        _fail(message)


def _fail(message: str, code: int = 2):
    print(f"{PROG}: error: {' '.join(str(message).splitlines())}", file=sys.stderr)
    sys.exit(code)


def _info(args, message: str) -> None:
    if not getattr(args, "quiet", False):
        print(f"{PROG}: {message}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- argument types


def _int_at_least(lo: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"need an integer >= {lo}, got {text!r}") from None
        if value < lo:
            raise argparse.ArgumentTypeError(f"need an integer >= {lo}, got {value}")
        return value

    return parse


def _seed(text: str) -> int:
    """A seed in [0, 2^32): without x64, JAX keeps only the low 32 bits, so larger seeds would collide."""
    value = _int_at_least(0)(text)
    if value >= 2**32:
        raise argparse.ArgumentTypeError(f"need a seed below 2^32, got {value}")
    return value


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"need a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"need a finite number, got {text!r}")
    return value


def _positive(text: str) -> float:
    value = _float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value:g}")
    return value


def _non_negative(text: str) -> float:
    value = _float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value:g}")
    return value


def _eps_max(text: str) -> float:
    value = _float(text)
    if not 0 <= value <= math.pi / 2:
        raise argparse.ArgumentTypeError(f"need 0 <= eps_max <= pi/2 (Theorem 1's condition), got {value:g}")
    return value


def _int_range(text: str) -> tuple[int, int]:
    """`MIN:MAX` (or `N` for `N:N`), integers with 0 <= MIN <= MAX."""
    parts = text.split(":")
    try:
        lo, hi = (int(parts[0]), int(parts[-1])) if len(parts) in (1, 2) else (None, None)
    except ValueError:
        lo = hi = None
    if lo is None or not 0 <= lo <= hi:
        raise argparse.ArgumentTypeError(f"expected MIN:MAX with integers 0 <= MIN <= MAX, got {text!r}")
    return lo, hi


def _float_range(text: str) -> tuple[float, float]:
    """`A:B`, finite numbers with 0 < A <= B."""
    parts = text.split(":")
    try:
        lo, hi = (float(parts[0]), float(parts[1])) if len(parts) == 2 else (math.nan, math.nan)
    except ValueError:
        lo = hi = math.nan
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise argparse.ArgumentTypeError(f"expected A:B with finite numbers 0 < A <= B, got {text!r}")
    return lo, hi


def _point(text: str) -> tuple[float, float]:
    """`X,Y`, finite numbers."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected X,Y, got {text!r}")
    return _float(parts[0]), _float(parts[1])


def _controller_name(text: str) -> str:
    if text not in CONTROLLERS:
        raise argparse.ArgumentTypeError(f"unknown controller {text!r} (choose from {', '.join(CONTROLLERS)})")
    return text


def _controller_list(text: str) -> list[str]:
    names = [t.strip() for t in text.split(",")]
    for name in names:
        _controller_name(name)
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"controller named twice in {text!r}")
    return names


# ----------------------------------------------------------------------------- factories


def make_controller(args, name: str | None = None):
    """The controller called `name` (default `args.controller`), configured from `args`."""
    name = name or args.controller
    eps = {} if getattr(args, "eps_max", None) is None else dict(eps_max=args.eps_max)
    if name == "teacher":
        return TeacherController(**eps)
    if name == "apf":
        return APFController(**eps)
    raise JaxnavError(f"--controller: unknown controller {name!r} (choose from {', '.join(CONTROLLERS)})")


def make_robot(args):
    """`PointMass()` for `--robot point` (the default), `RPArm(r1, r_max, base)` for `--robot arm`."""
    kind = getattr(args, "robot", "point")
    if kind == "point":
        return PointMass()
    if kind == "arm":
        return RPArm(r1=args.r1, r_max=args.r_max, base=tuple(args.base))
    raise JaxnavError(f"--robot: unknown robot {kind!r} (choose from {', '.join(ROBOTS)})")


def make_sim_config(args, steps: int | None = None, save_every: int = 0) -> SimConfig:
    """A validated `SimConfig` from the shared simulation options.

    Without `steps` or `--steps` the step count is a placeholder; `choose_steps` sets it.
    """
    placeholder = args.steps or save_every or 1  # until the horizon is chosen; must be a multiple of save_every
    cfg = SimConfig(
        dt=args.dt,
        steps=steps if steps is not None else placeholder,
        v0=args.v0,
        d_max=args.d_max,
        robot_radius=args.robot_radius,
        target_radius=args.target_radius,
        save_every=save_every,
    )
    cfg.validate()
    return cfg


def make_workspace_config(args) -> WorkspaceConfig:
    """A `WorkspaceConfig` from the sampling options; radii agree with the `SimConfig`."""
    wcfg = WorkspaceConfig(
        n_obstacles=args.obstacles,
        radius_range=args.radius_range,
        robot_radius=args.robot_radius,
        target_radius=args.target_radius,
    )
    wcfg.check()
    return wcfg


def sample(args, robot, wcfg: WorkspaceConfig):
    """`args.n` workspaces from `jax.random.key(args.seed)`, reachable by the arm if `robot` is one."""
    arm = robot if isinstance(robot, RPArm) else None
    try:
        return sample_workspaces(jax.random.key(args.seed), args.n, wcfg, arm=arm)
    except JaxnavError as e:
        if arm is None:
            raise
        hint = f"start and target must also lie in the arm's reach, {arm.r1:g} < |x - base| < {arm.r1 + arm.r_max:g}"
        raise JaxnavError(f"{e}; with --robot arm, {hint}") from None


def choose_steps(args, ws, cfg: SimConfig) -> SimConfig:
    """`cfg` with `--steps`, or with a horizon of `--horizon-factor` times the slowest `t*`."""
    if args.steps is not None:
        return cfg.replace(steps=args.steps)
    steps = horizon_steps(ws, cfg, factor=args.horizon_factor)
    d0 = np.linalg.norm(np.asarray(ws.target) - np.asarray(ws.start), axis=-1)
    t_star = float(np.max(obstacle_free_time(d0, cfg.v0, cfg.target_radius)))
    _info(
        args,
        f"horizon: {steps:,} steps of dt = {cfg.dt:g} s ({steps * cfg.dt:,.1f} s, {args.horizon_factor:g} x the "
        f"slowest obstacle-free t* = {t_star:,.1f} s); --steps overrides",
    )
    return cfg.replace(steps=steps)


# ----------------------------------------------------------------------------- shared options


def _add_controller_args(p, *, several: bool = False) -> None:
    if several:
        p.add_argument(
            "--controller",
            type=_controller_list,
            default=["teacher"],
            metavar="NAME[,NAME...]",
            help=f"controllers to draw on the same workspaces, from {', '.join(CONTROLLERS)} (default teacher)",
        )
    else:
        p.add_argument(
            "--controller",
            type=_controller_name,
            default="teacher",
            metavar="NAME",
            help=f"one of {', '.join(CONTROLLERS)} (default teacher)",
        )
    p.add_argument(
        "--eps-max",
        type=_eps_max,
        default=None,
        metavar="E",
        help="largest turn angle, radians, in [0, pi/2] (default the controller's, pi/2)",
    )


def _add_sim_args(p) -> None:
    g = p.add_argument_group("simulation")
    g.add_argument(
        "--steps",
        type=_int_at_least(1),
        default=None,
        metavar="T",
        help="RK4 steps (default: sized from the obstacle-free time t*, see --horizon-factor)",
    )
    g.add_argument(
        "--horizon-factor",
        type=_positive,
        default=3.0,
        metavar="F",
        help="without --steps, the horizon is F times the slowest t* (default 3)",
    )
    g.add_argument("--dt", type=_positive, default=_SIM.dt, metavar="DT", help=f"RK4 step, s (default {_SIM.dt:g})")
    g.add_argument(
        "--v0",
        type=_positive,
        default=_SIM.v0,
        metavar="V",
        help=f"initial speed |v0| of eq. (2) (default {_SIM.v0:g})",
    )
    g.add_argument(
        "--d-max",
        type=_non_negative,
        default=_SIM.d_max,
        metavar="D",
        help=f"clearance below which the robot turns, Rule 2 (default {_SIM.d_max:g})",
    )
    g.add_argument(
        "--robot-radius",
        type=_non_negative,
        default=_SIM.robot_radius,
        metavar="RT",
        help=f"protective radius rt (default {_SIM.robot_radius:g})",
    )
    g.add_argument(
        "--target-radius",
        type=_positive,
        default=_SIM.target_radius,
        metavar="RT",
        help=f"target radius rT (default {_SIM.target_radius:g})",
    )


def _add_sampling_args(p, *, seed_default, n_default, n_help: str = "") -> None:
    """--seed, --n, --obstacles, --radius-range. Defaults of None mean "not given" (plot uses
    that to reject them beside --scenario); `n_help` then says what the default is."""
    g = p.add_argument_group("sampled workspaces")
    seed_help = "" if seed_default is None else f" (default {seed_default})"
    g.add_argument(
        "--seed", type=_seed, default=seed_default, metavar="S", help=f"random seed, jax.random.key(S){seed_help}"
    )
    n_help = n_help or ("" if n_default is None else f" (default {n_default})")
    g.add_argument("--n", type=_int_at_least(1), default=n_default, metavar="N", help=f"number of workspaces{n_help}")
    g.add_argument(
        "--obstacles",
        type=_int_range,
        default=None if seed_default is None else _WS.n_obstacles,
        metavar="MIN:MAX",
        help=f"obstacle count per workspace, drawn uniformly (default {_WS.n_obstacles[0]}:{_WS.n_obstacles[1]})",
    )
    g.add_argument(
        "--radius-range",
        type=_float_range,
        default=_WS.radius_range,
        metavar="A:B",
        help=f"obstacle radii, drawn uniformly (default {_WS.radius_range[0]:g}:{_WS.radius_range[1]:g})",
    )


def _add_robot_args(p) -> None:
    arm = RPArm()
    g = p.add_argument_group("robot")
    g.add_argument("--robot", choices=ROBOTS, default="point", help="point mass (default) or RP arm")
    g.add_argument("--r1", type=_positive, default=arm.r1, help=f"arm: revolute link length (default {arm.r1:g})")
    g.add_argument("--r-max", type=_positive, default=arm.r_max, help=f"arm: prismatic stroke (default {arm.r_max:g})")
    g.add_argument(
        "--base",
        type=_point,
        default=arm.base,
        metavar="X,Y",
        help=f"arm: base position (default {arm.base[0]:g},{arm.base[1]:g})",
    )


# ----------------------------------------------------------------------------- evaluate


def _add_evaluate(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="Monte Carlo evaluation on sampled workspaces",
        description="Samples N workspaces from jax.random.key(S), runs every episode to its end and writes\n"
        "DIR/summary.json (summary fields, settings, versions) and DIR/episodes.npz (per-episode\n"
        "arrays and the workspaces), both atomically, then prints a table.",
        epilog="example:\n  jaxnav evaluate --controller teacher --n 10000 --obstacles 4:10 --seed 0 --out runs/t",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_controller_args(p)
    _add_sampling_args(p, seed_default=0, n_default=1000)
    _add_sim_args(p)
    _add_robot_args(p)
    p.add_argument(
        "--chunk-size",
        type=_int_at_least(1),
        default=8192,
        metavar="C",
        help="episodes per compiled call (default 8192)",
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory (created)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress or information on stderr")
    p.set_defaults(func=_cmd_evaluate)


def _scalar_fields(obj) -> dict:
    """The scalar (number, bool, string, short tuple) dataclass fields of `obj`, for the record."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, (bool, int, float, str)) or (isinstance(v, tuple) and len(v) <= 4):
            out[f.name] = v
    return out


def _versions() -> dict:
    return dict(
        jaxnav=jaxnav.__version__,
        jax=jax.__version__,
        numpy=np.__version__,
        python=platform.python_version(),
        backend=jax.default_backend(),
        devices=jax.local_device_count(),
    )


def _check_out_dir(path: Path) -> Path:
    """Rejects an output directory that is a file or lies under one (before any work is done)."""
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                raise JaxnavError(f"--out: {p} exists and is not a directory")
            break
    return path


def _make_out_dir(path: Path) -> Path:
    """Creates the output directory (once the inputs have been checked)."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise JaxnavError(f"--out: cannot create {path}: {e.strerror}") from None
    return path


def _cmd_evaluate(args) -> int:
    out_dir = _check_out_dir(args.out)
    controller, robot = make_controller(args), make_robot(args)
    cfg, wcfg = make_sim_config(args), make_workspace_config(args)
    ws = sample(args, robot, wcfg)
    cfg = choose_steps(args, ws, cfg)
    t0 = time.perf_counter()
    summary = evaluate(ws, controller, cfg, robot, chunk_size=args.chunk_size, progress=not args.quiet)
    elapsed = time.perf_counter() - t0

    settings = dict(
        command="evaluate",
        argv=list(getattr(args, "argv", [])),
        controller=dict(name=args.controller, **_scalar_fields(controller)),
        robot=dict(name=args.robot, **_scalar_fields(robot)),
        seed=args.seed,
        n=args.n,
        steps_auto=args.steps is None,
        horizon_factor=args.horizon_factor if args.steps is None else None,
        sim=dataclasses.asdict(cfg),
        workspace=dataclasses.asdict(wcfg),
        chunk_size=args.chunk_size,
        elapsed_s=round(elapsed, 3),
    )
    record = dict(summary.to_dict(), settings=settings, versions=_versions())
    extra = {f"workspace_{k}": np.asarray(v) for k, v in ws._asdict().items()}
    _make_out_dir(out_dir)
    io.save_episodes(out_dir / "episodes.npz", summary.episodes, extra=extra)
    io.write_json(out_dir / "summary.json", record)
    who = args.controller if args.robot == "point" else f"{args.controller} ({args.robot})"
    print(summary.table(f"{who} on {args.n:,} workspaces, seed {args.seed}, {cfg.steps:,} steps"))
    _info(args, f"wrote {out_dir / 'summary.json'} and {out_dir / 'episodes.npz'} ({elapsed:.1f} s)")
    return 0


# ----------------------------------------------------------------------------- plot

PLOT_SUFFIXES = (".png", ".pdf", ".svg")
MAX_PANELS = 16
PLOT_N = 4


def _add_plot(subparsers) -> None:
    p = subparsers.add_parser(
        "plot",
        help="Fig. 7-style trajectories, v(t) and L(t) = v^2/2",
        description="Draws the paths of one or more controllers on one of the paper's Fig. 7 scenarios\n"
        "(--scenario) or on sampled workspaces (--seed, --n, --obstacles), with the speed v(t) and\n"
        "the Lyapunov function L(t) = v^2/2 computed from the saved positions.",
        epilog="examples:\n  jaxnav plot --scenario fig7a --controller teacher,apf --out fig7a.png\n"
        "  jaxnav plot --seed 3 --n 4 --obstacles 6:8 --out sampled.png",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenario", choices=sorted(plot.FIG7), default=None, help="one of the paper's Fig. 7 scenarios")
    _add_controller_args(p, several=True)
    _add_sampling_args(p, seed_default=None, n_default=None, n_help=f" (default {PLOT_N} with --seed)")
    _add_sim_args(p)
    p.add_argument(
        "--save-every",
        type=_int_at_least(1),
        default=1,
        metavar="K",
        help="keep the position every K steps (default 1)",
    )
    p.add_argument("--title", default=None, help="figure title (default: describes the run)")
    p.add_argument("--out", type=Path, required=True, metavar="FILE", help="image file (.png, .pdf or .svg)")
    p.add_argument("-q", "--quiet", action="store_true", help="no information on stderr")
    p.set_defaults(func=_cmd_plot)


def _plot_workspaces(args, cfg: SimConfig):
    """The workspaces to draw and a default title, from --scenario or --seed."""
    if (args.scenario is None) == (args.seed is None):
        raise JaxnavError("plot: give either --scenario NAME or --seed S (with --n and --obstacles)")
    if args.scenario is not None:
        if args.n is not None or args.obstacles is not None:
            raise JaxnavError("plot: --n and --obstacles go with --seed, not with --scenario")
        s = plot.fig7_scenarios(cfg)[args.scenario]
        return s.workspace, f"Fig. 7{s.caption}"
    args.n = PLOT_N if args.n is None else args.n
    args.obstacles = _WS.n_obstacles if args.obstacles is None else args.obstacles
    if args.n > MAX_PANELS:
        raise JaxnavError(f"--n: plot draws at most {MAX_PANELS} workspaces, got {args.n}")
    ws = sample(args, None, make_workspace_config(args))
    lo, hi = args.obstacles
    return ws, f"{args.n} sampled workspace{'s' * (args.n > 1)}, seed {args.seed}, {lo}:{hi} obstacles"


def _cmd_plot(args) -> int:
    if args.out.suffix.lower() not in PLOT_SUFFIXES:
        raise JaxnavError(f"--out: the image must end in {', '.join(PLOT_SUFFIXES)}, got {args.out.name!r}")
    parent = _check_out_dir(args.out.parent)
    cfg = make_sim_config(args, save_every=args.save_every)
    ws, title = _plot_workspaces(args, cfg)
    cfg = choose_steps(args, ws, cfg)
    outputs = {name: rollout(ws, make_controller(args, name), cfg) for name in args.controller}
    for name, out in outputs.items():
        counts = np.bincount(np.asarray(out.status), minlength=len(jaxnav.Status))
        summary = ", ".join(f"{s.name.lower()} {counts[s]}" for s in jaxnav.Status if counts[s])
        _info(args, f"{name}: {summary}")
    title = args.title if args.title is not None else title
    if ws.batch_size == 1:
        fig = plot.scenario_figure(ws, outputs, cfg, title=title)
    else:
        fig = plot.grid_figure(ws, outputs, cfg, title=title)
    _make_out_dir(parent)
    io.save_figure(fig, args.out)
    plt.close(fig)
    _info(args, f"wrote {args.out}")
    return 0


# ----------------------------------------------------------------------------- main

COMMANDS = (_add_evaluate, _add_plot)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="jaxnav: batched JAX simulation of a neural navigation controller.")
    parser.add_argument("--version", action="version", version=f"jaxnav {jaxnav.__version__} (jax {jax.__version__})")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in COMMANDS:
        add(subparsers)
    return parser


def main(argv=None) -> int:
    """Runs the command line; returns 0, or exits with status 2 on bad input (one line on stderr)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        return int(args.func(args) or 0)
    except JaxnavError as e:
        _fail(str(e))
    except KeyboardInterrupt:
        _fail("interrupted", code=130)
    except OSError as e:
        _fail(f"{e.filename or ''}{': ' if e.filename else ''}{e.strerror or e}", code=1)
