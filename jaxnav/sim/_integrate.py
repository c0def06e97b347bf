"""Rollouts: RK4 over episodes with `lax.scan`, statuses, freezing, saving.

The physics, the statuses and the metrics are written for one episode (the
step below knows one workspace). A batch is simulated by vmapping that step
with the batch as the *last* (minor, contiguous) axis of every array and
running the time loop outside the vmap, so that XLA's CPU loops vectorise over
episodes and the obstacle axis is reduced in one pass. `rollout` and `evaluate`
(through `final_episode`) share this batched driver; the single-episode
functions run it on a batch of one.

Each step reuses the derivative at the new state as the first RK4 stage of the
next step (the same call also gives the statuses), so a step costs four
controller calls, not five. An episode that ends is frozen: its state no longer
changes and its metrics stop accumulating.

How the hot loop is kept fast on XLA CPU (each a field of `KernelOptions`, the
static argument every entry point passes down; each measured, see `jaxnav.bench`):

- a two-component state is carried as one complex number, so each RK stage is
  computed by one fused loop rather than once per component;
- every RK stage derivative is materialised (divided by a traced 1.0, which
  XLA treats as an expensive op it must not re-compute inside the obstacle
  reduction; bit-exact, gradient-neutral);
- the nearest obstacle is one variadic reduction (`jaxnav.sim._observe.nearest`);
- `sin`/`cos`/`atan2` are the polynomials of `jaxnav._fast.fastmath` in float32;
- the controller runs through `jaxnav._fast.scalarize.scalarized`;
- large batches are cut into chunks that keep the obstacle arrays in cache;
- the kernels carry per-computation XLA options (`KernelOptions.compiler_options`),
  and `KernelOptions.unroll` can unroll the time loop (same bits; off by default).
"""

from __future__ import annotations

import functools
import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_batching import custom_vmap

from jaxnav._checks import check_dtype, check_memory, is_traced
from jaxnav._errors import JaxnavError
from jaxnav.sim._config import (
    SimConfig,
    check_step_length,
    obstacle_free_time,
    saved_instants,
    trajectory_bytes,
)
from jaxnav.sim._observe import clearance_offset
from jaxnav.sim._options import DEFAULT_OPTIONS, KernelOptions, check_options
from jaxnav.sim._robots import Aux, Scene, check_robot, vector_field
from jaxnav.sim._solver import RK4, rk_step
from jaxnav.sim._status import Status
from jaxnav.sim._workspace import Workspace, validate_geometry


class Carry(NamedTuple):
    """The state of one episode between steps (no batch axis)."""

    z: jax.Array  # packed state (complex scalar for a two-component state)
    k1: jax.Array  # packed f(state)
    d: jax.Array  # [] distance to the target centre at the state
    eps: jax.Array  # [] turn angle at the state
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


# ------------------------------------------------------------------ packing


def _pack(y, opts: KernelOptions):
    """A `[2]` real state as one complex scalar (with `opts.pack`); any other state pytree is kept."""
    if opts.pack and isinstance(y, jax.Array) and y.shape == (2,) and jnp.issubdtype(y.dtype, jnp.floating):
        return jax.lax.complex(y[0], y[1])
    return y


def _unpack(z):
    if isinstance(z, jax.Array) and z.shape == () and jnp.issubdtype(z.dtype, jnp.complexfloating):
        return jnp.stack([jnp.real(z), jnp.imag(z)])
    return z


# The kernels' XLA options with the default `KernelOptions` (recorded by `jaxnav.bench`).
COMPILER_OPTIONS = DEFAULT_OPTIONS.compiler_options()


@functools.cache
def _jit_with(fun, static_argnames: tuple, compiler_options: tuple):
    """`jax.jit(fun)` with these XLA options, one jit (and so one compilation cache) per set."""
    return jax.jit(fun, static_argnames=static_argnames, compiler_options=dict(compiler_options))


def top_level_jit(fun, static_argnames: tuple, options: KernelOptions):
    """The jit of a top-level kernel that carries `options.compiler_options()`.

    Compiler options are fixed when a function is jitted, so each set of them has a
    jit of its own; with the default options every call gets the same one.

    Args:
        fun: the kernel's Python function.
        static_argnames: its static arguments (`options` among them).
        options: the `KernelOptions` whose XLA options the jit carries.

    Returns:
        The jitted function (the same object for the same function and XLA options).
    """
    return _jit_with(fun, tuple(static_argnames), tuple(sorted(options.compiler_options().items())))


def _one(cfg: SimConfig, dtype):
    """A traced 1.0 (`dt / dt`), with no gradient of its own."""
    dt = jnp.asarray(cfg.dt, dtype)
    return jax.lax.stop_gradient(dt / dt)


def _store(x, one, opts: KernelOptions):
    """The identity on `x`, which XLA CPU must compute once and store.

    XLA CPU re-computes a cheap producer inside every consumer it fuses into, and
    the obstacle reduction of the next RK stage reads the stage derivative once per
    obstacle: left alone, the whole observation and controller would be evaluated
    K times per stage. A value passed through a `lax.cond` is materialised. The
    predicate is always true (`one` is 1.0, or NaN for a NaN `dt`); the other
    branch differs so that XLA cannot merge the two and drop the conditional. The
    gradient passes through unchanged. `opts.store` chooses the mechanism.
    """
    mode = opts.store
    if mode == "none":
        return x
    if mode == "divide":  # a division by a traced 1.0 also works, at the price of a (complex) division
        return jax.tree.map(lambda a: a / one.astype(a.dtype), x)
    return jax.lax.cond(~(one < 0), lambda t: t, lambda t: jax.tree.map(jnp.negative, t), x)


def _stored_real(a, one, opts: KernelOptions):
    """A real scalar (per episode) computed once: divided by a traced 1.0, bit-exact."""
    return a / one.astype(a.dtype) if opts.store != "none" else a


# ------------------------------------------------------------------ one episode


def _components(x):
    """The entries of a small vector as scalars (elementwise code fuses better than reductions)."""
    x = jnp.asarray(x)
    return [x] if x.ndim == 0 else [x[i] for i in range(x.shape[0])] if x.ndim == 1 and x.shape[0] <= 4 else None


