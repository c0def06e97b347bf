"""What the controller sees: the target and the nearest obstacle.

Everything here is written for one robot position (no batch axis). Angles are
kept as unit vectors; the paper's raw angles `theta` and `phi` are properties
that compute `atan2` only when a controller asks for them (with the vectorising
float32 polynomial of `jaxnav._fast.fastmath`: XLA's own `atan2` is the most
expensive operation in a step on a CPU).

The nearest obstacle is found by one variadic reduction over the obstacle axis
that carries the clearance and the centre offset of the best obstacle so far,
instead of an `argmin` followed by a one-hot gather: XLA fuses it into a
single pass over the obstacles. Its derivative is defined by `custom_jvp` as
that of the selected obstacle's entries (what `argmin` plus indexing gives).

A controller that sums a function over all obstacles (the potential field's
push) declares that function as its `obstacle_term` (`ObstacleTerm`): the
integrator then adds it up inside the same reduction and hands the totals to the
controller as `Observation.sums`, so the per-obstacle values never leave the
fused pass.
"""

from __future__ import annotations

from typing import NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp

from jaxnav._fast import fastmath as fastmath

# Clearance given to masked obstacle slots; large but far from float32 overflow.
FAR = 1.0e9
# Obstacles per nearest-obstacle reduction. XLA's CPU reduction loop vectorises over the
# batch only while it can unroll the loop over the obstacles: at 18 slots and more it ran
# scalar, and the teacher rollout fell from 56 to 8 M robot-steps/s (16 against 18 obstacles).
NEAREST_CHUNK = 16
# Obstacles per reduction that also sums a controller's `obstacle_term`: with the sums and
# their per-obstacle arithmetic the loop no longer vectorises at 16 obstacles (APF ran about
# ten times slower in chunks of 16 than of 8, at 16 and 32 obstacles; 4 was slower than 8).
SUM_CHUNK = 8
# Above this many obstacle slots, `geometry` builds its `[K]` arrays from one scalar per
# obstacle. Under the integrator's vmap a `[K]` array is `[B, K]`, and XLA CPU stores the
# arrays passed between its fused loops row-major, so obstacle k is read with a stride of K
# floats; LLVM vectorises such loads (as interleaved groups) only up to a stride of 8, so at
# 9 slots and more those loops run scalar. Built from scalars, each obstacle's entries are
# one contiguous row of the batch. At 8 slots and fewer the arrays are kept as they are.
STRIDED_MAX = 8


class Observation(NamedTuple):
    """Features of one robot position.

    Attributes:
        d: `[]` distance to the target centre.
        u: `[2]` unit vector towards the target, `(cos theta, sin theta)`.
        R: `[]` clearance to the nearest (inflated) obstacle, `|o - x| - r - rt`.
        w: `[2]` unit vector towards the nearest obstacle centre, `(cos phi, sin phi)`.
        clearance: `[K]` clearance to every obstacle (`FAR` for masked slots); with
            walls, four more entries, one per wall.
        away: `[K, 2]` unit vectors from each obstacle centre towards the robot (a
            wall's inward normal).
        d_max: `[]` the turning distance of Rule 2.
        sums: None, or a tuple of `[]` totals over the obstacles (walls included when
            seen) of the controller's `obstacle_term`, when the integrator computed
            them in its obstacle pass (read them with `obstacle_sum`).
    """

    d: jax.Array
    u: jax.Array
    R: jax.Array
    w: jax.Array
    clearance: jax.Array
    away: jax.Array
    d_max: jax.Array
    sums: tuple | None = None

    @property
    def theta(self) -> jax.Array:
        """Direction to the target, `atan2(p2 - y, p1 - x)`, in `(-pi, pi]`."""
        return fastmath.atan2(self.u[1], self.u[0])

    @property
    def phi(self) -> jax.Array:
        """Direction to the nearest obstacle centre, in `(-pi, pi]`."""
        return fastmath.atan2(self.w[1], self.w[0])

    @property
    def cos_delta(self) -> jax.Array:
        """`cos(theta - phi)`; positive while the robot heads towards the obstacle."""
        return self.u[0] * self.w[0] + self.u[1] * self.w[1]

    @property
    def sin_delta(self) -> jax.Array:
        """`sin(theta - phi)`; positive when the target lies counter-clockwise of the obstacle."""
        return self.u[1] * self.w[0] - self.u[0] * self.w[1]

    @property
    def delta(self) -> jax.Array:
        """`wrap(theta - phi)` in `(-pi, pi]`."""
        return fastmath.atan2(self.sin_delta, self.cos_delta)


