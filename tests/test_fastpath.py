"""The fast path kept honest: approximation error bounds, and statuses equal to the plain formulas.

`jaxnav._fast.fastmath` replaces `sin`, `cos`, `atan2`, `rsqrt` and `tanh` by polynomials
and rationals for float32 inputs. These tests check each documented bound on dense
grids and by hypothesis, exactness in float64, the derivatives, the fused
observation against the textbook formulas, the MLP's `tanh_form` against the
plain network, and finally that the float32 fast path ends 10,000 episodes with
the same status as the plain float64 formulas on at least 99.9 % of them (the
10,000-episode checks are marked slow; the default run checks the teacher on 2,000): for
the teacher a NumPy implementation of the same step
(`jaxnav.bench.numpy_teacher_run`), for a trained MLP controller the plain
networks (`fast=False`) in float64.
"""

import dataclasses
import functools
import importlib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import jaxnav
from jaxnav._fast import fastmath as fastmath
from jaxnav.bench._benchmark import numpy_teacher_run
from jaxnav.learn._netfile import load_mlp
from jaxnav.learn._nn import init_mlp, make_net, net_apply, net_apply_fast, tanh_form
from jaxnav.sim._observe import geometry, observe

observe_module = importlib.import_module("jaxnav.sim._observe")  # `jaxnav.observe` is the facade's function
TRAINED_MLP = Path(__file__).resolve().parents[1] / "experiments" / "results" / "finetune_mlp.npz"

F32 = st.floats(width=32, allow_nan=False, allow_infinity=False, allow_subnormal=False)  # XLA CPU flushes subnormals


def _f32(x):
    return jnp.asarray(np.asarray(x, np.float32))


# ------------------------------------------------------------------ bounds on dense grids


def test_sincos_bound_on_a_dense_grid():
    x = np.concatenate(
        [
            np.linspace(-4 * np.pi, 4 * np.pi, 1_000_001, dtype=np.float32),
            np.linspace(-fastmath.SINCOS_RANGE, fastmath.SINCOS_RANGE, 1_000_001, dtype=np.float32),
        ]
    )
    s, c = jax.jit(fastmath.sincos)(_f32(x))
    x64 = x.astype(np.float64)
    assert np.max(np.abs(np.asarray(s, np.float64) - np.sin(x64))) <= fastmath.SINCOS_MAX_ERROR
    assert np.max(np.abs(np.asarray(c, np.float64) - np.cos(x64))) <= fastmath.SINCOS_MAX_ERROR


def test_atan2_bound_on_a_dense_grid():
    rng = np.random.default_rng(0)
    ang = rng.uniform(-np.pi, np.pi, 1_000_000)
    mag = 10.0 ** rng.uniform(-6, 6, ang.size)
    y, x = (mag * np.sin(ang)).astype(np.float32), (mag * np.cos(ang)).astype(np.float32)
    # The axes and diagonals, where the octant logic switches.
    t = np.linspace(-3, 3, 13, dtype=np.float32)
    y = np.concatenate([y, t, np.zeros_like(t), t, -t])
    x = np.concatenate([x, np.zeros_like(t), t, t, t])
    keep = (x != 0) | (y != 0)
    y, x = y[keep], x[keep]
    a = np.asarray(jax.jit(fastmath.atan2)(_f32(y), _f32(x)), np.float64)
    exact = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    err = np.abs(a - exact)
    err = np.minimum(err, 2 * np.pi - err)  # +pi and -pi are the same direction
    assert np.max(err) <= fastmath.ATAN2_MAX_ERROR


def test_atan2_signed_zeros_follow_arctan2():
    y = _f32([0.0, -0.0, 0.0, -0.0, 0.0])
    x = _f32([-1.0, -1.0, 1.0, 1.0, 0.0])
    np.testing.assert_array_equal(np.asarray(fastmath.atan2(y, x)), np.asarray(jnp.arctan2(y, x)))


def test_rsqrt_bound_and_edge_cases():
    x = np.logspace(np.log10(fastmath.RSQRT_MIN), 38, 2_000_001).astype(np.float32)
    r = np.asarray(jax.jit(fastmath.rsqrt)(_f32(x)), np.float64)
    exact = 1.0 / np.sqrt(x.astype(np.float64))
    assert np.max(np.abs(r / exact - 1)) <= fastmath.RSQRT_MAX_REL_ERROR
    edge = np.asarray(fastmath.rsqrt(_f32([0.0, np.inf, -1.0, np.nan])))
    assert edge[0] == np.inf and edge[1] == 0 and np.isnan(edge[2]) and np.isnan(edge[3])