def _all(pred, *xs):
    """`all(pred(x))` over the entries of the arrays `xs`, unrolled for small vectors."""
    out = jnp.ones((), bool)
    for x in xs:
        parts = _components(x)
        if parts is None:
            out = out & jnp.all(pred(x))
        else:
            for p in parts:
                out = out & pred(p)
    return out


def _status_of(robot, y, k1, aux: Aux, scene: Scene, target_radius):
    """Status implied by a state: the first of NUMERICAL, COLLIDED, OUT_OF_BOUNDS,
    JOINT_LIMIT, REACHED that holds, else TIMEOUT (still running)."""
    finite = _all(jnp.isfinite, *jax.tree.leaves(y), *jax.tree.leaves(k1), aux.R)
    rt = scene.robot_radius
    inside = [(p - rt >= 0) & (p + rt <= w) for p, w in zip(_components(aux.pos), _components(scene.size))]
    oob = ~(inside[0] & inside[1])
    s = jnp.int32(Status.TIMEOUT)
    s = jnp.where(aux.d <= target_radius, jnp.int32(Status.REACHED), s)
    s = jnp.where(robot.limit_violated(y), jnp.int32(Status.JOINT_LIMIT), s)
    s = jnp.where(oob, jnp.int32(Status.OUT_OF_BOUNDS), s)
    s = jnp.where(aux.R < 0, jnp.int32(Status.COLLIDED), s)
    return jnp.where(finite, s, jnp.int32(Status.NUMERICAL))


def segment_disk_clearance2(ox, oy, sx, sy, lo=0.0, hi=1.0):
    """Squared distance from disk centres to a piece of a straight segment.

    The segment runs from `p1` back to `p0 = p1 - s`: `x(tau) = p1 - tau s`. With
    `(ox, oy) = o - p1` the offsets of the centres from `p1`,
    `|o - x(tau)|^2 = q + 2 tau (o - p1).s + tau^2 |s|^2`, a parabola in `tau` whose
    minimum over `[lo, hi]` is at the clamped parameter `clip(-(o - p1).s / |s|^2, lo, hi)`.
    Exact in exact arithmetic; a segment of length zero gives the distance to `p1`.

    Args:
        ox, oy: `[K]` centre minus `p1`, length.
        sx, sy: `[]` the segment `p1 - p0`, length.
        lo, hi: `[]` the piece of the segment, `0 <= lo <= hi <= 1` (0 is `p1`, 1 is `p0`).

    Returns:
        `[K]` the smallest squared centre distance over the piece, length^2.
    """
    sq = sx * sx + sy * sy
    inv = jnp.where(sq > 0, 1.0 / jnp.where(sq > 0, sq, 1.0), 0.0)
    b = ox * sx + oy * sy  # [K] the one extra dot product per obstacle
    tau = jnp.clip(-b * inv, lo, hi)
    return (ox * ox + oy * oy) + tau * (2.0 * b + tau * sq)


# Obstacles per swept-collision reduction. As for `NEAREST_CHUNK` in `geometry`, XLA's CPU
# reduction loop vectorises over the batch only while it unrolls the loop over the obstacles,
# and this loop body is larger: chunks of 16 slots ran scalar, chunks of 8 stay vectorised.
SWEPT_CHUNK = 8


def _step_status(robot, y1, k1, aux: Aux, pos0, d0, scene: Scene, target_radius):
    """Status of a step from `pos0` to the new state, with swept checks, and its ending fraction.

    The controlled point is taken to move along the straight segment from `pos0`
    to `aux.pos` within the step, and every event is judged on that segment:

    - the target is entered at the first crossing of its boundary along the
      segment: where the step ends inside the disk, at the fraction interpolated
      from the distances `(d0 - rT) / (d0 - d1)` (d is monotone within a step for
      `|eps| <= pi/2`); where it ends outside but the segment passes through the
      disk, at the segment's exact first crossing;
    - the segment is cut there, and COLLIDED holds if the cut segment comes
      closer than `r_k + rt` to an obstacle centre (closest point on the segment,
      clamped parameter; exact for the segment), so the earlier of a collision
      and the target along the segment decides; an uncut step also collides when
      its end does (`aux.R < 0`, the end-of-step test);
    - the workspace box, shrunk by `rt`, is convex, so the segment leaves it iff
      its (cut) end does: OUT_OF_BOUNDS is judged at the cut end;
    - JOINT_LIMIT (the arm) is judged at the end state, before REACHED as at a
      step end: the joint state at a crossing is not computed, so a step that
      ends beyond a joint limit is never a success (conservative). Along the
      gripper's segment `r = |x - base| - r1` is convex, so `r > r_max` inside a
      step shows at an end, and `r < 0` means entering the base disk, an
      obstacle that the swept test covers.

    Touching an inflated disk (clearance exactly 0) is not a collision, as at a
    step end. The arm's links are not bodies of the model: only the gripper is
    checked, against the workspace's obstacles and the base disk.

    Args:
        robot: the `Robot`.
        y1, k1: the new state and its derivative (pytrees of the robot's state).
        aux: the vector field's `Aux` at the new state (`pos` `[2]`, `d`, `R` `[]`).
        pos0: `[2]` controlled point at the start of the step.
        d0: `[]` distance to the target centre at the start of the step.
        scene: the episode's `Scene`.
        target_radius: `rT`, length.

    Returns:
        `(status, frac)`: the int32 `Status` (TIMEOUT while running) and the
        fraction of the step at which the episode ended (1 unless REACHED).
    """
    dtype = aux.d.dtype
    rT = jnp.asarray(target_radius, dtype)
    finite = _all(jnp.isfinite, *jax.tree.leaves(y1), *jax.tree.leaves(k1), aux.R)
    p1x, p1y = aux.pos[0], aux.pos[1]
    sx, sy = p1x - pos0[0], p1y - pos0[1]  # the segment p1 - p0
    sq = sx * sx + sy * sy
    # The target: the segment's crossings of |x - T| = rT solve sq l^2 - 2 b l + c = 0
    # in l (0 at p0, 1 at p1); the first one is c / (b + sqrt(b^2 - sq c)) (no cancellation).
    tx, ty = scene.target[0] - pos0[0], scene.target[1] - pos0[1]
    b = tx * sx + ty * sy
    c = tx * tx + ty * ty - rT * rT
    disc = b * b - sq * c
    at_end = aux.d <= rT
    through = ~at_end & (b > 0) & (b < sq) & (disc >= 0)
    l_through = c / jnp.where(through, b + jnp.sqrt(jnp.where(through, disc, 0.0)), 1.0)
    l_end = (d0 - rT) / (d0 - aux.d)
    lam = jnp.where(at_end, l_end, jnp.where(through, l_through, 1.0))
    lam = jnp.clip(jnp.where(jnp.isfinite(lam), lam, 1.0), 0.0, 1.0)
    reached = at_end | through
    # Obstacles on the segment cut at the target (`tau` in [1 - lam, 1]; 0 is p1).
    offset = scene.offset
    if offset is None:
        offset = clearance_offset(scene.radii, scene.mask, scene.robot_radius)
    lo = 1.0 - jnp.where(reached, lam, 1.0)
    hit = jnp.zeros((), bool)
    for s0 in range(0, scene.centers.shape[0], SWEPT_CHUNK):
        c, off = scene.centers[s0 : s0 + SWEPT_CHUNK], offset[s0 : s0 + SWEPT_CHUNK]
        dist2 = segment_disk_clearance2(c[:, 0] - p1x, c[:, 1] - p1y, sx, sy, lo, 1.0)
        hit = hit | jnp.any((off > 0) & (dist2 < off * off))  # masked slots have offset -FAR
    collided = hit | (~reached & (aux.R < 0))
    # The box test at the cut end (the step's end unless the target cut it).
    ex = jnp.where(reached, pos0[0] + lam * sx, p1x)
    ey = jnp.where(reached, pos0[1] + lam * sy, p1y)
    rt = scene.robot_radius
    inside = [(p - rt >= 0) & (p + rt <= w) for p, w in zip((ex, ey), _components(scene.size))]
    oob = ~(inside[0] & inside[1])
    s = jnp.int32(Status.TIMEOUT)
    s = jnp.where(reached, jnp.int32(Status.REACHED), s)
    s = jnp.where(robot.limit_violated(y1), jnp.int32(Status.JOINT_LIMIT), s)
    s = jnp.where(oob, jnp.int32(Status.OUT_OF_BOUNDS), s)
    s = jnp.where(collided, jnp.int32(Status.COLLIDED), s)
    s = jnp.where(finite, s, jnp.int32(Status.NUMERICAL))
    return s, jnp.where(s == Status.REACHED, lam, 1.0)


