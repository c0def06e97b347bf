"""The batch summary: Wilson intervals, rates, medians, JSON."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import jaxnav
from jaxnav.sim._metrics import Episodes, _median, streamed_median, summarize, summarize_blocks

S = jaxnav.Status
Z95 = 1.959963984540054

# The fields every summary reports.
REQUIRED_FIELDS = {
    "n",
    "success_rate",
    "success_ci95",
    "collision_rate",
    "out_of_bounds_rate",
    "timeout_rate",
    "numerical_rate",
    "joint_limit_rate",
    "time_ratio_median",
    "path_length_ratio_median",
    "min_clearance_min",
    "min_clearance_median",
    "lyapunov_monotone_rate",
    "final_distance_median",
}


def wilson_by_quadratic(k, n, z=Z95):
    """The Wilson interval as the two roots p of (k/n - p)^2 = z^2 p (1 - p) / n."""
    p_hat = k / n
    a = 1 + z**2 / n
    b = -(2 * p_hat + z**2 / n)
    c = p_hat**2
    roots = np.roots([a, b, c]).real
    return float(roots.min()), float(roots.max())


@pytest.mark.parametrize(
    "k, n, expected",
    [
        (0, 10, (0.0, 0.2775)),  # published table values, 4 decimals
        (5, 10, (0.2366, 0.7634)),
        (10, 10, (0.7225, 1.0)),
        (1, 20, (0.0089, 0.2361)),
    ],
)
def test_wilson_interval_known_values(k, n, expected):
    lo, hi = jaxnav.wilson_interval(k, n)
    assert lo == pytest.approx(expected[0], abs=1e-4)
    assert hi == pytest.approx(expected[1], abs=1e-4)
    qlo, qhi = wilson_by_quadratic(k, n)
    assert lo == pytest.approx(max(qlo, 0.0), abs=1e-12)
    assert hi == pytest.approx(min(qhi, 1.0), abs=1e-12)


@pytest.mark.parametrize("k, n", [(3, 7), (37, 100), (999, 1000), (1, 100000)])
def test_wilson_interval_properties(k, n):
    lo, hi = jaxnav.wilson_interval(k, n)
    assert 0.0 <= lo <= k / n <= hi <= 1.0
    assert (lo, hi) == pytest.approx(wilson_by_quadratic(k, n), abs=1e-12)
    lo90, hi90 = jaxnav.wilson_interval(k, n, z=1.6448536269514722)
    assert lo <= lo90 and hi90 <= hi  # a lower confidence gives a narrower interval
    # Symmetry: failures mirror successes.
    mlo, mhi = jaxnav.wilson_interval(n - k, n)
    assert (mlo, mhi) == pytest.approx((1 - hi, 1 - lo), abs=1e-12)


def test_wilson_interval_of_nothing_is_nan():
    lo, hi = jaxnav.wilson_interval(0, 0)
    assert math.isnan(lo) and math.isnan(hi)


def _episodes(status, rt=1.0, **overrides):
    """Per-episode arrays with simple, distinct values; `overrides` replaces columns."""
    status = np.asarray(status, np.int32)
    b = status.size
    d0 = np.full(b, 11.0)
    arrays = dict(
        status=status,
        time=np.arange(1, b + 1, dtype=np.float32) * 10.0,
        path_length=np.linspace(10.0, 20.0, b).astype(np.float32),
        min_clearance=np.linspace(0.5, 1.5, b).astype(np.float32),
        final_distance=np.linspace(0.2, 5.0, b).astype(np.float32),
        max_abs_eps=np.zeros(b, np.float32),
        max_lyapunov_rise=np.full(b, -1e-3, np.float32),
        d0=d0.astype(np.float32),
        t_star=np.full(b, 20.0, np.float32),
    )
    arrays.update(overrides)
    return Episodes.from_arrays(arrays, rt)


def test_summary_rates_ratios_and_medians():
    status = [S.REACHED, S.REACHED, S.COLLIDED, S.OUT_OF_BOUNDS, S.TIMEOUT, S.NUMERICAL, S.REACHED, S.JOINT_LIMIT]
    ep = _episodes(status)
    s = summarize(ep)
    assert s.n == 8
    assert s.success_rate == 3 / 8
    assert s.success_ci95 == pytest.approx(jaxnav.wilson_interval(3, 8))
    for name in ("collision", "out_of_bounds", "timeout", "numerical", "joint_limit"):
        assert getattr(s, f"{name}_rate") == 1 / 8, name
        assert getattr(s, f"{name}_ci95") == pytest.approx(jaxnav.wilson_interval(1, 8))
    reached = np.array([0, 1, 6])
    np.testing.assert_allclose(ep.time_ratio[reached], ep.time[reached] / 20.0)
    np.testing.assert_allclose(ep.path_length_ratio[reached], ep.path_length[reached] / 10.0, rtol=1e-6)
    assert np.all(np.isnan(np.delete(ep.time_ratio, reached)))
    assert s.time_ratio_median == pytest.approx(float(np.median(ep.time[reached] / 20.0)))
    assert s.path_length_ratio_median == pytest.approx(float(np.median(ep.path_length[reached] / 10.0)), rel=1e-6)
    ok = np.arange(8) != 5  # the NUMERICAL episode is left out of minima and medians
    assert s.min_clearance_min == pytest.approx(float(ep.min_clearance[ok].min()))
    assert s.min_clearance_median == pytest.approx(float(np.median(ep.min_clearance[ok])))
    assert s.final_distance_median == pytest.approx(float(np.median(ep.final_distance[ok])))
    assert s.lyapunov_monotone_rate == 1.0


def test_non_finite_numerical_episodes_do_not_poison_statistics():
    status = [S.REACHED, S.NUMERICAL, S.REACHED, S.NUMERICAL]
    nan = np.float32(np.nan)
    ep = _episodes(
        status,
        min_clearance=np.array([0.5, nan, 0.7, -np.inf], np.float32),
        final_distance=np.array([0.9, nan, 0.8, np.inf], np.float32),
        max_lyapunov_rise=np.array([-1e-3, nan, -2e-3, np.inf], np.float32),
    )
    s = summarize(ep)
    assert s.numerical_rate == 0.5
    assert s.min_clearance_min == pytest.approx(0.5)
    assert s.min_clearance_median == pytest.approx(0.6)
    assert s.final_distance_median == pytest.approx(0.85)
    assert s.lyapunov_monotone_rate == 1.0  # over the two finite episodes
    json.dumps(s.to_dict(), allow_nan=False)


def test_lyapunov_monotone_rate_uses_the_tolerance():
    rise = np.array([-1e-3, 5e-7, 2e-6, 1e-2], np.float32)
    ep = _episodes([S.REACHED] * 4, max_lyapunov_rise=rise)
    assert summarize(ep).lyapunov_monotone_rate == 0.5  # default tolerance 1e-6
    assert summarize(ep, lyapunov_tol=1e-5).lyapunov_monotone_rate == 0.75
    assert summarize(ep, lyapunov_tol=0.0).lyapunov_monotone_rate == 0.25


def test_to_dict_is_json_ready_with_design_field_names_and_nan_as_none():
    # Nothing reached: every ratio median is NaN and must come out as None.
    ep = _episodes([S.COLLIDED, S.TIMEOUT, S.TIMEOUT])
    s = summarize(ep)
    assert math.isnan(s.time_ratio_median) and math.isnan(s.path_length_ratio_median)
    d = s.to_dict()
    assert REQUIRED_FIELDS <= set(d)
    assert "episodes" not in d
    text = json.dumps(d, allow_nan=False)  # raises on NaN or inf
    back = json.loads(text)
    assert back["time_ratio_median"] is None and back["path_length_ratio_median"] is None
    assert back["n"] == 3 and isinstance(back["n"], int)
    assert back["success_rate"] == 0.0 and back["timeout_rate"] == pytest.approx(2 / 3)
    assert back["success_ci95"] == pytest.approx(list(jaxnav.wilson_interval(0, 3)))
    rates = [
        back[f"{k}_rate"] for k in ("success", "collision", "out_of_bounds", "joint_limit", "timeout", "numerical")
    ]
    assert sum(rates) == pytest.approx(1.0)
    for key, value in back.items():
        assert value is None or isinstance(value, (int, float, list)), key


def test_summary_table_mentions_every_rate():
    s = summarize(_episodes([S.REACHED, S.COLLIDED]))
    text = s.table("demo")
    for word in ("success", "collision", "out_of_bounds", "timeout", "numerical", "lyapunov"):
        assert word in text


# The out-of-core statistics of streamed runs: equal to the in-memory ones to the bit.

_floats = st.sampled_from([np.float16, np.float32, np.float64]).flatmap(
    lambda dt: st.tuples(
        st.just(dt),
        st.lists(
            st.one_of(
                st.floats(width=8 * np.dtype(dt).itemsize, allow_nan=True, allow_infinity=True),
                st.sampled_from([0.0, -0.0, 1.5, -2.0]),  # ties
            ),
            max_size=60,
        ),
    )
)


def _same_float(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) == math.copysign(1, b))


def _split(x, cuts):
    cuts = sorted({c % (x.size + 1) for c in cuts})
    return np.split(x, cuts)


@settings(max_examples=300, deadline=None)
@given(_floats, st.lists(st.integers(0, 1000), max_size=4))
def test_streamed_median_equals_median(data, cuts):
    dt, values = data
    with np.errstate(over="ignore", invalid="ignore"):
        x = np.array(values, np.float64).astype(dt)
        ref = _median(x)
        got = streamed_median(lambda: iter(_split(x, cuts)))
    assert _same_float(got, ref), (x, got, ref)


@pytest.mark.parametrize(
    "x",
    [
        np.zeros(0, np.float32),  # empty
        np.array([np.nan, np.inf, -np.inf], np.float32),  # nothing finite
        np.array([3.0], np.float32),
        np.array([1.0, 2.0], np.float32),  # even: the mean of the two middle values
        np.array([5.0, 1.0, np.nan, 2.0], np.float32),  # odd once the NaN is left out
        np.full(7, 0.25, np.float32),  # all equal
        np.array([1.0, 1.0 + 2**-23, 1.0 + 2**-22, 1.0 + 3 * 2**-23], np.float32),  # one ulp apart
        np.array([3e38, 3.2e38], np.float32),  # the float32 sum of the middle values overflows
        np.array([-1e-45, 1e-45, -2.0, 7.0], np.float32),  # subnormals of both signs
        np.random.default_rng(0).standard_normal(10_001),  # float64: four passes
    ],
)
def test_streamed_median_cases(x):
    with np.errstate(over="ignore"):
        ref = _median(x)
        got = streamed_median(lambda: iter(np.array_split(x, 3)))
    assert _same_float(got, ref), (got, ref)


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.sampled_from([int(s) for s in S]), min_size=0, max_size=40),
    st.integers(0, 2**32 - 1),
    st.lists(st.integers(0, 1000), max_size=4),
)
def test_summarize_blocks_equals_summarize(status, seed, cuts):
    rng = np.random.default_rng(seed)
    b = len(status)
    arrays = {
        name: np.round(rng.standard_normal(b) * 4, int(rng.integers(0, 3))).astype(np.float32)
        for name in ("time", "path_length", "min_clearance", "final_distance", "max_abs_eps", "d0")
    }
    arrays["max_lyapunov_rise"] = rng.choice([-1e-3, 1e-7, 1e-6, 1e-5], b).astype(np.float32)
    arrays["t_star"] = rng.choice([0.0, 2.0, 3.5], b).astype(np.float32)
    arrays["min_clearance"][rng.random(b) < 0.2] = 2e9  # no obstacle: infinite clearance
    arrays["final_distance"][rng.random(b) < 0.1] = np.nan
    ep = Episodes.from_arrays({"status": np.asarray(status, np.int32), **arrays}, 1.0)
    ref = summarize(ep)

    def blocks():
        for part in _split(np.arange(b), cuts):
            yield Episodes(*(v[part] for v in ep))

    got = summarize_blocks(blocks, episodes=ep)
    assert got.to_dict() == ref.to_dict()
    for k, v in ref.to_dict().items():
        if isinstance(v, float):
            assert math.copysign(1, getattr(got, k)) == math.copysign(1, v), k
    assert got.episodes is ep