def test_tanh_bound_on_a_dense_grid():
    big = np.finfo(np.float32).max
    x = np.concatenate(
        [
            np.linspace(-30, 30, 6_000_001, dtype=np.float32),
            np.linspace(-1e-3, 1e-3, 200_001, dtype=np.float32),
            np.float32([big, -big, 1e-30, -1e-30, 0.0]),
        ]
    )
    y = np.asarray(jax.jit(fastmath.tanh)(_f32(x)), np.float64)
    assert np.max(np.abs(y - np.tanh(x.astype(np.float64)))) <= fastmath.TANH_MAX_ERROR
    assert np.max(np.abs(y)) < 1.0
    assert np.array_equal(np.asarray(jax.jit(fastmath.tanh)(_f32(-x))), -y.astype(np.float32))  # odd
    assert np.isnan(float(fastmath.tanh(jnp.float32(np.nan))))


@settings(max_examples=300, deadline=None)
@given(x=F32.filter(lambda v: abs(v) <= fastmath.SINCOS_RANGE), y=F32, z=F32)
def test_bounds_hold_for_arbitrary_float32(x, y, z):
    s, c = fastmath.sincos(_f32(x))
    assert abs(float(s) - np.sin(float(np.float32(x)))) <= fastmath.SINCOS_MAX_ERROR
    assert abs(float(c) - np.cos(float(np.float32(x)))) <= fastmath.SINCOS_MAX_ERROR
    if (y, z) != (0.0, 0.0):
        a = float(fastmath.atan2(_f32(y), _f32(z)))
        e = abs(a - np.arctan2(float(np.float32(y)), float(np.float32(z))))
        assert min(e, 2 * np.pi - e) <= fastmath.ATAN2_MAX_ERROR
    assert abs(float(fastmath.tanh(_f32(y))) - np.tanh(float(np.float32(y)))) <= fastmath.TANH_MAX_ERROR


def test_float64_is_exact_and_derivatives_are_the_exact_formulas():
    with jax.enable_x64(True):
        x = jnp.linspace(-10.0, 10.0, 1001, dtype=jnp.float64)
        s, c = fastmath.sincos(x)
        np.testing.assert_array_equal(np.asarray(s), np.asarray(jnp.sin(x)))
        np.testing.assert_array_equal(np.asarray(c), np.asarray(jnp.cos(x)))
        np.testing.assert_array_equal(np.asarray(fastmath.atan2(x, 2.0 - x)), np.asarray(jnp.arctan2(x, 2.0 - x)))
        np.testing.assert_array_equal(np.asarray(fastmath.rsqrt(x * x + 1)), np.asarray(jax.lax.rsqrt(x * x + 1)))
        np.testing.assert_array_equal(np.asarray(fastmath.tanh(x)), np.asarray(jnp.tanh(x)))
    x = _f32(np.linspace(-3, 3, 101))
    ds = jax.vmap(jax.grad(lambda v: fastmath.sincos(v)[0]))(x)
    dc = jax.vmap(jax.grad(lambda v: fastmath.sincos(v)[1]))(x)
    np.testing.assert_allclose(np.asarray(ds), np.cos(np.asarray(x, np.float64)), atol=1e-6)
    np.testing.assert_allclose(np.asarray(dc), -np.sin(np.asarray(x, np.float64)), atol=1e-6)
    gy, gx = jax.vmap(jax.grad(fastmath.atan2, argnums=(0, 1)))(x, 2.0 + 0 * x)
    r2 = np.asarray(x, np.float64) ** 2 + 4
    np.testing.assert_allclose(np.asarray(gy), 2 / r2, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(gx), -np.asarray(x, np.float64) / r2, rtol=1e-6, atol=1e-7)
    dr = jax.vmap(jax.grad(fastmath.rsqrt))(x * x + 1)
    np.testing.assert_allclose(np.asarray(dr), -0.5 * (np.asarray(x, np.float64) ** 2 + 1) ** -1.5, rtol=1e-6)
    dt = jax.vmap(jax.grad(fastmath.tanh))(x)
    np.testing.assert_allclose(np.asarray(dt), 1 - np.tanh(np.asarray(x, np.float64)) ** 2, atol=4e-6)


