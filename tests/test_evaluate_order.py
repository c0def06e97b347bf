"""`evaluate_arrays` runs episodes sorted by start-target distance: same bits, given order back."""

import jax
import numpy as np
import pytest

import jaxnav
from jaxnav.evaluate import EPISODE_FIELDS, evaluate_arrays, run_order


def _ws(n=40, seed=3):
    return jaxnav.sample_workspaces(jax.random.key(seed), n, jaxnav.WorkspaceConfig(n_obstacles=(2, 6)))


def test_run_order_sorts_by_start_target_distance():
    start = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 1.0], [5.0, 5.0]])
    target = np.array([[3.0, 4.0], [1.0, 0.0], [1.0, 3.0], [5.0, 5.5]])  # d0 = 5, 1, 2, 0.5
    assert run_order(start, target).tolist() == [3, 1, 2, 0]
    # Stable: equal distances keep the given order.
    assert run_order(np.zeros((3, 2)), np.ones((3, 2))).tolist() == [0, 1, 2]


@pytest.mark.parametrize("controller", [jaxnav.TeacherController(), jaxnav.APFController()], ids=["teacher", "apf"])
def test_length_aware_is_bit_identical_in_the_given_order(controller):
    ws = _ws()
    cfg = jaxnav.SimConfig(steps=1500, save_every=0)
    # Chunks of 8 over 40 episodes: the sorted run cuts other chunks than the given one.
    plain = evaluate_arrays(ws, controller, cfg, chunk_size=8, length_aware=False)
    aware = evaluate_arrays(ws, controller, cfg, chunk_size=8)
    for k in EPISODE_FIELDS:
        np.testing.assert_array_equal(aware[k], plain[k], err_msg=k)
    # The episodes' own d0 comes back in the given order, so nothing was left permuted.
    d0 = np.hypot(*(np.asarray(ws.target) - np.asarray(ws.start)).T)
    np.testing.assert_allclose(aware["d0"], d0, rtol=1e-6)
    assert not np.all(np.diff(aware["d0"]) >= 0)  # the given order is not the sorted one


def test_length_aware_is_bit_identical_for_the_arm():
    arm = jaxnav.RPArm(r1=5.0, r_max=30.0, base=(0.0, 0.0))
    ws = jaxnav.sample_workspaces(jax.random.key(4), 24, jaxnav.WorkspaceConfig(n_obstacles=(2, 5)), arm=arm)
    cfg = jaxnav.SimConfig(steps=1500, save_every=0)
    plain = evaluate_arrays(ws, jaxnav.TeacherController(), cfg, robot=arm, chunk_size=8, length_aware=False)
    aware = evaluate_arrays(ws, jaxnav.TeacherController(), cfg, robot=arm, chunk_size=8)
    for k in EPISODE_FIELDS:
        np.testing.assert_array_equal(aware[k], plain[k], err_msg=k)


def test_evaluate_summary_is_unchanged_by_the_order():
    ws = _ws(30, seed=5)
    cfg = jaxnav.SimConfig(steps=1500, save_every=0)
    a = jaxnav.evaluate(ws, jaxnav.TeacherController(), cfg, chunk_size=7)
    b = jaxnav.evaluate(ws, jaxnav.TeacherController(), cfg, chunk_size=30)
    assert a.to_dict() == b.to_dict()
