"""Robots: the state, its map to the plane, and the vector fields of eq. (3) and (4).

A robot is a pytree whose leaves are its physical parameters. It maps its state
to the controlled point (`position`), turns a Cartesian velocity of that point
into a state derivative (`state_velocity`), may add artificial obstacles, and
says when the state leaves its limits. The velocity law and the controller are
shared by all robots (`cartesian_velocity`), so the arm runs exactly the point
mass's law at its gripper.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore

from jaxnav._fast import fastmath as fastmath
from jaxnav.sim._observe import Observation, assemble, clearance_offset, geometry
from jaxnav.sim._workspace import validate_arm


class Scene(NamedTuple):
    """One episode's workspace and settings as seen by a vector field (no batch axis).

    Attributes:
        target: `[2]`; centers: `[K, 2]`; radii: `[K]`; mask: `[K]` (the robot's
        artificial obstacles already appended); size: `[2]`; v0, d0, d_max,
        robot_radius: `[]`.
        offset: optional `[K]` `jaxnav.sim._observe.clearance_offset(radii, mask,
            robot_radius)`, precomputed once per episode by the integrator
            (computed on the fly when None).
        speed: optional `[]` `|v0| / d0^2`, so that `v = speed * d^2`.
        inv_d0: optional `[]` `1 / d0`.
        walls: None, or the `[2]` workspace size when the controller sees the walls
            (`SimConfig.walls`).
    """

    target: jax.Array
    centers: jax.Array
    radii: jax.Array
    mask: jax.Array
    size: jax.Array
    v0: jax.Array
    d0: jax.Array
    d_max: jax.Array
    robot_radius: jax.Array
    offset: jax.Array | None = None
    speed: jax.Array | None = None
    inv_d0: jax.Array | None = None
    walls: jax.Array | None = None


class Aux(NamedTuple):
    """What the integrator keeps of each vector-field call."""

    pos: jax.Array  # [2]
    d: jax.Array  # []
    R: jax.Array  # [] clearance of the nearest disk (walls never count here: leaving is OUT_OF_BOUNDS)
    eps: jax.Array  # []


# ---------------------------------------------------------------- fused controller calls

# Arrays of at most this many elements are split into scalars by `scalarized`.
SMALL = 64
# Switch for `jaxnav.bench`'s ablations; not an API.
_TUNING = dict(scalarize=True)

_ELEMENTWISE = frozenset(
    """abs acos acosh add and asin asinh atan atan2 atanh cbrt ceil clamp convert_element_type copysign cos
    cosh div eq erf erf_inv erfc exp exp2 expm1 floor ge gt integer_pow is_finite le log log1p logistic lt max
    min mul ne neg nextafter not or pow reduce_precision rem round rsqrt select_n sign sin sinh sqrt square sub
    tan tanh xor""".split()
)
_CALLS = frozenset(("pjit", "jit", "closed_call", "core_call", "remat", "checkpoint"))


class _Split:
    """A small array held as a NumPy object array of scalar JAX values."""

    __slots__ = ("elems",)

    def __new__(cls, elems: np.ndarray):
        if elems.ndim == 0:  # a scalar is held as itself
            return elems[()]
        self = super().__new__(cls)
        self.elems = elems
        return self


def _as_split(x):
    if isinstance(x, _Split):
        return x
    x = jnp.asarray(x)
    if x.ndim == 0:
        out = np.empty((), dtype=object)
        out[()] = x
        return _Holder(out)
    flat = jnp.reshape(x, (-1,))
    elems = np.empty(flat.shape, dtype=object)
    for i in range(flat.shape[0]):
        elems[i] = jax.lax.index_in_dim(flat, i, keepdims=False)
    return _Split(elems.reshape(x.shape))


class _Holder:
    """A 0-d object array, for code that wants `.elems` of a scalar."""

    __slots__ = ("elems",)

    def __init__(self, elems):
        self.elems = elems


def _as_array(x, aval=None):
    if not isinstance(x, _Split):
        return x
    flat = [jnp.asarray(e) for e in x.elems.reshape(-1)]
    dtype = aval.dtype if aval is not None else (flat[0].dtype if flat else jnp.float32)
    if not flat:
        return jnp.zeros(x.elems.shape, dtype)
    return jnp.stack(flat).reshape(x.elems.shape).astype(dtype)


def _splittable(x) -> bool:
    if isinstance(x, _Split):
        return True
    shape = np.shape(x)
    return 0 < math.prod(shape) <= SMALL


def _elementwise(prim, params, args):
    shape = np.broadcast_shapes(*(np.shape(a.elems) if isinstance(a, _Split) else np.shape(a) for a in args))
    parts = []
    for a in args:
        if np.ndim(a.elems if isinstance(a, _Split) else a) == 0:
            parts.append(None)  # a scalar, broadcast as is
        else:
            parts.append(np.broadcast_to(_as_split(a).elems, shape))
    out = np.empty(shape, dtype=object)
    for idx in np.ndindex(shape):
        vals = [a if p is None else p[idx] for a, p in zip(args, parts)]
        out[idx] = prim.bind(*vals, **params)
    return _Split(out)


def _structural(name, params, args):
    """Shape operations on split arrays, or None if `name` is not one of them."""
    if name == "stack":
        return _Split(np.stack([_as_split(a).elems for a in args], axis=params["axis"]))
    x = _as_split(args[0]).elems
    if name in ("squeeze", "reshape"):
        shape = params.get("new_sizes") if name == "reshape" else None
        if shape is None:
            shape = tuple(d for i, d in enumerate(x.shape) if i not in params["dimensions"])
        return _Split(x.reshape(shape))
    if name == "broadcast_in_dim":
        shape, dims = params["shape"], params["broadcast_dimensions"]
        out = np.empty(shape, dtype=object)
        for idx in np.ndindex(*shape):
            out[idx] = x[tuple(idx[d] if x.shape[i] != 1 else 0 for i, d in enumerate(dims))]
        return _Split(out)
    if name == "slice":
        strides = params["strides"] or (1,) * x.ndim
        sl = tuple(slice(a, b, c) for a, b, c in zip(params["start_indices"], params["limit_indices"], strides))
        return _Split(x[sl])
    if name == "concatenate":
        return _Split(np.concatenate([_as_split(a).elems for a in args], axis=params["dimension"]))
    if name == "transpose":
        return _Split(np.transpose(x, params["permutation"]))
    if name in ("reduce_sum", "reduce_max", "reduce_min"):
        axes = tuple(params["axes"])
        op = {"reduce_sum": jnp.add, "reduce_max": jnp.maximum, "reduce_min": jnp.minimum}[name]
        keep = [i for i in range(x.ndim) if i not in axes]
        moved = np.transpose(x, keep + list(axes)).reshape([x.shape[i] for i in keep] + [-1])
        out = np.empty(moved.shape[:-1], dtype=object)
        for idx in np.ndindex(out.shape):
            terms = list(moved[idx])
            acc = terms[0]
            for t in terms[1:]:
                acc = op(acc, t)
            out[idx] = acc
        return _Split(out)
    if name == "dot_general":
        (lc, rc), (lb, rb) = params["dimension_numbers"]
        if lb or rb:
            return None
        y = _as_split(args[1]).elems
        lfree = [i for i in range(x.ndim) if i not in lc]
        rfree = [i for i in range(y.ndim) if i not in rc]
        xs = np.transpose(x, lfree + list(lc)).reshape([x.shape[i] for i in lfree] + [-1])
        ys = np.transpose(y, list(rc) + rfree).reshape([-1] + [y.shape[i] for i in rfree])
        out = np.empty(xs.shape[:-1] + ys.shape[1:], dtype=object)
        dtype = params.get("preferred_element_type")
        for i in np.ndindex(xs.shape[:-1]):
            for j in np.ndindex(ys.shape[1:]):
                acc = xs[i + (0,)] * ys[(0,) + j]
                for c in range(1, xs.shape[-1]):
                    acc = acc + xs[i + (c,)] * ys[(c,) + j]
                out[i + j] = acc if dtype is None else acc.astype(dtype)
        return _Split(out)
    return None


def _eval_split(jaxpr, consts, args):
    env = {}

    def read(v):
        return v.val if isinstance(v, jcore.Literal) else env[v]

    for v, x in zip(jaxpr.constvars, consts):
        env[v] = x
    for v, x in zip(jaxpr.invars, args):
        env[v] = x
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        name = eqn.primitive.name
        outs = None
        if name in _CALLS and "jaxpr" in eqn.params:
            inner = eqn.params["jaxpr"]
            inner_jaxpr, inner_consts = (inner.jaxpr, inner.consts) if hasattr(inner, "consts") else (inner, ())
            outs = _eval_split(inner_jaxpr, inner_consts, ins)
        elif all(_splittable(x) or np.ndim(x) == 0 for x in ins) and any(np.ndim(_raw(x)) > 0 for x in ins):
            if name in _ELEMENTWISE:
                outs = [_elementwise(eqn.primitive, eqn.params, ins)]
            else:
                res = _structural(name, eqn.params, ins)
                outs = None if res is None else [res]
        if outs is None:
            vals = [_as_array(x, v.aval) for x, v in zip(ins, eqn.invars)]
            outs = eqn.primitive.bind(*vals, **eqn.primitive.get_bind_params(eqn.params))
            outs = outs if eqn.primitive.multiple_results else [outs]
        for v, x in zip(eqn.outvars, outs):
            if not isinstance(v, jcore.DropVar):
                env[v] = x
    return [read(v) for v in jaxpr.outvars]


def _raw(x):
    return x.elems if isinstance(x, _Split) else x


def scalarized(fun):
    """`fun` evaluated with its small arrays split into scalars.

    The controller interface works on one position, and controllers naturally
    use small vectors: the `[3]` input and `[10]` hidden layer of an MLP, the `[K]`
    obstacle arrays of the potential field. Vmapped over a batch, a small matrix
    product becomes a library call per RK stage (XLA CPU does not fuse dots)
    with its intermediates stored, and reductions over small axes break fusion.
    This re-traces `fun`, replacing every array of at most `SMALL` elements by its
    scalar entries: dot products become multiply-adds, `tanh` of a vector becomes
    scalar `tanh`s, and the whole controller fuses into one elementwise loop with
    the rest of the RK stage. Same operations and values up to the order of the
    additions inside a dot product; differentiable like the original. Anything
    it does not know (large arrays, control flow, custom derivatives) is passed
    through unchanged.
    """

    def wrapped(*args):
        flat, tree = jax.tree.flatten(args)
        closed, shapes = jax.make_jaxpr(lambda *xs: fun(*jax.tree.unflatten(tree, xs)), return_shape=True)(*flat)
        outs = _eval_split(closed.jaxpr, closed.consts, flat)
        outs = [_as_array(x, v.aval) for x, v in zip(outs, closed.jaxpr.outvars)]
        return jax.tree.unflatten(jax.tree.structure(shapes), outs)

    return wrapped


def _control(controller, g, d_max):
    obs = assemble(g, d_max)
    return controller(obs), obs.d, obs.u


# Under `jit` the scalar re-trace runs once per controller type and input shapes, not once
# per RK stage: the kernel then calls one cached jaxpr, which vmap batches once and XLA
# inlines, so it still fuses into the stage while tracing takes a fraction of the time.
_scalarized_control = jax.jit(scalarized(_control))


def _velocity(pos, scene: Scene, controller):
    offset = scene.offset
    if offset is None:
        offset = clearance_offset(scene.radii, scene.mask, scene.robot_radius)
    walls = None if scene.walls is None else (scene.walls, scene.robot_radius)
    g = geometry(pos, scene.target, scene.centers, offset, walls)
    control = _scalarized_control if _TUNING["scalarize"] else _control
    eps, d, u = control(controller, g, scene.d_max)
    obs = Observation(d=d, u=u, R=g.R_disk, w=None, clearance=None, away=None, d_max=None)
    if scene.speed is None:
        v = jnp.abs(scene.v0) * (obs.d / scene.d0) ** 2
    else:
        v = scene.speed * (obs.d * obs.d)
    s, c = fastmath.sincos(eps)
    ux, uy = obs.u[0], obs.u[1]
    vel = jnp.stack([v * (ux * c - uy * s), v * (uy * c + ux * s)])
    return vel, (obs.d, obs.R, eps)


def cartesian_velocity(pos, scene: Scene, controller) -> tuple[jax.Array, Aux]:
    """Eq. (2)-(3): velocity of the controlled point and the observation summary.

    `v = |v0| d^2 / d0^2` along `theta + eps`, with `theta` the target direction
    and `eps = controller(obs)`. The rotation by `eps` is applied to the unit
    vector `u = (cos theta, sin theta)` so `theta` itself is never computed, and
    `cos eps`, `sin eps` come from `jaxnav._fast.fastmath.sincos` (a polynomial in
    float32, exact in float64). The controller is evaluated through
    `scalarized`, so that its small vectors fuse into the loop of the RK stage.
    """
    vel, (d, R, eps) = _velocity(pos, scene, controller)
    return vel, Aux(pos=pos, d=d, R=R, eps=eps)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PointMass:
    """The point-mass robot of eq. (3); its state is the position `[2]`."""

    def init_state(self, start):
        return start

    def position(self, state):
        return state

    def state_velocity(self, state, vel):
        return vel

    def obstacles(self, centers, radii, mask):
        return centers, radii, mask

    def limit_violated(self, state):
        return jnp.zeros((), bool)

    def joints(self, state):
        return None

    def validate(self, ws, cfg) -> None:
        """Host-side checks; the point mass adds none to the workspace's own."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class RPArm:
    """The planar revolute-prismatic arm of eq. (4); state `(r, psi)`.

    The gripper sits at `base + (r1 + r) (cos psi, sin psi)`. The disk of radius
    `r1` around the base (the mechanical singularity) is an artificial obstacle,
    and `r` must stay in `[0, r_max]`. `cos psi` and `sin psi` come from
    `jaxnav._fast.fastmath.sincos` (a polynomial in float32, exact in float64).

    Attributes:
        r1: length of the revolute link, > 0.
        r_max: stroke of the prismatic link, > 0.
        base: `(x, y)` of the base.
    """

    r1: float = 5.0
    r_max: float = 30.0
    base: tuple[float, float] = (0.0, 0.0)

    def init_state(self, start):
        rel = start - jnp.asarray(self.base, start.dtype)
        rho = jnp.sqrt(rel[0] ** 2 + rel[1] ** 2)
        return jnp.stack([rho - self.r1, jnp.arctan2(rel[1], rel[0])])

    def position(self, state):
        r, psi = state[0], state[1]
        s, c = fastmath.sincos(psi)
        rho = self.r1 + r
        return jnp.stack([self.base[0] + rho * c, self.base[1] + rho * s]).astype(state.dtype)

    def state_velocity(self, state, vel):
        # Eq. (4) with X = gripper - base: r' = (X . v) / |X|, psi' = (X x v) / |X|^2.
        # Written with |X| = r1 + r and X = |X| (cos psi, sin psi) to avoid a sqrt.
        r, psi = state[0], state[1]
        s, c = fastmath.sincos(psi)
        rho = self.r1 + r
        return jnp.stack([c * vel[0] + s * vel[1], (c * vel[1] - s * vel[0]) / rho])

    def obstacles(self, centers, radii, mask):
        base = jnp.asarray(self.base, centers.dtype)[None]
        r1 = jnp.asarray(self.r1, radii.dtype)[None]
        return (
            jnp.concatenate([centers, base]),
            jnp.concatenate([radii, r1]),
            jnp.concatenate([mask, jnp.ones((1,), bool)]),
        )

    def limit_violated(self, state):
        return (state[0] < 0) | (state[0] > self.r_max)

    def joints(self, state):
        return state

    def validate(self, ws, cfg) -> None:
        """Host-side checks of the arm against a concrete workspace batch."""
        validate_arm(ws, r1=self.r1, r_max=self.r_max, base=self.base, robot_radius=float(cfg.robot_radius))


def vector_field(robot, controller, scene: Scene):
    """Returns `f(state) -> (state', Aux)` for one episode."""

    def f(state):
        pos = robot.position(state)
        vel, aux = cartesian_velocity(pos, scene, controller)
        return robot.state_velocity(state, vel), aux

    return f
