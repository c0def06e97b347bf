"""The command line's options, each defined once.

Argument types (`int_at_least`, `steps`, `seed`, `positive`, `int_range`, ...) check
a value as argparse parses it, so a bad value is one line naming the flag. The
simulation and sampling options are built from the fields of `SimConfig` and
`WorkspaceConfig` (`SIM_OPTIONS`, `WORKSPACE_OPTIONS`: flag, type, metavar and help
per field; the default is the field's own), so every command spells a setting
the same way and `sim_config` / `workspace_config` are the one place where the
configs are built from parsed options.

`--obstacles` is a range everywhere a workspace is drawn: `MIN:MAX`, or `N` for
`N:N`. (`sweep --obstacles` is a grid axis instead: a list of exact counts.)
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

from jaxnav._checks import MAX_STEPS, check_eps_max
from jaxnav._errors import JaxnavError
from jaxnav.runs._evaluate import CHUNK_SIZE
from jaxnav.sim._config import SimConfig
from jaxnav.sim._robots import RPArm
from jaxnav.sim._workspace import WorkspaceConfig

CONTROLLERS = ("teacher", "teacher-aware", "apf", "mlp")
ROBOTS = ("point", "arm")

# ----------------------------------------------------------------------------- argument types


def int_at_least(lo: int) -> Callable[[str], int]:
    """An argument type: an integer >= `lo`."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"need an integer >= {lo}, got {text!r}") from None
        if value < lo:
            raise argparse.ArgumentTypeError(f"need an integer >= {lo}, got {value}")
        return value

    return parse


def step_count(text: str) -> int:
    """A step count in [1, MAX_STEPS]: the integrator counts steps in int32."""
    value = int_at_least(1)(text)
    if value > MAX_STEPS:
        raise argparse.ArgumentTypeError(
            f"need at most {MAX_STEPS:,} steps (the integrator counts in int32), got {value:,}"
        )
    return value


def seed(text: str) -> int:
    """A seed in [0, 2^32): without x64, JAX keeps only the low 32 bits, so larger seeds would collide."""
    value = int_at_least(0)(text)
    if value >= 2**32:
        raise argparse.ArgumentTypeError(f"need a seed below 2^32, got {value}")
    return value


def number(text: str) -> float:
    """A finite number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"need a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"need a finite number, got {text!r}")
    return value


def positive(text: str) -> float:
    """A finite number > 0."""
    value = number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value:g}")
    return value


def non_negative(text: str) -> float:
    """A finite number >= 0."""
    value = number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value:g}")
    return value


def share(text: str) -> float:
    """A share in [0, 1)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"need a share in [0, 1), got {text!r}") from None
    if not 0 <= value < 1:
        raise argparse.ArgumentTypeError(f"need a share in [0, 1), got {text!r}")
    return value


def eps_max(text: str) -> float:
    """The controllers' own limit (`jaxnav._checks.check_eps_max`), as an argparse error."""
    value = number(text)
    try:
        check_eps_max(value)
    except JaxnavError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("eps_max: ")) from None
    return value


def int_range(text: str) -> tuple[int, int]:
    """`MIN:MAX` (or `N` for `N:N`), integers with 0 <= MIN <= MAX."""
    parts = text.split(":")
    try:
        lo, hi = (int(parts[0]), int(parts[-1])) if len(parts) in (1, 2) else (None, None)
    except ValueError:
        lo = hi = None
    if lo is None or not 0 <= lo <= hi:
        raise argparse.ArgumentTypeError(f"expected MIN:MAX with integers 0 <= MIN <= MAX, got {text!r}")
    return lo, hi


def float_range(text: str) -> tuple[float, float]:
    """`A:B`, finite numbers with 0 < A <= B."""
    parts = text.split(":")
    try:
        lo, hi = (float(parts[0]), float(parts[1])) if len(parts) == 2 else (math.nan, math.nan)
    except ValueError:
        lo = hi = math.nan
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise argparse.ArgumentTypeError(f"expected A:B with finite numbers 0 < A <= B, got {text!r}")
    return lo, hi


def point(text: str) -> tuple[float, float]:
    """`X,Y`, finite numbers."""
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected X,Y, got {text!r}")
    return number(parts[0]), number(parts[1])


def controller_name(text: str) -> str:
    """One of `CONTROLLERS`."""
    if text not in CONTROLLERS:
        raise argparse.ArgumentTypeError(f"unknown controller {text!r} (choose from {', '.join(CONTROLLERS)})")
    return text


def controller_list(text: str) -> list[str]:
    """`NAME[,NAME...]` of `CONTROLLERS`, none twice."""
    names = [t.strip() for t in text.split(",")]
    for name in names:
        controller_name(name)
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"controller named twice in {text!r}")
    return names


