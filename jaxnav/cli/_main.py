"""The `jaxnav` command line (also `python -m jaxnav`).

Commands:
    jaxnav evaluate   Monte Carlo evaluation of a controller on sampled workspaces;
                      writes DIR/summary.json and DIR/episodes.npz, prints a table.
                      --resume keeps finished chunks (a rerun skips them), --shares P
                      draws the episodes of a P-process run, --distributed runs one
                      process of a multi-process evaluation.
    jaxnav plot       Fig. 7-style trajectories, speed and Lyapunov function to an image;
                      with --robot arm, the Fig. 9-style arm figure (links, r(t), psi(t)).
    jaxnav sweep      a grid of settings x controllers, compiled once per controller type
                      and resumable; DIR/sweep.csv, sweep.json and plots.
    jaxnav finetune   gradient fine-tuning of a saved MLP controller through differentiable
                      rollouts, evaluated before and after on held-out workspaces.
    (teach, train, record: the neural controller's commands, from `jaxnav.cli`;
    suite from `jaxnav.cli`; benchmark from `jaxnav.bench._benchmark.add_parser`.)

Every command goes through one parser (`build_parser`) and one handler (`main`):
bad arguments, and any `JaxnavError` from the library, print one line
`jaxnav: error: <message>` on stderr and exit with status 2, no traceback. A
command refuses what it can before any work: it builds and checks its configs,
checks step counts and horizons against the integrator's counter
(`_check_horizon_bound`) and array sizes against the memory available
(`_check_sampling_memory`, `_check_trajectory_memory`), loads its networks, and
then probes its output (`io.probe_output`), all before it samples or simulates.

Adding a command: write `_add_<name>(subparsers)` (which builds its parser and
calls `set_defaults(func=_cmd_<name>)`) and `_cmd_<name>(args) -> int`, and list
`_add_<name>` in `COMMANDS`. Shared option groups are the `_add_*_args`
helpers; controllers come from `make_controller` (names in `CONTROLLERS`; add a
branch there for a new one), robots from `make_robot`. Commands of other modules
register through `EXTERNAL_COMMANDS`: each entry is a function
`add_parsers(subparsers)` that adds its parsers the same way.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import math
import platform
import sys
import time
from pathlib import Path

import jax
import matplotlib.pyplot as plt
import numpy as np

import jaxnav
from jaxnav import viz as plot
from jaxnav._checks import MAX_STEPS, check_eps_max, check_memory
from jaxnav._errors import JaxnavError
from jaxnav.learn._finetune import TUNE_CHOICES
from jaxnav.paper import _scenarios as scenarios
from jaxnav.runs import _io as io
from jaxnav.runs._evaluate import CHUNK_SIZE, evaluate
from jaxnav.sim._config import SimConfig, check_horizon, horizon_steps, obstacle_free_time, trajectory_bytes
from jaxnav.sim._controllers import APFController, TeacherController, strong_leaves
from jaxnav.sim._integrate import rollout
from jaxnav.sim._robots import PointMass, RPArm
from jaxnav.sim._workspace import WorkspaceConfig, sample_shares, sample_workspaces

try:  # the neural controller's commands; the rest of the CLI works without them
    from jaxnav.cli import _nn as cli_nn
except ImportError:  # pragma: no cover - only while that module is missing
    cli_nn = None

PROG = "jaxnav"
CONTROLLERS = ("teacher", "teacher-aware", "apf", "mlp")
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


def _steps(text: str) -> int:
    """A step count in [1, MAX_STEPS]: the integrator counts steps in int32."""
    value = _int_at_least(1)(text)
    if value > MAX_STEPS:
        raise argparse.ArgumentTypeError(
            f"need at most {MAX_STEPS:,} steps (the integrator counts in int32), got {value:,}"
        )
    return value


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
    """The controllers' own limit (`jaxnav._checks.check_eps_max`), as an argparse error."""
    value = _float(text)
    try:
        check_eps_max(value)
    except JaxnavError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("eps_max: ")) from None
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


def _list_of(parse, what: str):
    """`A,B,...`: comma-separated values, each checked by `parse`, none twice (grid axes)."""

    def parse_list(text: str) -> list:
        items = [t.strip() for t in text.split(",")]
        if any(t == "" for t in items):
            raise argparse.ArgumentTypeError(f"expected comma-separated {what}, got {text!r}")
        values = []
        for t in items:
            try:
                values.append(parse(t))
            except argparse.ArgumentTypeError as e:
                raise argparse.ArgumentTypeError(f"{t!r} in {text!r}: {e}") from None
        if len(set(values)) != len(values):
            raise argparse.ArgumentTypeError(f"a value is given twice in {text!r}")
        return values

    return parse_list


