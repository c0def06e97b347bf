"""The pure-JAX MLP: shapes, activations, masks, scaling."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav._errors import JaxnavError
from jaxnav.learn._nn import (
    activation,
    activation_derivative,
    fit_scaling,
    init_mlp,
    make_net,
    mlp_apply,
    net_apply,
    unpad_hidden,
)


def test_init_shapes_and_scale():
    params = init_mlp(jax.random.key(0), [3, 64, 1])
    assert [(w.shape, b.shape) for w, b in params] == [((3, 64), (64,)), ((64, 1), (1,))]
    w1 = np.asarray(params[0][0])
    assert abs(w1.std() - 1 / np.sqrt(3)) < 0.15
    assert np.all(np.asarray(params[0][1]) == 0)
    with pytest.raises(JaxnavError):
        init_mlp(jax.random.key(0), [3])


def test_apply_matches_formula_and_batches():
    params = init_mlp(jax.random.key(1), [3, 5, 1], bias_init=0.1)
    x = jnp.array([0.3, -1.2, 2.0])
    (w1, b1), (w2, b2) = params
    want = jnp.tanh(jnp.tanh(x @ w1 + b1) @ w2 + b2)
    np.testing.assert_allclose(mlp_apply(params, x), want, rtol=1e-6)
    sig = jax.nn.sigmoid(jax.nn.sigmoid(x @ w1 + b1) @ w2 + b2)
    np.testing.assert_allclose(mlp_apply(params, x, "sigmoid", "sigmoid"), sig, rtol=1e-6)
    xb = jnp.stack([x, 2 * x, -x])
    yb = mlp_apply(params, xb)
    assert yb.shape == (3, 1)
    np.testing.assert_allclose(yb[0], want, rtol=1e-6)


def test_output_ranges():
    params = init_mlp(jax.random.key(2), [3, 8, 1])
    x = 10 * jax.random.normal(jax.random.key(3), (1000, 3))
    y1 = mlp_apply(params, x, "tanh", "tanh")
    y2 = mlp_apply(params, x, "sigmoid", "sigmoid")
    assert float(y1.min()) >= -1 and float(y1.max()) <= 1
    assert float(y2.min()) >= 0 and float(y2.max()) <= 1


def test_activation_derivatives():
    z = jnp.linspace(-3, 3, 13)
    for name in ("tanh", "sigmoid", "linear"):
        f = activation(name)
        want = jax.vmap(jax.grad(f))(z)
        np.testing.assert_allclose(activation_derivative(name, f(z)), want, rtol=1e-5, atol=1e-7)
    with pytest.raises(JaxnavError):
        activation("relu6")


def test_hidden_mask_equals_unpadded_network():
    small = init_mlp(jax.random.key(4), [3, 4, 1])
    (w1, b1), (w2, b2) = small
    junk = jax.random.normal(jax.random.key(5), (3, 6))
    padded = [
        (jnp.concatenate([w1, junk[:, :2]], 1), jnp.concatenate([b1, jnp.ones(2)])),
        (jnp.concatenate([w2, jnp.ones((2, 1))], 0), b2),
    ]
    mask = jnp.array([1, 1, 1, 1, 0, 0], jnp.float32)
    x = jax.random.normal(jax.random.key(6), (20, 3))
    apply = jax.jit(mlp_apply, static_argnums=(2, 3))
    for acts in (("tanh", "tanh"), ("sigmoid", "sigmoid")):
        np.testing.assert_allclose(apply(padded, x, *acts, hidden_mask=mask), apply(small, x, *acts), rtol=1e-6)
    # masked units get no gradient
    g = jax.jit(jax.grad(lambda p: mlp_apply(p, x, hidden_mask=mask).sum()))(padded)
    assert np.all(np.asarray(g[0][0])[:, 4:] == 0) and np.all(np.asarray(g[1][0])[4:] == 0)
    unp = unpad_hidden(padded, 4)
    np.testing.assert_array_equal(unp[0][0], w1)
    np.testing.assert_array_equal(unp[1][0], w2)


def test_scaling():
    x = np.random.default_rng(0).normal([5.0, 0.0, -2.0], [2.0, 1.0, 0.5], size=(5000, 3))
    off, sc = fit_scaling(x, "standard")
    z = (x - off) / sc
    np.testing.assert_allclose(z.mean(0), 0, atol=1e-3)
    np.testing.assert_allclose(z.std(0), 1, atol=1e-3)
    off, sc = fit_scaling(x, "range", [(0, 10), (-1, 1), (-4, 0)])
    np.testing.assert_allclose(off, [5, 0, -2])
    np.testing.assert_allclose(sc, [5, 1, 2])
    assert np.all(fit_scaling(np.ones((10, 2)), "standard")[1] == 1)
    with pytest.raises(JaxnavError):
        fit_scaling(x, "range", [(0, 1)])
    with pytest.raises(JaxnavError):
        fit_scaling(x, "minmax")
    net = make_net(init_mlp(jax.random.key(7), [3, 4, 1]), off, sc)
    xi = jnp.asarray(x[:3], jnp.float32)
    np.testing.assert_allclose(net_apply(net, xi), mlp_apply(net.layers, (xi - off) / sc), rtol=1e-6)
    assert net.sizes == (3, 4, 1)


@pytest.mark.parametrize("shape", [(3, 32), (10, 1), (10, 10), (16, 16), (17, 17), (32, 32)])
def test_dense_of_one_vector_is_the_matrix_product(shape):
    """Every way `dense` writes a layer for one input vector (unrolled, summed, row by row)."""
    from jaxnav.learn._nn import dense

    k1, k2, k3 = jax.random.split(jax.random.key(shape[0] * 100 + shape[1]), 3)
    x = jax.random.normal(k1, shape[:1])
    w, b = jax.random.normal(k2, shape), jax.random.normal(k3, shape[1:])
    want = np.asarray(x, np.float64) @ np.asarray(w, np.float64) + np.asarray(b, np.float64)
    np.testing.assert_allclose(np.asarray(dense(x, w, b)), want, rtol=2e-5, atol=2e-5)
    np.testing.assert_allclose(
        np.asarray(jax.vmap(dense, (0, None, None))(x[None], w, b))[0], want, rtol=2e-5, atol=2e-5
    )
