"""Cheap float32 approximations of the transcendentals on the hot path.

XLA's CPU `sin`, `cos` and `atan2` are scalar library calls (about 0.45 and 0.11
G elements/s on a 2-core CPU), while multiplies and adds
vectorise. The functions here replace them by short polynomials made of
elementwise arithmetic only, so they fuse into the surrounding XLA loop and run
at the speed of the loop. `tanh` vectorises in XLA too, but its float32 rational
is of degree 13/6 and the MLP controller calls it 88 times per RK4 step: the
degree 7/6 rational here has fewer operations and fewer constants (the loop's
register pressure fell with it; `jaxnav.learn._nn.tanh_form`).

Every approximation:

- is used for float32 inputs only; any other dtype (float64 under
  `jax.enable_x64(True)`, the reference precision) gets the exact `jax.numpy`
  function, so float64 results are not degraded;
- has a documented bound on its error against the exact function, checked on a
  dense grid and by hypothesis in `tests/test_fastpath.py`;
- is smooth where the exact function is, and carries a `custom_jvp` whose
  derivative is the exact derivative formula evaluated on the approximation
  (so gradients are as accurate as the values and cost no extra
  transcendentals).

Bounds (float32 inputs, measured against float64 `numpy`):

| function | domain | bound |
| --- | --- | --- |
| `sincos(x)` | `|x| <= SINCOS_RANGE` | `SINCOS_MAX_ERROR` absolute on sin and cos |
| `atan2(y, x)` | finite, not both zero, no subnormals | `ATAN2_MAX_ERROR` radians absolute |
| `rsqrt(x)` | `1e-37 <= x < inf` | `RSQRT_MAX_REL_ERROR` relative |
| `tanh(x)` | finite | `TANH_MAX_ERROR` absolute; `|tanh(x)| < 1` |

XLA CPU flushes subnormal float32 numbers (below 1.2e-38) to zero, so
`atan2(1e-45, 0)` is `atan2(0, 0) = 0` there; positions and distances never get
that small. Outside `|x| <= SINCOS_RANGE` the argument reduction loses accuracy gradually
(the absolute error grows like `|x| * 2^-24`), as for any float32 sine. A
controller's turn angle is within `[-pi, pi]`, far inside the range.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

# Largest |x| for which SINCOS_MAX_ERROR is guaranteed (three-part Cody-Waite reduction).
SINCOS_RANGE = 1.0e4
SINCOS_MAX_ERROR = 1.5e-7
ATAN2_MAX_ERROR = 4.0e-7
RSQRT_MAX_REL_ERROR = 2.0e-7
RSQRT_MIN = 1.0e-37
TANH_MAX_ERROR = 1.5e-6

# pi/2 split so that q * _PIO2_A and q * _PIO2_B are exact for |q| < 2^15 (cephes sinf).
_PIO2_A = 1.5703125
_PIO2_B = 4.837512969970703125e-4
_PIO2_C = 7.54978995489188216e-8
_TWO_OVER_PI = 2.0 / math.pi

# Minimax polynomials on [-pi/4, pi/4] (cephes sinf / cosf).
_SIN = (-1.6666654611e-1, 8.3321608736e-3, -1.9515295891e-4)
_COS = (4.166664568298827e-2, -1.388731625493765e-3, 2.443315711809948e-5)

# atan(t) ~ t * P(t^2) on [0, 1]; weighted least-squares minimax fit, float64 error 5.8e-9.
_ATAN = (
    0.9999998807907104,
    -0.33332598209381104,
    0.19985906779766083,
    -0.141612246632576,
    0.10498932003974915,
    -0.07234828174114227,
    0.0397808775305748,
    -0.014401142485439777,
    0.0024566699285060167,
)

# tanh(x) ~ x P(x^2) / Q(x^2) on |x| <= _TANH_CLIP, constant beyond: a degree 7/6 rational,
# fitted by Lawson-weighted least squares to minimise the largest error on [0, 7] (float64
# error 9.0e-7; float32 evaluation and the clip add the rest of TANH_MAX_ERROR).
_TANH_CLIP = 7.0
_TANH_P = (0.9999957084655762, 0.12302188575267792, 0.0022769940551370382, 3.930037109967088e-06)
_TANH_Q = (1.0, 0.45634037256240845, 0.021072203293442726, 0.00014235140406526625)


def _is_f32(x) -> bool:
    return jnp.result_type(x) == jnp.float32


def _horner(z, coeffs):
    acc = coeffs[-1]
    for c in coeffs[-2::-1]:
        acc = acc * z + c
    return acc


def _sincos32(x):
    q = jnp.round(x * _TWO_OVER_PI)
    r = ((x - q * _PIO2_A) - q * _PIO2_B) - q * _PIO2_C  # r in [-pi/4, pi/4]
    z = r * r
    s = r + r * z * _horner(z, _SIN)
    c = 1.0 - 0.5 * z + z * z * _horner(z, _COS)
    n = q.astype(jnp.int32) & 3
    swap = (n & 1) == 1
    sin = jnp.where(swap, c, s)
    cos = jnp.where(swap, s, c)
    sin = jnp.where(n >= 2, -sin, sin)
    cos = jnp.where((n == 1) | (n == 2), -cos, cos)
    return sin, cos


@jax.custom_jvp
def _sincos32_jvp(x):
    return _sincos32(x)


@_sincos32_jvp.defjvp
def _sincos32_rule(primals, tangents):
    (x,), (t,) = primals, tangents
    s, c = _sincos32_jvp(x)
    return (s, c), (c * t, -s * t)


def sincos(x):
    """`(sin x, cos x)`; a vectorising polynomial for float32, exact otherwise.

    Error at most `SINCOS_MAX_ERROR` (absolute, both outputs) for float32
    `|x| <= SINCOS_RANGE`; `sin^2 + cos^2` stays within `2 * SINCOS_MAX_ERROR` of 1.
    Non-finite inputs give NaN.
    """
    x = jnp.asarray(x)
    if not _is_f32(x):
        return jnp.sin(x), jnp.cos(x)
    return _sincos32_jvp(x)


def _atan2_32(y, x):
    ax, ay = jnp.abs(x), jnp.abs(y)
    mx = jnp.maximum(ax, ay)
    mn = jnp.minimum(ax, ay)
    t = mn / jnp.where(mx > 0, mx, 1.0)  # in [0, 1]; 0 at the origin
    r = t * _horner(t * t, _ATAN)
    r = jnp.where(ay > ax, (math.pi / 2) - r, r)
    r = jnp.where(jnp.signbit(x), math.pi - r, r)
    return jnp.where(jnp.signbit(y), -r, r)


@jax.custom_jvp
def _atan2_32_jvp(y, x):
    return _atan2_32(y, x)


@_atan2_32_jvp.defjvp
def _atan2_32_rule(primals, tangents):
    (y, x), (ty, tx) = primals, tangents
    r2 = x * x + y * y
    return _atan2_32_jvp(y, x), (x * ty - y * tx) / r2


def atan2(y, x):
    """`atan2(y, x)` in `[-pi, pi]`; a vectorising polynomial for float32, exact otherwise.

    Follows `jnp.arctan2` on the signs, signed zeros included (`atan2(+-0, -1) = +-pi`,
    `atan2(0, 0) = 0`). Error at most `ATAN2_MAX_ERROR` radians for finite float32
    inputs. NaN propagates; infinite inputs are not supported.
    """
    y, x = jnp.asarray(y), jnp.asarray(x)
    if not (_is_f32(y) and _is_f32(x)):
        return jnp.arctan2(y, x)
    return _atan2_32_jvp(y, x)


def _rsqrt32(x):
    # The classic bit-level first guess (relative error < 3.5 %), then three Newton steps
    # y <- y (3/2 - x y^2 / 2): 1.8e-3, 4.7e-6, then float32 round-off.
    i = jax.lax.bitcast_convert_type(x, jnp.int32)
    y = jax.lax.bitcast_convert_type(jnp.int32(0x5F375A86) - (i >> 1), jnp.float32)
    h = 0.5 * x
    for _ in range(3):
        y = y * (1.5 - h * y * y)
    # Edge cases as lax.rsqrt: +0 -> inf, inf -> 0, negative or NaN -> NaN.
    return jnp.where(x > 0, jnp.where(x < jnp.inf, y, 0.0), jnp.where(x == 0, jnp.inf, jnp.nan))


def _with_derivative(f, dydx):
    """`f` as a `custom_jvp` whose derivative is `dydx(y)` at `y = f(x)`: no transcendental of its own."""
    g = jax.custom_jvp(f)

    @g.defjvp
    def _rule(primals, tangents):
        y = g(primals[0])
        return y, dydx(y) * tangents[0]

    return g


_rsqrt32_jvp = _with_derivative(_rsqrt32, lambda y: -0.5 * y * y * y)


def rsqrt(x):
    """`1 / sqrt(x)`; multiplies and adds only for float32 (XLA fuses it anywhere), exact otherwise.

    Relative error at most `RSQRT_MAX_REL_ERROR` for float32 `RSQRT_MIN <= x < inf`
    (below, near the smallest normal float, the first guess fails); `+0 -> inf`,
    `inf -> 0`, negative or NaN -> NaN, as `jax.lax.rsqrt`.
    """
    x = jnp.asarray(x)
    if not _is_f32(x):
        return jax.lax.rsqrt(x)
    return _rsqrt32_jvp(x)


def _tanh32(x):
    xc = jnp.clip(x, -_TANH_CLIP, _TANH_CLIP)
    z = xc * xc
    return xc * _horner(z, _TANH_P) / _horner(z, _TANH_Q)


_tanh32_jvp = _with_derivative(_tanh32, lambda y: 1.0 - y * y)


def tanh(x):
    """`tanh(x)`; a degree 7/6 rational for float32, exact otherwise.

    Error at most `TANH_MAX_ERROR` (absolute) for finite float32 inputs, odd, and
    `|tanh(x)| < 1` (the approximation's largest value is `1 - 6e-7`). NaN propagates.
    The derivative is `1 - y^2` of the approximation `y`.
    """
    x = jnp.asarray(x)
    if not _is_f32(x):
        return jnp.tanh(x)
    return _tanh32_jvp(x)


def max_error_table() -> dict:
    """The documented bounds, for reports (`jaxnav benchmark` prints them)."""
    return {
        "sincos_abs": SINCOS_MAX_ERROR,
        "sincos_range": SINCOS_RANGE,
        "atan2_abs_rad": ATAN2_MAX_ERROR,
        "rsqrt_rel": RSQRT_MAX_REL_ERROR,
        "rsqrt_min": RSQRT_MIN,
        "tanh_abs": TANH_MAX_ERROR,
        "float32_eps": float(np.finfo(np.float32).eps),
    }
