"""The generic explicit Runge-Kutta step `jaxnav.rk_step` on ODEs with known solutions."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav


def _integrate(tableau, f, y0, t_end, n):
    """n fixed steps of `tableau` from y0 to t_end, compiled once per (tableau, f, n)."""

    @jax.jit
    def run(y0):
        dt = t_end / n
        return jax.lax.fori_loop(0, n, lambda _, y: jaxnav.rk_step(tableau, f, y, dt), y0)

    return run(y0)


def _riccati(y):
    return -(y**2)


def _oscillator(state):
    x, v = state
    return (v, -x)


def _errors(tableau, f, y0, exact, t_end, ns):
    errs = []
    for n in ns:
        y = _integrate(tableau, f, y0, t_end, n)
        errs.append(max(abs(float(a) - b) for a, b in zip(jax.tree.leaves(y), jax.tree.leaves(exact))))
    return np.array(errs)


@pytest.mark.parametrize(
    "f, y0, exact, t_end, n0",
    [
        # y' = -y^2, y(0) = 1: y = 1 / (1 + t).
        (_riccati, 1.0, 1.0 / 3.0, 2.0, 10),
        # The distance ODE of the velocity law, d' = -|v0| d^2 / d0^2 (d0 = 20, v0 = 3).
        (lambda d: -3.0 * d**2 / 400.0, 20.0, 20.0 / (1.0 + 3.0 * 40.0 / 20.0), 40.0, 40),
        # A pytree state: x'' = -x, (x, v)(0) = (1, 0).
        (_oscillator, (1.0, 0.0), (math.cos(3.0), -math.sin(3.0)), 3.0, 10),
    ],
    ids=["riccati", "distance", "oscillator"],
)
def test_rk4_error_slope_is_four_in_float64(f, y0, exact, t_end, n0):
    with jax.enable_x64(True):
        y0 = jax.tree.map(lambda v: jnp.asarray(v, jnp.float64), y0)
        assert jax.tree.leaves(_integrate(jaxnav.RK4, f, y0, t_end, 4))[0].dtype == jnp.float64
        errs = _errors(jaxnav.RK4, f, y0, exact, t_end, [n0, 2 * n0, 4 * n0, 8 * n0])
    assert np.all(errs > 1e-14), errs  # the study is above float64 round-off
    slopes = np.log2(errs[:-1] / errs[1:])
    assert np.all((slopes > 3.7) & (slopes < 4.3)), slopes


def test_euler_error_slope_is_one_in_float64():
    """The same study tells a first-order method apart."""
    with jax.enable_x64(True):
        errs = _errors(jaxnav.EULER, _riccati, jnp.float64(1.0), 1.0 / 3.0, 2.0, [20, 40, 80, 160])
    slopes = np.log2(errs[:-1] / errs[1:])
    assert np.all((slopes > 0.85) & (slopes < 1.15)), slopes


def test_rk4_single_step_is_the_fourth_order_taylor_polynomial():
    """For y' = y one classical RK4 step multiplies by 1 + h + h^2/2 + h^3/6 + h^4/24 exactly."""
    with jax.enable_x64(True):
        for h in (0.1, 0.5, 1.0):
            y1 = float(jaxnav.rk_step(jaxnav.RK4, lambda y: y, jnp.float64(2.0), h))
            assert y1 == pytest.approx(2.0 * (1 + h + h**2 / 2 + h**3 / 6 + h**4 / 24), rel=1e-14)


def test_rk4_first_stage_reuse():
    """Passing k1 = f(y) gives the same step; a different k1 is really used."""
    with jax.enable_x64(True):
        y = jnp.float64(0.7)
        plain = jaxnav.rk_step(jaxnav.RK4, _riccati, y, 0.3)
        reused = jaxnav.rk_step(jaxnav.RK4, _riccati, y, 0.3, k1=_riccati(y))
        wrong = jaxnav.rk_step(jaxnav.RK4, _riccati, y, 0.3, k1=jnp.float64(0.0))
    assert float(plain) == float(reused)
    assert float(wrong) != float(plain)


def test_rk4_step_is_jittable_vmappable_and_differentiable():
    def step(y, dt):
        return jaxnav.rk_step(jaxnav.RK4, _riccati, y, dt)

    ys = jnp.linspace(0.5, 2.0, 5)
    batched = jax.jit(jax.vmap(step, in_axes=(0, None)))(ys, 0.1)
    single = jnp.stack([step(y, 0.1) for y in ys])
    np.testing.assert_allclose(np.asarray(batched), np.asarray(single), rtol=1e-6)
    # d(y1)/d(y0) of one step of y' = -y^2 against a central difference.
    with jax.enable_x64(True):
        g = float(jax.grad(step)(jnp.float64(1.0), 0.1))
        h = 1e-6
        fd = (float(step(jnp.float64(1.0 + h), 0.1)) - float(step(jnp.float64(1.0 - h), 0.1))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-8)
