"""The scalariser: a function re-traced with its small arrays split into scalars.

A jaxpr interpreter for the controller call of the hot loop (see `scalarized`):
elementwise primitives and shape operations on arrays of at most `SMALL`
elements are evaluated entry by entry on scalar JAX values, everything else is
bound as in the original jaxpr.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore

# Arrays of at most this many elements are split into scalars by `scalarized`.
SMALL = 64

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
        elif name == "custom_jvp_call":
            # The primal only: `scalarized` differentiates the original function instead.
            inner = eqn.params["call_jaxpr"]
            outs = _eval_split(inner.jaxpr, inner.consts, ins)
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
    additions inside a dot product. A `custom_jvp` function inside (the fast
    `tanh`) is split through its primal. Anything else it does not know (large
    arrays, control flow) is passed through unchanged.

    The result is itself a `custom_jvp`: its values come from the split form, its
    derivative from `fun` unsplit (with `fun`'s own custom derivatives), so that
    under `grad` the linearised and transposed controller stay vector operations:
    the backward pass of the split form is a far larger program, slower to compile
    and to run.
    """

    def split(*args):
        flat, tree = jax.tree.flatten(args)
        closed, shapes = jax.make_jaxpr(lambda *xs: fun(*jax.tree.unflatten(tree, xs)), return_shape=True)(*flat)
        outs = _eval_split(closed.jaxpr, closed.consts, flat)
        outs = [_as_array(x, v.aval) for x, v in zip(outs, closed.jaxpr.outvars)]
        return jax.tree.unflatten(jax.tree.structure(shapes), outs)

    @jax.custom_jvp
    def wrapped(*args):
        return split(*args)

    @wrapped.defjvp
    def _jvp(primals, tangents):
        # The values come from the split form; the derivative from the original function,
        # whose linearisation and transpose stay vectors (and keep its custom derivatives).
        # Its vector primal is computed too, as far as the tangents need it.
        _, out_tangents = jax.jvp(fun, primals, tangents)
        return split(*primals), out_tangents

    return wrapped