def _scene(ws1, cfg: SimConfig, robot) -> Scene:
    start, target, centers, radii, mask, size = ws1
    dtype = start.dtype
    centers, radii, mask = robot.obstacles(centers, radii, mask)
    rt = jnp.asarray(cfg.robot_radius, dtype)
    d0 = jnp.linalg.norm(target - start)
    v0 = jnp.asarray(cfg.v0, dtype)
    return Scene(
        target=target,
        centers=centers,
        radii=radii,
        mask=mask,
        size=size,
        v0=v0,
        d0=d0,
        d_max=jnp.asarray(cfg.d_max, dtype),
        robot_radius=rt,
        offset=clearance_offset(radii, mask, rt),
        speed=jnp.abs(v0) / (d0 * d0),
        inv_d0=1.0 / d0,
        walls=size if cfg.walls else None,
    )


def _packed_field(robot, controller, scene: Scene, one, opts: KernelOptions):
    f = vector_field(robot, controller, scene, scalarize=opts.scalarize, store=lambda x: _store(x, one, opts))

    def fz(z):
        k, aux = f(_unpack(z))
        return _store(_pack(k, opts), one, opts), aux

    return fz


class EpisodeDynamics(NamedTuple):
    """One episode's dynamics exactly as the rollout integrates them (no batch axis).

    The state is packed (`pack`/`unpack`: a point-mass position is one complex
    scalar) and every stage derivative is stored once, so XLA does not recompute
    the observation and controller once per obstacle and stage.
    """

    scene: Scene
    z0: object  # packed initial state
    field: object  # z -> (dz, Aux): the vector field and its by-products at z
    step: object  # (z, k1) -> z1: one RK4 step of `cfg.dt`, `k1 = field(z)[0]`
    unpack: object  # z -> the robot state pytree


def episode_dynamics(
    ws1, controller, cfg: SimConfig, robot, options: KernelOptions = DEFAULT_OPTIONS
) -> EpisodeDynamics:
    """The scene, packed vector field and RK4 step of one workspace (no batch axis).

    For code that integrates episodes its own way (fine-tuning losses, diagnostics)
    with the rollout's arithmetic and speed.

    Args:
        ws1: the six arrays of one workspace (no batch axis).
        controller: the controller, as for `rollout`.
        cfg: a `SimConfig`, as for `rollout`.
        robot: a `Robot`, as for `rollout`.
        options: the `KernelOptions` whose `store`, `pack` and `scalarize` apply.

    Returns:
        An `EpisodeDynamics`.
    """
    scene = _scene(ws1, cfg, robot)
    one = _one(cfg, scene.d0.dtype)
    fz = _packed_field(robot, controller, scene, one, options)
    dt = jnp.asarray(cfg.dt, scene.d0.dtype)

    def step(z, k1):
        return _store(rk_step(RK4, lambda s: fz(s)[0], z, dt, k1), one, options)

    return EpisodeDynamics(scene, _pack(robot.init_state(ws1[0]), options), fz, step, _unpack)


def _episode_init(ws1, controller, cfg: SimConfig, robot, opts: KernelOptions):
    """Scene and initial carry for one workspace (no batch axis)."""
    scene = _scene(ws1, cfg, robot)
    one = _one(cfg, scene.d0.dtype)
    fz = _packed_field(robot, controller, scene, one, opts)
    y0 = robot.init_state(ws1[0])
    z0 = _pack(y0, opts)
    k1, aux = fz(z0)
    status = _status_of(robot, y0, _unpack(k1), aux, scene, cfg.target_radius)
    zero = jnp.zeros((), scene.d0.dtype)
    carry = Carry(
        z=z0,
        k1=k1,
        d=aux.d,
        eps=aux.eps,
        status=status,
        t_end=zero,
        path=zero,
        min_clear=aux.R,
        max_eps=jnp.abs(aux.eps),
        max_rise=jnp.full((), -jnp.inf, zero.dtype),
    )
    return scene, carry


