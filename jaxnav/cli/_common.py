"""What the command handlers share: controllers and robots by name, sampling, the horizon,
the checks that refuse a command before any work, and the output folders held for a command.

Every function takes values, not parsed `args`, so that a handler reads its options
once and passes on what each step needs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import shutil
import sys
from pathlib import Path

import jax
import numpy as np

from jaxnav._checks import check_memory
from jaxnav._errors import JaxnavError
from jaxnav.cli._options import CONTROLLERS, ROBOTS
from jaxnav.runs import _io as io
from jaxnav.sim._config import (
    SimConfig,
    check_horizon,
    horizon_steps,
    obstacle_free_time,
    step_length_message,
    trajectory_bytes,
)
from jaxnav.sim._controllers import APFController, TeacherController, strong_leaves
from jaxnav.sim._robots import PointMass, RPArm
from jaxnav.sim._workspace import WorkspaceConfig, sample_shares, sample_workspaces

PROG = "jaxnav"


def info(quiet: bool, message: str) -> None:
    """`jaxnav: MESSAGE` on stderr, unless `quiet`."""
    if not quiet:
        print(f"{PROG}: {message}", file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- factories


def load_mlp_controller(path, round_direction: bool | None = None):
    """The `MLPController` saved in `path` (by `jaxnav train`, `jaxnav finetune` or `save_mlp`).

    Raises:
        JaxnavError: for a missing, truncated, corrupted or mismatched file.
    """
    from jaxnav.learn._netfile import load_mlp

    return load_mlp(path, round_direction=round_direction)[0]


def make_controller(name: str, *, eps_max: float | None = None, params: Path | None = None):
    """The controller called `name`.

    `teacher` (the paper's rules), `teacher-aware` (`TeacherController(target_aware=True)`:
    no turn for an obstacle beyond the target) and `apf` take `eps_max`; `mlp` loads the
    network file `params` (and takes `eps_max` too, overriding the saved one). A new
    controller is one more branch here and one more name in `CONTROLLERS`.

    Args:
        name: one of `CONTROLLERS`.
        eps_max: the largest turn, radians; None keeps the controller's own.
        params: the network file of `mlp`.
    """
    eps = {} if eps_max is None else dict(eps_max=eps_max)
    if name == "teacher":
        return TeacherController(**eps)
    if name == "teacher-aware":
        return TeacherController(target_aware=True, **eps)
    if name == "apf":
        return APFController(**eps)
    if name == "mlp":
        if params is None:
            raise JaxnavError("--controller mlp: needs --params FILE, a network saved by jaxnav train")
        ctl = load_mlp_controller(params)
        return strong_leaves(ctl.replace(**eps) if eps else ctl)
    raise JaxnavError(f"--controller: unknown controller {name!r} (choose from {', '.join(CONTROLLERS)})")


def check_params(params: Path | None, names) -> None:
    """`--params` belongs to the mlp controller: refuse it when no mlp controller is run."""
    if params is not None and "mlp" not in names:
        raise JaxnavError("--params: goes with the mlp controller (--controller mlp)")


def make_robot(kind: str = "point", *, r1: float | None = None, r_max: float | None = None, base=None):
    """`PointMass()` for `point`, `RPArm(r1, r_max, base)` for `arm` (None: `RPArm`'s default)."""
    if kind == "point":
        return PointMass()
    if kind == "arm":
        arm = RPArm()
        return RPArm(
            r1=arm.r1 if r1 is None else r1,
            r_max=arm.r_max if r_max is None else r_max,
            base=arm.base if base is None else tuple(base),
        )
    raise JaxnavError(f"--robot: unknown robot {kind!r} (choose from {', '.join(ROBOTS)})")


def arm_hint(arm: RPArm) -> str:
    """What a sampling failure with the arm also needs."""
    return f"start and target must also lie in the arm's reach, {arm.r1:g} < |x - base| < {arm.r1 + arm.r_max:g}"


def with_arm_hint(error: JaxnavError, robot) -> JaxnavError:
    """`error`, with `arm_hint` appended when `robot` is an arm."""
    if not isinstance(robot, RPArm):
        return error
    return JaxnavError(f"{error}; with --robot arm, {arm_hint(robot)}")


def sample(n: int, robot, wcfg: WorkspaceConfig, *, seed: int | None = None, key=None, shares: int = 1):
    """`n` workspaces from `jax.random.key(seed)` (or `key`), reachable by the arm if `robot` is one.

    With `shares = P`, drawn as the P parts of a P-process run (`sample_shares`).
    """
    key = jax.random.key(seed) if key is None else key
    if shares > 1 and n % shares:
        raise JaxnavError(f"--shares: {shares} does not divide --n {n}")
    try:
        if shares > 1:
            return sample_shares(key, n, wcfg, shares=shares, robot=robot)
        return sample_workspaces(key, n, wcfg, robot=robot)
    except JaxnavError as e:
        raise with_arm_hint(e, robot) from None


def horizon_message(ws, cfg: SimConfig, factor: float) -> str:
    """The information line of a horizon of `cfg.steps` chosen as `factor` times the slowest t* of `ws`."""
    d0 = np.linalg.norm(np.asarray(ws.target) - np.asarray(ws.start), axis=-1)
    t_star = float(np.max(obstacle_free_time(d0, cfg.v0, cfg.target_radius)))
    return (
        f"horizon: {cfg.steps:,} steps of dt = {cfg.dt:g} s ({cfg.steps * cfg.dt:,.1f} s, {factor:g} x the "
        f"slowest obstacle-free t* = {t_star:,.1f} s); --steps overrides"
    )


def choose_steps(ws, cfg: SimConfig, *, steps: int | None, horizon_factor: float, quiet: bool = False) -> SimConfig:
    """`cfg` with `steps`, or with a horizon of `horizon_factor` times the slowest `t*` of `ws`."""
    if steps is not None:
        return cfg.replace(steps=steps)
    cfg = cfg.replace(steps=horizon_steps(ws, cfg, factor=horizon_factor))
    info(quiet, horizon_message(ws, cfg, horizon_factor))
    return cfg


# ----------------------------------------------------------------------------- checks before the work

STEPS_HINT = "take a larger --dt, a smaller --horizon-factor or a fixed --steps"


STEP_WARNING = "dt: a step of"
"""How the library's step-length warning starts; the command line prints its own instead (`warn_step_length`)."""


def warn_step_length(wcfg: WorkspaceConfig, cfg: SimConfig) -> None:
    """One line on stderr when a step of `cfg.dt` can cross a whole obstacle that `wcfg` may draw.

    The bound is the smallest radius of `wcfg.radius_range` (see
    `jaxnav.sim.largest_safe_dt`); the line names the largest safe `dt`. Printed before
    any workspace is drawn; the library's own warning on the drawn obstacles is then
    not shown (`main` filters it), so a run prints one line.
    """
    if wcfg.n_obstacles[1] < 1:
        return
    message = step_length_message(cfg, float(wcfg.radius_range[0]), "the smallest radius --radius-range allows")
    if message is not None:
        print(f"{PROG}: warning: {message}", file=sys.stderr, flush=True)


def check_horizon_bound(
    wcfg: WorkspaceConfig,
    cfg: SimConfig,
    *,
    steps: int | None,
    horizon_factor: float,
    multiple: int = 1,
    warn: bool = True,
) -> int:
    """Without `steps`, refuses a horizon that overflows the step counter before any workspace is drawn.

    The bound is the horizon of the closest start and target that sampling allows
    (`min_start_target` apart, `t*` grows with the distance), at `cfg`'s `dt`, `v0` and
    target radius: if even that one is too long, every draw is. Longer draws are caught
    by `horizon_steps` after sampling. With `warn`, it also prints `warn_step_length`'s
    line for `cfg`'s `dt`.

    Returns:
        `steps` if given, else the bound: the fewest steps the chosen horizon can have.
    """
    if warn:
        warn_step_length(wcfg, cfg)
    if steps is not None:
        return steps
    d0 = float(wcfg.min_start_target)
    t_star = max(0.0, float(obstacle_free_time(d0, float(cfg.v0), float(cfg.target_radius))))
    seconds = horizon_factor * t_star
    what = f"--horizon-factor {horizon_factor:g} x t* = {t_star:.4g} s of the closest start and target"
    check_horizon(seconds, float(cfg.dt), multiple, what, hint=STEPS_HINT)
    return max(1, math.ceil(max(1.0, seconds / float(cfg.dt)) / multiple) * multiple)


def workspace_bytes(k: int) -> int:
    """Bytes of one float32 workspace with `k` obstacle slots: start, target, size, centres, radii, mask."""
    return (6 + 3 * int(k)) * 4 + int(k)


# Per-episode result arrays (`jaxnav.Episodes`: eleven 4-byte fields) that evaluate keeps until it writes.
EPISODE_BYTES = 11 * 4


def check_sampling_memory(n: int, k: int, what: str, per_episode: int = 0) -> None:
    """Refuses `n` workspaces of `k` obstacle slots (and `per_episode` bytes of results each)
    that would not fit in memory.

    The sampler draws in blocks and then joins them, so the workspaces exist twice for a moment.
    """
    check_memory(n * (2 * workspace_bytes(k) + per_episode), what, hint="take a smaller --n")


# What a streamed evaluation holds at its largest (`jaxnav.runs._stream`): one chunk of
# workspaces and results in flight, or one block of the passes over its files (the queue
# order's sort, a field of episodes.npz), about 40 bytes a row; nothing per episode.
STREAM_CHUNK_BYTES = 64 * 2**20
STREAM_BLOCK_ROW_BYTES = 48
# The streamed run's files beside the workspaces, chunks and episodes.npz, per episode: the
# queue order (int32) and one field's scratch parts (an int64 index and a 4-byte value).
STREAM_SCRATCH_BYTES = 4 + 12


def check_stream_memory(n: int, k: int, what: str) -> None:
    """Refuses a streamed evaluation of `n` episodes whose chunk or blocks would not fit in memory."""
    from jaxnav.runs._stream import BLOCK_ROWS, MAX_PARTS

    rows = max(BLOCK_ROWS, -(-n // MAX_PARTS))  # past BLOCK_ROWS * MAX_PARTS episodes a block grows
    check_memory(STREAM_CHUNK_BYTES + rows * STREAM_BLOCK_ROW_BYTES, what, hint="take a smaller --n")


def stream_disk_bytes(n: int, k: int) -> int:
    """Bytes a streamed evaluation writes at its largest: the sampled workspaces, the chunk files,
    episodes.npz, the queue order and one field's scratch files."""
    return n * (2 * workspace_bytes(k) + 2 * EPISODE_BYTES + STREAM_SCRATCH_BYTES)


def _gb(nbytes: int) -> str:
    """A size in GB, to one decimal, or to two significant digits below 0.1 GB."""
    return f"{nbytes / 1e9:,.1f}" if nbytes >= 1e8 else f"{nbytes / 1e9:.2g}"


def check_stream_disk(n: int, k: int, out: Path, what: str, flag: str = "--out") -> None:
    """Refuses a streamed evaluation whose files would not fit on the disk of `out` (which exists).

    The refusal reads as the one of a write that ran out of room (`io.ResultsDir`), with
    the estimate: nothing has been computed or published.
    """
    need = stream_disk_bytes(n, k)
    try:
        free = shutil.disk_usage(out).free
    except OSError:
        return
    if need > free:
        raise JaxnavError(
            f"{flag} {out}: cannot write the results (No space left on device): {what} needs about "
            f"{_gb(need)} GB of disk, more than the {_gb(free)} GB free; take a smaller --n or another --out"
        )


def check_trajectory_memory(n: int, cfg: SimConfig, arm: bool, controllers: int = 1) -> None:
    """Refuses saved trajectories (positions, turn angles and the arm's joints) that would not fit in memory."""
    check_memory(
        controllers * trajectory_bytes(n, cfg, arm),
        f"trajectories of {n} episode{'s' * (n != 1)} x {cfg.steps:,} steps saved every {cfg.save_every}",
        hint="take a larger --save-every or fewer --steps",
    )


# ----------------------------------------------------------------------------- records


def scalar_fields(obj) -> dict:
    """The scalar (number, bool, string, short tuple) dataclass fields of `obj`, for the record."""
    out = {}
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if isinstance(v, (bool, int, float, str)) or (isinstance(v, tuple) and len(v) <= 4):
            out[f.name] = v
    return out


def holds_outputs(run):
    """Decorates a command handler: `args.outputs` is an `ExitStack` that lives as long as the command.

    The output locks the handler takes (`open_results`, `open_result_file`) are
    released when the handler returns or fails, also when it is called directly.
    """

    @functools.wraps(run)
    def handler(args):
        with contextlib.ExitStack() as stack:
            args.outputs = stack
            return run(args)

    return handler


def open_results(args, path, flag: str = "--out") -> io.ResultsDir:
    """`io.ResultsDir(path)`, held until the command ends: probes the folder, takes its lock, cleans up."""
    quiet = bool(getattr(args, "quiet", False))
    return args.outputs.enter_context(io.ResultsDir(path, flag=flag, log=lambda line: info(quiet, line)))


def open_result_file(args, path, flag: str = "--out") -> io.ResultFile:
    """`io.ResultFile(path)`, held until the command ends: probes the file's folder, takes its lock, cleans up."""
    return args.outputs.enter_context(io.ResultFile(path, flag=flag))


def make_out_dir(path: Path) -> Path:
    """Creates the output directory again, should it have been removed since `io.probe_output` made it."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise JaxnavError(f"--out: cannot create {path}: {e.strerror}") from None
    return path


def pct(v) -> str:
    """A rate in percent with one decimal, `-` for None."""
    return "-" if v is None else f"{100 * v:.1f}"


def num(v) -> str:
    """A number with three significant digits, `-` for None."""
    return "-" if v is None else f"{v:.3g}"
