"""Simulation settings: physical values are traced leaves, sizes are static."""

from __future__ import annotations

import dataclasses
import math
import warnings

import jax
import numpy as np

from jaxnav._checks import MAX_STEPS, check_count, check_flag, check_steps
from jaxnav._errors import JaxnavError


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Settings of one simulation.

    `dt`, `v0`, `d_max`, `robot_radius` and `target_radius` are pytree leaves:
    they can be arrays, vmapped over and changed without recompiling. `steps` and
    `save_every` fix array shapes and so are static.

    Attributes:
        dt: RK4 step, seconds.
        steps: number of RK4 steps (the horizon is `steps * dt`).
        v0: initial speed `|v0|` of eq. (2), length / second.
        d_max: clearance below which the robot turns (Rule 2), length.
        robot_radius: protective radius `rt`, length.
        target_radius: target radius `rT`, length.
        save_every: keep the position every this many steps (0: only start and end).
        walls: the controller sees the four walls of the workspace as obstacles: they
            join the nearest-obstacle search (clearance `distance - robot_radius`,
            direction the wall's outward normal) for every controller and robot.
            Statuses do not change meaning: touching a disk is COLLIDED, leaving the
            workspace OUT_OF_BOUNDS. Static (it changes the program). False is the
            paper's set-up, whose rules see disks only.
    """

    dt: float = 0.1
    steps: int = dataclasses.field(default=3000, metadata=dict(static=True))
    v0: float = 3.0
    d_max: float = 2.0
    robot_radius: float = 0.25
    target_radius: float = 1.0
    save_every: int = dataclasses.field(default=10, metadata=dict(static=True))
    walls: bool = dataclasses.field(default=False, metadata=dict(static=True))

    def replace(self, **changes) -> SimConfig:
        return dataclasses.replace(self, **changes)

    def validate(self) -> None:
        """Host-side checks; skipped for traced values.

        Raises:
            JaxnavError: naming the field, for non-finite or non-positive values,
                zero steps or more than `MAX_STEPS`, a bool where a step count
                belongs, or a `save_every` that does not divide `steps`.
        """
        check_steps(self.steps, "steps")
        check_count(self.save_every, "save_every", 0)
        if self.save_every and self.steps % self.save_every:
            raise JaxnavError(f"save_every: {self.save_every} does not divide steps={self.steps}")
        check_flag(self.walls, "walls")
        for name, positive in (
            ("dt", True),
            ("v0", True),
            ("d_max", False),
            ("robot_radius", False),
            ("target_radius", True),
        ):
            value = getattr(self, name)
            if isinstance(value, jax.core.Tracer):
                continue
            if isinstance(value, (bool, np.bool_)):
                raise JaxnavError(f"{name}: need a number, got the bool {bool(value)}")
            arr = np.asarray(value, dtype=float)
            if not np.all(np.isfinite(arr)):
                raise JaxnavError(f"{name}: non-finite value {value!r}")
            if positive and np.any(arr <= 0):
                raise JaxnavError(f"{name}: must be positive, got {value!r}")
            if not positive and np.any(arr < 0):
                raise JaxnavError(f"{name}: must be >= 0, got {value!r}")


def obstacle_free_time(d0, v0, target_radius):
    """Time to enter the target disk without obstacles, `t* = d0 (d0 - rT) / (|v0| rT)`.

    From `d(t) = d0 / (1 + |v0| t / d0)`, the closed form of eq. (2)-(3) with eps = 0.
    Works on floats and arrays alike.
    """
    return d0 * (d0 - target_radius) / (abs(v0) * target_radius)


def horizon_steps(ws, cfg: SimConfig, factor: float = 3.0, multiple: int | None = None) -> int:
    """Number of steps that covers `factor` times the slowest obstacle-free `t*`.

    Convergence under eq. (2) is hyperbolic, so `t*` grows like `d0^2 / (v0 rT)`;
    size horizons from it rather than guessing. The result is rounded up to a
    multiple of `multiple` (default `cfg.save_every`, if set).

    Args:
        ws: a `Workspace` (concrete arrays).
        cfg: the `SimConfig` whose `dt`, `v0` and `target_radius` are used.
        factor: horizon as a multiple of the largest `t*` in the batch; detours
            around obstacles typically take 1.0 to 2.0 times `t*`.
        multiple: round the step count up to a multiple of this.

    Returns:
        The step count, an int >= 1.

    Raises:
        JaxnavError: if the horizon needs more than `MAX_STEPS` steps (a tiny `dt`
            or `v0`, or a huge `factor`), naming the slowest `t*` and `dt`.
    """
    m = check_count(multiple, "multiple") if multiple is not None else (cfg.save_every or 1)
    if isinstance(factor, (bool, np.bool_)) or not (math.isfinite(factor) and factor > 0):
        raise JaxnavError(f"factor: need a positive horizon factor, got {factor!r}")
    d0 = np.linalg.norm(np.asarray(ws.target) - np.asarray(ws.start), axis=-1)
    t_star = float(np.max(obstacle_free_time(d0, float(cfg.v0), float(cfg.target_radius))))
    check_horizon(factor * t_star, float(cfg.dt), m, f"{factor:g} x the slowest obstacle-free t* = {t_star:.4g} s")
    steps = max(1, math.ceil(factor * t_star / float(cfg.dt)))
    return int(math.ceil(steps / m) * m)


def check_horizon(
    seconds: float,
    dt: float,
    multiple: int = 1,
    what: str = "",
    hint: str = "take a larger dt, a smaller horizon factor or a fixed number of steps",
) -> None:
    """Refuses a horizon of `seconds` whose step count at `dt` would not fit the integrator's counter.

    `horizon_steps` calls it with the horizon of drawn workspaces; the command line
    calls it before any workspace is drawn, with the shortest horizon that sampling
    allows, so that a tiny `dt` fails at once rather than in the integrator.

    Args:
        seconds: the horizon, seconds.
        dt: the RK4 step, seconds.
        multiple: the step count is rounded up to a multiple of this.
        what: how the horizon was chosen, for the message.
        hint: what to change, for the message.

    Raises:
        JaxnavError: if `seconds / dt` steps, rounded up to `multiple`, exceed `MAX_STEPS`
            (or are not finite).
    """
    steps = seconds / dt if dt > 0 else math.inf
    if math.isfinite(steps) and math.ceil(max(1.0, steps) / multiple) * multiple <= MAX_STEPS:
        return
    horizon = f"a horizon of {seconds:.4g} s" + (f" ({what})" if what else "")
    raise JaxnavError(
        f"horizon: {horizon} needs {steps:.3g} steps of dt = {dt:g} s, more than the {MAX_STEPS:,} that the "
        f"integrator counts; {hint}"
    )


def largest_safe_dt(v0, min_radius, robot_radius) -> float:
    """The largest `dt` at which no step can cross a whole inflated obstacle.

    The speed of eq. (2) is `|v0| d^2 / d0^2 <= |v0|` (the distance to the target never
    rises for `|eps| <= pi/2`), so a step is at most `|v0| dt` long. An inflated disk of
    radius `r + rt` has diameter `2 (r + rt)`: a step no longer than that has an end in
    or on every disk its segment crosses through the middle.

    Args:
        v0: `|v0|`, length / second (the largest, for an array).
        min_radius: the smallest obstacle radius, length.
        robot_radius: `rt`, length (the smallest, for an array).

    Returns:
        `2 (min_radius + rt) / |v0|`, seconds (infinite for `v0 = 0`).
    """
    v = float(np.max(np.abs(np.asarray(v0, dtype=float))))
    rt = float(np.min(np.asarray(robot_radius, dtype=float)))
    return 2.0 * (float(min_radius) + rt) / v if v > 0 else math.inf


def step_length_message(cfg: SimConfig, min_radius, what: str = "the obstacles given") -> str | None:
    """The warning for a `dt` at which one step can cross a whole obstacle, or None.

    Statuses stay right at any `dt` (collisions, exits and the target are checked
    along each step's segment); the warning is about the controller, which sees the
    world at step ends only and so has no step at which to turn away.

    Args:
        cfg: the `SimConfig` (its `dt`, `v0` and `robot_radius`; the largest `dt`
            and `v0` for arrays); traced values give None.
        min_radius: the smallest obstacle radius, length; None (no obstacle) gives None.
        what: where `min_radius` comes from, for the message.

    Returns:
        A one-line message naming the largest safe `dt`, or None when `dt` is safe.
    """
    if min_radius is None or isinstance(cfg.dt, jax.core.Tracer) or isinstance(cfg.v0, jax.core.Tracer):
        return None
    if isinstance(cfg.robot_radius, jax.core.Tracer):
        return None
    dt = float(np.max(np.asarray(cfg.dt, dtype=float)))
    v = float(np.max(np.abs(np.asarray(cfg.v0, dtype=float))))
    safe = largest_safe_dt(v, min_radius, cfg.robot_radius)
    if not (math.isfinite(safe) and dt > safe):
        return None
    rt = float(np.min(np.asarray(cfg.robot_radius, dtype=float)))
    return (
        f"dt: a step of up to |v0| dt = {v * dt:.4g} can cross a whole obstacle (smallest inflated diameter "
        f"2 (r + rt) = {2.0 * (float(min_radius) + rt):.4g}, {what}), so the controller has no step at which to "
        f"react; statuses stay right (each step is checked along its segment); the largest safe dt is {safe:.4g} s"
    )


def check_step_length(cfg: SimConfig, min_radius, what: str = "the obstacles given", stacklevel: int = 2) -> None:
    """Warns (`UserWarning`) when one step of `cfg.dt` can cross a whole obstacle.

    On concrete values only; a no-op for traced ones. See `step_length_message`.

    Args:
        cfg: the `SimConfig`.
        min_radius: the smallest obstacle radius, length, or None.
        what: where `min_radius` comes from, for the message.
        stacklevel: passed to `warnings.warn`.
    """
    message = step_length_message(cfg, min_radius, what)
    if message is not None:
        warnings.warn(message, UserWarning, stacklevel=stacklevel + 1)


def saved_instants(cfg: SimConfig) -> int:
    """Instants a trajectory rollout keeps: every `save_every` steps and the start (2 for `save_every = 0`)."""
    every = cfg.save_every or cfg.steps
    return cfg.steps // every + 1


def trajectory_bytes(batch: int, cfg: SimConfig, arm: bool = False, itemsize: int = 4) -> int:
    """Bytes of the per-instant arrays of a trajectory rollout of `batch` episodes.

    `rollout` keeps, per episode and saved instant (`saved_instants`), the position
    and the turn angle, and the arm's two joints.

    Args:
        batch: episodes.
        cfg: gives `steps` and `save_every`.
        arm: the robot is an arm.
        itemsize: bytes per number (4 for float32).
    """
    return int(batch) * saved_instants(cfg) * (5 if arm else 3) * int(itemsize)
