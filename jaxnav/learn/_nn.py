"""Pure-JAX multilayer perceptrons: parameters as a list of `(w, b)` pairs.

The paper's networks (section "Artificial Neural Network (ANN) Technique") have
one hidden layer of `m` neurons; ANN1 uses tanh in the hidden and output
layers, ANN2 the sigmoid. Everything here works for any depth, is written for
one input vector or any leading batch axes, and is differentiable in the
parameters.

Input scaling is part of a network: a `Net` holds the layers and the affine map
`x_scaled = (x - offset) / scale` that was fitted to the training inputs, so a
saved network can be applied to raw features. Hidden units may be switched off
with a `hidden_mask` (used by training sweeps that pad every width to the
largest one so that one compilation trains networks of several widths).

`net_apply_fast` is the controller's forward pass inside rollouts: the same
network rewritten by `tanh_form` (scaling folded into the first layer, sigmoids
written through tanh) with `jaxnav._fast.fastmath.tanh` for float32; float64 gets
`net_apply`'s plain formulas.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav._checks import check_count, check_dtype
from jaxnav._errors import JaxnavError
from jaxnav._fast import fastmath as fastmath
from jaxnav._fast.scalarize import SMALL

Params = list  # list[tuple[jax.Array, jax.Array]]: weights [n_in, n_out], biases [n_out]


def _linear(x):
    return x


ACTIVATIONS = {
    "tanh": jnp.tanh,
    "sigmoid": jax.nn.sigmoid,
    "linear": _linear,
}


def activation(name: str):
    """The activation function called `name` ("tanh", "sigmoid" or "linear")."""
    try:
        return ACTIVATIONS[name]
    except KeyError:
        raise JaxnavError(f"activation: unknown {name!r}, expected one of {sorted(ACTIVATIONS)}") from None


def activation_derivative(name: str, y):
    """Derivative of the activation expressed through its output `y = Phi(X)`.

    `tanh' = 1 - y^2`, `sigmoid' = y (1 - y)`, `linear' = 1`; used by the paper's
    backpropagation rule in `jaxnav.learn`.
    """
    if name == "tanh":
        return 1.0 - y * y
    if name == "sigmoid":
        return y * (1.0 - y)
    if name == "linear":
        return jnp.ones_like(y)
    raise JaxnavError(f"activation: unknown {name!r}, expected one of {sorted(ACTIVATIONS)}")


class Net(NamedTuple):
    """A network with its input scaling (a pytree; every leaf is an array).

    Attributes:
        layers: list of `(w, b)` with `w: [n_in, n_out]`, `b: [n_out]`.
        offset: `[n_in]` subtracted from the raw input.
        scale: `[n_in]` the shifted input is divided by it.
    """

    layers: list
    offset: jax.Array
    scale: jax.Array

    @property
    def sizes(self) -> tuple[int, ...]:
        """Layer sizes `(n_in, m, ..., n_out)`."""
        return (int(self.layers[0][0].shape[0]),) + tuple(int(w.shape[1]) for w, _ in self.layers)


def _shape(x, name: str, want: str) -> tuple[int, ...]:
    if not hasattr(x, "shape") or not hasattr(x, "dtype"):
        raise JaxnavError(f"{name}: need an array of shape {want}, got {type(x).__name__}")
    check_dtype(x.dtype, f"{name} dtype")
    return tuple(int(n) for n in x.shape)


def check_net(net, name: str = "net", *, n_in: int | None = None, n_out: int | None = None, why: str = "") -> None:
    """Checks that `net` is a `Net` whose layers chain, on the host.

    `dense` reads `w[i]` for each input `i`, and JAX clamps an index past the end,
    so a layer of the wrong shape would give a wrong result instead of an error.
    Shapes and dtypes are checked always (they are static, also under tracing);
    values (finite, a non-zero scale) only when they are concrete.

    Args:
        net: the network.
        name: its name in messages ("ann1").
        n_in: the input count it must have, if given.
        n_out: the output count it must have, if given.
        why: where `n_in` comes from, for the message ("encoding 'paper'").

    Raises:
        JaxnavError: naming the array, its shape and the shape expected.
    """
    if not isinstance(net, Net):
        raise JaxnavError(f"{name}: need a jaxnav.learn._nn.Net (layers, offset, scale), got {type(net).__name__}")
    layers = net.layers
    if not isinstance(layers, (list, tuple)) or len(layers) == 0:
        raise JaxnavError(f"{name}.layers: need a non-empty list of (w, b) pairs, got {layers!r}")
    prev, arrays = None, []
    for i, layer in enumerate(layers):
        if not isinstance(layer, (list, tuple)) or len(layer) != 2:
            raise JaxnavError(f"{name}.layers[{i}]: need a (w, b) pair, got {type(layer).__name__}")
        w, b = layer
        ws = _shape(w, f"{name}.layers[{i}].w", "[n_in, n_out]")
        if len(ws) != 2:
            raise JaxnavError(f"{name}.layers[{i}].w: need shape [n_in, n_out], got {list(ws)}")
        if prev is not None and ws[0] != prev:
            raise JaxnavError(
                f"{name}.layers[{i}].w: shape {list(ws)}, but layer {i - 1} has {prev} outputs: need [{prev}, n_out]"
            )
        bs = _shape(b, f"{name}.layers[{i}].b", f"[{ws[1]}]")
        if bs != (ws[1],):
            raise JaxnavError(f"{name}.layers[{i}].b: shape {list(bs)}, need [{ws[1]}] (w has {ws[1]} outputs)")
        prev = ws[1]
        arrays += [(f"{name}.layers[{i}].w", w), (f"{name}.layers[{i}].b", b)]
    first = int(layers[0][0].shape[0])
    for field in ("offset", "scale"):
        shape = _shape(getattr(net, field), f"{name}.{field}", f"[{first}]")
        if shape != (first,):
            raise JaxnavError(f"{name}.{field}: shape {list(shape)}, need [{first}] (one per input)")
        arrays.append((f"{name}.{field}", getattr(net, field)))
    if n_in is not None and first != n_in:
        raise JaxnavError(
            f"{name}: {first} inputs, need {n_in}" + (f" ({why})" if why else "") + f"; sizes {list(net.sizes)}"
        )
    if n_out is not None and prev != n_out:
        raise JaxnavError(f"{name}: {prev} outputs, need {n_out}; sizes {list(net.sizes)}")
    for label, arr in arrays:
        if isinstance(arr, jax.core.Tracer):
            continue
        if not np.all(np.isfinite(np.asarray(arr))):
            raise JaxnavError(f"{label}: holds non-finite values")
    if not isinstance(net.scale, jax.core.Tracer) and np.any(np.asarray(net.scale) == 0):
        raise JaxnavError(f"{name}.scale: holds zeros (the input is divided by it)")


def init_mlp(key: jax.Array, sizes: Sequence[int], *, dtype=None, bias_init: float = 0.0) -> Params:
    """Random parameters for a fully connected network.

    Weights are drawn from `N(0, 1/n_in)` (LeCun normal: unit-variance
    pre-activations for unit-variance inputs, the right regime for tanh and the
    sigmoid); biases are `bias_init`.

    Args:
        key: a `jax.random.key`.
        sizes: `(n_in, m_1, ..., n_out)`, at least two integers, all >= 1.
        dtype: float32 or float64 (default the JAX default float).
        bias_init: initial value of every bias.

    Returns:
        A list of `(w, b)` pairs, one per layer.
    """
    if isinstance(sizes, (str, bytes)) or not hasattr(sizes, "__len__") or len(sizes) < 2:
        raise JaxnavError(f"sizes: need at least an input and an output size, all >= 1, got {sizes!r}")
    sizes = [check_count(s, f"sizes[{i}]") for i, s in enumerate(sizes)]
    dtype = check_dtype(dtype or jnp.zeros(()).dtype)
    keys = jax.random.split(key, len(sizes) - 1)
    params = []
    for k, n_in, n_out in zip(keys, sizes[:-1], sizes[1:]):
        w = jax.random.normal(k, (n_in, n_out), dtype) / np.sqrt(n_in)
        b = jnp.full((n_out,), bias_init, dtype)
        params.append((w, b))
    return params


# The largest weight matrix `dense` writes row by row for one input vector.
ROW_SPLIT_MAX = 4 * SMALL


def dense(x, w, b):
    """`x @ w + b` for `x: [..., n_in]`.

    For one input vector (`x.ndim == 1`, the controller's case) a small layer is
    written as elementwise products and sums, unrolled over its fan-in, so that under
    `vmap` (one vector per episode) XLA fuses it with its activation into one loop,
    where a `[B, n_in] x [n_in, m]` matrix product is not fused. That is a fan-in of
    at most 8, or a matrix of more than `SMALL` and at most `ROW_SPLIT_MAX` entries (a
    hidden-to-hidden layer, or the output layer of a network wider than 64), whose
    rows the scalariser splits while it leaves the whole matrix an array operation.
    Other layers are one product and sum over `[n_in, m]`: the scalariser splits it
    when it has at most `SMALL` entries, and larger matrices stay whole, since a split
    layer's compilation grows with its `n_in * m` scalar products
    (`docs/performance.md` has the speeds).
    """
    if x.ndim != 1:
        return x @ w + b
    if x.shape[0] <= 8 or SMALL < w.size <= ROW_SPLIT_MAX:
        z = b
        for i in range(x.shape[0]):
            z = z + x[i] * w[i]
        return z
    return jnp.sum(x[:, None] * w, axis=0) + b


def mlp_apply(params: Params, x, hidden: str = "tanh", output: str = "tanh", hidden_mask=None):
    """Applies the network to `x: [..., n_in]`; returns `[..., n_out]`.

    Args:
        params: list of `(w, b)`.
        x: inputs, already scaled.
        hidden: activation of every hidden layer.
        output: activation of the output layer.
        hidden_mask: optional `[m]` 0/1 array multiplying the activations of the
            first hidden layer; masked units contribute nothing and get zero
            gradient.
    """
    act_h, act_o = activation(hidden), activation(output)
    h = x
    for i, (w, b) in enumerate(params[:-1]):
        h = act_h(dense(h, w, b))
        if i == 0 and hidden_mask is not None:
            h = h * hidden_mask
    w, b = params[-1]
    return act_o(dense(h, w, b))


def scale_inputs(net: Net, x):
    """`(x - offset) / scale`."""
    return (x - net.offset) / net.scale


def net_apply(net: Net, x, hidden: str = "tanh", output: str = "tanh", hidden_mask=None):
    """Scales the raw input `x: [..., n_in]` with the net's scaling, then applies it."""
    return mlp_apply(net.layers, scale_inputs(net, x), hidden, output, hidden_mask)


def tanh_form(net: Net, hidden: str = "tanh", output: str = "tanh"):
    """The network rewritten with tanh as its only nonlinearity, and no input scaling.

    `sigmoid(z) = (1 + tanh(z / 2)) / 2`: a sigmoid layer becomes a tanh layer with
    halved weights and bias, and the affine map back to `(0, 1)` moves into the next
    layer (`w -> w / 2`, `b -> b + sum_i w_i / 2`) or, after the output layer, into
    `(a, c)`. The input scaling `(x - offset) / scale` moves into the first layer.
    Equal to `net_apply` in exact arithmetic; in float32 the folded parameters round
    differently (relative 1e-7 each). Parameter-only work: under `vmap` over
    episodes it is done once, not per episode.

    Args:
        net: the network.
        hidden, output: its activations ("tanh", "sigmoid" or "linear").

    Returns:
        `(layers, acts, (a, c))`: `[(w, b)]` on raw inputs, each layer's activation
        ("tanh" or "linear"), and `net_apply(net, x) == a * f(x) + c` with `f` the
        rewritten network.
    """
    names = [hidden] * (len(net.layers) - 1) + [output]
    for name in names:
        activation(name)  # clear error for an unknown name
    (w0, b0), rest = net.layers[0], list(net.layers[1:])
    layers = [(w0 / net.scale[:, None], b0 - (net.offset / net.scale) @ w0)] + rest
    out, acts, halved = [], [], False
    for (w, b), name in zip(layers, names):
        if halved:  # the previous layer's output is (1 + t) / 2
            w, b = 0.5 * w, b + 0.5 * jnp.sum(w, axis=0)
        halved = name == "sigmoid"
        if halved:
            w, b = 0.5 * w, 0.5 * b
        out.append((w, b))
        acts.append("linear" if name == "linear" else "tanh")
    return out, acts, ((0.5, 0.5) if halved else (1.0, 0.0))


def net_apply_fast(net: Net, x, hidden: str = "tanh", output: str = "tanh"):
    """`net_apply` through `tanh_form` and `jaxnav._fast.fastmath.tanh` for float32 inputs.

    Within `fastmath.TANH_MAX_ERROR` of `net_apply` per activation (the test suite
    bounds the whole network's error); any other dtype gets `net_apply` itself.

    Args:
        net: the network.
        x: raw inputs `[..., n_in]`.
        hidden, output: its activations.

    Returns:
        `[..., n_out]`.
    """
    x = jnp.asarray(x)
    if x.dtype != jnp.float32:
        return net_apply(net, x, hidden, output)
    layers, acts, (a, c) = tanh_form(net, hidden, output)
    h = x
    for (w, b), name in zip(layers, acts):
        h = dense(h, w, b)
        if name == "tanh":
            h = fastmath.tanh(h)
    return h if (a, c) == (1.0, 0.0) else a * h + c


def fit_scaling(x, kind: str = "standard", ranges=None) -> tuple[np.ndarray, np.ndarray]:
    """Input scaling `(offset, scale)` for raw inputs `x: [N, n_in]`.

    Args:
        x: training inputs (NumPy or JAX).
        kind: "standard" (mean and standard deviation of `x`), "range" (the given
            fixed `ranges`, mapped to [-1, 1]) or "none".
        ranges: for "range", a sequence of `(lo, hi)` per input.

    Returns:
        `offset, scale`, float32 NumPy arrays of shape `[n_in]`; a constant input
        gets scale 1.
    """
    x = np.asarray(x, dtype=np.float64)
    n_in = x.shape[-1]
    if kind == "standard":
        offset = x.mean(axis=0)
        scale = x.std(axis=0)
        scale = np.where(scale > 1e-12, scale, 1.0)
    elif kind == "range":
        if ranges is None or len(ranges) != n_in:
            raise JaxnavError(f"ranges: need {n_in} (lo, hi) pairs for kind='range', got {ranges!r}")
        lo = np.array([r[0] for r in ranges], dtype=np.float64)
        hi = np.array([r[1] for r in ranges], dtype=np.float64)
        if not np.all(hi > lo):
            raise JaxnavError(f"ranges: need lo < hi for every input, got {ranges!r}")
        offset, scale = (lo + hi) / 2, (hi - lo) / 2
    elif kind == "none":
        offset, scale = np.zeros(n_in), np.ones(n_in)
    else:
        raise JaxnavError(f"scaling: unknown kind {kind!r}, expected 'standard', 'range' or 'none'")
    return offset.astype(np.float32), scale.astype(np.float32)


def make_net(layers: Params, offset=None, scale=None) -> Net:
    """A `Net` from layers and an optional scaling (identity by default)."""
    n_in = int(layers[0][0].shape[0])
    dtype = layers[0][0].dtype
    offset = jnp.zeros((n_in,), dtype) if offset is None else jnp.asarray(offset, dtype)
    scale = jnp.ones((n_in,), dtype) if scale is None else jnp.asarray(scale, dtype)
    return Net(layers=[(jnp.asarray(w), jnp.asarray(b)) for w, b in layers], offset=offset, scale=scale)


def unpad_hidden(layers: Params, width: int) -> Params:
    """Keeps the first `width` units of the (single) hidden layer of a padded network."""
    if len(layers) != 2:
        raise JaxnavError(f"unpad_hidden: needs one hidden layer, got {len(layers) - 1}")
    (w1, b1), (w2, b2) = layers
    return [(w1[:, :width], b1[:width]), (w2[:width], b2)]