def _episode_step(c: Carry, i, scene: Scene, controller, cfg: SimConfig, robot, opts: KernelOptions) -> Carry:
    """One RK4 step of one episode; `i` is the number of steps taken before it."""
    dtype = scene.d0.dtype
    dt = jnp.asarray(cfg.dt, dtype)
    rT = jnp.asarray(cfg.target_radius, dtype)
    one = _one(cfg, dtype)
    fz = _packed_field(robot, controller, scene, one, opts)
    running = c.status == Status.TIMEOUT
    z1 = _store(rk_step(RK4, lambda z: fz(z)[0], c.z, dt, c.k1), one, opts)
    k1n, auxn = fz(z1)
    # Computed once and stored: every carry update below reads them.
    auxn = auxn._replace(d=_stored_real(auxn.d, one, opts))
    y1 = _unpack(z1)
    pos0 = robot.position(_unpack(c.z))
    # Swept checks along the segment pos0 -> pos1; `frac`: the fraction of the step at
    # which the target boundary was crossed for REACHED, 1 for every other ending.
    new, frac = _step_status(robot, y1, _unpack(k1n), auxn, pos0, c.d, scene, rT)
    new = _stored_real(new.astype(dtype), one, opts).astype(jnp.int32)
    ended = new != Status.TIMEOUT
    sq = (auxn.pos[0] - pos0[0]) ** 2 + (auxn.pos[1] - pos0[1]) ** 2
    seg = jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)  # NaN-free gradient at 0
    t = jnp.asarray(i, dtype) * dt
    inv_d0 = scene.inv_d0 if scene.inv_d0 is not None else 1.0 / scene.d0
    rise = (auxn.d * inv_d0) ** 4 - (c.d * inv_d0) ** 4
    ok = new != Status.NUMERICAL
    adv = running & ok  # a non-finite state is never stored

    def keep(a, b):
        return jax.tree.map(lambda x, z: jnp.where(adv, x, z), a, b)

    return Carry(
        z=keep(z1, c.z),
        k1=keep(k1n, c.k1),
        d=keep(auxn.d, c.d),
        eps=keep(auxn.eps, c.eps),
        status=jnp.where(running, new, c.status),
        t_end=jnp.where(running & ended, t + frac * dt, c.t_end),
        path=jnp.where(adv, c.path + frac * seg, c.path),
        min_clear=jnp.where(adv, jnp.minimum(c.min_clear, auxn.R), c.min_clear),
        max_eps=jnp.where(running, jnp.maximum(c.max_eps, jnp.abs(c.eps)), c.max_eps),
        max_rise=jnp.where(adv, jnp.maximum(c.max_rise, rise), c.max_rise),
    )


def _episode_saved(c: Carry, robot):
    y = _unpack(c.z)
    return robot.position(y), c.eps, robot.joints(y)


def _episode_finish(c: Carry, scene: Scene, cfg: SimConfig, steps=None) -> dict:
    """The per-episode results of a final carry; `steps`: the horizon, if not `cfg.steps` (a traced count)."""
    dtype = scene.d0.dtype
    n = cfg.steps if steps is None else steps
    t_horizon = jnp.asarray(n, dtype) * jnp.asarray(cfg.dt, dtype)
    return dict(
        status=c.status,
        time=jnp.where(c.status == Status.TIMEOUT, t_horizon, c.t_end),
        path_length=c.path,
        min_clearance=c.min_clear,
        final_distance=c.d,
        max_abs_eps=c.max_eps,
        max_lyapunov_rise=c.max_rise,
        d0=scene.d0,
        t_star=obstacle_free_time(scene.d0, scene.v0, jnp.asarray(cfg.target_radius, dtype)),
    )


# ------------------------------------------------------------------ batched driver

# Episodes per chunk: at least MIN_CHUNK, because one XLA CPU device spreads a fused
# loop over its cores only when the loop is that wide (narrower chunks ran on one core);
# above it, as many as keep the chunk's obstacle arrays (3 K floats per episode) within
# a 2 MiB cache while the four RK stages read them.
CACHE_BYTES = 2 << 20
MIN_CHUNK = 8192
MAX_CHUNK = 16384


def chunk_size(batch: int, k: int, itemsize: int = 4) -> int:
    """Episodes simulated together: all of them, or a cache-sized power of two."""
    target = CACHE_BYTES // max(1, 3 * k * itemsize)
    size = 1 << max(0, int(math.floor(math.log2(max(1, target)))))
    size = min(MAX_CHUNK, max(MIN_CHUNK, size))
    return batch if batch <= size else size


def _minor(x):
    return jnp.moveaxis(x, 0, -1)


def _major(x):
    return jnp.moveaxis(x, -1, 0)


def _axes_minor(tree, batched):
    """Moves the leading batch axis of batched leaves last; in_axes tree for vmap."""
    moved = jax.tree.map(lambda x, b: _minor(x) if b else x, tree, batched)
    axes = jax.tree.map(lambda b: -1 if b else None, batched)
    return moved, axes


def _scan_steps(step, carry, i0, n: int, remat, unroll: int = 1):
    """`n` steps from step index `i0`; remat: False, True (checkpoint blocks of
    about sqrt(n) steps, nested) or an int block size; `unroll`: steps per loop
    iteration without remat."""
    if n == 0:
        return carry

    def one(c, i):
        return step(c, i), None

    unroll = 1 if remat else max(1, min(n, int(unroll)))

    def plain(c, i_start, m):
        c, _ = jax.lax.scan(one, c, i_start + jnp.arange(m, dtype=jnp.int32), unroll=min(m, unroll))
        return c

    if not remat:
        return plain(carry, i0, n)
    block = max(1, int(round(math.sqrt(n)))) if remat is True else max(1, min(int(remat), n))
    n_blocks, rest = divmod(n, block)

    @partial(jax.checkpoint, prevent_cse=False)
    def run_block(c, i_start):
        return plain(c, i_start, block)

    def outer(c, b):
        return run_block(c, i0 + b * block), None

    carry, _ = jax.lax.scan(outer, carry, jnp.arange(n_blocks, dtype=jnp.int32))
    if rest:
        carry = jax.checkpoint(lambda c: plain(c, i0 + n_blocks * block, rest), prevent_cse=False)(carry)
    return carry