@runtime_checkable
class ObstacleTerm(Protocol):
    """A controller that sums a function of each obstacle over all obstacles.

    `obstacle_term(clearance, away_x, away_y)` is written for one obstacle: its
    clearance `[]` (`FAR` for a masked slot) and the unit vector `[]`, `[]` from its
    centre towards the robot (a wall's inward normal). It returns a tuple of `[]`
    values, zero for a masked slot. The controller reads the totals with
    `obstacle_sum(obs, self.obstacle_term)`: the integrator adds the terms up in
    its fused obstacle pass, `observe` leaves them to be summed from `clearance`
    and `away`. Both add the same terms, to float32 rounding, in another order.
    """

    def obstacle_term(self, clearance: jax.Array, away_x: jax.Array, away_y: jax.Array) -> tuple: ...


def obstacle_sum(obs: Observation, term) -> tuple:
    """`sum_k term(clearance_k, away_k)` over the obstacles of `obs`: a tuple of `[]` totals.

    Args:
        obs: an `Observation`; its `sums` are returned when the integrator computed
            them (from this controller's `obstacle_term`), else the terms are summed
            from `obs.clearance` and `obs.away`.
        term: the controller's `obstacle_term`.
    """
    if obs.sums is not None:
        return obs.sums
    parts = jax.vmap(term)(obs.clearance, obs.away[:, 0], obs.away[:, 1])
    return tuple(jnp.sum(p) for p in parts)


def clearance_offset(radii, mask, robot_radius):
    """`r_k + rt` for real obstacles and `-FAR` for masked slots: clearance is `min(|o_k - x| - offset_k, FAR)`.

    It does not depend on the position, so the integrator computes it once per episode.
    """
    return jnp.where(mask, radii + robot_radius, -FAR)


def _pick(a, b):
    # lax.select rather than jnp.where: a `jnp.where` inside a reducer lowers to a
    # function call, which StableHLO's unused-result canonicalisation of variadic
    # reductions mishandles (a compiler crash when R is unused but w is used).
    keep = a[0] <= b[0]  # the first of equal clearances wins, like argmin
    return tuple(jax.lax.select(keep, x, y) for x, y in zip(a, b))


def _reducer(n_sums: int):
    """Combines two partial results `(clear, ox, oy, *sums[, index])`: the nearest is picked, the sums added."""

    def combine(a, b):
        picked = _pick(a[:3] + a[3 + n_sums :], b[:3] + b[3 + n_sums :])
        sums = tuple(x + y for x, y in zip(a[3 : 3 + n_sums], b[3 : 3 + n_sums]))
        return picked[:3] + sums + picked[3:]

    return combine


def _nearest_reduce(clear, ox, oy, sums, with_index: bool):
    dt = clear.dtype
    operands = (clear, ox, oy, *sums)
    init = (jnp.array(jnp.inf, dt), jnp.zeros((), dt), jnp.ones((), dt)) + tuple(jnp.zeros((), s.dtype) for s in sums)
    if with_index:
        operands += (jax.lax.iota(jnp.int32, clear.shape[0]),)
        init += (jnp.zeros((), jnp.int32),)
    return jax.lax.reduce(operands, init, _reducer(len(sums)), (0,))


@jax.custom_jvp
def nearest(clear, ox, oy, *terms):
    """The entries of the obstacle with the smallest clearance, and the totals of `terms`.

    One variadic reduction over the obstacle axis (XLA fuses it with the
    computation of its inputs into a single pass), instead of `argmin` and a
    gather. Its derivative is that of the selected obstacle's entries, as for
    `argmin` plus indexing, and the sum of the terms' derivatives.

    Args:
        clear, ox, oy: `[K]` clearance and centre offset `o - x` of each obstacle.
        terms: further `[K]` arrays, summed over the obstacles.

    Returns:
        `(R, ox*, oy*, *totals)`, scalars: the selected obstacle's entries, then the sums.
    """
    return _nearest_reduce(clear, ox, oy, terms, with_index=False)