def list_of(parse: Callable, what: str) -> Callable[[str], list]:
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


def host_port(text: str) -> str:
    """`HOST:PORT` with a port in 1..65535."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return text


# ----------------------------------------------------------------------------- the configs' options


@dataclasses.dataclass(frozen=True)
class Option:
    """How the command line spells one config field: its flag, argument type, metavar and help."""

    flag: str
    parse: Callable[[str], object]
    metavar: str
    help: str


# `SimConfig` fields set from the command line (besides `walls`, a switch; `steps` and
# `save_every` are the commands' own). The destination of each flag is the field's name.
SIM_OPTIONS = {
    "dt": Option("--dt", positive, "DT", "RK4 step, s"),
    "v0": Option("--v0", positive, "V", "initial speed |v0| of eq. (2)"),
    "d_max": Option("--d-max", non_negative, "D", "clearance below which the robot turns, Rule 2"),
    "robot_radius": Option("--robot-radius", non_negative, "RT", "protective radius rt"),
    "target_radius": Option("--target-radius", positive, "RT", "target radius rT"),
}
# `WorkspaceConfig` fields set from the command line; `robot_radius` and `target_radius`
# come from the simulation options, so that the two configs agree.
WORKSPACE_OPTIONS = {
    "n_obstacles": Option(
        "--obstacles", int_range, "MIN:MAX", "obstacle count per workspace, drawn uniformly; N means N:N"
    ),
    "radius_range": Option("--radius-range", float_range, "A:B", "obstacle radii, drawn uniformly"),
}
GRID_FIELDS = ("dt", "v0", "d_max")  # the simulation options that `sweep` takes as comma-separated axes


def field_default(config: type, field: str):
    """The default of `field` of the dataclass `config`."""
    return next(f.default for f in dataclasses.fields(config) if f.name == field)


def show(value) -> str:
    """A default as the command line writes it: `1:2.5` for a range, `0.1` for a number."""
    if isinstance(value, tuple):
        return ":".join(show(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def _add(group, field: str, option: Option, value, *, grid: bool = False, given: bool = False) -> None:
    """Adds `option` for `field`, whose default is `value` (None with `given`: "not given")."""
    if grid:
        group.add_argument(
            option.flag,
            dest=field,
            type=list_of(option.parse, "numbers"),
            default=None,
            metavar=f"{option.metavar}[,{option.metavar}...]",
            help=f"{option.help} (comma-separated values are swept; default {show(value)}, not swept)",
        )
        return
    group.add_argument(
        option.flag,
        dest=field,
        type=option.parse,
        default=None if given else value,
        metavar=option.metavar,
        help=f"{option.help} (default {show(value)})",
    )


def add_horizon_options(p, *, steps_help: str, factor: float = 3.0, steps: bool = True) -> None:
    """`--steps` (unless `steps` is False) and `--horizon-factor`: a fixed horizon, or one sized from t*."""
    if steps:
        p.add_argument("--steps", type=step_count, default=None, metavar="T", help=steps_help)
    p.add_argument(
        "--horizon-factor",
        type=positive,
        default=factor,
        metavar="F",
        help=f"without --steps, the horizon is F times the slowest t* (default {factor:g})",
    )


def add_sim_options(p, *, grid: bool = False, steps: bool = True, horizon: bool = True) -> None:
    """The simulation options, `SIM_OPTIONS` and `--walls`, in a group "simulation".

    Args:
        p: the parser.
        grid: `--dt`, `--v0` and `--d-max` take comma-separated lists (sweep axes; None when not given).
        steps: with `--steps` (a fixed horizon).
        horizon: with `--steps` and `--horizon-factor` at all.
    """
    g = p.add_argument_group("simulation")
    if horizon:
        add_horizon_options(
            g, steps_help="RK4 steps (default: sized from the obstacle-free time t*, see --horizon-factor)", steps=steps
        )
    for field, option in SIM_OPTIONS.items():
        _add(g, field, option, field_default(SimConfig, field), grid=grid and field in GRID_FIELDS)
    g.add_argument(
        "--walls",
        action="store_true",
        help="the controller sees the four walls as obstacles (SimConfig.walls; default off, the paper's rules)",
    )


def add_workspace_options(p, fields=tuple(WORKSPACE_OPTIONS), *, given: bool = False) -> None:
    """The sampling options of `fields` (`WORKSPACE_OPTIONS`), in the current group of `p`.

    With `given`, `--obstacles` defaults to None ("not given"; plot rejects it beside --scenario).
    """
    for field in fields:
        option, value = WORKSPACE_OPTIONS[field], field_default(WorkspaceConfig, field)
        _add(p, field, option, value, given=given and field == "n_obstacles")


def add_sampling_options(p, *, seed_default, n_default, n_help: str = "") -> None:
    """`--seed`, `--n` and the workspace options. Defaults of None mean "not given" (plot uses
    that to reject them beside `--scenario`); `n_help` then says what the default is."""
    g = p.add_argument_group("sampled workspaces")
    seed_help = "" if seed_default is None else f" (default {seed_default})"
    g.add_argument(
        "--seed", type=seed, default=seed_default, metavar="S", help=f"random seed, jax.random.key(S){seed_help}"
    )
    n_help = n_help or ("" if n_default is None else f" (default {n_default})")
    g.add_argument("--n", type=int_at_least(1), default=n_default, metavar="N", help=f"number of workspaces{n_help}")
    add_workspace_options(g, given=seed_default is None)


def add_params_option(p) -> None:
    """`--params FILE`: the network of the mlp controller."""
    p.add_argument(
        "--params",
        type=Path,
        default=None,
        metavar="FILE",
        help="network file of the mlp controller (from jaxnav train or jaxnav finetune)",
    )


def add_controller_options(p, *, several: bool = False) -> None:
    """`--controller` (one name, or with `several` a list), `--eps-max` and `--params`."""
    if several:
        p.add_argument(
            "--controller",
            type=controller_list,
            default=["teacher"],
            metavar="NAME[,NAME...]",
            help=f"controllers to draw on the same workspaces, from {', '.join(CONTROLLERS)} (default teacher)",
        )
    else:
        p.add_argument(
            "--controller",
            type=controller_name,
            default="teacher",
            metavar="NAME",
            help=f"one of {', '.join(CONTROLLERS)} (default teacher)",
        )
    p.add_argument(
        "--eps-max",
        type=eps_max,
        default=None,
        metavar="E",
        help="largest turn angle, radians, in [0, pi/2] (default the controller's, pi/2)",
    )
    add_params_option(p)


def add_robot_options(p, *, default: str | None = "point", robot_help: str = "point mass (default) or RP arm") -> None:
    """`--robot` and the arm's `--r1`, `--r-max`, `--base` (defaults those of `RPArm`)."""
    arm = RPArm()
    g = p.add_argument_group("robot")
    g.add_argument("--robot", choices=ROBOTS, default=default, help=robot_help)
    g.add_argument("--r1", type=positive, default=arm.r1, help=f"arm: revolute link length (default {arm.r1:g})")
    g.add_argument("--r-max", type=positive, default=arm.r_max, help=f"arm: prismatic stroke (default {arm.r_max:g})")
    g.add_argument(
        "--base",
        type=point,
        default=arm.base,
        metavar="X,Y",
        help=f"arm: base position (default {arm.base[0]:g},{arm.base[1]:g})",
    )