# ------------------------------------------------------------------ the MLP's tanh form


def _net(seed, width=10, depth=1):
    sizes = [3] + [width] * depth + [1]
    layers = init_mlp(jax.random.key(seed), sizes, dtype=jnp.float64, bias_init=0.3)
    return make_net(layers, np.array([2.0, -0.5, 0.1]), np.array([1.5, 0.7, 2.0]))


ACT_PAIRS = [(h, o) for h in ("tanh", "sigmoid", "linear") for o in ("tanh", "sigmoid", "linear")]


@pytest.mark.parametrize("hidden,output", ACT_PAIRS)
def test_tanh_form_is_the_same_network(hidden, output):
    with jax.enable_x64(True):
        rng = np.random.default_rng(0)
        x = jnp.asarray(rng.normal(0, 3, (2000, 3)))
        for depth in (1, 2):
            net = _net(depth, depth=depth)
            layers, acts, (a, c) = tanh_form(net, hidden, output)
            h = x
            for (w, b), name in zip(layers, acts):
                h = h @ w + b
                h = jnp.tanh(h) if name == "tanh" else h
            np.testing.assert_allclose(np.asarray(a * h + c), np.asarray(net_apply(net, x, hidden, output)), atol=1e-12)
        # float64 inputs take the plain formulas themselves
        np.testing.assert_array_equal(
            np.asarray(net_apply_fast(net, x, hidden, output)), np.asarray(net_apply(net, x, hidden, output))
        )


@pytest.mark.parametrize("hidden,output", [("tanh", "tanh"), ("sigmoid", "sigmoid")])
def test_fast_float32_network_is_within_the_tanh_bound(hidden, output):
    rng = np.random.default_rng(1)
    x = rng.normal(0, 3, (20_000, 3))
    with jax.enable_x64(True):
        net64 = _net(7)
        exact = np.asarray(net_apply(net64, jnp.asarray(x), hidden, output))[:, 0]
    net32 = jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), net64)
    one = jax.vmap(lambda v: net_apply_fast(net32, v, hidden, output))  # the controller's per-episode form
    fast = np.asarray(one(_f32(x)), np.float64)[:, 0]
    # A batch `[N, 3]` at once takes the vector tanh, the same formula.
    np.testing.assert_allclose(np.asarray(net_apply_fast(net32, _f32(x), hidden, output))[:, 0], fast, atol=1e-6)
    plain = np.asarray(net_apply(net32, _f32(x), hidden, output), np.float64)[:, 0]
    # Each unit errs by at most TANH_MAX_ERROR (half of it through a sigmoid); the output
    # layer adds its weights' sum of those, on top of float32 rounding (what plain float32 errs by).
    w_out = float(np.abs(np.asarray(net64.layers[-1][0])).sum())
    bound = fastmath.TANH_MAX_ERROR * (1 + w_out) + 2 * np.max(np.abs(plain - exact)) + 1e-6
    assert np.max(np.abs(fast - exact)) <= bound
    assert np.max(np.abs(fast - exact)) < 2e-5
    g_fast = jax.grad(lambda n: jnp.sum(jax.vmap(lambda v: net_apply_fast(n, v, hidden, output))(_f32(x[:500]))))
    g_plain = jax.grad(lambda n: jnp.sum(net_apply(n, _f32(x[:500]), hidden, output)))
    for a, b in zip(jax.tree.leaves(g_fast(net32)), jax.tree.leaves(g_plain(net32))):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-4, atol=2e-3)


# ------------------------------------------------------------------ the fused observation


