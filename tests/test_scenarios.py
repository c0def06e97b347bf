"""Hand-built scenarios with known outcomes, and the literal Rule 3 against the corrected one.

All scenarios share one batch ([8, 4]) so each controller type compiles once.
"""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

import jaxnav
from jaxnav.sim._metrics import LYAPUNOV_TOL

S = jaxnav.Status

# (start, target, [(centre, radius), ...]); the robot radius is 0.25, the target radius 1.
SCENARIOS = [
    ((5.0, 12.5), (17.0, 12.5), [((11.0, 12.5), 2.0)]),  # 0: obstacle centred on the line
    ((5.0, 12.5), (17.0, 12.5), [((11.0, 13.0), 2.0)]),  # 1: on the line, a little above
    ((5.0, 1.0), (17.0, 1.0), [((11.0, 2.0), 1.5)]),  # 2: above the line next to the lower wall
    ((17.0, 12.5), (5.0, 12.5), [((11.0, 13.0), 2.0)]),  # 3: heading -x (theta = pi), obstacle above
    ((5.0, 12.5), (17.0, 12.5), [((11.0, 11.8), 2.0), ((11.0, 16.5), 1.5)]),  # 4: two obstacles
    ((5.0, 20.0), (20.0, 20.0), []),  # 5: free; a masked disk sits on the line
    ((5.0, 5.0), (20.0, 5.0), [((12.0, 9.0), 1.5)]),  # 6: an obstacle beside the path, never closer than d_max
    ((17.0, 12.6), (5.0, 12.5), [((11.0, 12.0), 2.0)]),  # 7: heading -x, obstacle below
]
BLOCKED = [0, 1, 2, 3, 4, 7]  # the straight line runs into an obstacle
AVOIDED = [0, 1, 3, 4, 7]  # ... and the teacher gets round it (2 ends at the wall)
MASKED = [(5, (12.5, 20.0), 2.0)]


@pytest.fixture(scope="module")
def scen_ws(build):
    return build(SCENARIOS, masked=MASKED)


@pytest.fixture(scope="module")
def teacher(scen_ws, cfg):
    return jaxnav.rollout(scen_ws, jaxnav.TeacherController(), cfg)


def _status(out):
    return np.asarray(out.status)


def test_scenarios_are_what_they_claim(scen_ws, cfg):
    """The straight line from start to target meets an (inflated) obstacle exactly in BLOCKED."""
    start, target = np.asarray(scen_ws.start, float), np.asarray(scen_ws.target, float)
    centers, radii, mask = np.asarray(scen_ws.centers, float), np.asarray(scen_ws.radii), np.asarray(scen_ws.mask)
    s = np.linspace(0.0, 1.0, 2001)
    line = start[:, None] + s[None, :, None] * (target - start)[:, None]  # [B, P, 2]
    clear = np.linalg.norm(line[:, :, None] - centers[:, None], axis=-1) - radii[:, None] - cfg.robot_radius
    blocked = np.any((clear < 0) & mask[:, None], axis=(1, 2))
    np.testing.assert_array_equal(np.flatnonzero(blocked), BLOCKED)
    assert not mask[5].any()


def test_teacher_avoids_obstacles_on_the_line(teacher):
    status = _status(teacher)
    np.testing.assert_array_equal(status[AVOIDED], S.REACHED)
    assert np.all(np.asarray(teacher.min_clearance)[BLOCKED] > 0)
    assert np.all(np.asarray(teacher.max_abs_eps)[BLOCKED] > 0.1)  # it turned
    detour = np.asarray(teacher.path_length)[AVOIDED] / (np.asarray(teacher.d0)[AVOIDED] - 1.0)
    assert np.all(detour > 1.0 + 1e-3)


def test_unblocked_episodes_go_straight(teacher):
    for i in (5, 6):
        assert _status(teacher)[i] == S.REACHED
        assert float(teacher.max_abs_eps[i]) == 0.0  # the masked disk and the far obstacle are ignored
        ratio = float(teacher.path_length[i]) / (float(teacher.d0[i]) - 1.0)
        assert ratio == pytest.approx(1.0, abs=1e-5)


def test_without_turning_the_robot_collides(scen_ws, cfg, teacher):
    out = jaxnav.rollout(scen_ws, jaxnav.TeacherController(eps_max=0.0), cfg)
    status = _status(out)
    np.testing.assert_array_equal(status[BLOCKED], S.COLLIDED)
    assert np.all(np.asarray(out.min_clearance)[BLOCKED] < 0)
    # The collision happens within a step of first touching the inflated disk.
    assert np.all(np.asarray(out.min_clearance)[BLOCKED] > -float(cfg.v0) * float(cfg.dt))
    np.testing.assert_array_equal(status[[5, 6]], S.REACHED)
    # ... while the teacher, with the same compilation, does not collide anywhere.
    assert not np.any(_status(teacher) == S.COLLIDED)


