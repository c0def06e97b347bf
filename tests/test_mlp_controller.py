"""MLPController: encodings, eps = y1 y2 eps_max, rollouts, evaluate, the arm, gradients."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav._errors import JaxnavError
from jaxnav.learn._mlp import MLPController, encode
from jaxnav.learn._nn import init_mlp, make_net


def _constant_net(value, act):
    """A 3-m-1 network whose output is `value` for every input (zero input weights)."""
    inv = math.atanh(value) if act == "tanh" else math.log(value / (1 - value))
    layers = [(jnp.zeros((3, 4)), jnp.zeros(4)), (jnp.zeros((4, 1)), jnp.array([inv]))]
    return make_net(layers)


def _random_controller(seed=0, width=4, encoding="relative", dtype=jnp.float32):
    k1, k2 = jax.random.split(jax.random.key(seed))
    off = np.array([2.0, 0.0, 0.0])
    sc = np.array([2.0, 1.0, 1.0])
    ctl = MLPController(
        ann1=make_net(init_mlp(k1, [3, width, 1], bias_init=0.2), off, sc),
        ann2=make_net(init_mlp(k2, [3, width, 1], bias_init=0.1), off, sc),
        eps_max=math.pi / 2,
        encoding=encoding,
    )
    return jax.tree.map(lambda a: jnp.asarray(a, dtype), ctl)


def _obs(pos=(4.0, 5.0)):
    return jaxnav.observe(
        jnp.array(pos), jnp.array([20.0, 15.0]), jnp.array([[7.0, 6.0], [15.0, 3.0]]), jnp.array([1.0, 2.0]),
        jnp.array([True, True]), 0.25, 2.0,
    )  # fmt: skip


def test_encodings():
    obs = _obs()
    np.testing.assert_allclose(encode(obs, "paper"), [obs.R, obs.phi, obs.theta])
    np.testing.assert_allclose(encode(obs, "relative"), [obs.R, obs.sin_delta, obs.cos_delta])
    d = np.asarray(obs.theta - obs.phi)
    np.testing.assert_allclose(encode(obs, "relative")[1:], [np.sin(d), np.cos(d)], atol=1e-6)
    with pytest.raises(JaxnavError):
        encode(obs, "polar")


def test_eps_is_y1_y2_eps_max_and_rounding():
    ctl = MLPController(ann1=_constant_net(0.6, "tanh"), ann2=_constant_net(0.25, "sigmoid"), eps_max=1.5)
    obs = _obs()
    np.testing.assert_allclose(ctl.outputs(obs), [0.6, 0.25], rtol=1e-5)
    np.testing.assert_allclose(ctl(obs), 0.6 * 0.25 * 1.5, rtol=1e-5)
    np.testing.assert_allclose(ctl.replace(round_direction=True)(obs), 1.0 * 0.25 * 1.5, rtol=1e-5)
    low = ctl.replace(ann1=_constant_net(-0.3, "tanh"), round_direction=True)
    assert float(low(obs)) == 0.0
    assert ctl.widths == (4, 4)


def test_turn_is_clipped_to_half_pi_only_beyond_it():
    obs = _obs()
    # Within pi/2 the clip never acts: bit-identical to y1 * y2 * eps_max.
    ctl = _random_controller(3).replace(eps_max=jnp.float32(math.pi / 2))
    y1, y2 = ctl.outputs(obs)
    assert float(ctl(obs)) == float(y1 * y2 * ctl.eps_max)
    sat = MLPController(ann1=_constant_net(-0.99, "tanh"), ann2=_constant_net(0.99, "sigmoid"), eps_max=math.pi / 2)
    assert float(sat(obs)) == pytest.approx(-0.99 * 0.99 * math.pi / 2, rel=1e-5)
    # A fine-tuned turn scale above pi/2 still keeps Theorem 1's |eps| <= pi/2 ...
    big = sat.replace(eps_max=2.0)
    assert float(big(obs)) == pytest.approx(-math.pi / 2, rel=1e-7)
    # ... and below the clip the turn keeps its gradient in eps_max.
    mid = big.replace(eps_max=1.6)
    assert float(mid(obs)) == pytest.approx(-0.99 * 0.99 * 1.6, rel=1e-5)
    g = jax.grad(lambda e: mid.replace(eps_max=e)(obs))(1.6)
    assert float(g) == pytest.approx(-0.99 * 0.99, rel=1e-5)


@pytest.mark.slow  # MLP kernels for both robots and both entry points
def test_rollout_evaluate_and_arm():
    ws = jaxnav.make_workspaces(
        [[3.0, 5.0], [6.0, 20.0]], [[20.0, 8.0], [22.0, 6.0]], [[[12.0, 7.0]], [[14.0, 13.0]]], [[2.0], [1.5]],
        robot_radius=0.25, target_radius=1.0,
    )  # fmt: skip
    cfg = jaxnav.SimConfig(dt=0.1, steps=200, save_every=10)
    const = MLPController(ann1=_constant_net(0.5, "tanh"), ann2=_constant_net(0.2, "sigmoid"), encoding="relative")
    out = jaxnav.rollout(ws, const, cfg)
    np.testing.assert_allclose(out.eps[:, 0], 0.5 * 0.2 * math.pi / 2, rtol=1e-5)
    assert out.positions.shape == (2, 21, 2)
    ctl = _random_controller()  # the same pytree structure as `const`: no new compilation below
    want = [ctl(jaxnav.observe(*(a[i] for a in tuple(ws)[:5]), 0.25, 2.0)) for i in range(2)]  # eps at the starts
    np.testing.assert_allclose(jaxnav.rollout(ws, ctl, cfg).eps[:, 0], want, rtol=1e-5)
    s = jaxnav.evaluate(ws, ctl, cfg.replace(save_every=0))
    assert s.n == 2 and s.numerical_rate == 0
    arm = jaxnav.RPArm(r1=2.0, r_max=30.0)
    out = jaxnav.rollout(ws, ctl, cfg, robot=arm)
    assert out.joints.shape == (2, 21, 2) and np.all(np.isfinite(np.asarray(out.positions)))
    # a batch of controllers (e.g. a sweep) is a pytree with a leading axis: vmap over it
    many = jax.tree.map(lambda *a: jnp.stack(a), ctl, _random_controller(seed=1))
    eps = jax.vmap(lambda c: c(_obs()))(many)
    np.testing.assert_allclose(eps, [ctl(_obs()), _random_controller(seed=1)(_obs())], rtol=1e-6)


def _grad_setup():
    ws = jaxnav.make_workspaces(
        [[3.0, 12.0]], [[27.0, 13.0]], [[[10.0, 13.5], [8.0, 7.0]]], [[1.5, 1.0]],
        robot_radius=0.25, target_radius=1.0, dtype=jnp.float64,
    )  # fmt: skip
    cfg = jaxnav.SimConfig(dt=0.1, steps=15, save_every=15)  # at most 4.5 units: no collision
    ctl = _random_controller(seed=2, width=3, encoding="paper", dtype=jnp.float64)
    return ws, cfg, ctl


def _episode_loss(c, ws1, cfg):
    """A smooth function of a short episode; also returns its status."""
    out = jaxnav.rollout_episode(ws1, c, cfg)
    p = out["positions"][-1]
    return p[0] + 2.0 * p[1] + 0.1 * out["path_length"], out["status"]


# One compilation serves the value, the gradient and every finite difference.
_value_and_grad = jax.jit(jax.value_and_grad(_episode_loss, has_aux=True))


@pytest.mark.slow  # float64 finite differences; a gradient through the MLP is checked in test_finetune.py
def test_rollout_gradient_matches_finite_differences():
    with jax.enable_x64(True):
        ws, cfg, ctl = _grad_setup()
        ws1 = tuple(leaf[0] for leaf in ws)
        assert ctl.ann1.layers[0][0].dtype == jnp.float64

        def value(c):
            return float(_value_and_grad(c, ws1, cfg)[0][0])

        (_, status), grad = _value_and_grad(ctl, ws1, cfg)
        assert int(status) == jaxnav.Status.TIMEOUT  # no ending event: the loss is smooth
        leaves, tree = jax.tree.flatten(ctl)
        gleaves = jax.tree.leaves(grad)
        assert sum(float(jnp.abs(g).sum()) for g in gleaves) > 0
        rng = np.random.default_rng(0)
        h = 1e-6
        directions = [[jnp.asarray(rng.normal(size=np.shape(a))) for a in leaves] for _ in range(2)]
        one = [jnp.zeros_like(a) for a in leaves]
        one[0] = one[0].at[0, 1].set(1.0)  # a single weight of ANN1's hidden layer
        for v in directions + [one]:
            plus = jax.tree.unflatten(tree, [a + h * d for a, d in zip(leaves, v)])
            minus = jax.tree.unflatten(tree, [a - h * d for a, d in zip(leaves, v)])
            fd = (value(plus) - value(minus)) / (2 * h)
            ad = sum(float(jnp.sum(g * d)) for g, d in zip(gleaves, v))
            assert ad == pytest.approx(fd, rel=1e-5, abs=1e-8)


@pytest.mark.slow  # a second gradient compilation; a gradient through the MLP is checked in test_finetune.py
def test_gradient_through_the_batched_rollout():
    """`jax.grad` of the public `jaxnav.rollout` gives the episode's gradient."""
    with jax.enable_x64(True):
        ws, cfg, ctl = _grad_setup()

        def batch_loss(c):
            out = jaxnav.rollout(ws, c, cfg)
            p = out.positions[0, -1]
            return p[0] + 2.0 * p[1] + 0.1 * out.path_length[0]

        g_batch = jax.grad(batch_loss)(ctl)
        _, g_episode = _value_and_grad(ctl, tuple(leaf[0] for leaf in ws), cfg)
        for a, b in zip(jax.tree.leaves(g_batch), jax.tree.leaves(g_episode)):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