@pytest.mark.parametrize("k", [6, 37])  # 37: three chunks of the nearest-obstacle reduction
def test_fused_observation_matches_the_textbook_formulas(k):
    assert 37 > 2 * observe_module.NEAREST_CHUNK
    rng = np.random.default_rng(1)
    n = 4000
    pos = rng.uniform(0, 30, (n, 2))
    target = rng.uniform(0, 30, (n, 2))
    centers = rng.uniform(0, 30, (n, k, 2))
    radii = rng.uniform(0.5, 2.5, (n, k))
    mask = rng.random((n, k)) < 0.8
    mask[:, 0] = True
    rt, d_max = 0.25, 2.0
    args = [jnp.asarray(a, jnp.float32) for a in (pos, target, centers, radii)] + [jnp.asarray(mask)]
    obs = jax.vmap(lambda p, t, c, r, m: observe(p, t, c, r, m, rt, d_max))(*args)
    dist = np.linalg.norm(centers - pos[:, None], axis=-1)
    clear = np.where(mask, dist - radii - rt, np.inf)
    j = np.argmin(clear, axis=1)
    rows = np.arange(n)
    R = clear[rows, j]
    o = centers[rows, j] - pos
    to_t = target - pos
    theta = np.arctan2(to_t[:, 1], to_t[:, 0])
    phi = np.arctan2(o[:, 1], o[:, 0])
    np.testing.assert_allclose(np.asarray(obs.R, np.float64), R, atol=2e-5)
    np.testing.assert_allclose(np.asarray(obs.d, np.float64), np.linalg.norm(to_t, axis=-1), rtol=1e-6, atol=1e-5)
    wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    angles = jax.vmap(lambda o: (o.theta, o.phi))(obs)
    assert np.max(np.abs(wrap(np.asarray(angles[0], np.float64) - theta))) < 1e-5
    assert np.max(np.abs(wrap(np.asarray(angles[1], np.float64) - phi))) < 1e-5


def _nearest_of(pos, centers, offset, chunk, monkeypatch):
    """`geometry`'s (R, wx, wy) and the gradient of R, traced afresh with `NEAREST_CHUNK = chunk`."""
    monkeypatch.setattr(observe_module, "NEAREST_CHUNK", chunk)
    tgt = jnp.zeros(2, jnp.float32)

    def one(p, c, o):
        g = geometry(p, tgt, c, o)
        return g.R, g.wx, g.wy

    out = jax.jit(jax.vmap(one))(pos, centers, offset)
    grads = jax.jit(jax.vmap(jax.grad(lambda p, c, o: one(p, c, o)[0], argnums=(0, 1))))(pos, centers, offset)
    return [np.asarray(a) for a in (*out, *grads)]


def test_chunked_nearest_obstacle_equals_one_reduction(monkeypatch):
    """More obstacles than NEAREST_CHUNK: the chunked reduction gives the same bits and gradients,
    ties (duplicated obstacles) go to the first slot as with argmin, and masked slots never win."""
    rng = np.random.default_rng(7)
    n, k = 3000, 40
    pos = rng.uniform(0, 30, (n, 2)).astype(np.float32)
    centers = rng.uniform(0, 30, (n, k, 2)).astype(np.float32)
    centers[:, 25] = centers[:, 3]  # a tie across chunks: slot 3 must win
    offset = rng.uniform(0.5, 2.5, (n, k)).astype(np.float32)
    offset[:, 25] = offset[:, 3]
    masked = rng.random((n, k)) < 0.3
    masked[:, 25] = masked[:, 3]
    offset = np.where(masked, -observe_module.FAR, offset).astype(np.float32)
    args = [jnp.asarray(a) for a in (pos, centers, offset)]
    one_pass = _nearest_of(*args, chunk=10**6, monkeypatch=monkeypatch)
    chunked = _nearest_of(*args, chunk=16, monkeypatch=monkeypatch)
    for a, b in zip(one_pass, chunked):
        np.testing.assert_array_equal(a, b)
    clear = np.where(masked, np.inf, np.linalg.norm(centers - pos[:, None], axis=-1) - offset)
    j = np.argmin(clear, axis=1)
    assert np.any(j == 3) and not np.any(j == 25)  # the duplicate never wins over slot 3
    rows = np.arange(n)
    np.testing.assert_allclose(chunked[0], clear[rows, j], atol=2e-5)
    np.testing.assert_allclose(chunked[1], centers[rows, j, 0] - pos[:, 0], atol=1e-5)
    # dR/dcentre is non-zero for the nearest obstacle only (as argmin plus indexing)
    nonzero = np.abs(chunked[4]).sum(-1) > 0
    assert np.array_equal(np.argmax(nonzero, axis=1), j) and np.all(nonzero.sum(1) == 1)


