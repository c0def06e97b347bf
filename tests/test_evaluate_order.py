"""`evaluate_arrays` runs episodes as a queue in refilled lanes, longest first, and gives them back in order."""

import io

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.runs._evaluate import (
    MAX_SLOTS,
    Progress,
    chunk_slots,
    evaluate_arrays,
    evaluation_kernel,
    queue_horizon,
    queue_slots,
    queue_work,
    run_order,
)
from jaxnav.sim._integrate import simulate
from jaxnav.sim._metrics import EPISODE_FIELDS
from jaxnav.sim._options import DEFAULT_OPTIONS

# The two drivers run the same per-episode functions, compiled in other contexts: the
# statuses agree exactly, the real-valued fields to float32 round-off.
EXACT = ("status",)
ROUND_OFF = tuple(k for k in EPISODE_FIELDS if k not in EXACT)


def _ws(n=40, seed=3):
    return jaxnav.sample_workspaces(jax.random.key(seed), n, jaxnav.WorkspaceConfig(n_obstacles=(2, 6)))


def _same(a, b):
    for k in EXACT:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for k in ROUND_OFF:
        # max_lyapunov_rise is a difference of two nearly equal numbers (of order 1): absolute round-off.
        np.testing.assert_allclose(a[k], b[k], rtol=1e-5, atol=1e-9 if k == "max_lyapunov_rise" else 0, err_msg=k)


def test_run_order_sorts_by_start_target_distance():
    start = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [5.0, 5.0]])
    target = np.array([[3.0, 4.0], [1.0, 0.0], [1.0, 3.0], [5.0, 5.5]])  # d0 = 5, 1, 2, 0.5
    assert run_order(start, target).tolist() == [0, 2, 1, 3]
    # Stable: equal distances keep the given order.
    assert run_order(np.zeros((3, 2)), np.ones((3, 2))).tolist() == [0, 1, 2]


# The queue does not look at the controller: the APF case (a second pair of compilations)
# runs with `-m slow`.
@pytest.mark.parametrize(
    "controller",
    [jaxnav.TeacherController(), pytest.param(jaxnav.APFController(), marks=pytest.mark.slow)],
    ids=["teacher", "apf"],
)
def test_queue_equals_chunks_in_the_given_order(controller):
    ws = _ws()
    cfg = jaxnav.SimConfig(steps=1500, save_every=0)
    plain = evaluate_arrays(ws, controller, cfg, chunk_size=8, length_aware=False)
    queued = evaluate_arrays(ws, controller, cfg, chunk_size=16)
    _same(queued, plain)
    # d0 comes back in the given order, so nothing was left permuted.
    d0 = np.hypot(*(np.asarray(ws.target) - np.asarray(ws.start)).T)
    np.testing.assert_allclose(queued["d0"], d0, rtol=1e-6)
    assert not np.all(np.diff(queued["d0"]) >= 0)  # the given order is not a sorted one


@pytest.mark.parametrize(
    "steps", [pytest.param(1024, marks=pytest.mark.slow), 1500], ids=["whole-blocks", "ragged-horizon"]
)  # a horizon of whole blocks is the simpler case of the ragged one
def test_few_lanes_refilled_many_times(steps):
    """4 lanes for 30 episodes: each lane runs several episodes one after the other, some time out."""
    ws = _ws(30, seed=7)
    cfg = jaxnav.SimConfig(steps=steps, save_every=0)
    ctl = jaxnav.TeacherController()
    robot = jaxnav.PointMass()
    ref = evaluate_arrays(ws, ctl, cfg, length_aware=False)
    out = jax.jit(lambda w: simulate(w, ctl, cfg, robot, trajectory=False, slots=4))(tuple(ws))
    out = {k: np.asarray(v) for k, v in out.items()}
    _same(out, ref)
    assert (ref["status"] == jaxnav.Status.TIMEOUT).any()  # a horizon short enough to cut some episodes
    assert (ref["status"] == jaxnav.Status.REACHED).any()


@pytest.mark.parametrize(
    ("rows", "lanes"), [(1, 1), (30, 30), (1500, 1024), (10_000, 2048), (65_536, 16384), (10**6, MAX_SLOTS)]
)
def test_queue_slots_is_a_clipped_power_of_two_near_a_quarter_of_the_queue(rows, lanes):
    assert queue_slots(rows) == lanes


def test_a_chunk_that_runs_to_the_horizon_takes_every_row_as_a_lane():
    ws = jaxnav.sample_workspaces(jax.random.key(3), 5000, jaxnav.WorkspaceConfig())
    start, target = np.asarray(ws.start), np.asarray(ws.target)
    short = jaxnav.SimConfig(steps=200, save_every=0)  # 20 s, below every t* (d0 >= 10, v0 = 3: t* >= 30 s)
    assert chunk_slots(start, target, short, 5000) == 5000
    assert chunk_slots(start, target, short, 20_000) == MAX_SLOTS
    long = short.replace(steps=jaxnav.horizon_steps(ws, short, 2.0))
    assert chunk_slots(start, target, long, 5000) == queue_slots(5000)
    per_episode = short.replace(v0=jax.numpy.full((5000,), 3.0))  # no single horizon: the queue's rule
    assert chunk_slots(start, target, per_episode, 5000) == queue_slots(5000)