@nearest.defjvp
def _nearest_jvp(primals, tangents):
    *out, k = _nearest_reduce(primals[0], primals[1], primals[2], primals[3:], with_index=True)
    onehot = jnp.arange(primals[0].shape[0]) == k
    dout = [jnp.sum(jnp.where(onehot, t, jnp.zeros_like(t))) for t in tangents[:3]]
    dout += [jnp.sum(t) for t in tangents[3:]]
    return tuple(out), tuple(dout)


class Geometry(NamedTuple):
    """The position-dependent vectors behind an `Observation` (see `geometry`).

    With walls, the `[K]` arrays carry four more entries after the obstacles, one
    per wall (left, bottom, right, top): the wall's outward unit normal as the
    offset (`q = 1`) and `distance - robot_radius` as the clearance.
    """

    tx: jax.Array  # [] target - x
    ty: jax.Array
    ox: jax.Array  # [K] obstacle centre - x (K + 4 with walls)
    oy: jax.Array
    q: jax.Array  # [K] squared centre distance
    raw: jax.Array  # [K] clearance before the FAR cap
    R: jax.Array  # [] nearest clearance (capped at FAR), walls included when seen
    wx: jax.Array  # [] centre offset of the nearest obstacle (a wall's normal)
    wy: jax.Array
    R_disk: jax.Array  # [] nearest clearance of the disks alone (what COLLIDED is judged on)
    sums: tuple | None = None  # totals of the controller's `obstacle_term`, when `geometry` got one


def wall_entries(pos, size, robot_radius):
    """The four walls as obstacles: `(clearance, nx, ny)`, each a tuple of four scalars.

    Order: left (`x = 0`), bottom (`y = 0`), right (`x = W`), top (`y = H`). The
    offset of a wall is its outward unit normal, the direction from the robot to
    the wall's nearest point.
    """
    px, py = pos[0], pos[1]
    one, zero = jnp.ones((), px.dtype), jnp.zeros((), px.dtype)
    rt = jnp.asarray(robot_radius, px.dtype)
    clear = (px - rt, py - rt, size[0] - px - rt, size[1] - py - rt)
    return clear, (-one, zero, one, zero), (zero, -one, zero, one)


