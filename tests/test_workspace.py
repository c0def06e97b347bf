"""Workspaces: `make_workspaces` (padding, masks, shapes) and `sample_workspaces` (properties)."""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings, strategies as st

import jaxnav

# Every distinct (n, config) compiles the sampler once (~3 s on 2 cores), so the
# property tests draw the key freely and the config from a fixed list, with a fixed n.
N_SAMPLE = 8
SAMPLE_CONFIGS = [
    # The shape the rollout tests use ([8, 4]); shares its compilation with the `sampled_ws` fixture.
    jaxnav.WorkspaceConfig(n_obstacles=(0, 4), radius_range=(1.0, 2.5), min_start_target=8.0, target_radius=1.0),
    # Overlapping disks allowed, a smaller workspace, tight margins.
    jaxnav.WorkspaceConfig(
        n_obstacles=(3, 6),
        radius_range=(0.5, 4.0),
        size=(20.0, 15.0),
        non_overlapping=False,
        clearance=0.2,
        margin=0.5,
        min_start_target=5.0,
    ),
    # Non-overlapping with a wide gap, a large robot and target, big margins.
    jaxnav.WorkspaceConfig(
        n_obstacles=(2, 3),
        radius_range=(2.0, 2.0),
        size=(40.0, 30.0),
        obstacle_gap=1.5,
        robot_radius=0.5,
        target_radius=0.75,
        clearance=1.0,
        margin=2.0,
        min_start_target=15.0,
    ),
]
TOL = 1e-4  # float32 recomputation of the sampler's own float32 checks


def check_sampled(ws: jaxnav.Workspace, c: jaxnav.WorkspaceConfig, n: int) -> None:
    """Every property `sample_workspaces` promises, recomputed in float64 NumPy."""
    kmin, kmax = c.n_obstacles
    k = max(kmax, 1)
    assert ws.start.shape == (n, 2) and ws.target.shape == (n, 2) and ws.size.shape == (n, 2)
    assert ws.centers.shape == (n, k, 2) and ws.radii.shape == (n, k) and ws.mask.shape == (n, k)
    assert ws.mask.dtype == jnp.bool_
    start, target = np.asarray(ws.start, float), np.asarray(ws.target, float)
    centers, radii, mask = np.asarray(ws.centers, float), np.asarray(ws.radii, float), np.asarray(ws.mask)
    size = np.asarray(ws.size, float)
    for leaf in (start, target, centers, radii, size):
        assert np.all(np.isfinite(leaf))
    np.testing.assert_allclose(size, np.broadcast_to(c.size, (n, 2)), rtol=1e-6)

    counts = mask.sum(axis=1)
    assert np.all((counts >= kmin) & (counts <= kmax)), counts
    rmin, rmax = c.radius_range
    real_r = radii[mask]
    assert np.all((real_r >= rmin - TOL) & (real_r <= rmax + TOL))
    # Masked slots are harmless: far outside the workspace with a positive radius.
    w, h = c.size
    far = np.linalg.norm(centers - np.array([w / 2, h / 2]), axis=-1) - radii
    assert np.all(far[~mask] > 10 * max(w, h)) and np.all(radii[~mask] > 0)

    if c.non_overlapping:
        gap = np.linalg.norm(centers[:, :, None] - centers[:, None], axis=-1) - radii[:, :, None] - radii[:, None]
        pair = mask[:, :, None] & mask[:, None, :] & ~np.eye(k, dtype=bool)[None]
        assert np.all(gap[pair] >= c.obstacle_gap - TOL), gap[pair].min()

    lo = max(c.margin, c.robot_radius, c.target_radius)
    for p in (start, target):
        assert np.all(p >= lo - TOL) and np.all(p <= size - lo + TOL)
    assert np.all(start - c.robot_radius >= 0) and np.all(start + c.robot_radius <= size)

    def clearance(p, extra):
        dist = np.linalg.norm(p[:, None] - centers, axis=-1)
        return np.where(mask, dist - radii - c.robot_radius - extra, np.inf)

    assert np.all(clearance(start, 0.0) >= c.clearance - TOL)
    assert np.all(clearance(target, c.target_radius) >= c.clearance - TOL)
    assert np.all(np.linalg.norm(target - start, axis=1) >= c.min_start_target - TOL)
    # The result passes the host-side validation of make_workspaces as it is.
    jaxnav.make_workspaces(
        start, target, centers, radii, mask, c.size, robot_radius=c.robot_radius, target_radius=c.target_radius
    )


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), which=st.sampled_from(range(len(SAMPLE_CONFIGS))))
def test_sampled_workspaces_have_the_requested_properties(seed, which):
    c = SAMPLE_CONFIGS[which]
    ws = jaxnav.sample_workspaces(jax.random.key(seed), N_SAMPLE, c)
    check_sampled(ws, c, N_SAMPLE)