def add_chunk_option(p, default: int = CHUNK_SIZE) -> None:
    """`--chunk-size C`: episodes per compiled call."""
    p.add_argument(
        "--chunk-size",
        type=int_at_least(1),
        default=default,
        metavar="C",
        help=f"episodes per compiled call (default {default})",
    )


def add_out_option(p, what: str = "output directory (created)", metavar: str = "DIR") -> None:
    """`--out` (required)."""
    p.add_argument("--out", type=Path, required=True, metavar=metavar, help=what)


def add_quiet_option(p, what: str = "no progress or information on stderr") -> None:
    """`-q/--quiet`."""
    p.add_argument("-q", "--quiet", action="store_true", help=what)


# ----------------------------------------------------------------------------- configs from options


def sim_config(args: argparse.Namespace, **fields) -> SimConfig:
    """The validated `SimConfig` of the simulation options in `args`.

    Args:
        args: parsed options; every `SIM_OPTIONS` field and `walls` found in it is used.
        **fields: the other fields (`steps`, `save_every`) or values that replace an option's.

    Raises:
        JaxnavError: for a config that `SimConfig.validate` refuses.
    """
    given = vars(args)
    values = {name: given[name] for name in SIM_OPTIONS if name in given}
    values["walls"] = bool(given.get("walls", False))
    values.update(fields)
    cfg = SimConfig(**values)
    cfg.validate()
    return cfg


def workspace_config(args: argparse.Namespace, *, check: bool = True, **fields) -> WorkspaceConfig:
    """The `WorkspaceConfig` of the sampling options in `args`; radii agree with the `SimConfig`.

    Args:
        args: parsed options; every `WORKSPACE_OPTIONS` field found in it (and not None),
            `robot_radius` and `target_radius` are used.
        check: refuse a config that `WorkspaceConfig.check` refuses.
        **fields: values that replace an option's.
    """
    given = vars(args)
    values = {name: given[name] for name in WORKSPACE_OPTIONS if given.get(name) is not None}
    values.update(robot_radius=given["robot_radius"], target_radius=given["target_radius"], **fields)
    wcfg = WorkspaceConfig(**values)
    if check:
        wcfg.check()
    return wcfg