def test_no_episode_reaches_its_target_before_the_obstacle_free_time():
    """`chunk_slots` relies on `t*` bounding the arrival time from below."""
    ws = _ws(64, seed=5)
    cfg = jaxnav.SimConfig(steps=3000, save_every=0)
    for ctl in (jaxnav.TeacherController(), jaxnav.APFController()):
        out = evaluate_arrays(ws, ctl, cfg)
        reached = out["status"] == jaxnav.Status.REACHED
        assert reached.sum() > 32
        assert np.all(out["time"][reached] >= out["t_star"][reached] * (1 - 1e-4))


@pytest.mark.slow  # the arm's second driver; the point robot's queue is checked above
def test_queue_equals_chunks_for_the_arm():
    arm = jaxnav.RPArm(r1=5.0, r_max=30.0, base=(0.0, 0.0))
    ws = jaxnav.sample_workspaces(jax.random.key(4), 24, jaxnav.WorkspaceConfig(n_obstacles=(2, 5)), robot=arm)
    cfg = jaxnav.SimConfig(steps=1500, save_every=0)
    plain = evaluate_arrays(ws, jaxnav.TeacherController(), cfg, robot=arm, chunk_size=8, length_aware=False)
    queued = evaluate_arrays(ws, jaxnav.TeacherController(), cfg, robot=arm, chunk_size=10)
    _same(queued, plain)


def test_slots_refused_where_they_do_not_apply():
    ws = _ws(4)
    cfg = jaxnav.SimConfig(steps=64, save_every=0)
    with pytest.raises(jaxnav.JaxnavError, match="slots"):
        simulate(tuple(ws), jaxnav.TeacherController(), cfg, trajectory=True, slots=2)


def test_evaluate_summary_is_unchanged_by_the_chunking():
    ws = _ws(30, seed=5)
    cfg = jaxnav.SimConfig(steps=1500, save_every=0)
    a = jaxnav.evaluate(ws, jaxnav.TeacherController(), cfg, chunk_size=7)
    b = jaxnav.evaluate(ws, jaxnav.TeacherController(), cfg, chunk_size=30)
    assert a.to_dict() == b.to_dict()


def test_queue_work_counts_steps_to_t_star_and_a_sample_stands_for_the_queue():
    cfg = jaxnav.SimConfig(dt=0.1, steps=2000, v0=2.0, target_radius=0.5)
    rng = np.random.default_rng(0)
    d0 = -np.sort(-rng.uniform(1.0, 30.0, 100_000))  # queue order, longest first
    t_star = d0 * (d0 - 0.5) / (2.0 * 0.5)
    steps = np.minimum(t_star, 200.0) / 0.1 + 32  # the horizon caps the long ones
    exact = queue_work(d0, cfg)
    assert exact(0, 10) == pytest.approx(steps[:10].sum(), rel=1e-12)
    assert exact(5_000, 90_000) == pytest.approx(steps[5_000:90_000].sum(), rel=1e-12)
    # Every 50th episode, sorted, estimates the chunks of the whole queue to within 1 %.
    sampled = queue_work(-np.sort(-d0[::50]), cfg, n=d0.size)
    for lo, hi in ((0, 16_384), (40_000, 56_384), (83_616, 100_000)):
        assert sampled(lo, hi) == pytest.approx(steps[lo:hi].sum(), rel=0.01)
    assert exact(0, 16_384) > 3 * exact(83_616, 100_000)  # why counting episodes misleads
    assert queue_work(d0, cfg.replace(v0=jax.numpy.full(3, 2.0))) is None  # per-episode parameters


def test_progress_scales_the_time_so_far_by_the_work_left(monkeypatch):
    now = [0.0]
    monkeypatch.setattr("jaxnav.runs._evaluate.time.perf_counter", lambda: now[0])
    out = io.StringIO()
    p = Progress(stream=out)
    p.set_work(lambda lo, hi: float(sum(range(100 - hi, 100 - lo))))  # position j costs 100 - j - 1
    now[0] = 10.0
    p(50, 100)  # 10 s for work 3725; 1225 left
    p.skipped(25)
    now[0] = 30.0
    p(75, 100)  # a loaded chunk: no work computed; 300 left
    lines = out.getvalue().splitlines()
    assert lines[0].endswith(f"~{10 * 1225 / 3725:.0f} s left")
    assert lines[1].endswith(f"~{30 * 300 / 3725:.0f} s left")
    counted = Progress(stream=io.StringIO())  # without an estimate: the episodes left at the rate so far
    now[0] = 40.0
    counted(50, 100)
    assert counted.stream.getvalue().strip().endswith("~10 s left")


@pytest.mark.slow  # two more compilations of the queue, with the horizon static
@pytest.mark.parametrize("steps", [1024, 1500], ids=["whole-blocks", "ragged-horizon"])
def test_a_traced_horizon_gives_the_bits_of_a_static_one(steps):
    ws = _ws(64, seed=3)
    cfg = jaxnav.SimConfig(steps=steps, save_every=0)
    host = tuple(jnp.asarray(a) for a in ws)
    kernel, robot, ctl = evaluation_kernel(DEFAULT_OPTIONS), jaxnav.PointMass(), jaxnav.TeacherController()
    static = kernel(host, ctl, cfg, robot, None, slots=16, options=DEFAULT_OPTIONS)
    kcfg, horizon = queue_horizon(cfg)
    traced = kernel(host, ctl, kcfg, robot, horizon, slots=16, options=DEFAULT_OPTIONS)
    for k in static:
        np.testing.assert_array_equal(np.asarray(traced[k]), np.asarray(static[k]), err_msg=k)
    assert (np.asarray(static["status"]) == jaxnav.Status.TIMEOUT).any()