def _obstacle_arrays(pos, centers, offset, strided_max, monkeypatch):
    """`geometry`'s `[K + 4]` arrays (walls included), traced afresh with `STRIDED_MAX = strided_max`."""
    monkeypatch.setattr(observe_module, "STRIDED_MAX", strided_max)
    tgt, size = jnp.zeros(2, jnp.float32), jnp.full(2, 30.0, jnp.float32)

    def one(p, c, o):
        g = geometry(p, tgt, c, o, walls=(size, 0.25))
        return g.ox, g.oy, g.q, g.raw, g.R, g.R_disk

    return [np.asarray(a) for a in jax.jit(jax.vmap(one))(pos, centers, offset)]


def test_per_obstacle_rows_equal_the_array_path(monkeypatch):
    """More obstacles than STRIDED_MAX: the arrays stacked from per-obstacle scalars hold the same
    values, in the same slots, as the array path (to float32 rounding), walls appended last."""
    rng = np.random.default_rng(3)
    n, k = 2000, 12
    assert k > observe_module.STRIDED_MAX
    pos = rng.uniform(1, 29, (n, 2)).astype(np.float32)
    centers = rng.uniform(0, 30, (n, k, 2)).astype(np.float32)
    offset = rng.uniform(0.5, 2.5, (n, k)).astype(np.float32)
    offset[:, 5] = -observe_module.FAR  # a masked slot
    args = [jnp.asarray(a) for a in (pos, centers, offset)]
    rows = _obstacle_arrays(*args, strided_max=8, monkeypatch=monkeypatch)
    arrays = _obstacle_arrays(*args, strided_max=10**6, monkeypatch=monkeypatch)
    for a, b in zip(rows, arrays):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-5)
    np.testing.assert_allclose(rows[0][:, :k], centers[..., 0] - pos[:, :1], atol=1e-5)
    np.testing.assert_array_equal(rows[0][:, k:], np.array([[-1, 0, 1, 0]] * n, np.float32))


@functools.partial(jax.tree_util.register_dataclass, data_fields=["apf"], meta_fields=[])
@dataclasses.dataclass(frozen=True)
class _ArrayAPF:
    """APF without `obstacle_term`: the integrator hands it the `[K]` arrays to sum itself."""

    apf: jaxnav.APFController

    def __call__(self, obs):
        return self.apf(obs)


def _array_apf(ctl=None):
    return _ArrayAPF(ctl or jaxnav.APFController())


@pytest.mark.slow  # two compilations after clearing the caches; the per-obstacle rows are checked above
def test_array_reading_rollout_above_strided_max_matches_the_array_path(monkeypatch):
    """A controller reading the `[K]` arrays at 10 obstacles: the per-obstacle rows and the stored
    (eps, R) change no status and move the trajectories by float32 rounding only."""
    ws = jaxnav.sample_workspaces(jax.random.key(4), 128, jaxnav.WorkspaceConfig(n_obstacles=(10, 10)))
    cfg = jaxnav.SimConfig(steps=300, save_every=100)
    outs = []
    for strided_max in (8, 10**6):
        monkeypatch.setattr(observe_module, "STRIDED_MAX", strided_max)
        jax.clear_caches()
        outs.append(jaxnav.rollout(ws, _array_apf(), cfg))
    rows, arrays = outs
    np.testing.assert_array_equal(np.asarray(rows.status), np.asarray(arrays.status))
    np.testing.assert_allclose(np.asarray(rows.positions), np.asarray(arrays.positions), atol=1e-3)


def test_only_controllers_reading_the_obstacle_arrays_get_the_stored_eps():
    """The (eps, R) store above STRIDED_MAX is for controllers that read `clearance` or `away`;
    APF reads its pushes from `sums` when the geometry pass computed them."""
    robots = importlib.import_module("jaxnav.sim._robots")
    apf = jaxnav.APFController()
    g = geometry(jnp.zeros(2), jnp.ones(2), jnp.ones((10, 2)), jnp.ones(10))
    g_term = geometry(jnp.zeros(2), jnp.ones(2), jnp.ones((10, 2)), jnp.ones(10), term=apf.obstacle_term)
    assert robots._reads_obstacle_arrays(apf, g, 2.0)
    assert not robots._reads_obstacle_arrays(apf, g_term, 2.0)
    assert not robots._reads_obstacle_arrays(jaxnav.TeacherController(), g, 2.0)
    assert robots._reads_obstacle_arrays(lambda obs: obs.clearance[3], g, 2.0)
    assert not robots._reads_obstacle_arrays(lambda obs: obs.R + 0.0 * obs.d, g, 2.0)