def test_sampled_counts_cover_the_range():
    """Counts are drawn over the whole [min, max], not pinned to one end."""
    c = SAMPLE_CONFIGS[0]
    counts = np.concatenate(
        [np.asarray(jaxnav.sample_workspaces(jax.random.key(s), N_SAMPLE, c).mask).sum(1) for s in range(6)]
    )
    assert set(counts.tolist()) == set(range(c.n_obstacles[0], c.n_obstacles[1] + 1))


def test_sampling_is_deterministic_in_the_key(sampled_ws):
    c = SAMPLE_CONFIGS[0]  # the config and key of the `sampled_ws` fixture
    again = jaxnav.sample_workspaces(jax.random.key(1), N_SAMPLE, c)
    for a, b in zip(sampled_ws, again):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    other = jaxnav.sample_workspaces(jax.random.key(2), N_SAMPLE, c)
    assert not np.array_equal(np.asarray(other.start), np.asarray(sampled_ws.start))
    assert not np.array_equal(np.asarray(other.target), np.asarray(sampled_ws.target))


def test_sampling_without_obstacles():
    c = dataclasses.replace(SAMPLE_CONFIGS[0], n_obstacles=(0, 0))
    ws = jaxnav.sample_workspaces(jax.random.key(5), N_SAMPLE, c)
    check_sampled(ws, c, N_SAMPLE)
    assert not np.asarray(ws.mask).any()


def test_infeasible_request_fails_fast_with_a_clear_message():
    c = jaxnav.WorkspaceConfig(n_obstacles=(200, 200), radius_range=(5.0, 5.0))
    t0 = time.perf_counter()
    with pytest.raises(jaxnav.JaxnavError, match=r"n_obstacles: 200 non-overlapping disks .* do not fit"):
        jaxnav.sample_workspaces(jax.random.key(0), 4, c)
    assert time.perf_counter() - t0 < 2.0


@pytest.mark.slow  # 100,000 workspaces
def test_sample_100k_workspaces():
    """A draw at Monte Carlo scale meets the same constraints as a small one (every 997th checked)."""
    c = jaxnav.WorkspaceConfig()
    n = 100_000
    ws = jaxnav.sample_workspaces(jax.random.key(1), n, c)
    sub = ws[np.arange(0, n, 997)]
    check_sampled(sub, c, sub.batch_size)


# ---------------------------------------------------------------- make_workspaces


def test_make_workspaces_single_workspace_without_batch_axis():
    ws = jaxnav.make_workspaces([1.0, 2.0], [20.0, 10.0], [[10.0, 5.0]], [1.5])
    assert ws.batch_size == 1 and ws.max_obstacles == 1
    assert ws.start.shape == (1, 2) and ws.centers.shape == (1, 1, 2)
    np.testing.assert_array_equal(np.asarray(ws.size), [[30.0, 25.0]])
    assert ws.start.dtype == jnp.zeros(()).dtype
    assert bool(ws.mask.all())


def test_make_workspaces_without_obstacles_keeps_one_masked_slot():
    for centers, radii in ((np.zeros((3, 0, 2)), np.zeros((3, 0))), (np.zeros((3, 0)), np.zeros((3, 0)))):
        ws = jaxnav.make_workspaces(np.full((3, 2), 2.0), np.full((3, 2), 9.0), centers, radii)
        assert ws.centers.shape == (3, 1, 2) and ws.radii.shape == (3, 1)
        assert not np.asarray(ws.mask).any()
        assert np.all(np.isfinite(np.asarray(ws.centers))) and np.all(np.asarray(ws.radii) > 0)