def _host_port(text: str) -> str:
    """`HOST:PORT` with a port in 1..65535."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return text


# ----------------------------------------------------------------------------- factories


def load_params(path):
    """The `MLPController` saved in `path` (by `jaxnav train`, `jaxnav finetune` or `netfile.save_mlp`)."""
    if cli_nn is not None and hasattr(cli_nn, "load_mlp_controller"):
        return cli_nn.load_mlp_controller(path)
    from jaxnav.learn._netfile import load_mlp

    return load_mlp(path)[0]


def make_controller(args, name: str | None = None):
    """The controller called `name` (default `args.controller`), configured from `args`.

    `teacher` (the paper's rules), `teacher-aware` (`TeacherController(target_aware=True)`:
    no turn for an obstacle beyond the target) and `apf` take `--eps-max`; `mlp` loads `--params FILE` (and takes
    `--eps-max` too, overriding the saved one). A new controller is one more branch here
    and one more name in `CONTROLLERS`.
    """
    name = name or args.controller
    eps = {} if getattr(args, "eps_max", None) is None else dict(eps_max=args.eps_max)
    if name == "teacher":
        return TeacherController(**eps)
    if name == "teacher-aware":
        return TeacherController(target_aware=True, **eps)
    if name == "apf":
        return APFController(**eps)
    if name == "mlp":
        path = getattr(args, "params", None)
        if path is None:
            raise JaxnavError("--controller mlp: needs --params FILE, a network saved by jaxnav train")
        ctl = load_params(path)
        return strong_leaves(ctl.replace(**eps) if eps else ctl)
    raise JaxnavError(f"--controller: unknown controller {name!r} (choose from {', '.join(CONTROLLERS)})")


def _check_params(args, names) -> None:
    """`--params` belongs to the mlp controller: refuse it when no mlp controller is run."""
    if getattr(args, "params", None) is not None and "mlp" not in names:
        raise JaxnavError("--params: goes with the mlp controller (--controller mlp)")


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
        walls=bool(args.walls),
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


def _arm_hint(arm) -> str:
    return f"start and target must also lie in the arm's reach, {arm.r1:g} < |x - base| < {arm.r1 + arm.r_max:g}"


def sample(args, robot, wcfg: WorkspaceConfig, *, shares: int = 1, key=None):
    """`args.n` workspaces from `jax.random.key(args.seed)` (or `key`), reachable by the arm if
    `robot` is one; with `shares = P`, drawn as the P parts of a P-process run (`sample_shares`)."""
    arm = robot if isinstance(robot, RPArm) else None
    key = jax.random.key(args.seed) if key is None else key
    try:
        if shares > 1:
            if args.n % shares:
                raise JaxnavError(f"--shares: {shares} does not divide --n {args.n}")
            return sample_shares(key, args.n, wcfg, shares=shares, arm=arm)
        return sample_workspaces(key, args.n, wcfg, arm=arm)
    except JaxnavError as e:
        if arm is None or str(e).startswith("--shares"):
            raise
        raise JaxnavError(f"{e}; with --robot arm, {_arm_hint(arm)}") from None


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


# ----------------------------------------------------------------------------- checks before the work

_STEPS_HINT = "take a larger --dt, a smaller --horizon-factor or a fixed --steps"


def _check_horizon_bound(args, wcfg: WorkspaceConfig, *, dt, v0, target_radius, multiple: int = 1) -> int:
    """Without --steps, refuses a horizon that overflows the step counter before any workspace is drawn.

    The bound is the horizon of the closest start and target that sampling allows
    (`min_start_target` apart, `t*` grows with the distance): if even that one is too
    long, every draw is. Longer draws are caught by `horizon_steps` after sampling.

    Returns:
        `--steps` if given, else the bound: the fewest steps the chosen horizon can have.
    """
    if getattr(args, "steps", None) is not None:
        return args.steps
    d0 = float(wcfg.min_start_target)
    t_star = max(0.0, float(obstacle_free_time(d0, float(v0), float(target_radius))))
    seconds = args.horizon_factor * t_star
    what = f"--horizon-factor {args.horizon_factor:g} x t* = {t_star:.4g} s of the closest start and target"
    check_horizon(seconds, float(dt), multiple, what, hint=_STEPS_HINT)
    return max(1, math.ceil(max(1.0, seconds / float(dt)) / multiple) * multiple)


def _workspace_bytes(k: int) -> int:
    """Bytes of one float32 workspace with `k` obstacle slots: start, target, size, centres, radii, mask."""
    return (6 + 3 * int(k)) * 4 + int(k)


# Per-episode result arrays (`jaxnav.Episodes`: eleven 4-byte fields) that evaluate keeps until it writes.
_EPISODE_BYTES = 11 * 4


def _check_sampling_memory(n: int, k: int, what: str, per_episode: int = 0) -> None:
    """Refuses `n` workspaces of `k` obstacle slots (and `per_episode` bytes of results each)
    that would not fit in memory.

    The sampler draws in blocks and then joins them, so the workspaces exist twice for a moment.
    """
    check_memory(n * (2 * _workspace_bytes(k) + per_episode), what, hint="take a smaller --n")


def _check_trajectory_memory(n: int, cfg: SimConfig, arm: bool, controllers: int = 1) -> None:
    """Refuses saved trajectories (positions, turn angles and the arm's joints) that would not fit in memory."""
    check_memory(
        controllers * trajectory_bytes(n, cfg, arm),
        f"trajectories of {n} episode{'s' * (n != 1)} x {cfg.steps:,} steps saved every {cfg.save_every}",
        hint="take a larger --save-every or fewer --steps",
    )


# ----------------------------------------------------------------------------- shared options


def _add_params_arg(p) -> None:
    p.add_argument(
        "--params",
        type=Path,
        default=None,
        metavar="FILE",
        help="network file of the mlp controller (from jaxnav train or jaxnav finetune)",
    )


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
    _add_params_arg(p)


def _add_sim_args(p, *, grid: bool = False, steps: bool = True) -> None:
    """The simulation options. With `grid`, --dt, --v0 and --d-max take comma-separated
    lists (sweep axes; None when not given); without `steps`, --steps is left out."""
    g = p.add_argument_group("simulation")
    if steps:
        g.add_argument(
            "--steps",
            type=_steps,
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
    swept = " (comma-separated values are swept; default {:g}, not swept)"
    for flag, parse, default, metavar, text in (
        ("--dt", _positive, _SIM.dt, "DT", "RK4 step, s"),
        ("--v0", _positive, _SIM.v0, "V", "initial speed |v0| of eq. (2)"),
        ("--d-max", _non_negative, _SIM.d_max, "D", "clearance below which the robot turns, Rule 2"),
    ):
        if grid:
            g.add_argument(
                flag,
                type=_list_of(parse, "numbers"),
                default=None,
                metavar=f"{metavar}[,{metavar}...]",
                help=text + swept.format(default),
            )
        else:
            g.add_argument(flag, type=parse, default=default, metavar=metavar, help=f"{text} (default {default:g})")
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
    g.add_argument(
        "--walls",
        action="store_true",
        help="the controller sees the four walls as obstacles (SimConfig.walls; default off, the paper's rules)",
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


def _add_robot_args(p, *, default: str | None = "point", robot_help: str = "point mass (default) or RP arm") -> None:
    arm = RPArm()
    g = p.add_argument_group("robot")
    g.add_argument("--robot", choices=ROBOTS, default=default, help=robot_help)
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


def _add_chunk_arg(p, default: int = CHUNK_SIZE) -> None:
    p.add_argument(
        "--chunk-size",
        type=_int_at_least(1),
        default=default,
        metavar="C",
        help=f"episodes per compiled call (default {default})",
    )


def _add_evaluate(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="Monte Carlo evaluation on sampled workspaces",
        description="Samples N workspaces from jax.random.key(S), runs every episode to its end and writes\n"
        "DIR/summary.json (summary fields, settings, versions) and DIR/episodes.npz (per-episode\n"
        "arrays and the workspaces), both atomically, then prints a table.\n\n"
        "Scale-out:\n"
        "  --resume       keep every finished chunk in DIR/run; a rerun with the same arguments\n"
        "                 (after a crash, say) skips the finished chunks and gives the same files.\n"
        "  --shares P     draw the N episodes as P parts, part p from fold_in(key, p): exactly the\n"
        "                 episodes of a P-process --distributed run, in one process.\n"
        "  --distributed  run as one process of a multi-process evaluation: start one process per\n"
        "                 host (or per core group), all with the same arguments and --coordinator\n"
        "                 (HOST:PORT of process 0), --num-processes P, each its own --process-id.\n"
        "                 Each process draws and runs its share (N/P episodes), the per-episode\n"
        "                 results are gathered; every process prints the table, process 0 writes\n"
        "                 the files. Under SLURM and other launchers JAX detects, the three\n"
        "                 may be left out. The summary equals that of --shares P (take a\n"
        "                 --chunk-size that divides N/P, so that both compile the same shapes).",
        epilog="examples:\n  jaxnav evaluate --controller teacher --n 10000 --obstacles 4:10 --seed 0 --out runs/t\n"
        "  jaxnav evaluate --n 100000 --chunk-size 4096 --resume --out runs/big\n"
        "  jaxnav evaluate --n 4096 --distributed --coordinator 10.0.0.1:7777 --num-processes 2 "
        "--process-id 0 --out runs/d\n"
        "  jaxnav evaluate --controller mlp --params net.npz --n 1000 --out runs/mlp",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    _add_controller_args(p)
    _add_sampling_args(p, seed_default=0, n_default=1000)
    _add_sim_args(p)
    _add_robot_args(p)
    _add_chunk_arg(p)
    g = p.add_argument_group("scale-out")
    g.add_argument("--resume", action="store_true", help="keep finished chunks in DIR/run; a rerun skips them")
    g.add_argument(
        "--shares",
        type=_int_at_least(1),
        default=1,
        metavar="P",
        help="sample the episodes of a P-process run (P must divide --n; default 1)",
    )
    g.add_argument("--distributed", action="store_true", help="one process of a multi-process evaluation")
    g.add_argument("--coordinator", type=_host_port, default=None, metavar="HOST:PORT", help="process 0's address")
    g.add_argument("--num-processes", type=_int_at_least(1), default=None, metavar="P", help="number of processes")
    g.add_argument("--process-id", type=_int_at_least(0), default=None, metavar="I", help="this process, 0..P-1")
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
    """What a result depends on besides its inputs: versions, backend, devices, float type."""
    return dict(
        jaxnav=jaxnav.__version__,
        jax=jax.__version__,
        numpy=np.__version__,
        python=platform.python_version(),
        backend=jax.default_backend(),
        devices=jax.local_device_count(),
        processes=jax.process_count(),
        # Under JAX_ENABLE_X64 the same seed draws other workspaces in float64.
        x64=bool(jax.config.jax_enable_x64),
        dtype=str(jax.numpy.zeros(()).dtype),
    )


def _make_out_dir(path: Path) -> Path:
    """Creates the output directory again, should it have been removed since `io.probe_output` made it."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise JaxnavError(f"--out: cannot create {path}: {e.strerror}") from None
    return path


def _check_scale_out(args) -> None:
    """Rejects inconsistent scale-out flags, before anything (JAX included) is started."""
    dist = (args.coordinator, args.num_processes, args.process_id)
    if args.n % args.shares:
        raise JaxnavError(f"--shares: {args.shares} does not divide --n {args.n}")
    if not args.distributed:
        if any(v is not None for v in dist):
            raise JaxnavError("--coordinator, --num-processes and --process-id go with --distributed")
        return
    if args.resume:
        raise JaxnavError("--resume: not supported with --distributed")
    if args.shares != 1:
        raise JaxnavError("--shares: not with --distributed, whose processes draw their own shares")
    given = [v is not None for v in dist]
    if any(given) and not all(given):
        raise JaxnavError(
            "--distributed: give all of --coordinator, --num-processes and --process-id, or none of them "
            "(for a launcher that JAX detects)"
        )
    if all(given) and args.process_id >= args.num_processes:
        raise JaxnavError(f"--process-id: {args.process_id} is not below --num-processes {args.num_processes}")
    if args.num_processes and args.n % args.num_processes:
        raise JaxnavError(f"--n: {args.n} episodes do not split evenly over {args.num_processes} processes")


def _cmd_evaluate(args) -> int:
    _check_scale_out(args)
    _check_params(args, [args.controller])
    out_dir = args.out
    cfg, wcfg = make_sim_config(args), make_workspace_config(args)
    _check_horizon_bound(args, wcfg, dt=cfg.dt, v0=cfg.v0, target_radius=cfg.target_radius)
    _check_sampling_memory(args.n, wcfg.n_obstacles[1], f"--n {args.n:,}", per_episode=_EPISODE_BYTES)
    if args.distributed:  # before any other JAX call (loading --params included)
        from jaxnav.runs import _distributed as distributed

        if args.process_id in (None, 0):  # process 0 writes the files (None: the launcher decides)
            io.probe_output(out_dir)
        distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    controller, robot = make_controller(args), make_robot(args)
    if not args.distributed:
        io.probe_output(out_dir)
    if args.distributed:
        return _evaluate_distributed(args, out_dir, controller, robot, cfg, wcfg)
    ws = sample(args, robot, wcfg, shares=args.shares)
    cfg = choose_steps(args, ws, cfg)
    t0 = time.perf_counter()
    progress = not args.quiet
    if args.resume:
        from jaxnav.runs._resume import evaluate_resumable

        run_dir = _make_out_dir(out_dir) / "run"
        done = len(list((run_dir / "chunks").glob("chunk_*.npz"))) if (run_dir / "chunks").is_dir() else 0
        summary = evaluate_resumable(
            ws, controller, cfg, robot, run_dir=run_dir, chunk_size=args.chunk_size, progress=progress
        )
        _info(args, f"resume: {done} finished chunk file{'s' * (done != 1)} found in {run_dir} were skipped")
    else:
        summary = evaluate(ws, controller, cfg, robot, chunk_size=args.chunk_size, progress=progress)
    elapsed = time.perf_counter() - t0
    how = f", {args.shares} shares" if args.shares > 1 else ""
    _write_evaluation(args, out_dir, summary, ws, cfg, wcfg, controller, robot, elapsed, how)
    return 0


def _evaluate_distributed(args, out_dir: Path, controller, robot, cfg: SimConfig, wcfg: WorkspaceConfig) -> int:
    """One process of `evaluate --distributed`: its share, the gathered summary, files from process 0."""
    from jaxnav.runs import _distributed as distributed
    from jaxnav.runs._evaluate import Progress

    pid, count = jax.process_index(), jax.process_count()
    if args.n % count:
        raise JaxnavError(f"--n: {args.n} episodes do not split evenly over {count} processes")
    key = jax.random.key(args.seed)
    arm = robot if isinstance(robot, RPArm) else None
    try:
        local = distributed.process_share(key, args.n, wcfg, arm=arm)
    except JaxnavError as e:
        raise JaxnavError(f"{e}; with --robot arm, {_arm_hint(arm)}" if arm is not None else str(e)) from None
    # The horizon of the whole batch, as a one-process run would choose it: from the
    # farthest start-target pair of every share.
    far = int(np.argmax(np.linalg.norm(np.asarray(local.target) - np.asarray(local.start), axis=-1)))
    pair = np.concatenate([np.asarray(local.start)[far], np.asarray(local.target)[far]])
    pairs = _allgather(pair).reshape(-1, 4)
    cfg = choose_steps(args, jaxnav.Workspace(pairs[:, :2], pairs[:, 2:], None, None, None, None), cfg)
    t0 = time.perf_counter()
    progress = None if args.quiet else Progress(f"evaluate[{pid}/{count}]")
    summary = distributed.evaluate_distributed(
        key, args.n, wcfg, controller, cfg, robot, chunk_size=args.chunk_size, progress=progress
    )
    elapsed = time.perf_counter() - t0
    ws = jaxnav.Workspace(*(_allgather(np.asarray(leaf)) for leaf in local))
    how = f", {count} processes"
    if pid == 0:
        _write_evaluation(
            args,
            out_dir,
            summary,
            ws,
            cfg,
            wcfg,
            controller,
            robot,
            elapsed,
            how,
            distributed=dict(processes=count, coordinator=args.coordinator),
        )
    else:
        print(summary.table(_evaluation_title(args, cfg, how)))
        _info(args, f"process {pid} of {count} done; process 0 writes the files ({elapsed:.1f} s)")
    try:
        jax.distributed.shutdown()
    except Exception:  # best effort; the results are already out
        pass
    return 0


def _allgather(a: np.ndarray) -> np.ndarray:
    """Every process's `a` (same shape on all), concatenated along the first axis in process order."""
    if jax.process_count() == 1:
        return a
    from jax.experimental import multihost_utils

    dtype = a.dtype
    g = np.asarray(multihost_utils.process_allgather(a.astype(np.uint8) if dtype == np.bool_ else a))
    return g.astype(dtype).reshape((-1,) + a.shape[1:])


def _evaluation_title(args, cfg: SimConfig, how: str = "") -> str:
    who = args.controller if args.robot == "point" else f"{args.controller} ({args.robot})"
    return f"{who} on {args.n:,} workspaces, seed {args.seed}, {cfg.steps:,} steps{how}"


def _write_evaluation(args, out_dir, summary, ws, cfg, wcfg, controller, robot, elapsed, how="", distributed=None):
    settings = dict(
        command="evaluate",
        argv=list(getattr(args, "argv", [])),
        controller=dict(
            name=args.controller,
            **_scalar_fields(controller),
            **({"params": str(args.params)} if args.controller == "mlp" else {}),
        ),
        robot=dict(name=args.robot, **_scalar_fields(robot)),
        seed=args.seed,
        n=args.n,
        steps_auto=args.steps is None,
        horizon_factor=args.horizon_factor if args.steps is None else None,
        sim=dataclasses.asdict(cfg),
        workspace=dataclasses.asdict(wcfg),
        chunk_size=args.chunk_size,
        shares=args.shares if distributed is None else distributed["processes"],
        resume=bool(args.resume),
        distributed=distributed,
        elapsed_s=round(elapsed, 3),
    )
    record = dict(summary.to_dict(), settings=settings, versions=_versions())
    extra = {f"workspace_{k}": np.asarray(v) for k, v in ws._asdict().items()}
    _make_out_dir(out_dir)
    io.save_episodes(out_dir / "episodes.npz", summary.episodes, extra=extra)
    io.write_json(out_dir / "summary.json", record)
    print(summary.table(_evaluation_title(args, cfg, how)))
    _info(args, f"wrote {out_dir / 'summary.json'} and {out_dir / 'episodes.npz'} ({elapsed:.1f} s)")


# ----------------------------------------------------------------------------- plot

PLOT_SUFFIXES = (".png", ".pdf", ".svg")
MAX_PANELS = 16
PLOT_N = 4


def _add_plot(subparsers) -> None:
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
    _add_controller_args(p, several=True)
    _add_sampling_args(p, seed_default=None, n_default=None, n_help=f" (default {PLOT_N} with --seed)")
    _add_sim_args(p)
    _add_robot_args(
        p, default=None, robot_help="point mass or RP arm (default: arm for the fig9 scenarios, else point)"
    )
    p.add_argument(
        "--save-every",
        type=_int_at_least(1),
        default=1,
        metavar="K",
        help="keep the position every K steps (default 1)",
    )
    p.add_argument(
        "--instants",
        type=_int_at_least(1),
        default=None,
        metavar="K",
        help="arm: poses drawn along each path (default 6, 4 per panel for several workspaces)",
    )
    p.add_argument("--title", default=None, help="figure title (default: describes the run)")
    p.add_argument("--out", type=Path, required=True, metavar="FILE", help="image file (.png, .pdf or .svg)")
    p.add_argument("-q", "--quiet", action="store_true", help="no information on stderr")
    p.set_defaults(func=_cmd_plot)


def _plot_robot(args) -> None:
    """Resolves `--robot` for plot: a Fig. 9 scenario means the arm."""
    fig9 = args.scenario in scenarios.FIG9
    if args.robot is None:
        args.robot = "arm" if fig9 else "point"
    elif fig9 and args.robot != "arm":
        raise JaxnavError(f"--scenario {args.scenario}: a Fig. 9 scenario is for the arm (--robot arm)")


def _plot_source(args) -> None:
    """Checks --scenario against --seed, --n and --obstacles, and sets --n and --obstacles for --seed."""
    if (args.scenario is None) == (args.seed is None):
        raise JaxnavError("plot: give either --scenario NAME or --seed S (with --n and --obstacles)")
    if args.scenario is not None:
        if args.n is not None or args.obstacles is not None:
            raise JaxnavError("plot: --n and --obstacles go with --seed, not with --scenario")
        return
    args.n = PLOT_N if args.n is None else args.n
    args.obstacles = _WS.n_obstacles if args.obstacles is None else args.obstacles
    if args.n > MAX_PANELS:
        raise JaxnavError(f"--n: plot draws at most {MAX_PANELS} workspaces, got {args.n}")


def _plot_workspaces(args, cfg: SimConfig, robot):
    """The workspaces to draw and a default title, from --scenario or --seed (checked by `_plot_source`)."""
    if args.scenario is not None:
        if args.scenario in scenarios.FIG9:
            s = scenarios.fig9_scenarios(cfg)[args.scenario]
            return s.workspace, f"Fig. 9{s.caption}"
        s = scenarios.fig7_scenarios(cfg)[args.scenario]
        return s.workspace, f"Fig. 7{s.caption}"
    ws = sample(args, robot, make_workspace_config(args))
    lo, hi = args.obstacles
    arm = f", RP arm r1 = {robot.r1:g}, r_max = {robot.r_max:g}" if isinstance(robot, RPArm) else ""
    return ws, f"{args.n} sampled workspace{'s' * (args.n > 1)}, seed {args.seed}, {lo}:{hi} obstacles{arm}"


def _cmd_plot(args) -> int:
    if args.out.suffix.lower() not in PLOT_SUFFIXES:
        raise JaxnavError(f"--out: the image must end in {', '.join(PLOT_SUFFIXES)}, got {args.out.name!r}")
    _plot_robot(args)
    _check_params(args, args.controller)
    if args.instants is not None and args.robot != "arm":
        raise JaxnavError("--instants: goes with the arm (--robot arm)")
    robot = make_robot(args)
    arm = isinstance(robot, RPArm)
    cfg = make_sim_config(args, save_every=args.save_every)
    _plot_source(args)
    if args.scenario is None:
        _check_horizon_bound(args, make_workspace_config(args), dt=cfg.dt, v0=cfg.v0, target_radius=cfg.target_radius)
    if args.steps is not None:
        panels = 1 if args.scenario is not None else args.n
        _check_trajectory_memory(panels, cfg, arm, controllers=len(args.controller))
    controllers = {name: make_controller(args, name) for name in args.controller}
    io.probe_output(args.out, "file")
    ws, title = _plot_workspaces(args, cfg, robot)
    robot.validate(ws, cfg)  # an arm that cannot reach the scenario fails here, before any message or work
    cfg = choose_steps(args, ws, cfg)
    _check_trajectory_memory(ws.batch_size, cfg, arm, controllers=len(controllers))
    outputs = {name: rollout(ws, ctl, cfg, robot) for name, ctl in controllers.items()}
    for name, out in outputs.items():
        counts = np.bincount(np.asarray(out.status), minlength=len(jaxnav.Status))
        summary = ", ".join(f"{s.name.lower()} {counts[s]}" for s in jaxnav.Status if counts[s])
        _info(args, f"{name}: {summary}")
    title = args.title if args.title is not None else title
    if isinstance(robot, RPArm):
        if ws.batch_size == 1:
            fig = plot.arm_figure(ws, outputs, robot, cfg, instants=args.instants or 6, title=title)
        else:
            fig = plot.arm_grid_figure(ws, outputs, robot, cfg, instants=args.instants or 4, title=title)
    elif ws.batch_size == 1:
        fig = plot.scenario_figure(ws, outputs, cfg, title=title)
    else:
        fig = plot.grid_figure(ws, outputs, cfg, title=title)
    _make_out_dir(args.out.parent)
    io.save_figure(fig, args.out)
    plt.close(fig)
    _info(args, f"wrote {args.out}")
    return 0


# ----------------------------------------------------------------------------- sweep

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


def _heatmap_axes(text: str) -> tuple[str, str]:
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


def _add_sweep(subparsers) -> None:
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
        type=_controller_list,
        default=["teacher"],
        metavar="NAME[,NAME...]",
        help=f"controllers, from {', '.join(CONTROLLERS)} (default teacher); a grid axis",
    )
    _add_params_arg(p)
    g = p.add_argument_group(
        "grid axes besides --v0, --d-max and --dt (comma-separated values; only given flags are swept)"
    )
    g.add_argument(
        "--obstacles",
        type=_list_of(_int_at_least(0), "integers >= 0"),
        default=None,
        metavar="K[,K...]",
        help=f"obstacle counts: every workspace of a configuration has exactly K (default {_WS.n_obstacles[0]}, "
        "not swept)",
    )
    g.add_argument(
        "--radius-ranges",
        type=_list_of(_float_range, "A:B ranges"),
        default=None,
        metavar="A:B[,A:B...]",
        help=f"obstacle radius ranges (default {_WS.radius_range[0]:g}:{_WS.radius_range[1]:g}, not swept)",
    )
    g.add_argument(
        "--eps-max",
        type=_list_of(_eps_max, "angles in [0, pi/2]"),
        default=None,
        metavar="E[,E...]",
        help="the controllers' largest turn, radians, in [0, pi/2] (default theirs, not swept)",
    )
    _add_sim_args(p, grid=True)
    _add_robot_args(p)
    s = p.add_argument_group("episodes")
    s.add_argument(
        "--n", type=_int_at_least(1), default=500, metavar="N", help="episodes per configuration (default 500)"
    )
    s.add_argument("--seed", type=_seed, default=0, metavar="S", help="random seed, jax.random.key(S) (default 0)")
    _add_chunk_arg(s, 4096)
    p.add_argument(
        "--heatmap",
        type=_heatmap_axes,
        default=None,
        metavar="X,Y",
        help="the two axes of the heatmaps, e.g. d_max,v0 (default: the first two swept numeric axes)",
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory (created; reruns resume)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress or information on stderr")
    p.set_defaults(func=_cmd_sweep)


def _sweep_value(v) -> str:
    if isinstance(v, (list, tuple)):
        return ":".join(_sweep_value(x) for x in v)
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def _num(v) -> str:
    return "-" if v is None else f"{v:.3g}"


def sweep_table(rows: list, keys: list, *, arm: bool = False) -> str:
    """One line per configuration: its grid values, then success (with its 95 % interval),
    the other outcome rates (%), the median time ratio and the smallest clearance."""
    rates = ["collision", "out_of_bounds"] + (["joint_limit"] if arm else []) + ["timeout"]
    head = list(keys) + ["success % [95% CI]"] + [f"{r.replace('_', ' ')} %" for r in rates]
    head += ["time ratio", "min clear"]
    body = []
    for r in rows:
        lo, hi = r["success_ci95"]
        line = [_sweep_value(r[k]) for k in keys]
        line.append(f"{_pct(r['success_rate'])} [{_pct(lo)}, {_pct(hi)}]")
        line += [_pct(r[f"{name}_rate"]) for name in rates]
        line += [_num(r["time_ratio_median"]), _num(r["min_clearance_min"])]
        body.append(line)
    widths = [max(len(x) for x in col) for col in zip(head, *body)]
    fmt = "  ".join(f"{{:<{w}}}" if j < len(keys) else f"{{:>{w}}}" for j, w in enumerate(widths))
    return "\n".join(fmt.format(*line) for line in [head, *body])


def _cmd_sweep(args) -> int:
    from jaxnav.runs._sweep import sweep
    from jaxnav.viz._sweep import plot_heatmap, plot_success_vs

    _check_params(args, args.controllers)
    out_dir = args.out
    robot = make_robot(args)
    base = SimConfig(
        dt=_SIM.dt,
        steps=args.steps or 1,
        v0=_SIM.v0,
        d_max=_SIM.d_max,
        robot_radius=args.robot_radius,
        target_radius=args.target_radius,
        save_every=0,
        walls=bool(args.walls),
    )
    base.validate()
    wbase = WorkspaceConfig(robot_radius=args.robot_radius, target_radius=args.target_radius)
    grid = {"controller": list(args.controllers)}
    for arg, key, _, _ in SWEEP_AXES:
        if getattr(args, arg) is not None:
            grid[key] = list(getattr(args, arg))
    for k in grid.get("n_obstacles", [None]):  # every obstacle setting must be drawable, before any work
        for rr in grid.get("radius_range", [None]):
            c = dataclasses.replace(
                wbase, **({} if k is None else {"n_obstacles": (k, k)}), **({} if rr is None else {"radius_range": rr})
            )
            try:
                c.check()
            except JaxnavError as e:
                which = [f"--obstacles {k}"] if k is not None else []
                which += [f"--radius-ranges {rr[0]:g}:{rr[1]:g}"] if rr is not None else []
                raise JaxnavError(f"{' with '.join(which) or 'workspaces'}: {e}") from None
    numeric = [key for _, key, _, num in SWEEP_AXES if num and key in grid]
    if args.heatmap is not None:
        for key in args.heatmap:
            if key not in grid:
                flag = next(f for _, k, f, _ in SWEEP_AXES if k == key)
                raise JaxnavError(f"--heatmap: {key} is not swept (give {flag} with several values)")
        axes = args.heatmap
    else:
        several = [key for key in numeric if len(grid[key]) > 1]
        axes = tuple(several[:2]) if len(several) >= 2 else None
    # Controllers without --eps-max (a grid axis here): their own defaults.
    plain = argparse.Namespace(params=args.params, eps_max=None)
    controllers = {name: make_controller(plain, name) for name in args.controllers}
    # One horizon serves the whole grid: that of the smallest dt and v0 (the sweep rounds it to 64).
    _check_horizon_bound(
        args,
        wbase,
        dt=min(grid.get("dt", [_SIM.dt])),
        v0=min(grid.get("v0", [_SIM.v0])),
        target_radius=args.target_radius,
        multiple=64,
    )
    settings = len(grid.get("n_obstacles", [None])) * len(grid.get("radius_range", [None]))
    k = max(grid.get("n_obstacles", [wbase.n_obstacles[1]]))
    _check_sampling_memory(
        settings * args.n, k, f"--n {args.n:,} workspaces for each of {settings} obstacle setting(s)", _EPISODE_BYTES
    )
    io.probe_output(out_dir)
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
        out_dir=out_dir,
        progress=not args.quiet,
    )
    written = [out_dir / "sweep.csv", out_dir / "sweep.json"]
    if len(grid.get("n_obstacles", [])) > 1:
        fig = plot_success_vs(result.rows, "n_obstacles", path=out_dir / "success_vs_obstacles.png")
        plt.close(fig)
        written.append(out_dir / "success_vs_obstacles.png")
    if axes is not None:
        for name in args.controllers:
            path = out_dir / f"heatmap_{name}_{axes[0]}_{axes[1]}.png"
            plt.close(plot_heatmap(result.rows, axes[0], axes[1], name, path=path))
            written.append(path)
    else:
        _info(args, "no heatmap: fewer than two numeric axes have several values (see --heatmap)")
    types = len({type(c) for c in controllers.values()})
    print(
        f"sweep: {len(result.rows)} configurations x {args.n:,} episodes, {result.steps:,} RK4 steps, "
        f"{result.compilations} compilation{'s' * (result.compilations != 1)} "
        f"({types} controller type{'s' * (types != 1)}), {result.seconds:.1f} s"
    )
    print(sweep_table(result.rows, list(grid), arm=isinstance(robot, RPArm)))
    _info(args, "wrote " + ", ".join(str(p) for p in written))
    return 0


# ----------------------------------------------------------------------------- finetune


def _add_finetune(subparsers) -> None:
    from jaxnav.learn._finetune import FinetuneConfig

    fc = FinetuneConfig()
    p = subparsers.add_parser(
        "finetune",
        help="fine-tune a saved MLP controller by gradient descent through differentiable rollouts",
        description="Loads an MLP controller (--params, from jaxnav train), tunes its network weights by\n"
        "Adam on a smooth loss of RK4 rollouts (progress to the target, time, a clearance barrier;\n"
        "truncated backpropagation in windows of --window steps) on fresh random workspaces every\n"
        "iteration, then evaluates the controller before and after on --eval-n held-out workspaces\n"
        "(drawn from a key different from training's). Writes, atomically:\n"
        "  DIR/finetuned.npz        the tuned controller (use with --controller mlp --params)\n"
        "  DIR/history.json, .csv   loss and gradient norm per iteration\n"
        "  DIR/learning_curve.png   the learning curve\n"
        "  DIR/finetune.json        the summaries before and after, settings and versions\n"
        "and prints the two summaries side by side.",
        epilog="example:\n  jaxnav finetune --params net.npz --iterations 150 --batch 128 --steps 800 --window 100 "
        "--out runs/ft",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--params", type=Path, required=True, metavar="FILE", help="the MLP controller to start from")
    g = p.add_argument_group("training")
    g.add_argument(
        "--iterations",
        type=_int_at_least(1),
        default=fc.iterations,
        metavar="N",
        help=f"optimiser steps (default {fc.iterations})",
    )
    g.add_argument(
        "--batch",
        type=_int_at_least(1),
        default=fc.batch,
        metavar="B",
        help=f"fresh random workspaces per step (default {fc.batch})",
    )
    g.add_argument(
        "--steps",
        type=_steps,
        default=fc.steps,
        metavar="T",
        help=f"RK4 steps of each training episode (default {fc.steps})",
    )
    g.add_argument(
        "--window",
        type=_int_at_least(1),
        default=fc.window,
        metavar="W",
        help=f"truncated-backpropagation window, steps (default {fc.window})",
    )
    g.add_argument("--lr", type=_positive, default=fc.lr, metavar="LR", help=f"Adam learning rate (default {fc.lr:g})")
    g.add_argument(
        "--clip-norm",
        type=_positive,
        default=fc.clip_norm,
        metavar="C",
        help=f"global gradient-norm clip (default {fc.clip_norm:g})",
    )
    g.add_argument(
        "--w-anchor",
        type=_non_negative,
        default=fc.w_anchor,
        metavar="W",
        help="weight of the anchor term, the squared turn-angle change from the starting controller "
        f"along the trajectory (default {fc.w_anchor:g}: off)",
    )
    g.add_argument(
        "--tune",
        choices=TUNE_CHOICES,
        default="weights",
        help="what to tune: both networks' weights and biases (default), the turn scale eps_max alone "
        "(the imitation MLP's saturated outputs keep its largest turn below pi/2), both, or the "
        "output layers of both networks",
    )
    g.add_argument(
        "--obstacles",
        type=_int_range,
        default=_WS.n_obstacles,
        metavar="MIN:MAX",
        help=f"obstacles per workspace, training and evaluation (default {_WS.n_obstacles[0]}:{_WS.n_obstacles[1]})",
    )
    g.add_argument(
        "--radius-range",
        type=_float_range,
        default=_WS.radius_range,
        metavar="A:B",
        help=f"obstacle radii (default {_WS.radius_range[0]:g}:{_WS.radius_range[1]:g})",
    )
    g.add_argument(
        "--seed",
        type=_seed,
        default=0,
        metavar="S",
        help="random seed: training and held-out workspaces come from split(key(S)) (default 0)",
    )
    g.add_argument(
        "--val-n",
        type=_int_at_least(0),
        default=0,
        metavar="N",
        help="keep the iterate with the fewest collisions on N validation workspaces among those whose "
        "validation success did not drop (default 0: keep the last iterate)",
    )
    g.add_argument(
        "--val-every",
        type=_int_at_least(1),
        default=10,
        metavar="K",
        help="iterations between validations (default 10)",
    )
    g.add_argument(
        "--pool-n",
        type=_int_at_least(0),
        default=0,
        metavar="N",
        help="draw N more training workspaces, keep those where the starting controller collides or "
        "passes within --pool-clearance (within --steps), and mix them into every batch (default 0: none)",
    )
    g.add_argument(
        "--pool-clearance", type=_non_negative, default=0.1, metavar="C", help="near-miss clearance (default 0.1)"
    )
    g.add_argument(
        "--pool-fraction",
        type=_non_negative,
        default=0.5,
        metavar="F",
        help="share of each batch taken from the pool, in [0, 1] (default 0.5)",
    )
    e = p.add_argument_group("held-out evaluation")
    e.add_argument(
        "--eval-n", type=_int_at_least(1), default=1000, metavar="N", help="held-out workspaces (default 1000)"
    )
    e.add_argument(
        "--eval-steps",
        type=_steps,
        default=None,
        metavar="T",
        help="RK4 steps of the evaluation (default: sized from t*, see --horizon-factor)",
    )
    _add_chunk_arg(e)
    _add_sim_args(p, steps=False)
    _add_robot_args(p)
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory (created)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress or information on stderr")
    p.set_defaults(func=_cmd_finetune)


def side_by_side(before: dict, after: dict, title: str = "") -> str:
    """Two summaries (`Summary.to_dict()`) in two columns, rates in percent."""
    lines = [title] if title else []
    lines.append(f"{'':<26}{'before':>12}{'after':>12}")
    for name, _ in jaxnav.sim._metrics.RATE_FIELDS:
        key = f"{name}_rate"
        lines.append(f"{name + ' rate':<26}{_pct(before[key]) + '%':>12}{_pct(after[key]) + '%':>12}")
    for key in (
        "time_ratio_median",
        "path_length_ratio_median",
        "min_clearance_min",
        "min_clearance_median",
        "final_distance_median",
    ):
        lines.append(f"{key:<26}{_num(before[key]):>12}{_num(after[key]):>12}")
    key = "lyapunov_monotone_rate"
    lines.append(f"{key:<26}{_pct(before[key]) + '%':>12}{_pct(after[key]) + '%':>12}")
    return "\n".join(lines)


def _cmd_finetune(args) -> int:
    from jaxnav.learn._finetune import FinetuneConfig, finetune, hard_workspaces, tune_mask
    from jaxnav.learn._netfile import load_mlp, save_mlp
    from jaxnav.viz._curves import plot_finetune_history

    out_dir = args.out
    fc = FinetuneConfig(
        iterations=args.iterations,
        batch=args.batch,
        steps=args.steps,
        window=args.window,
        lr=args.lr,
        clip_norm=args.clip_norm,
        w_anchor=args.w_anchor,
    )
    fc.check()
    robot = make_robot(args)
    cfg = SimConfig(
        dt=args.dt,
        steps=args.steps,
        v0=args.v0,
        d_max=args.d_max,
        robot_radius=args.robot_radius,
        target_radius=args.target_radius,
        save_every=0,
        walls=bool(args.walls),
    )
    cfg.validate()
    wcfg = make_workspace_config(args)
    eval_steps = argparse.Namespace(steps=args.eval_steps, horizon_factor=args.horizon_factor)
    _check_horizon_bound(eval_steps, wcfg, dt=cfg.dt, v0=cfg.v0, target_radius=cfg.target_radius)
    n = args.eval_n + args.val_n + args.pool_n + fc.batch
    _check_sampling_memory(n, wcfg.n_obstacles[1], "--eval-n, --val-n, --pool-n and --batch", 2 * _EPISODE_BYTES)
    ctl, meta = load_mlp(args.params)
    io.probe_output(out_dir)
    ctl = strong_leaves(ctl)  # so that training and both evaluations compile once each
    train_key, eval_key = jax.random.split(jax.random.key(args.seed))
    val = None
    if args.val_n:  # a third key: the validation set is apart from training and held-out workspaces
        vws = sample(argparse.Namespace(n=args.val_n, seed=args.seed), robot, wcfg, key=jax.random.fold_in(eval_key, 1))
        quiet = argparse.Namespace(steps=args.eval_steps, horizon_factor=args.horizon_factor, quiet=True)
        val = [(vws, choose_steps(quiet, vws, cfg))]
    ws = sample(argparse.Namespace(n=args.eval_n, seed=args.seed), robot, wcfg, key=eval_key)
    eval_cfg = choose_steps(
        argparse.Namespace(steps=args.eval_steps, horizon_factor=args.horizon_factor, quiet=args.quiet), ws, cfg
    )
    progress = not args.quiet

    pool = None
    if args.pool_n:  # a fourth key, apart from training, validation and held-out workspaces
        mined = sample(
            argparse.Namespace(n=args.pool_n, seed=args.seed), robot, wcfg, key=jax.random.fold_in(eval_key, 2)
        )
        pool, mined_summary = hard_workspaces(ctl, mined, cfg, robot, clearance=args.pool_clearance)
        _info(
            args,
            f"pool: {pool.batch_size:,} of {args.pool_n:,} workspaces with a collision or a near miss "
            f"(collision rate {100 * mined_summary.collision_rate:.2f} % within {cfg.steps} steps)",
        )
        if pool.batch_size == 0:
            pool = None
    _info(args, f"evaluating {args.params} on {args.eval_n:,} held-out workspaces")
    before = evaluate(ws, ctl, eval_cfg, robot, chunk_size=args.chunk_size, progress=progress)
    t0 = time.perf_counter()
    tuned, history = finetune(
        ctl,
        train_key,
        cfg=cfg,
        ws_config=wcfg,
        fc=fc,
        robot=robot if isinstance(robot, RPArm) else None,
        val=val,
        val_every=args.val_every,
        pool=pool,
        pool_fraction=args.pool_fraction,
        trainable=tune_mask(args.tune),
        progress=progress,
    )
    train_s = time.perf_counter() - t0
    _info(args, f"evaluating the tuned controller on the same {args.eval_n:,} held-out workspaces")
    after = evaluate(ws, tuned, eval_cfg, robot, chunk_size=args.chunk_size, progress=progress)

    settings = dict(
        command="finetune",
        argv=list(getattr(args, "argv", [])),
        params=str(args.params),
        finetune=dataclasses.asdict(fc),
        sim=dataclasses.asdict(cfg),
        eval_sim=dataclasses.asdict(eval_cfg),
        workspace=dataclasses.asdict(wcfg),
        robot=dict(name=args.robot, **_scalar_fields(robot)),
        seed=args.seed,
        keys="training from split(key(seed))[0] folded with the iteration, held-out from split(key(seed))[1]",
        eval_n=args.eval_n,
        tune=args.tune,
        pool=dict(
            n=args.pool_n,
            kept=0 if pool is None else pool.batch_size,
            clearance=args.pool_clearance,
            fraction=args.pool_fraction,
        ),
        eval_steps_auto=args.eval_steps is None,
        train_s=round(train_s, 3),
        eps_max=dict(before=float(ctl.eps_max), after=float(tuned.eps_max)),
    )
    _make_out_dir(out_dir)
    info = dict(
        finetuned_from=str(args.params),
        source_info=meta.get("info", {}),
        finetune=dataclasses.asdict(fc),
        seed=args.seed,
        final_loss=history["loss"][-1],
        before=before.to_dict(),
        after=after.to_dict(),
    )
    save_mlp(out_dir / "finetuned.npz", tuned, info=info)
    its = list(range(1, len(history["loss"]) + 1))
    io.write_json(out_dir / "history.json", dict(iteration=its, **history))
    io.write_csv(
        out_dir / "history.csv",
        [
            dict(iteration=i, loss=l, grad_norm=g, seconds=t)
            for i, l, g, t in zip(its, history["loss"], history["grad_norm"], history["seconds"])
        ],
    )
    fig = plot_finetune_history(history, out_dir / "learning_curve.png", title=f"fine-tuning {args.params.name}")
    plt.close(fig)
    record = dict(before=before.to_dict(), after=after.to_dict(), settings=settings, versions=_versions())
    io.write_json(out_dir / "finetune.json", record)
    title = (
        f"{args.params.name} before and after {fc.iterations} iterations, on {args.eval_n:,} held-out "
        f"workspaces, {eval_cfg.steps:,} steps"
    )
    print(side_by_side(before.to_dict(), after.to_dict(), title))
    _info(args, f"wrote {out_dir / 'finetuned.npz'}, finetune.json, history.json/.csv and learning_curve.png")
    return 0


# ----------------------------------------------------------------------------- reproduce


def _add_reproduce(subparsers) -> None:
    p = subparsers.add_parser(
        "reproduce",
        help="the main job: re-create the paper's results and the Monte Carlo tables",
        description="Makes teacher data (the paper's ten-workspace preset and a large one), trains ANN1 and\n"
        "ANN2, evaluates teacher, MLP and APF on fresh workspaces for the point mass and the RP arm,\n"
        "draws the Fig. 7 and Fig. 9 scenarios, checks Lemma 1, Claims 1-3 and Theorem 1, and writes\n"
        "DIR/report.md, DIR/results.json, CSV tables and PNG figures. The numbers depend on --seed only.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--out", type=Path, required=True, help="output directory")
    size = p.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_const", const="quick", dest="preset", help="small sizes, ~1 minute")
    size.add_argument(
        "--full",
        action="store_const",
        const="full",
        dest="preset",
        help="100,000 episodes per table and a wider network",
    )
    p.add_argument("--seed", type=_seed, default=0, help="the seed every random draw derives from (default 0)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=_cmd_reproduce, preset="default")


def _cmd_reproduce(args) -> int:
    from jaxnav.paper._reproduce import reproduce

    out_dir = io.probe_output(args.out)
    reproduce(out_dir, preset=args.preset, seed=args.seed, progress=not args.quiet)
    print(f"jaxnav reproduce: wrote {out_dir / 'report.md'}, results.json, point_mass.csv, arm.csv, figures/")
    return 0


def _add_benchmark(subparsers) -> None:
    from jaxnav.bench import _benchmark as benchmark

    benchmark.add_parser(subparsers)


# ----------------------------------------------------------------------------- main

COMMANDS = (_add_evaluate, _add_plot, _add_sweep, _add_finetune, _add_reproduce, _add_benchmark)
EXTERNAL_COMMANDS = tuple(
    f
    for f in (getattr(cli_nn, "add_parsers", None), importlib.import_module("jaxnav.cli._suite").add_parsers)
    if f is not None
)
"""`add_parsers(subparsers)` of other modules: `jaxnav.cli` (teach, train, record)."""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="jaxnav: batched JAX simulation of a neural navigation controller.")
    parser.add_argument("--version", action="version", version=f"jaxnav {jaxnav.__version__} (jax {jax.__version__})")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in COMMANDS + EXTERNAL_COMMANDS:
        add(subparsers)
    return parser


def main(argv=None) -> int:
    """Runs the command line; returns 0, or exits with status 2 on bad input (one line on stderr)."""
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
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
    except OverflowError as e:  # a number beyond what a check foresaw: still one line, not a traceback
        _fail(f"a value is too large for the simulator ({e})")