@pytest.mark.parametrize(
    "k, walls", [(5, False), (8, True), pytest.param(20, False, marks=pytest.mark.slow), (20, True)]
)  # 20 with walls covers the chunked sum and the walls after it
def test_obstacle_sums_in_the_reduction_equal_the_array_sums(k, walls):
    """`geometry(term=...)` adds an `obstacle_term` up inside the nearest-obstacle reduction (in
    chunks of SUM_CHUNK above it, walls last): the totals and their gradients equal the sums of
    the terms over `clearance` and `away`, masked slots contributing nothing."""
    assert 20 > 2 * observe_module.SUM_CHUNK
    rng = np.random.default_rng(11 + k)
    n = 2000
    pos = rng.uniform(1, 29, (n, 2)).astype(np.float32)
    centers = rng.uniform(0, 30, (n, k, 2)).astype(np.float32)
    offset = rng.uniform(0.5, 2.5, (n, k)).astype(np.float32)
    offset[:, 1] = -observe_module.FAR  # a masked slot
    apf = jaxnav.APFController(rho0=6.0)  # wide enough that most obstacles push
    wall_args = (jnp.full(2, 30.0, jnp.float32), 0.25) if walls else None
    tgt = jnp.zeros(2, jnp.float32)

    def fused(p, c, o):
        return observe_module.assemble(geometry(p, tgt, c, o, wall_args, term=apf.obstacle_term), 2.0).sums

    def plain(p, c, o):
        obs = observe_module.assemble(geometry(p, tgt, c, o, wall_args), 2.0)
        assert obs.sums is None
        return observe_module.obstacle_sum(obs, apf.obstacle_term)

    args = [jnp.asarray(a) for a in (pos, centers, offset)]
    a, b = (np.asarray(jax.jit(jax.vmap(f))(*args), np.float64) for f in (fused, plain))
    assert a.shape == (2, n) and np.all(np.isfinite(a))
    # The float64 reference, and the bound float32 rounding allows: a clearance R = |o - x| - r
    # carries the rounding of |o - x|, so the push ~ R^-3 is good to about 3 |o - x| / R ulps.
    o = centers.astype(np.float64) - pos[:, None]
    dist = np.linalg.norm(o, axis=-1)
    clear = np.where(offset > -1e8, dist - offset, np.inf)
    away = -o / dist[..., None]
    if walls:
        clear = np.concatenate([clear, pos - 0.25, 30.0 - pos - 0.25], axis=1)
        normals = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
        away = np.concatenate([away, np.broadcast_to(normals, (n, 4, 2))], axis=1)
        dist = np.concatenate([dist, np.ones((n, 4))], axis=1)
    R = np.maximum(clear, 1e-3)
    push = np.where(R < apf.rho0, apf.eta * (1 / R - 1 / apf.rho0) / R**2, 0.0)
    ref = np.einsum("nk,nkc->cn", push, away)
    bound = 1e-6 * np.einsum("nk,nk->n", np.abs(push), 1 + 3 * dist / R) + 1e-7
    assert np.mean(np.abs(ref[0]) > 0) > 0.5  # not a vacuous agreement
    for sums in (a, b):
        assert np.all(np.abs(sums - ref) <= bound)

    # Gradients where no obstacle is in contact (the push is clipped there), row by row.
    def grad_fx(f):  # d(total fx) / d(position), d(total fx) / d(centres)
        return jax.jit(jax.vmap(jax.grad(lambda p, c, o: f(p, c, o)[0], argnums=(0, 1))))(*args)

    grads = [np.asarray(g) for f in (fused, plain) for g in grad_fx(f)]
    free = clear.min(axis=1) > 0.1
    assert free.mean() > 0.5
    for g_fused, g_plain in ((grads[0], grads[2]), (grads[1], grads[3])):
        rows_f, rows_p = g_fused[free].reshape(free.sum(), -1), g_plain[free].reshape(free.sum(), -1)
        err = np.linalg.norm(rows_f - rows_p, axis=1)
        assert np.all(err <= 1e-4 * np.linalg.norm(rows_p, axis=1) + 1e-5)
    assert np.all(grads[1][:, 1] == 0)  # the masked slot's centre has no gradient


