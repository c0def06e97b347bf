"""Rollouts: RK4 over one episode with `lax.scan`, statuses, freezing, saving.

The episode function knows one workspace; `rollout` vmaps it over the batch at
the edge. Each step reuses the derivative at the new state as the first RK4
stage of the next step (the same call also gives the statuses), so a step costs
four controller calls, not five. An episode that ends is frozen: its state no
longer changes and its metrics stop accumulating.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.config import SimConfig, obstacle_free_time
from jaxnav.errors import JaxnavError
from jaxnav.robots import Aux, PointMass, Scene, vector_field
from jaxnav.solver import RK4, rk_step
from jaxnav.status import Status
from jaxnav.workspace import Workspace, validate_geometry


class Carry(NamedTuple):
    y: jax.Array  # state
    k1: jax.Array  # f(y)
    aux: Aux  # observation summary at y
    n: jax.Array  # [] int, steps taken so far
    status: jax.Array  # [] int32; TIMEOUT while running
    t_end: jax.Array  # [] time of the ending event
    path: jax.Array  # [] path length so far
    min_clear: jax.Array  # [] smallest R so far
    max_eps: jax.Array  # [] largest |eps| so far
    max_rise: jax.Array  # [] largest rise of L between steps, relative to L(0)


class RolloutOutput(NamedTuple):
    """Result of `rollout` for a batch of `B` episodes saved at `S` instants.

    Attributes:
        positions: `[B, S, 2]` controlled point (gripper) every `save_every` steps,
            start included; with `save_every = 0`, `S = 2` (start and end).
        eps: `[B, S]` turn angle at the saved instants, radians.
        joints: `[B, S, 2]` `(r, psi)` for the arm, None for the point mass.
        times: `[S]` times of the saved instants.
        status: `[B]` int32, values of `Status`.
        time: `[B]` time of the ending event (entry into the target, interpolated
            within the step, for REACHED; the horizon for TIMEOUT).
        path_length: `[B]` length of the path up to the end (to the target boundary for REACHED).
        min_clearance: `[B]` smallest clearance `R` over the episode.
        final_distance: `[B]` distance to the target centre at the end.
        max_abs_eps: `[B]` largest `|eps|`.
        max_lyapunov_rise: `[B]` largest rise of `L = v^2/2` between consecutive
            steps, divided by `L(0)` (<= 0 when L never rises).
        d0: `[B]` initial distance to the target centre.
        t_star: `[B]` obstacle-free time to the target disk, `d0 (d0 - rT) / (|v0| rT)`.
    """

    positions: jax.Array
    eps: jax.Array
    joints: jax.Array | None
    times: jax.Array
    status: jax.Array
    time: jax.Array
    path_length: jax.Array
    min_clearance: jax.Array
    final_distance: jax.Array
    max_abs_eps: jax.Array
    max_lyapunov_rise: jax.Array
    d0: jax.Array
    t_star: jax.Array


def _status_of(robot, y, k1, aux: Aux, scene: Scene, target_radius):
    """Status implied by a state: the first of NUMERICAL, COLLIDED, OUT_OF_BOUNDS,
    JOINT_LIMIT, REACHED that holds, else TIMEOUT (still running)."""
    finite = jnp.all(jnp.isfinite(y)) & jnp.all(jnp.isfinite(k1)) & jnp.isfinite(aux.R)
    rt = scene.robot_radius
    oob = jnp.any((aux.pos - rt < 0) | (aux.pos + rt > scene.size))
    s = jnp.int32(Status.TIMEOUT)
    s = jnp.where(aux.d <= target_radius, jnp.int32(Status.REACHED), s)
    s = jnp.where(robot.limit_violated(y), jnp.int32(Status.JOINT_LIMIT), s)
    s = jnp.where(oob, jnp.int32(Status.OUT_OF_BOUNDS), s)
    s = jnp.where(aux.R < 0, jnp.int32(Status.COLLIDED), s)
    return jnp.where(finite, s, jnp.int32(Status.NUMERICAL))


def _episode_setup(ws1, controller, cfg: SimConfig, robot):
    """Scene, vector field and initial carry for one workspace (no batch axis)."""
    start, target, centers, radii, mask, size = ws1
    dtype = start.dtype
    centers, radii, mask = robot.obstacles(centers, radii, mask)
    d0 = jnp.linalg.norm(target - start)
    scene = Scene(
        target=target,
        centers=centers,
        radii=radii,
        mask=mask,
        size=size,
        v0=jnp.asarray(cfg.v0, dtype),
        d0=d0,
        d_max=jnp.asarray(cfg.d_max, dtype),
        robot_radius=jnp.asarray(cfg.robot_radius, dtype),
    )
    f = vector_field(robot, controller, scene)
    y0 = robot.init_state(start)
    k1, aux = f(y0)
    status = _status_of(robot, y0, k1, aux, scene, cfg.target_radius)
    zero = jnp.zeros((), dtype)
    carry = Carry(
        y=y0,
        k1=k1,
        aux=aux,
        n=jnp.zeros((), jnp.int32),
        status=status,
        t_end=zero,
        path=zero,
        min_clear=aux.R,
        max_eps=jnp.abs(aux.eps),
        max_rise=jnp.full((), -jnp.inf, dtype),
    )
    return scene, f, carry


def _make_step(f, robot, scene: Scene, cfg: SimConfig):
    dt = jnp.asarray(cfg.dt, scene.d0.dtype)
    rT = jnp.asarray(cfg.target_radius, scene.d0.dtype)

    def step(c: Carry) -> Carry:
        running = c.status == Status.TIMEOUT
        y1 = rk_step(RK4, lambda y: f(y)[0], c.y, dt, c.k1)
        k1n, auxn = f(y1)
        new = _status_of(robot, y1, k1n, auxn, scene, rT)
        ended = new != Status.TIMEOUT
        # Fraction of the step at which the target boundary was crossed (d is monotone
        # within a step for |eps| <= pi/2); 1 for every other ending.
        frac = jnp.where(new == Status.REACHED, (c.aux.d - rT) / (c.aux.d - auxn.d), 1.0)
        frac = jnp.clip(jnp.where(jnp.isfinite(frac), frac, 1.0), 0.0, 1.0)
        sq = jnp.sum((auxn.pos - c.aux.pos) ** 2)
        seg = jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)  # NaN-free gradient at 0
        t = c.n.astype(dt.dtype) * dt
        rise = (auxn.d / scene.d0) ** 4 - (c.aux.d / scene.d0) ** 4
        ok = new != Status.NUMERICAL
        adv = running & ok  # a non-finite state is never stored

        def keep(a, b):
            return jax.tree.map(lambda x, z: jnp.where(adv, x, z), a, b)

        return Carry(
            y=keep(y1, c.y),
            k1=keep(k1n, c.k1),
            aux=keep(auxn, c.aux),
            n=c.n + running.astype(jnp.int32),
            status=jnp.where(running, new, c.status),
            t_end=jnp.where(running & ended, t + frac * dt, c.t_end),
            path=jnp.where(adv, c.path + frac * seg, c.path),
            min_clear=jnp.where(adv, jnp.minimum(c.min_clear, auxn.R), c.min_clear),
            max_eps=jnp.where(running, jnp.maximum(c.max_eps, jnp.abs(c.aux.eps)), c.max_eps),
            max_rise=jnp.where(adv, jnp.maximum(c.max_rise, rise), c.max_rise),
        )

    return step


def _finish(c: Carry, scene: Scene, cfg: SimConfig):
    t_horizon = jnp.asarray(cfg.steps, scene.d0.dtype) * jnp.asarray(cfg.dt, scene.d0.dtype)
    t_end = jnp.where(c.status == Status.TIMEOUT, t_horizon, c.t_end)
    return dict(
        status=c.status,
        time=t_end,
        path_length=c.path,
        min_clearance=c.min_clear,
        final_distance=c.aux.d,
        max_abs_eps=c.max_eps,
        max_lyapunov_rise=c.max_rise,
        d0=scene.d0,
        t_star=obstacle_free_time(scene.d0, scene.v0, jnp.asarray(cfg.target_radius, scene.d0.dtype)),
    )


def _scan_steps(step, carry, n: int, remat: bool):
    body = jax.checkpoint(step) if remat else step
    carry, _ = jax.lax.scan(lambda c, _: (body(c), None), carry, None, length=n)
    return carry


def rollout_episode(ws1, controller, cfg: SimConfig, robot=None, *, remat: bool = False):
    """One episode with saved trajectory; the building block that `rollout` vmaps.

    Args:
        ws1: the six arrays of one workspace, no batch axis: start `[2]`, target `[2]`,
            centers `[K, 2]`, radii `[K]`, mask `[K]`, size `[2]`.
        controller: a controller pytree (`eps = controller(obs)`).
        cfg: `SimConfig`; `steps` and `save_every` are static.
        robot: `PointMass()` (default) or `RPArm(...)`.
        remat: rematerialise each step in the backward pass (`jax.checkpoint`).

    Returns:
        A dict of the per-episode fields of `RolloutOutput` (no batch axis).
    """
    robot = PointMass() if robot is None else robot
    scene, f, carry = _episode_setup(ws1, controller, cfg, robot)
    step = _make_step(f, robot, scene, cfg)
    every = cfg.save_every or cfg.steps

    def block(c, _):
        c = _scan_steps(step, c, every, remat)
        return c, (c.aux.pos, c.aux.eps, robot.joints(c.y))

    first = (carry.aux.pos, carry.aux.eps, robot.joints(carry.y))
    carry, saved = jax.lax.scan(block, carry, None, length=cfg.steps // every)
    saved = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, saved)
    out = _finish(carry, scene, cfg)
    out.update(positions=saved[0], eps=saved[1], joints=saved[2])
    return out


def final_episode(ws1, controller, cfg: SimConfig, robot=None, *, block: int = 64):
    """One episode without trajectory, stopping early once it has ended.

    A `while_loop` over blocks of `block` steps; under `vmap` it runs until every
    episode of the batch has ended, which gives the same bits as the full scan
    since ended episodes are frozen. Not reverse-differentiable (use
    `rollout_episode` for gradients).
    """
    robot = PointMass() if robot is None else robot
    scene, f, carry = _episode_setup(ws1, controller, cfg, robot)
    step = _make_step(f, robot, scene, cfg)
    block = max(1, min(block, cfg.steps))
    n_blocks, rest = divmod(cfg.steps, block)

    def cond(state):
        i, c = state
        return (i < n_blocks) & (c.status == Status.TIMEOUT)

    def body(state):
        i, c = state
        return i + 1, _scan_steps(step, c, block, False)

    _, carry = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), carry))
    if rest:
        carry = _scan_steps(step, carry, rest, False)
    return _finish(carry, scene, cfg)


def check_inputs(ws: Workspace, cfg: SimConfig, robot=None) -> None:
    """Host-side validation shared by `rollout` and `evaluate`; a no-op under tracing."""
    if not isinstance(ws, Workspace):
        raise JaxnavError(f"ws: expected a jaxnav.Workspace, got {type(ws).__name__}")
    if not isinstance(cfg, SimConfig):
        raise JaxnavError(f"cfg: expected a jaxnav.SimConfig, got {type(cfg).__name__}")
    cfg.validate()
    if any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves((ws, cfg))):
        return
    b, k = ws.radii.shape
    shapes = dict(start=(b, 2), target=(b, 2), centers=(b, k, 2), radii=(b, k), mask=(b, k), size=(b, 2))
    for name, shape in shapes.items():
        if tuple(getattr(ws, name).shape) != shape:
            raise JaxnavError(f"{name}: expected shape {list(shape)}, got {list(getattr(ws, name).shape)}")
    if np.ndim(cfg.robot_radius) == 0 and np.ndim(cfg.target_radius) == 0:
        validate_geometry(ws, robot_radius=float(cfg.robot_radius), target_radius=float(cfg.target_radius))
    if robot is not None and hasattr(robot, "validate"):
        robot.validate(ws, cfg)


@partial(jax.jit, static_argnames=("remat",))
def _rollout_batch(ws, controller, cfg, robot, remat=False):
    out = jax.vmap(lambda w: rollout_episode(w, controller, cfg, robot, remat=remat))(tuple(ws))
    return out


def rollout(ws: Workspace, controller, cfg: SimConfig, robot=None, *, remat: bool = False) -> RolloutOutput:
    """Simulates a batch of episodes and keeps their trajectories.

    Jit-compiled once per shape, controller type and static settings: changing the
    workspaces, `dt`, `v0`, `d_max`, radii or controller parameters reuses the
    compilation. Differentiable with respect to every float leaf (use `remat=True`
    for long horizons).

    Args:
        ws: a `Workspace` batch (`B` episodes, `K` obstacle slots).
        controller: `TeacherController()`, `APFController()`, `MLPController(...)`, ...
        cfg: a `SimConfig`.
        robot: None or `PointMass()` for the point mass, `RPArm(...)` for the arm.
        remat: rematerialise each step in the backward pass.

    Returns:
        A `RolloutOutput`; `positions` is `[B, steps // save_every + 1, 2]`.
    """
    robot = PointMass() if robot is None else robot
    check_inputs(ws, cfg, robot)
    out = _rollout_batch(ws, controller, cfg, robot, remat=remat)
    every = cfg.save_every or cfg.steps
    times = jnp.arange(cfg.steps // every + 1, dtype=ws.start.dtype) * every * jnp.asarray(cfg.dt, ws.start.dtype)
    return RolloutOutput(times=times, **out)
