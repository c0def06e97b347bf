"""Explicit Runge-Kutta steps, as data. Knows nothing about robots."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp


class ButcherTableau(NamedTuple):
    """An explicit Runge-Kutta method.

    Attributes:
        a: lower-triangular stage coefficients, row `i` has `i` entries.
        b: weights of the stages in the update.
        c: stage times as fractions of `dt` (unused by autonomous fields, kept for completeness).
    """

    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    c: tuple[float, ...]


RK4 = ButcherTableau(
    a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
    b=(1 / 6, 1 / 3, 1 / 3, 1 / 6),
    c=(0.0, 0.5, 0.5, 1.0),
)
EULER = ButcherTableau(a=((),), b=(1.0,), c=(0.0,))


def _axpy(y, dt, coeffs, ks):
    """y + dt * sum_j coeffs[j] * ks[j], skipping zero coefficients, on pytrees."""
    terms = [(c, k) for c, k in zip(coeffs, ks) if c != 0.0]
    if not terms:
        return y

    def combine(y_leaf, *k_leaves):
        acc = terms[0][0] * k_leaves[0]
        for (c, _), k in zip(terms[1:], k_leaves[1:]):
            acc = acc + c * k
        return y_leaf + dt * acc

    def combine_leaf(y_leaf, *k_leaves):
        if jnp.iscomplexobj(y_leaf) and not jnp.iscomplexobj(dt):
            # Real coefficients times complex stages, one component at a time: a complex
            # product by a real number costs 4 multiplies and 2 adds otherwise.
            re = combine(jnp.real(y_leaf), *[jnp.real(k) for k in k_leaves])
            im = combine(jnp.imag(y_leaf), *[jnp.imag(k) for k in k_leaves])
            return jax.lax.complex(re, im)
        return combine(y_leaf, *k_leaves)

    return jax.tree.map(combine_leaf, y, *[k for _, k in terms])


def rk_step(tableau: ButcherTableau, f: Callable, y, dt, k1=None):
    """One explicit RK step of the autonomous ODE `y' = f(y)`.

    Args:
        tableau: the method, e.g. `RK4`.
        f: `f(y) -> dy` on pytrees; extra outputs are not allowed here (wrap `f`).
        y: the state pytree.
        dt: the step.
        k1: `f(y)` if already known (first-same-as-last reuse); computed otherwise.

    Returns:
        The state after one step.
    """
    ks = [f(y) if k1 is None else k1]
    for row in tableau.a[1:]:
        ks.append(f(_axpy(y, dt, row, ks)))
    return _axpy(y, dt, tableau.b, ks)