def _scan_dynamic(step, carry, m, unroll: int = 1):
    """`m` steps (a traced int32 scalar, at least 1) from step index 0, `unroll` per loop iteration.

    The steps of the last iteration past `m` leave the carry as it is.
    """
    u = max(1, int(unroll))

    def body(state):
        j, c = state
        for r in range(u):
            c1 = step(c, j + r)
            if r == 0:
                c = c1
            else:
                live = j + r < m
                c = jax.tree.map(lambda x, y, live=live: jnp.where(live, x, y), c1, c)
        return j + u, c

    _, carry = jax.lax.while_loop(lambda st: st[0] < m, body, (jnp.zeros((), jnp.int32), carry))
    return carry


def _simulate_chunk(
    wsT, controller, cfg: SimConfig, robot, axes, *, trajectory: bool, remat, block: int, opts: KernelOptions
):
    """Runs one chunk whose arrays have the batch as their last axis."""
    ws_axes, ctl_axes, cfg_axes, robot_axes = axes
    unroll = opts.unroll

    init = jax.vmap(partial(_episode_init, opts=opts), in_axes=(ws_axes, ctl_axes, cfg_axes, robot_axes), out_axes=-1)
    scene, carry = init(wsT, controller, cfg, robot)
    step_b = jax.vmap(
        partial(_episode_step, opts=opts), in_axes=(-1, None, -1, ctl_axes, cfg_axes, robot_axes), out_axes=-1
    )

    def step(c, i):
        return step_b(c, i, scene, controller, cfg, robot)

    finish = jax.vmap(_episode_finish, in_axes=(-1, -1, cfg_axes), out_axes=0)
    if trajectory:
        every = cfg.save_every or cfg.steps
        saved_b = jax.vmap(_episode_saved, in_axes=(-1, robot_axes), out_axes=0)

        def save_block(c, b):
            c = _scan_steps(step, c, b * every, every, remat, unroll)
            return c, saved_b(c, robot)

        first = saved_b(carry, robot)
        carry, saved = jax.lax.scan(save_block, carry, jnp.arange(cfg.steps // every, dtype=jnp.int32))
        # saved leaves: [S - 1, B, ...] -> with the start: [B, S, ...]
        saved = jax.tree.map(lambda a, s: jnp.moveaxis(jnp.concatenate([a[None], s]), 0, 1), first, saved)
        out = finish(carry, scene, cfg)
        out.update(positions=saved[0], eps=saved[1], joints=saved[2])
        return out

    blk = max(1, min(int(block), cfg.steps))
    n_blocks, rest = divmod(cfg.steps, blk)

    def cond(state):
        b, c = state
        return (b < n_blocks) & jnp.any(c.status == Status.TIMEOUT)

    def body(state):
        b, c = state
        return b + 1, _scan_steps(step, c, b * blk, blk, False, unroll)

    _, carry = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), carry))
    if rest:
        carry = _scan_steps(step, carry, n_blocks * blk, rest, False, unroll)
    return finish(carry, scene, cfg)


def _simulate_refill(
    ws, controller, cfg: SimConfig, robot, *, slots: int, block: int, opts: KernelOptions, steps=None
) -> dict:
    """Runs a queue of episodes (batch axis first) in `slots` lanes, to their ends.

    The horizon is `cfg.steps`, or `steps`, a traced int32 count (then `cfg.steps` is
    not read, and every horizon runs the same compiled loop: blocks of `block` steps,
    the last one cut at the horizon).

    A lane whose episode has ended takes the next episode of the queue at the next
    block boundary, so a long episode keeps one lane busy instead of holding back a
    whole chunk. Each episode is initialised, stepped and finished by the same
    per-episode functions as in `_simulate_chunk`, with its own step count: the
    statuses are those of `_simulate_chunk`, and the real-valued results agree to
    float32 round-off (XLA compiles the same formulas in another context).
    """
    q = ws[0].shape[0]
    s = max(1, min(int(slots), q))
    wsT = tuple(_minor(x) for x in ws)
    ws_axes = tuple(-1 for _ in ws)
    init = jax.vmap(partial(_episode_init, opts=opts), in_axes=(ws_axes, None, None, None), out_axes=-1)
    step_b = jax.vmap(partial(_episode_step, opts=opts), in_axes=(-1, -1, -1, None, None, None), out_axes=-1)
    finish = jax.vmap(partial(_episode_finish, steps=steps), in_axes=(-1, -1, None), out_axes=0)
    # Episodes start at block boundaries, so only a horizon that is not a multiple of the
    # block can end an episode inside a block: then a block stops at the first lane's
    # horizon instead of running that lane past it (a time-out would idle up to a block).
    # A traced horizon may be either, so it takes that path.
    if steps is None:
        horizon, blk = cfg.steps, max(1, min(int(block), cfg.steps))
        ragged = horizon % blk != 0
    else:
        horizon, blk, ragged = steps, max(1, int(block)), True

    # Every entry's scene and first carry, computed as in `_simulate_chunk`; lanes copy theirs.
    queue = init(wsT, controller, cfg, robot)

    def load(idx):  # the scenes and carries of entries `idx` (`q`: none, entry 0 made idle by the caller)
        return jax.tree.map(lambda x: jnp.take(x, jnp.minimum(idx, q - 1), axis=-1), queue)

    def select(pred, a, b):
        return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)

    idx = jnp.arange(s, dtype=jnp.int32)
    scene, carry = load(idx)
    shapes = jax.eval_shape(lambda sc, c: finish(c, sc, cfg), scene, carry)
    out = {k: jnp.zeros((q,) + a.shape[1:], a.dtype) for k, a in shapes.items()}

    def body(state):
        idx, i, scene, c, nxt, out = state

        def step(c, j):
            return step_b(c, i + j, scene, controller, cfg, robot)

        if ragged:
            # Every lane has at least one step left (ended lanes were refilled).
            m = jnp.minimum(blk, jnp.min(horizon - i))
            c = _scan_dynamic(step, c, m, opts.unroll)
        else:
            m = blk
            c = _scan_steps(step, c, 0, blk, False, opts.unroll)
        i = i + m
        ended = (c.status != Status.TIMEOUT) | (i >= horizon)
        res = finish(c, scene, cfg)
        dest = jnp.where(ended & (idx < q), idx, q)  # `q`: out of range, dropped
        out = {k: v.at[dest].set(res[k], mode="drop") for k, v in out.items()}
        # Ended lanes (idle ones included) take the next entries of the queue, in lane order.
        rank = jnp.cumsum(ended, dtype=jnp.int32) - 1
        idx = jnp.where(ended, jnp.minimum(nxt + rank, q), idx)
        nxt = jnp.minimum(nxt + jnp.sum(ended, dtype=jnp.int32), q)  # int32 under x64 too
        fresh_scene, fresh = load(idx)
        scene, c = select(ended, fresh_scene, scene), select(ended, fresh, c)
        c = c._replace(status=jnp.where(idx < q, c.status, jnp.int32(Status.REACHED)))  # idle lanes stay frozen
        return idx, jnp.where(ended, 0, i), scene, c, nxt, out

    state = (idx, jnp.zeros((s,), jnp.int32), scene, carry, jnp.int32(s), out)
    *_, out = jax.lax.while_loop(lambda st: jnp.any(st[0] < q), body, state)
    return out