def test_masked_slots_are_ignored_and_padded():
    """A masked slot may hold garbage, even a disk over the start: it is neither checked nor kept."""
    start = np.array([[5.0, 5.0], [5.0, 5.0]])
    target = np.array([[20.0, 20.0], [20.0, 20.0]])
    centers = np.array([[[10.0, 12.0], [5.0, 5.0]], [[np.nan, np.inf], [10.0, 12.0]]])
    radii = np.array([[1.0, 3.0], [-2.0, 1.0]])
    mask = np.array([[True, False], [False, True]])
    ws = jaxnav.make_workspaces(start, target, centers, radii, mask, robot_radius=0.25, target_radius=1.0)
    c, r, m = np.asarray(ws.centers), np.asarray(ws.radii), np.asarray(ws.mask)
    np.testing.assert_array_equal(m, mask)
    np.testing.assert_array_equal(c[0, 0], [10.0, 12.0])
    np.testing.assert_array_equal(c[1, 1], [10.0, 12.0])
    assert np.all(np.isfinite(c)) and np.all(r > 0)
    assert np.all(np.linalg.norm(c[~m], axis=-1) > 1e3)  # far outside any workspace
    # An integer 0/1 mask is accepted as boolean.
    ws01 = jaxnav.make_workspaces(start, target, np.nan_to_num(centers), np.abs(radii), mask.astype(int))
    assert ws01.mask.dtype == jnp.bool_


def test_make_workspaces_dtype_and_per_batch_size():
    with jax.enable_x64(True):
        ws = jaxnav.make_workspaces(
            np.array([[1.0, 1.0], [2.0, 2.0]]),
            np.array([[8.0, 8.0], [30.0, 40.0]]),
            np.zeros((2, 0, 2)),
            np.zeros((2, 0)),
            size=np.array([[10.0, 10.0], [35.0, 45.0]]),
            dtype=jnp.float64,  # float16 and bfloat16 are refused: the integrator cannot run them
        )
    assert ws.start.dtype == jnp.float64 and ws.size.dtype == jnp.float64
    np.testing.assert_array_equal(np.asarray(ws.size, float), [[10.0, 10.0], [35.0, 45.0]])


def test_workspace_indexing_keeps_the_batch_axis(sampled_ws):
    one = sampled_ws[3]
    assert one.batch_size == 1
    np.testing.assert_array_equal(np.asarray(one.start), np.asarray(sampled_ws.start[3:4]))
    last = sampled_ws[-1]
    np.testing.assert_array_equal(np.asarray(last.target), np.asarray(sampled_ws.target[-1:]))
    part = sampled_ws[2:5]
    assert part.batch_size == 3 and part.max_obstacles == sampled_ws.max_obstacles


@settings(max_examples=200, deadline=None)
@given(
    p=st.tuples(st.floats(1.0, 29.0), st.floats(1.0, 24.0)),
    c=st.tuples(st.floats(0.0, 30.0), st.floats(0.0, 25.0)),
    r=st.floats(0.1, 5.0),
    rt=st.floats(0.0, 0.5),
    which=st.sampled_from(["start", "target"]),
)
def test_inside_an_inflated_obstacle_is_a_distance_below_the_reach(p, c, r, rt, which):
    """The squared-distance check refuses exactly the points closer than `r + rt` to a centre."""
    from jaxnav.sim._workspace import validate_geometry

    dist = float(np.hypot(p[0] - c[0], p[1] - c[1]))
    assume(abs(dist - (r + rt)) > 1e-3)  # float32 rounding decides the boundary itself
    other = (0.5, 0.5) if p[0] > 15 else (29.5, 24.5)
    start, target = (p, other) if which == "start" else (other, p)
    assume(np.hypot(other[0] - c[0], other[1] - c[1]) > r + rt + 1e-3)
    assume(np.hypot(start[0] - target[0], start[1] - target[1]) > 1.5)
    ws = [
        np.array([start], np.float32),
        np.array([target], np.float32),
        np.array([[c]], np.float32),
        np.array([[r]], np.float32),
        np.array([[True]]),
        np.array([[30.0, 25.0]], np.float32),
    ]
    if dist < r + rt:
        with pytest.raises(jaxnav.JaxnavError, match=f"{which}: inside an obstacle inflated"):
            validate_geometry(ws, robot_radius=rt, target_radius=1.0)
    else:
        validate_geometry(ws, robot_radius=rt, target_radius=1.0)