# ------------------------------------------------------------------ statuses against the plain implementation


# The NumPy reference dominates the teacher's check and the float64 evaluation the MLP's:
# the 10,000-episode checks are marked slow; the default run checks the teacher's bound on
# 2,000 episodes (at most two disagreements), APF's and the MLP's only the slow run.
EPISODES = [2_000, pytest.param(10_000, marks=pytest.mark.slow)]


@pytest.mark.parametrize("n", EPISODES)
def test_fast_float32_statuses_match_plain_float64_numpy(n):
    ws = jaxnav.sample_workspaces(jax.random.key(2026), n, jaxnav.WorkspaceConfig())
    cfg = jaxnav.SimConfig(save_every=0)
    steps = jaxnav.horizon_steps(ws, cfg, 1.5, multiple=64)
    cfg = cfg.replace(steps=steps)
    fast = jaxnav.evaluate(ws, jaxnav.TeacherController(), cfg).episodes
    plain = numpy_teacher_run([np.asarray(a, np.float64) for a in ws], cfg, steps, dtype=np.float64)
    fast_status = np.asarray(fast.status)
    agree = float(np.mean(fast_status == plain["status"]))
    assert agree >= 0.999, f"statuses agree on {100 * agree:.3f} % of {n} episodes"
    # Not a vacuous agreement: the episodes end in several different ways.
    assert len(np.unique(plain["status"])) >= 3
    both = (fast_status == plain["status"]) & (plain["status"] == jaxnav.Status.REACHED)
    np.testing.assert_allclose(np.asarray(fast.time)[both], plain["time"][both], rtol=1e-3)


@pytest.mark.slow  # 10,000 episodes, evaluated again in float64
def test_fast_float32_apf_statuses_match_plain_float64():
    """APF with its pushes summed in the obstacle reduction, against the same formulas in float64
    summed over the `[K]` arrays."""
    n = 10_000
    ws = jaxnav.sample_workspaces(jax.random.key(2028), n, jaxnav.WorkspaceConfig())
    cfg = jaxnav.SimConfig(save_every=0)
    cfg = cfg.replace(steps=jaxnav.horizon_steps(ws, cfg, 1.5, multiple=64))
    fast = np.asarray(jaxnav.evaluate(ws, jaxnav.APFController(), cfg).episodes.status)
    with jax.enable_x64(True):
        plain = np.asarray(jaxnav.evaluate(_to64(ws), _array_apf(_to64(jaxnav.APFController())), cfg).episodes.status)
    agree = float(np.mean(fast == plain))
    assert agree >= 0.999, f"statuses agree on {100 * agree:.3f} % of {n} episodes"
    assert len(np.unique(plain)) >= 2


def _to64(tree):
    return jax.tree.map(
        lambda a: jnp.asarray(a, jnp.float64) if jnp.issubdtype(jnp.asarray(a).dtype, jnp.floating) else a, tree
    )


@pytest.mark.slow  # 10,000 episodes, evaluated again in float64
def test_fast_float32_mlp_statuses_match_plain_float64():
    n = 10_000
    ctl, _ = load_mlp(TRAINED_MLP)  # a trained controller (relative encoding, width 32)
    assert ctl.fast
    ws = jaxnav.sample_workspaces(jax.random.key(2027), n, jaxnav.WorkspaceConfig())
    cfg = jaxnav.SimConfig(save_every=0)
    cfg = cfg.replace(steps=jaxnav.horizon_steps(ws, cfg, 1.5, multiple=64))
    fast = np.asarray(jaxnav.evaluate(ws, ctl, cfg).episodes.status)
    with jax.enable_x64(True):
        plain = np.asarray(jaxnav.evaluate(_to64(ws), _to64(ctl.replace(fast=False)), cfg).episodes.status)
    agree = float(np.mean(fast == plain))
    assert agree >= 0.999, f"statuses agree on {100 * agree:.3f} % of {n} episodes"
    assert len(np.unique(plain)) >= 3  # reached, collided, out of bounds: not a vacuous agreement