def _pad_batch(tree, flags, size: int):
    """Pads batched leaves (batch axis first) to `size` rows by repeating row 0."""

    def pad(x, f):
        if not f or x.shape[0] == size:
            return x
        return jnp.concatenate([x, jnp.repeat(x[:1], size - x.shape[0], axis=0)])

    return jax.tree.map(pad, tree, flags)


def _simulate_local(
    args,
    flags,
    *,
    trajectory: bool,
    remat,
    block: int,
    chunk: int | None,
    opts: KernelOptions,
    slots: int | None = None,
) -> dict:
    """`simulate` on one device: chunks of the batch, run one after the other, or lanes refilled."""
    ws, controller, cfg, robot, steps = args
    if slots is not None:
        return _simulate_refill(ws, controller, cfg, robot, slots=slots, block=block, opts=opts, steps=steps)
    args, flags = args[:4], flags[:4]  # the chunked driver's horizon is cfg.steps (`simulate` checks)
    b = ws[0].shape[0]
    k = ws[3].shape[1] + robot.n_artificial
    size = chunk_size(b, k, jnp.dtype(ws[0].dtype).itemsize) if chunk is None else max(1, min(int(chunk), b))
    moved, axes = _axes_minor(args, flags)
    run = partial(_simulate_chunk, axes=axes, trajectory=trajectory, remat=remat, block=block, opts=opts)
    if size >= b:
        return run(*moved)
    n_chunks = -(-b // size)
    moved, axes = _axes_minor(_pad_batch(args, flags, n_chunks * size), flags)

    def split(x, f):  # [..., n_chunks * size] -> [n_chunks, ..., size]
        return jnp.moveaxis(x.reshape(x.shape[:-1] + (n_chunks, size)), -2, 0) if f else jnp.zeros((n_chunks,))

    parts = jax.tree.map(split, moved, flags)

    def one_chunk(part):
        return run(*jax.tree.map(lambda p, m, f: p if f else m, part, moved, flags))

    stacked = jax.lax.map(one_chunk, parts)
    return jax.tree.map(lambda a: a.reshape((n_chunks * size,) + a.shape[2:])[:b], stacked)


BATCH_AXIS = "jaxnav_batch"


def batch_devices(options: KernelOptions = DEFAULT_OPTIONS) -> list:
    """The local devices a top-level batch is split over.

    Args:
        options: `KernelOptions`; its `devices` field decides.

    Returns:
        Every local device with `devices="auto"`, else the first one alone.
    """
    return jax.local_devices() if options.devices == "auto" else jax.local_devices()[:1]


def batch_mesh(options: KernelOptions = DEFAULT_OPTIONS) -> jax.sharding.Mesh:
    """The one-axis mesh (axis `BATCH_AXIS`) over `batch_devices(options)`.

    `simulate` splits a batch over it with `shard_map`; `evaluate_arrays` places
    each chunk on it beforehand, so that the split moves no data.

    Args:
        options: `KernelOptions` (its `devices` field).

    Returns:
        A `jax.sharding.Mesh` with one axis, `BATCH_AXIS`, of automatic type.
    """
    # Auto axes: XLA propagates a sharding placed on it through the while loops itself.
    return jax.sharding.Mesh(np.array(batch_devices(options)), (BATCH_AXIS,), axis_types=(jax.sharding.AxisType.Auto,))


def _devices_for(b: int, options: KernelOptions) -> list:
    """Local devices to split a batch over: `batch_devices`, at top level; none inside shard_map."""
    if b < 2:
        return []
    if jax.sharding.get_abstract_mesh().manual_axes:  # already inside a shard_map
        return []
    devices = batch_devices(options)
    return devices if len(devices) > 1 else []


def simulate(
    ws,
    controller,
    cfg: SimConfig,
    robot=None,
    *,
    trajectory: bool,
    remat=False,
    block: int = 64,
    batched=None,
    chunk: int | None = None,
    slots: int | None = None,
    steps=None,
    options: KernelOptions = DEFAULT_OPTIONS,
) -> dict:
    """The batched driver behind `rollout`, `evaluate` and the single-episode functions.

    With several local devices (several GPUs, or CPU devices from
    `jax.config.update("jax_num_cpu_devices", n)`), the batch is split over them
    with `shard_map`: each device simulates its share independently.

    Args:
        ws: the six workspace arrays with a leading batch axis `B`.
        controller, cfg, robot: as for `rollout`; their leaves may also carry the
            leading batch axis where `batched` says so.
        trajectory: keep the saved instants and run every step (`rollout`);
            otherwise stop once every episode of a chunk has ended (`evaluate`).
        remat: rematerialisation of the steps in the backward pass (see `rollout`).
        block: steps between early-exit checks when `trajectory` is False.
        batched: optional pytree of bools `(ws, controller, cfg, robot)`; default:
            only the workspace arrays are batched.
        chunk: episodes per chunk and device (default `chunk_size(B, K)`).
        slots: without `trajectory` and with only the workspaces batched: run the
            batch as a queue in this many lanes, each lane taking the next episode
            once its own has ended (see `_simulate_refill`).
        steps: with `slots`: the horizon as a traced int32 count, in place of
            `cfg.steps` (which is then not read), so that horizons share a compilation.
        options: `KernelOptions`, static; `options.unroll` is used as given (RK4
            steps per iteration of the time loop where it is not rematerialised):
            entry points resolve it with `KernelOptions.for_call`.

    Returns:
        A dict of per-episode arrays with the leading batch axis (the fields of
        `RolloutOutput` but `times`).
    """
    robot = check_robot(robot)
    ws = tuple(ws)
    if steps is not None and slots is None:
        raise JaxnavError("steps: only for runs in refilled lanes (slots)")
    args = (ws, controller, cfg, robot, steps)
    if batched is None:
        batched = (tuple(True for _ in ws),) + tuple(jax.tree.map(lambda _: False, a) for a in args[1:])
    else:
        batched = tuple(batched) + (jax.tree.map(lambda _: False, steps),)
    if slots is not None and (trajectory or any(jax.tree.leaves(batched[1:]))):
        raise JaxnavError("slots: only for runs without trajectory whose batch is the workspaces alone")
    local = partial(
        _simulate_local,
        flags=batched,
        trajectory=trajectory,
        remat=remat,
        block=block,
        chunk=chunk,
        opts=options,
        slots=slots,
    )
    b = ws[0].shape[0]
    devices = _devices_for(b, options)
    if not devices:
        return local(args)
    n = len(devices)
    size = -(-b // n) * n
    mesh = batch_mesh(options)
    specs = jax.tree.map(
        lambda f: jax.sharding.PartitionSpec(BATCH_AXIS) if f else jax.sharding.PartitionSpec(), batched
    )
    sharded = jax.shard_map(
        local, mesh=mesh, in_specs=(specs,), out_specs=jax.sharding.PartitionSpec(BATCH_AXIS), check_vma=False
    )
    out = sharded(_pad_batch(args, batched, size))
    return jax.tree.map(lambda a: a[:b], out)


# ------------------------------------------------------------------ public functions


def rollout_episode(ws1, controller, cfg: SimConfig, robot=None, *, remat=False, options: KernelOptions | None = None):
    """One episode with saved trajectory; `rollout` for a batch of one.

    Args:
        ws1: the six arrays of one workspace, no batch axis: start `[2]`, target `[2]`,
            centers `[K, 2]`, radii `[K]`, mask `[K]`, size `[2]`.
        controller: a controller pytree (`eps = controller(obs)`).
        cfg: `SimConfig`; `steps` and `save_every` are static.
        robot: a `Robot`: `PointMass()` (default) or `RPArm(...)`.
        remat: rematerialisation in the backward pass (see `rollout`).
        options: `KernelOptions` (default `KernelOptions()`); one episode is never unrolled.

    Returns:
        A dict of the per-episode fields of `RolloutOutput` (no batch axis).
    """
    opts = check_options(options).for_call(1, nested=True)
    ws_b = tuple(jnp.asarray(a)[None] for a in ws1)
    out = simulate(ws_b, controller, cfg, robot, trajectory=True, remat=remat, options=opts)
    return jax.tree.map(lambda a: a[0], out)


def _final_single(ws1, controller, cfg, robot, block, opts):
    out = simulate(tuple(a[None] for a in ws1), controller, cfg, robot, trajectory=False, block=block, options=opts)
    return jax.tree.map(lambda a: a[0], out)


def final_episode(
    ws1, controller, cfg: SimConfig, robot=None, *, block: int = 64, options: KernelOptions | None = None
):
    """One episode without trajectory, stopping early once it has ended.

    A `while_loop` over blocks of `block` steps. Under `vmap` it runs the batched
    driver directly (a `custom_vmap` rule): the episodes are simulated together,
    batch as the minor axis, until every episode of a chunk has ended, which
    gives the same bits as the full scan since ended episodes are frozen. Not
    reverse-differentiable (use `rollout_episode` for gradients).

    Args:
        ws1: the six arrays of one workspace (no batch axis), as for `rollout_episode`.
        controller: the controller, as for `rollout_episode`.
        cfg: a `SimConfig`, as for `rollout_episode`.
        robot: a `Robot`, as for `rollout_episode`.
        block: steps between early-exit checks.
        options: `KernelOptions` (default `KernelOptions()`); run as a nested call
            (one step per loop iteration).

    Returns:
        A dict of the per-episode fields of `RolloutOutput` but the trajectory (no batch axis).
    """
    robot = check_robot(robot)
    opts = check_options(options).for_call(1, nested=True)
    ws1 = tuple(jnp.asarray(a) for a in ws1)

    @custom_vmap
    def run(ws1, controller, cfg, robot):
        return _final_single(ws1, controller, cfg, robot, block, opts)

    @run.def_vmap
    def run_batched(axis_size, in_batched, ws1, controller, cfg, robot):
        # Arguments arrive with the batch axis first where `in_batched` says so; the
        # workspace arrays are all given one (broadcast if needed).
        ws_b = tuple(x if f else jnp.broadcast_to(x, (axis_size,) + x.shape) for x, f in zip(ws1, in_batched[0]))
        flags = (tuple(True for _ in ws_b),) + tuple(in_batched[1:])
        out = simulate(ws_b, controller, cfg, robot, trajectory=False, block=block, batched=flags, options=opts)
        return out, jax.tree.map(lambda _: True, out)

    return run(ws1, controller, cfg, robot)


_NO_CONTROLLER = object()


def check_inputs(ws: Workspace, cfg: SimConfig, robot=None, controller=_NO_CONTROLLER) -> None:
    """Host-side validation shared by `rollout` and `evaluate`; a no-op under tracing.

    `controller`, where given, must be callable (`eps = controller(obs)`); its own
    parameters are checked where it is built.
    """
    if not isinstance(ws, Workspace):
        raise JaxnavError(f"ws: expected a jaxnav.Workspace, got {type(ws).__name__}")
    if not isinstance(cfg, SimConfig):
        raise JaxnavError(f"cfg: expected a jaxnav.SimConfig, got {type(cfg).__name__}")
    if controller is not _NO_CONTROLLER and not callable(controller):
        raise JaxnavError(
            "controller: expected a controller (TeacherController(), APFController(), MLPController(...) "
            f"or any callable obs -> eps), got {type(controller).__name__}"
        )
    robot = check_robot(robot)
    check_dtype(ws.start.dtype, "ws.start")
    cfg.validate()
    if is_traced((ws, cfg)):
        return
    b, k = ws.radii.shape
    shapes = dict(start=(b, 2), target=(b, 2), centers=(b, k, 2), radii=(b, k), mask=(b, k), size=(b, 2))
    for name, shape in shapes.items():
        if tuple(getattr(ws, name).shape) != shape:
            raise JaxnavError(f"{name}: expected shape {list(shape)}, got {list(getattr(ws, name).shape)}")
    if np.ndim(cfg.robot_radius) == 0 and np.ndim(cfg.target_radius) == 0:
        validate_geometry(ws, robot_radius=float(cfg.robot_radius), target_radius=float(cfg.target_radius))
    robot.validate(ws, cfg)
    check_step_length(cfg, smallest_radius(ws, robot), stacklevel=3)


def smallest_radius(ws: Workspace, robot=None) -> float | None:
    """The smallest radius of a concrete batch's obstacles and the robot's own (the arm's base disk).

    Args:
        ws: a `Workspace` of concrete arrays.
        robot: a `Robot` (None: the point mass).

    Returns:
        The smallest radius, length, or None when there is no obstacle at all.
    """
    robot = check_robot(robot)
    radii = np.asarray(ws.radii)[np.asarray(ws.mask, bool)]
    if robot.n_artificial and ws.batch_size:
        k = ws.radii.shape[1]
        _, r, m = robot.obstacles(ws.centers[0], ws.radii[0], ws.mask[0])
        radii = np.concatenate([radii, np.asarray(r[k:])[np.asarray(m[k:], bool)]])
    return float(np.min(radii)) if radii.size else None


def _rollout_impl(ws, controller, cfg, robot, remat=False, options=DEFAULT_OPTIONS):
    out = simulate(tuple(ws), controller, cfg, robot, trajectory=True, remat=remat, options=options)
    # The saved instants' times, computed in the kernel (outside it each new length would
    # compile small programs of its own). The step counts are exact integers, so each time
    # is one rounded product with dt, the same inside and outside a user's jit.
    every = cfg.save_every or cfg.steps
    steps_done = (jnp.arange(saved_instants(cfg)) * every).astype(ws.start.dtype)
    times = steps_done * jnp.asarray(cfg.dt, ws.start.dtype)
    return {**out, "times": times}


_ROLLOUT_STATIC = ("remat", "options")
# The plain jit nests inside users' jit and grad (where compiler options do not apply);
# calls on concrete arrays run `top_level_jit`, which carries the options' XLA options.
_rollout_nested = jax.jit(_rollout_impl, static_argnames=_ROLLOUT_STATIC)


def rollout_kernel(options: KernelOptions = DEFAULT_OPTIONS):
    """The jitted top-level rollout kernel for these options.

    What `rollout` runs on concrete arrays; `jaxnav.bench` times it directly.

    Args:
        options: the `KernelOptions` whose XLA options the kernel carries.

    Returns:
        A jitted `(ws, controller, cfg, robot, remat=..., options=...) -> dict`, whose
        `options` (static) are resolved by `KernelOptions.for_call`.
    """
    return top_level_jit(_rollout_impl, _ROLLOUT_STATIC, options)


def rollout(
    ws: Workspace, controller, cfg: SimConfig, robot=None, *, remat=False, options: KernelOptions | None = None
) -> RolloutOutput:
    """Simulates a batch of episodes and keeps their trajectories.

    Jit-compiled once per shape, controller type and static settings: changing the
    workspaces, `dt`, `v0`, `d_max`, radii or controller parameters reuses the
    compilation. Differentiable with respect to every float leaf.

    Args:
        ws: a `Workspace` batch (`B` episodes, `K` obstacle slots).
        controller: `TeacherController()`, `APFController()`, `MLPController(...)`, ...
        cfg: a `SimConfig`.
        robot: a `Robot`: None or `PointMass()` for the point mass, `RPArm(...)` for the arm.
        remat: rematerialisation for reverse-mode gradients (`jax.checkpoint`):
            False keeps every step's intermediates; True checkpoints blocks of
            about `sqrt(n)` steps (n = `save_every`, or `steps` if 0), so only the
            block boundaries are stored and each block is recomputed once in the
            backward pass; an int sets the block size (1: every step).
        options: `KernelOptions`, a static argument (default `KernelOptions()`).

    Returns:
        A `RolloutOutput`; `positions` is `[B, steps // save_every + 1, 2]`.
    """
    robot = check_robot(robot)
    options = check_options(options)
    check_inputs(ws, cfg, robot, controller)
    if not is_traced((ws, cfg)):
        check_memory(
            trajectory_bytes(ws.batch_size, cfg, robot.has_joints, jnp.dtype(ws.start.dtype).itemsize),
            f"rollout: {ws.batch_size:,} episodes x {saved_instants(cfg):,} saved instants",
            "save fewer instants (a larger save_every), or use evaluate, which keeps no trajectory",
        )
    remat = remat if isinstance(remat, bool) else int(remat)
    if is_traced((ws, controller, cfg, robot)):
        opts = options.for_call(ws.batch_size, nested=True)
        out = _rollout_nested(ws, controller, cfg, robot, remat=remat, options=opts)
    else:
        opts = options.for_call(ws.batch_size, nested=False)
        out = rollout_kernel(options)(ws, controller, cfg, robot, remat=remat, options=opts)
    return RolloutOutput(**out)