def geometry(pos, target, centers, offset, walls=None, term=None) -> Geometry:
    """The obstacle pass of `observe`: offsets, distances and the nearest obstacle.

    Split from `assemble` so that the integrator can run this part as array code
    (one fused reduction over the obstacles) and the rest, with the controller,
    through `jaxnav._fast.scalarize.scalarized`. More than `NEAREST_CHUNK` obstacles are
    reduced in chunks of that many (`SUM_CHUNK` with a `term`), each computed from its
    own slice of `centers` (the same operations per obstacle, so the same bits as one
    reduction). With more than `STRIDED_MAX` obstacles the returned `[K]` arrays are
    stacked from per-obstacle scalars (the same formulas; XLA may round them
    differently, by fusing other multiply-adds).

    Args:
        pos: `[2]` position; target: `[2]`; centers: `[K, 2]`; offset: `[K]`
            (`clearance_offset`).
        walls: None (the disks alone), or `(size, robot_radius)` with `size` the `[2]`
            workspace size: the four walls then compete with the disks for the
            nearest obstacle (a disk wins a tie) and are appended to the `[K]` arrays.
        term: None, or a controller's `obstacle_term` (`ObstacleTerm`): its values for
            every obstacle (and wall) are summed in the same reduction, into `sums`.
    """
    px, py = pos[0], pos[1]

    def part(c, off):
        ox, oy = c[:, 0] - px, c[:, 1] - py  # [k]
        q = ox * ox + oy * oy
        dist = jnp.sqrt(q)  # hardware sqrt: cheaper here than q * rsqrt(q) (measured)
        raw = dist - off  # about FAR + |o - x| for masked slots
        if term is None:
            return ox, oy, q, raw, ()
        inv = 1.0 / dist
        terms = jax.vmap(term)(jnp.minimum(raw, FAR), -ox * inv, -oy * inv)
        return ox, oy, q, raw, tuple(terms)

    k = centers.shape[0]
    chunk = NEAREST_CHUNK if term is None else SUM_CHUNK
    best = sums = None
    for s in range(0, k, chunk):  # one reduction over the arrays that `assemble` reads too when k <= chunk
        cx, cy, cq, craw, cterms = part(centers[s : s + chunk], offset[s : s + chunk])
        r = nearest(craw, cx, cy, *cterms)
        if best is None:
            best, sums = r[:3], r[3:]
            ox, oy, q, raw = cx, cy, cq, craw
        else:
            best = _pick(best, r[:3])  # an earlier chunk wins ties, like argmin
            sums = tuple(a + b for a, b in zip(sums, r[3:]))
    if k > chunk or k > STRIDED_MAX:  # one contiguous batch row per obstacle (see STRIDED_MAX)
        rows = []
        for i in range(k):
            cx, cy = centers[i, 0] - px, centers[i, 1] - py
            cq = cx * cx + cy * cy
            rows.append((cx, cy, cq, jnp.sqrt(cq) - offset[i]))
        ox, oy, q, raw = (jnp.stack(col) for col in zip(*rows))
    R_disk = jnp.minimum(best[0], FAR)  # exactly FAR when every slot is masked
    if walls is not None:
        size, rt = walls
        wc, wnx, wny = wall_entries(pos, size, rt)
        for entry in zip(wc, wnx, wny):
            best = _pick(best, entry)  # scalar selects: the disks' reduction stays one fused pass
            if term is not None:
                wall_terms = term(jnp.minimum(entry[0], FAR), -entry[1], -entry[2])
                sums = tuple(a + b for a, b in zip(sums, wall_terms))
        ox = jnp.concatenate([ox, jnp.stack(wnx)])
        oy = jnp.concatenate([oy, jnp.stack(wny)])
        q = jnp.concatenate([q, jnp.ones((4,), q.dtype)])
        raw = jnp.concatenate([raw, jnp.stack(wc)])
    R, wx, wy = best
    R = jnp.minimum(R, FAR)
    return Geometry(
        tx=target[0] - px,
        ty=target[1] - py,
        ox=ox,
        oy=oy,
        q=q,
        raw=raw,
        R=R,
        wx=wx,
        wy=wy,
        R_disk=R_disk,
        sums=None if term is None else tuple(sums),
    )


def assemble(g: Geometry, d_max) -> Observation:
    """The `Observation` of a `Geometry`: unit vectors, clearances, `d_max`."""
    d2 = g.tx * g.tx + g.ty * g.ty
    inv_d = fastmath.rsqrt(d2)
    d = d2 * inv_d
    u = jnp.stack([g.tx * inv_d, g.ty * inv_d])
    inv_w = fastmath.rsqrt(g.wx * g.wx + g.wy * g.wy)
    w = jnp.stack([g.wx * inv_w, g.wy * inv_w])
    inv_q = fastmath.rsqrt(g.q)
    away = jnp.stack([-g.ox * inv_q, -g.oy * inv_q], axis=-1)
    clearance = jnp.minimum(g.raw, FAR)  # exactly FAR for masked slots
    return Observation(
        d=d, u=u, R=g.R, w=w, clearance=clearance, away=away, d_max=jnp.asarray(d_max, d.dtype), sums=g.sums
    )


def observe(pos, target, centers, radii, mask, robot_radius, d_max, *, offset=None, size=None) -> Observation:
    """Nearest-obstacle features for one position.

    Written component by component, with `jaxnav._fast.fastmath.rsqrt` for the unit
    vectors: in float32 every operation here is a multiply, add or compare, so
    XLA fuses the whole observation and controller into one loop.

    Args:
        pos: `[2]` robot (gripper) position.
        target: `[2]` target centre.
        centers: `[K, 2]` obstacle centres (the arm appends its base disk).
        radii: `[K]` obstacle radii.
        mask: `[K]` bool, real obstacles.
        robot_radius: `rt`.
        d_max: turning distance, passed through to the controller.
        offset: optional `clearance_offset(radii, mask, robot_radius)`, precomputed.
        size: optional `[2]` workspace size: the four walls are then seen as obstacles
            (`SimConfig.walls`), and `clearance`/`away` get four wall entries.

    Returns:
        An `Observation`.
    """
    if offset is None:
        offset = clearance_offset(radii, mask, robot_radius)
    walls = None if size is None else (jnp.asarray(size), robot_radius)
    return assemble(geometry(pos, target, centers, offset, walls), d_max)