def test_turn_near_the_wall_leaves_the_workspace(teacher, cfg):
    """Scenario 2: the obstacle is above the line, so the teacher turns right, into the lower wall."""
    assert _status(teacher)[2] == S.OUT_OF_BOUNDS
    last = np.asarray(teacher.positions[2, -1])
    assert last[1] - float(cfg.robot_radius) < 0.0  # the robot disk crossed y = 0
    assert float(teacher.min_clearance[2]) > 0  # it left the workspace, it did not hit the disk
    assert float(teacher.time[2]) < 5.0


def test_literal_rule3_turns_into_the_obstacle(scen_ws, cfg, teacher):
    """Scenarios 3 and 7 (theta = pi): the paper's Rule 3 as printed collides, the corrected rule reaches."""
    literal = jaxnav.rollout(scen_ws, jaxnav.TeacherController(literal_rule3=True), cfg)
    np.testing.assert_array_equal(_status(literal)[[3, 7]], S.COLLIDED)
    np.testing.assert_array_equal(_status(teacher)[[3, 7]], S.REACHED)
    # Without an obstacle in range the two rules agree.
    np.testing.assert_array_equal(np.asarray(literal.positions[5]), np.asarray(teacher.positions[5]))


def test_lyapunov_never_rises_while_eps_is_at_most_half_pi(scen_ws, cfg, teacher):
    """L = v^2/2 is non-increasing exactly while |eps| <= pi/2."""
    assert np.all(np.asarray(teacher.max_abs_eps) <= math.pi / 2 + 1e-6)
    assert np.all(np.asarray(teacher.max_lyapunov_rise) <= LYAPUNOV_TOL)
    # Turning by more than pi/2 can walk away from the target: L rises (same compilation).
    # (Not in every episode: the RK4 stages of a robot chattering at R = d_max average
    # the backward turn with forward motion.)
    # The constructor refuses eps_max > pi/2; a tree map sets it without the check.
    beyond = jax.tree.map(lambda _: 3.0, jaxnav.TeacherController())
    wide = jaxnav.rollout(scen_ws, beyond, cfg)
    assert np.all(np.asarray(wide.max_abs_eps)[BLOCKED] > math.pi / 2)
    rise = np.asarray(wide.max_lyapunov_rise)
    assert np.any(rise > 1e-3), rise
    assert np.all(rise[[5, 6]] <= LYAPUNOV_TOL)  # no turn, no rise


def test_apf_avoids_obstacles_on_the_line(scen_ws, cfg):
    out = jaxnav.rollout(scen_ws, jaxnav.APFController(), cfg)
    status = _status(out)
    np.testing.assert_array_equal(status[[0, 1, 3]], S.REACHED)
    assert np.all(np.asarray(out.min_clearance)[[0, 1, 3]] > 0)
    assert status[2] == S.OUT_OF_BOUNDS  # it too is pushed into the lower wall
    assert not np.any(status == S.COLLIDED)


# ---------------------------------------------------------------- statistics

STAT_CONFIG = jaxnav.WorkspaceConfig(n_obstacles=(8, 8), target_radius=1.0)
STAT_CFG = jaxnav.SimConfig(dt=0.1, steps=1500, v0=3.0, d_max=2.0, robot_radius=0.25, target_radius=1.0, save_every=0)


def _literal_vs_corrected(n, seed):
    ws = jaxnav.sample_workspaces(jax.random.key(seed), n, STAT_CONFIG)
    corrected = jaxnav.evaluate(ws, jaxnav.TeacherController(), STAT_CFG)
    literal = jaxnav.evaluate(ws, jaxnav.TeacherController(literal_rule3=True), STAT_CFG)
    return corrected, literal


@pytest.mark.slow  # 256 episodes of two controllers, a study rather than a unit
def test_literal_rule3_collides_far_more_often():
    """8 random disks in 30 x 25: the literal rule collides much more often."""
    corrected, literal = _literal_vs_corrected(256, 11)
    assert literal.collision_rate >= 0.08
    assert literal.collision_rate >= 4 * corrected.collision_rate
    # The 95 % Wilson intervals do not even overlap.
    assert corrected.collision_ci95[1] < literal.collision_ci95[0]


@pytest.mark.slow
def test_literal_rule3_collision_rates_large_sample():
    steps = 6000  # long enough for most episodes to end
    ws = jaxnav.sample_workspaces(jax.random.key(12), 4096, STAT_CONFIG)
    cfg = STAT_CFG.replace(steps=steps)
    corrected = jaxnav.evaluate(ws, jaxnav.TeacherController(), cfg)
    literal = jaxnav.evaluate(ws, jaxnav.TeacherController(literal_rule3=True), cfg)
    rates = (corrected.collision_rate, literal.collision_rate)
    assert corrected.collision_rate < 0.05, rates
    assert literal.collision_rate > 0.10, rates  # 0.14 seen with seed 12
    assert corrected.collision_ci95[1] < literal.collision_ci95[0], rates
