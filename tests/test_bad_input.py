"""Bad input: a JaxnavError naming the field and, for batches,
the first offending index, raised on the host before anything is traced."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

import jaxnav

B = 5


def good():
    """Five valid workspaces with one obstacle each, as host arrays."""
    start = np.array([[2.0, 2.0], [3.0, 20.0], [25.0, 3.0], [10.0, 10.0], [28.0, 22.0]])
    target = np.array([[20.0, 20.0], [25.0, 5.0], [5.0, 20.0], [20.0, 15.0], [5.0, 5.0]])
    centers = np.array([[[12.0, 8.0]], [[14.0, 12.0]], [[15.0, 15.0]], [[25.0, 5.0]], [[15.0, 20.0]]])
    radii = np.full((B, 1), 1.5)
    return dict(start=start, target=target, centers=centers, radii=radii)


def make(**changes):
    args = good()
    args.update(changes)
    kwargs = {k: args.pop(k) for k in ("mask", "size", "robot_radius", "target_radius") if k in args}
    return jaxnav.make_workspaces(args["start"], args["target"], args["centers"], args["radii"], **kwargs)


def with_value(name, index, value):
    arr = good()[name].copy()
    arr[index] = value
    return {name: arr}


CFG = jaxnav.SimConfig(dt=0.05, steps=100, save_every=10, robot_radius=0.25, target_radius=1.0)
CTL = jaxnav.StraightController()


def test_good_input_is_accepted():
    ws = make(robot_radius=0.25, target_radius=1.0)
    assert ws.batch_size == B


# ---------------------------------------------------------------- non-finite numbers


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize(
    "name, index, pattern",
    [
        ("start", (3, 0), r"start: non-finite .*first at batch index 3"),
        ("target", (1, 1), r"target: non-finite .*first at batch index 1"),
        ("centers", (2, 0, 1), r"centers: non-finite .*first at batch index 2"),
        ("radii", (4, 0), r"radii: non-finite .*first at batch index 4"),
    ],
)
def test_non_finite_numbers(name, index, pattern, value):
    with pytest.raises(jaxnav.JaxnavError, match=pattern):
        make(**with_value(name, index, value))


def test_non_finite_first_of_several_is_reported():
    start = good()["start"].copy()
    start[[1, 3], 0] = np.nan
    with pytest.raises(jaxnav.JaxnavError, match=r"start: non-finite .*first at batch index 1, 2 in all"):
        make(start=start)


def test_non_finite_size():
    size = np.full((B, 2), [30.0, 25.0])
    size[2, 1] = np.nan
    with pytest.raises(jaxnav.JaxnavError, match=r"size: non-finite .*first at batch index 2"):
        make(size=size)


@pytest.mark.parametrize("field", ["dt", "v0", "d_max", "robot_radius", "target_radius"])
def test_non_finite_config(field):
    ws = make()
    with pytest.raises(jaxnav.JaxnavError, match=rf"{field}: non-finite"):
        jaxnav.rollout(ws, CTL, CFG.replace(**{field: float("nan")}))
    with pytest.raises(jaxnav.JaxnavError, match=rf"{field}: non-finite"):
        jaxnav.evaluate(ws, CTL, CFG.replace(**{field: float("inf")}))


# ---------------------------------------------------------------- non-positive values


@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_radii(value):
    with pytest.raises(jaxnav.JaxnavError, match=r"radii: .*positive.*first at batch index 3"):
        make(**with_value("radii", (3, 0), value))


@pytest.mark.parametrize("size", [(0.0, 25.0), (30.0, -1.0)])
def test_non_positive_size(size):
    with pytest.raises(jaxnav.JaxnavError, match=r"size: .*positive"):
        make(size=size)


def test_non_positive_size_in_a_batch():
    size = np.full((B, 2), [30.0, 25.0])
    size[4, 0] = 0.0
    with pytest.raises(jaxnav.JaxnavError, match=r"size: .*positive.*first at batch index 4"):
        make(size=size)


@pytest.mark.parametrize("dt", [0.0, -0.1])
def test_non_positive_dt(dt):
    with pytest.raises(jaxnav.JaxnavError, match=r"dt: must be positive"):
        jaxnav.rollout(make(), CTL, CFG.replace(dt=dt))
    with pytest.raises(jaxnav.JaxnavError, match=r"dt: must be positive"):
        jaxnav.evaluate(make(), CTL, CFG.replace(dt=dt))


@pytest.mark.parametrize("field", ["v0", "target_radius"])
def test_non_positive_speed_and_target_radius(field):
    with pytest.raises(jaxnav.JaxnavError, match=rf"{field}: must be positive"):
        jaxnav.rollout(make(), CTL, CFG.replace(**{field: 0.0}))


@pytest.mark.parametrize("field", ["d_max", "robot_radius"])
def test_negative_d_max_and_robot_radius(field):
    with pytest.raises(jaxnav.JaxnavError, match=rf"{field}: must be >= 0"):
        jaxnav.rollout(make(), CTL, CFG.replace(**{field: -0.5}))


@pytest.mark.parametrize("steps", [0, -3])
def test_zero_steps(steps):
    with pytest.raises(jaxnav.JaxnavError, match=r"steps: need an integer >= 1"):
        jaxnav.rollout(make(), CTL, CFG.replace(steps=steps, save_every=0))
    with pytest.raises(jaxnav.JaxnavError, match=r"steps: need an integer >= 1"):
        jaxnav.evaluate(make(), CTL, CFG.replace(steps=steps, save_every=0))


def test_save_every_must_divide_steps():
    with pytest.raises(jaxnav.JaxnavError, match=r"save_every: 7 does not divide steps=100"):
        jaxnav.rollout(make(), CTL, CFG.replace(save_every=7))
    with pytest.raises(jaxnav.JaxnavError, match=r"save_every: need an integer >= 0"):
        jaxnav.rollout(make(), CTL, CFG.replace(save_every=-10))


# ---------------------------------------------------------------- geometry


@pytest.mark.parametrize(
    "name, index, value, pattern",
    [
        ("start", (2, 0), -0.5, r"start: outside the workspace .*first at batch index 2"),
        ("start", (4, 1), 25.5, r"start: outside the workspace .*first at batch index 4"),
        ("target", (1, 0), 30.01, r"target: outside the workspace .*first at batch index 1"),
        ("target", (3, 1), -2.0, r"target: outside the workspace .*first at batch index 3"),
    ],
)
def test_start_or_target_outside_the_workspace(name, index, value, pattern):
    with pytest.raises(jaxnav.JaxnavError, match=pattern):
        make(**with_value(name, index, value))


def test_robot_disk_must_fit_in_the_workspace():
    start = good()["start"].copy()
    start[1] = [0.1, 12.0]  # inside WS, but the robot disk of radius 0.25 sticks out
    make(start=start)  # fine for a point robot
    with pytest.raises(jaxnav.JaxnavError, match=r"start: the robot disk .*first at batch index 1"):
        make(start=start, robot_radius=0.25)
    ws = make(start=start)
    with pytest.raises(jaxnav.JaxnavError, match=r"start: the robot disk .*first at batch index 1"):
        jaxnav.rollout(ws, CTL, CFG)


@pytest.mark.parametrize("name", ["start", "target"])
def test_start_or_target_inside_an_obstacle(name):
    arr = good()[name].copy()
    arr[3] = good()["centers"][3, 0] + [1.0, 0.0]  # inside the disk of radius 1.5
    with pytest.raises(jaxnav.JaxnavError, match=rf"{name}: inside an obstacle .*first at batch index 3"):
        make(**{name: arr})


@pytest.mark.parametrize("name", ["start", "target"])
def test_start_or_target_inside_an_inflated_obstacle(name):
    """1.6 from the centre of a 1.5 disk: clear of the disk, not of the disk inflated by rt = 0.25."""
    arr = good()[name].copy()
    arr[2] = good()["centers"][2, 0] + [0.0, 1.6]
    ws = make(**{name: arr})  # a point robot fits
    with pytest.raises(jaxnav.JaxnavError, match=rf"{name}: inside an obstacle inflated .*0.25.*batch index 2"):
        make(**{name: arr}, robot_radius=0.25)
    with pytest.raises(jaxnav.JaxnavError, match=rf"{name}: inside an obstacle inflated .*0.25.*batch index 2"):
        jaxnav.rollout(ws, CTL, CFG)
    with pytest.raises(jaxnav.JaxnavError, match=rf"{name}: inside an obstacle inflated .*batch index 2"):
        jaxnav.evaluate(ws, CTL, CFG)


def test_start_already_inside_the_target():
    target = good()["target"].copy()
    target[4] = good()["start"][4] + [0.6, 0.0]
    ws = make(target=target)  # target radius 0 by default: fine
    with pytest.raises(jaxnav.JaxnavError, match=r"start: already inside the target .*first at batch index 4"):
        make(target=target, target_radius=1.0)
    with pytest.raises(jaxnav.JaxnavError, match=r"start: already inside the target .*first at batch index 4"):
        jaxnav.rollout(ws, CTL, CFG)
    with pytest.raises(jaxnav.JaxnavError, match=r"start: already inside the target"):
        jaxnav.evaluate(ws, CTL, CFG)
    same = good()["target"].copy()
    same[0] = good()["start"][0]
    with pytest.raises(jaxnav.JaxnavError, match=r"start: already inside the target .*first at batch index 0"):
        make(target=same)


@pytest.mark.parametrize("field", ["robot_radius", "target_radius"])
def test_make_workspaces_rejects_bad_radii_arguments(field):
    with pytest.raises(jaxnav.JaxnavError, match=rf"{field}: must be finite and >= 0"):
        make(**{field: -1.0})
    with pytest.raises(jaxnav.JaxnavError, match=rf"{field}: must be finite and >= 0"):
        make(**{field: float("nan")})


# ---------------------------------------------------------------- shapes


@pytest.mark.parametrize(
    "changes, pattern",
    [
        (dict(start=np.zeros((B, 3))), r"start: expected shape \[B, 2\]"),
        (dict(target=np.ones((B + 1, 2))), r"target: expected shape \[5, 2\]"),
        (dict(centers=np.ones((B, 1, 3))), r"centers: expected shape \[5, K, 2\]"),
        (dict(centers=np.ones((B - 1, 1, 2))), r"centers: expected shape \[5, K, 2\]"),
        (dict(radii=np.ones((B, 2))), r"radii: expected shape \[5, 1\]"),
        (dict(mask=np.ones((B, 2), bool)), r"mask: expected shape \[5, 1\]"),
        (dict(mask=np.full((B, 1), 2)), r"mask: must be boolean"),
        (dict(size=(30.0, 25.0, 1.0)), r"size: expected \(W, H\) or shape \[5, 2\]"),
        (dict(start=np.zeros((0, 2)), target=np.zeros((0, 2))), r"start: the batch is empty"),
        (dict(start=[["a", "b"]] * B), r"start: cannot convert"),
    ],
)
def test_shapes_that_do_not_agree(changes, pattern):
    with pytest.raises(jaxnav.JaxnavError, match=pattern):
        make(**changes)


def test_rollout_rejects_a_hand_assembled_workspace_with_bad_shapes():
    ws = make()
    bad = ws._replace(target=ws.target[:3])
    with pytest.raises(jaxnav.JaxnavError, match=r"target: expected shape \[5, 2\], got \[3, 2\]"):
        jaxnav.rollout(bad, CTL, CFG)
    bad = ws._replace(mask=ws.mask[:, :0])
    with pytest.raises(jaxnav.JaxnavError, match=r"mask: expected shape \[5, 1\]"):
        jaxnav.evaluate(bad, CTL, CFG)


def test_rollout_rejects_wrong_argument_types():
    with pytest.raises(jaxnav.JaxnavError, match=r"ws: expected a jaxnav.Workspace"):
        jaxnav.rollout(tuple(make()), CTL, CFG)
    with pytest.raises(jaxnav.JaxnavError, match=r"cfg: expected a jaxnav.SimConfig"):
        jaxnav.rollout(make(), CTL, dataclasses.asdict(CFG))


def test_evaluate_rejects_bad_chunk_size():
    with pytest.raises(jaxnav.JaxnavError, match=r"chunk_size: need >= 1"):
        jaxnav.evaluate(make(), CTL, CFG, chunk_size=0)


# ---------------------------------------------------------------- sampling requests


@pytest.mark.parametrize(
    "changes, pattern",
    [
        (dict(n_obstacles=(200, 200), radius_range=(5.0, 5.0)), r"n_obstacles: 200 non-overlapping disks"),
        (dict(n_obstacles=(3, 2)), r"n_obstacles: need integers 0 <= min <= max"),
        (dict(n_obstacles=(-1, 2)), r"n_obstacles"),
        (dict(radius_range=(0.0, 1.0)), r"radius_range: need 0 < min <= max"),
        (dict(radius_range=(2.0, 1.0)), r"radius_range"),
        (dict(size=(0.0, 25.0)), r"size: width and height must be positive"),
        (dict(radius_range=(1.0, float("nan"))), r"every number must be finite"),
        (dict(clearance=-1.0), r"clearance: must be >= 0"),
        (dict(margin=13.0), r"margin 13: leaves no room"),
        (dict(min_start_target=50.0), r"min_start_target 50: no two points"),
        (dict(candidates=0), r"candidates and max_rounds must be >= 1"),
    ],
)
def test_infeasible_or_malformed_sampling_request(changes, pattern):
    c = dataclasses.replace(jaxnav.WorkspaceConfig(), **changes)
    with pytest.raises(jaxnav.JaxnavError, match=pattern):
        jaxnav.sample_workspaces(jax.random.key(0), 4, c)


def test_sampling_needs_at_least_one_workspace():
    with pytest.raises(jaxnav.JaxnavError, match=r"n: need at least one workspace"):
        jaxnav.sample_workspaces(jax.random.key(0), 0, jaxnav.WorkspaceConfig())


def test_request_that_passes_the_checks_but_cannot_be_drawn_says_so():
    """One huge disk whose clearance leaves no room for a start: redrawn max_rounds times, then an error."""
    c = jaxnav.WorkspaceConfig(
        n_obstacles=(1, 1), radius_range=(11.0, 11.0), clearance=12.0, candidates=4, max_rounds=2
    )
    with pytest.raises(jaxnav.JaxnavError, match=r"4 workspaces could not be drawn after 2 rounds.*too dense"):
        jaxnav.sample_workspaces(jax.random.key(0), 4, c)


# ---------------------------------------------------------------- the RP arm


def arm_ws(start, target):
    start = np.asarray(start, float)
    target = np.asarray(target, float)
    b = start.shape[0]
    return jaxnav.make_workspaces(start, target, np.zeros((b, 0, 2)), np.zeros((b, 0)))


ARM_WS = dict(start=[[8.0, 4.0], [6.0, 6.0], [10.0, 10.0]], target=[[3.0, 12.0], [12.0, 3.0], [8.0, 14.0]])


@pytest.mark.parametrize("field, value", [("r1", -1.0), ("r1", 0.0), ("r_max", 0.0), ("r1", float("nan"))])
def test_arm_with_bad_lengths(field, value):
    ws = arm_ws(**ARM_WS)
    arm = dataclasses.replace(jaxnav.RPArm(r1=5.0, r_max=15.0), **{field: value})
    with pytest.raises(jaxnav.JaxnavError, match=rf"{field}: .*finite and positive"):
        jaxnav.rollout(ws, CTL, CFG, robot=arm)
    with pytest.raises(jaxnav.JaxnavError, match=rf"{field}: .*finite and positive"):
        jaxnav.evaluate(ws, CTL, CFG, robot=arm)


def test_arm_target_out_of_reach():
    target = np.array(ARM_WS["target"])
    target[2] = [25.0, 20.0]  # |target| = 32 > r1 + r_max = 20
    ws = arm_ws(ARM_WS["start"], target)
    with pytest.raises(jaxnav.JaxnavError, match=r"target: out of the arm's reach.*first at batch index 2"):
        jaxnav.rollout(ws, CTL, CFG, robot=jaxnav.RPArm(r1=5.0, r_max=15.0))
    inside = np.array(ARM_WS["target"])
    inside[1] = [2.0, 2.0]  # |target| < r1: inside the singularity disk, also unreachable
    ws = arm_ws(ARM_WS["start"], inside)
    with pytest.raises(jaxnav.JaxnavError, match=r"target: out of the arm's reach.*first at batch index 1"):
        jaxnav.rollout(ws, CTL, CFG, robot=jaxnav.RPArm(r1=5.0, r_max=15.0))


def test_arm_start_inside_the_singularity_disk():
    start = np.array(ARM_WS["start"])
    start[1] = [3.0, 3.5]  # |start| = 4.6 < r1 = 5
    ws = arm_ws(start, ARM_WS["target"])
    with pytest.raises(jaxnav.JaxnavError, match=r"start: inside the arm's singularity disk.*first at batch index 1"):
        jaxnav.rollout(ws, CTL, CFG, robot=jaxnav.RPArm(r1=5.0, r_max=15.0))
    start[1] = [3.6, 3.5]  # |start| = 5.02: clear of r1, not of r1 + rt = 5.25
    ws = arm_ws(start, ARM_WS["target"])
    with pytest.raises(jaxnav.JaxnavError, match=r"start: inside the arm's singularity disk.*first at batch index 1"):
        jaxnav.evaluate(ws, CTL, CFG, robot=jaxnav.RPArm(r1=5.0, r_max=15.0))


def test_arm_start_out_of_reach():
    start = np.array(ARM_WS["start"])
    start[0] = [20.0, 20.0]
    ws = arm_ws(start, ARM_WS["target"])
    with pytest.raises(jaxnav.JaxnavError, match=r"start: out of the arm's reach.*first at batch index 0"):
        jaxnav.rollout(ws, CTL, CFG, robot=jaxnav.RPArm(r1=5.0, r_max=15.0))


def test_arm_base_must_be_a_finite_point():
    ws = arm_ws(**ARM_WS)
    with pytest.raises(jaxnav.JaxnavError, match=r"base: need a finite \(x, y\)"):
        jaxnav.rollout(ws, CTL, CFG, robot=jaxnav.RPArm(r1=5.0, r_max=15.0, base=(0.0, float("nan"))))


def test_errors_are_value_errors():
    """JaxnavError is the one exception type, and a ValueError for callers that catch those."""
    assert issubclass(jaxnav.JaxnavError, ValueError)


# ---------------------------------------------------------------- fixed library bugs


def test_horizon_steps_rejects_a_zero_multiple():
    with pytest.raises(jaxnav.JaxnavError, match=r"multiple"):
        jaxnav.horizon_steps(make(), CFG, multiple=0)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_float16_workspaces_are_rejected_or_simulated():
    try:
        ws = jaxnav.make_workspaces([5.0, 5.0], [15.0, 5.0], np.zeros((0, 2)), np.zeros((0,)), dtype=np.float16)
    except jaxnav.JaxnavError as e:
        assert "float16" in str(e)
        return  # rejecting an unsupported dtype is a fine answer
    out = jaxnav.rollout(ws, CTL, jaxnav.SimConfig(dt=0.1, steps=200, save_every=0))
    assert int(out.status[0]) != jaxnav.Status.NUMERICAL
