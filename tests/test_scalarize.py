"""The scalariser: values from the split form, derivatives from the original function."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav._fast import fastmath
from jaxnav._fast.scalarize import scalarized


def _net(x, w1, b1, w2):
    """A small MLP with the fast tanh (a custom_jvp) on its [8] hidden layer."""
    h = fastmath.tanh(x @ w1 + b1)
    return fastmath.tanh(h @ w2)[0]


def _params(seed=0):
    k = jax.random.split(jax.random.key(seed), 4)
    x = jax.random.normal(k[0], (3,), jnp.float32)
    w1 = jax.random.normal(k[1], (3, 8), jnp.float32)
    b1 = jax.random.normal(k[2], (8,), jnp.float32)
    w2 = jax.random.normal(k[3], (8, 1), jnp.float32) / 3
    return x, w1, b1, w2


def _split_eqns(closed):
    """Every equation of a jaxpr, nested calls and custom_jvp primals included."""
    for eqn in closed.jaxpr.eqns:
        yield eqn
        for key in ("jaxpr", "call_jaxpr"):
            inner = eqn.params.get(key)
            if inner is not None:
                yield from _split_eqns(inner if hasattr(inner, "jaxpr") else jax.extend.core.ClosedJaxpr(inner, ()))


def test_values_are_the_original_ones_computed_on_scalars():
    args = _params()
    f = scalarized(_net)
    assert np.asarray(f(*args)) == np.asarray(_net(*args))
    # The fast tanh (a custom_jvp) of the hidden vector runs as scalar operations in the split
    # form: 9 divisions of its rational, each on a scalar, and no custom_jvp left inside.
    closed = jax.make_jaxpr(f)(*args)
    (outer,) = [e for e in closed.jaxpr.eqns if e.primitive.name == "custom_jvp_call"]
    primal = list(_split_eqns(outer.params["call_jaxpr"]))
    divisions = [e for e in primal if e.primitive.name == "div"]
    assert len(divisions) == 9 and all(e.outvars[0].aval.ndim == 0 for e in divisions)
    assert not any(e.primitive.name == "custom_jvp_call" for e in primal)


def test_derivatives_are_the_original_functions():
    args = _params(1)
    f = scalarized(_net)
    grads = jax.grad(f, argnums=(0, 1, 2, 3))(*args)
    expected = jax.grad(_net, argnums=(0, 1, 2, 3))(*args)
    for g, e in zip(grads, expected):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(e))
    # Under jvp the value still comes from the split form.
    tangents = tuple(jnp.ones_like(a) for a in args)
    value, tangent = jax.jvp(f, args, tangents)
    assert np.asarray(value) == np.asarray(f(*args))
    assert np.asarray(tangent) == np.asarray(jax.jvp(_net, args, tangents)[1])
    # Batched and jitted, as the simulation kernel calls it.
    xs = jax.random.normal(jax.random.key(2), (16, 3), jnp.float32)
    batched = jax.jit(jax.vmap(jax.grad(f, argnums=1), in_axes=(0, None, None, None)))(xs, *args[1:])
    plain = jax.vmap(jax.grad(_net, argnums=1), in_axes=(0, None, None, None))(xs, *args[1:])
    np.testing.assert_allclose(np.asarray(batched), np.asarray(plain), rtol=1e-5, atol=1e-6)


def test_a_two_hidden_layer_network_splits_into_scalar_operations():
    """`dense` writes a small hidden-to-hidden layer row by row, so the scalariser splits it whole."""
    from jaxnav.learn._nn import ROW_SPLIT_MAX, init_mlp, make_net, net_apply_fast

    net = make_net(init_mlp(jax.random.key(3), (3, 10, 10, 1), bias_init=0.1))
    x = jnp.array([0.4, -0.7, 1.3], jnp.float32)
    f = scalarized(lambda v: net_apply_fast(net, v))
    want = jax.jit(lambda v: net_apply_fast(net, v))(x)
    np.testing.assert_allclose(np.asarray(jax.jit(f)(x)), np.asarray(want), rtol=1e-6, atol=1e-7)
    arithmetic = [e for e in _split_eqns(jax.make_jaxpr(f)(x)) if e.primitive.name in ("mul", "add", "reduce_sum")]
    assert len(arithmetic) >= 10 * 10 and all(e.outvars[0].aval.ndim == 0 for e in arithmetic)
    # A matrix beyond ROW_SPLIT_MAX entries stays one array product.
    wide = make_net(init_mlp(jax.random.key(3), (3, 17, 17, 1)))
    assert 17 * 17 > ROW_SPLIT_MAX
    eqns = list(_split_eqns(jax.make_jaxpr(scalarized(lambda v: net_apply_fast(wide, v)))(x)))
    assert any(e.primitive.name == "mul" and e.outvars[0].aval.shape == (17, 17) for e in eqns)
