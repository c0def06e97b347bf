"""Bad input: a JaxnavError naming the field and, for batches,
the first offending index, raised on the host before anything is traced."""

from __future__ import annotations

import dataclasses
import glob
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _cli import run

import jaxnav
from jaxnav.learn import _finetune as ft, _nn as nn
from jaxnav.learn._mlp import ENCODINGS, FEATURE_NAMES, MLPController
from jaxnav.learn._nn import Net, init_mlp, make_net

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


@pytest.mark.parametrize("controller", ["teacher", None, 3.0, {"eps_max": 1.0}])
@pytest.mark.parametrize("entry", ["rollout", "evaluate"])
def test_a_controller_that_is_not_one(entry, controller):
    with pytest.raises(jaxnav.JaxnavError, match=r"controller: expected a controller"):
        getattr(jaxnav, entry)(make(), controller, CFG)


def test_evaluate_rejects_bad_chunk_size():
    with pytest.raises(jaxnav.JaxnavError, match=r"chunk_size: need (an integer )?>= 1"):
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
        (dict(candidates=0), r"candidates: need an integer >= 1, got 0"),
    ],
)
def test_infeasible_or_malformed_sampling_request(changes, pattern):
    c = dataclasses.replace(jaxnav.WorkspaceConfig(), **changes)
    with pytest.raises(jaxnav.JaxnavError, match=pattern):
        jaxnav.sample_workspaces(jax.random.key(0), 4, c)


@pytest.mark.parametrize(
    "args, pattern",
    [
        ((jax.random.key(0), jaxnav.WorkspaceConfig(), 4), r"config must be a WorkspaceConfig, got int"),
        ((jax.random.key(0), 4, jaxnav.SimConfig()), r"config must be a WorkspaceConfig, got SimConfig"),
        ((jax.random.key(0), 4, {"n_obstacles": (2, 2)}), r"config must be a WorkspaceConfig, got dict"),
        ((True, 4), r"key: expected jax.random.key\(seed\) or an int seed, got bool"),
        ((0.5, 4), r"key: expected jax.random.key\(seed\) or an int seed, got float"),
        ((-1, 4), r"key: an int seed must lie in \[0, 2\^32\)"),
        ((jax.random.split(jax.random.key(0), 2), 4), r"key: expected jax.random.key"),
    ],
)
def test_sampling_arguments_of_the_wrong_kind(args, pattern):
    with pytest.raises(jaxnav.JaxnavError, match=pattern):
        jaxnav.sample_workspaces(*args)


def test_an_int_seed_draws_what_its_key_draws():
    a = jaxnav.sample_workspaces(7, 3)
    b = jaxnav.sample_workspaces(jax.random.key(7), 3)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_sampling_needs_at_least_one_workspace():
    with pytest.raises(jaxnav.JaxnavError, match=r"n: need an integer >= 1, got 0"):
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


# ---------------------------------------------------------------- dtypes


@pytest.mark.parametrize("dtype", [np.float16, jnp.bfloat16, np.int32, np.complex64, "float8_e4m3fn"])
def test_unsupported_workspace_dtypes_are_refused_with_the_supported_list(dtype):
    name = np.dtype(dtype).name
    with pytest.raises(
        jaxnav.JaxnavError, match=rf"dtype: {name} is not supported, expected one of \['float32', 'float64'\]"
    ):
        jaxnav.make_workspaces([5.0, 5.0], [15.0, 5.0], np.zeros((0, 2)), np.zeros((0,)), dtype=dtype)


def test_a_dtype_that_is_not_one():
    with pytest.raises(jaxnav.JaxnavError, match=r"dtype: 'real' is not a dtype, expected one of \['float32'"):
        jaxnav.make_workspaces([5.0, 5.0], [15.0, 5.0], np.zeros((0, 2)), np.zeros((0,)), dtype="real")


@pytest.mark.parametrize("dtype", [np.float16, jnp.bfloat16])
def test_unsupported_network_dtypes_are_refused(dtype):
    name = np.dtype(dtype).name
    with pytest.raises(jaxnav.JaxnavError, match=rf"dtype: {name} is not supported, expected one of"):
        init_mlp(jax.random.key(0), (3, 4, 1), dtype=dtype)


def test_supported_dtypes_simulate():
    """float32, and float64 under x64, run to a finite end: the list in the messages is true."""
    for dtype in ("float32", "float64"):
        with jax.enable_x64(dtype == "float64"):
            ws = jaxnav.make_workspaces([5.0, 5.0], [15.0, 5.0], [[10.0, 8.0]], [1.0], dtype=dtype)
            out = jaxnav.rollout(ws, jaxnav.TeacherController(), jaxnav.SimConfig(dt=0.1, steps=50, save_every=0))
            assert ws.start.dtype == dtype and out.positions.dtype == dtype
            assert np.all(np.isfinite(np.asarray(out.positions)))


# ---------------------------------------------------------------- networks of an MLPController


def _net(sizes, seed=0):
    return make_net(init_mlp(jax.random.key(seed), sizes))


def _shaped(*shapes, n_in=3, offset=None, scale=None):
    """A `Net` whose layers have the given `(w shape, b shape)` and a scaling for `n_in` inputs."""
    layers = [(jnp.full(w, 0.1), jnp.zeros(b)) for w, b in shapes]
    offset = jnp.zeros(n_in) if offset is None else jnp.asarray(offset)
    scale = jnp.ones(n_in) if scale is None else jnp.asarray(scale)
    return Net(layers=layers, offset=offset, scale=scale)


def _with_value(field, index, value, net=None):
    """`net` (default a 3-8-1 network) with one entry of `layers[i][j]`, `offset` or `scale` set."""
    net = net or _net((3, 8, 1))
    if field in ("offset", "scale"):
        return net._replace(**{field: getattr(net, field).at[index].set(value)})
    i, j = field
    layers = [list(layer) for layer in net.layers]
    layers[i][j] = layers[i][j].at[index].set(value)
    return net._replace(layers=[tuple(layer) for layer in layers])


def _cast(net, dtype):
    return jax.tree.map(lambda a: a.astype(dtype), net)


BAD_NETWORKS = {
    "second layer of 5 rows after 8 hidden units": (
        lambda: dict(ann1=_shaped(((3, 8), (8,)), ((5, 1), (1,)))),
        r"ann1.layers\[1\].w: shape \[5, 1\], but layer 0 has 8 outputs: need \[8, n_out\]",
    ),
    "second layer of 9 rows after 8 hidden units": (
        lambda: dict(ann2=_shaped(((3, 8), (8,)), ((9, 1), (1,)))),
        r"ann2.layers\[1\].w: shape \[9, 1\], but layer 0 has 8 outputs",
    ),
    "third layer that does not chain": (
        lambda: dict(ann1=_shaped(((3, 8), (8,)), ((8, 6), (6,)), ((5, 1), (1,)))),
        r"ann1.layers\[2\].w: shape \[5, 1\], but layer 1 has 6 outputs",
    ),
    "4-input ANN1 with the 3-feature paper encoding": (
        lambda: dict(ann1=_net((4, 8, 1))),
        r"ann1: 4 inputs, need 3 \(encoding 'paper' has 3 features",
    ),
    "4-input ANN2 with the relative encoding": (
        lambda: dict(ann2=_net((4, 8, 1)), encoding="relative"),
        r"ann2: 4 inputs, need 3 \(encoding 'relative'",
    ),
    "3-input networks with the 4-feature aware encoding": (
        lambda: dict(encoding="aware"),
        r"ann1: 3 inputs, need 4 \(encoding 'aware' has 4 features",
    ),
    "ANN2 with two outputs": (lambda: dict(ann2=_net((3, 8, 2))), r"ann2: 2 outputs, need 1; sizes \[3, 8, 2\]"),
    "ANN1 with three outputs": (lambda: dict(ann1=_net((3, 8, 3))), r"ann1: 3 outputs, need 1"),
    "bias shorter than the layer": (
        lambda: dict(ann1=_shaped(((3, 8), (7,)), ((8, 1), (1,)))),
        r"ann1.layers\[0\].b: shape \[7\], need \[8\]",
    ),
    "bias as a row matrix": (
        lambda: dict(ann2=_shaped(((3, 8), (8,)), ((8, 1), (1, 1)))),
        r"ann2.layers\[1\].b: shape \[1, 1\], need \[1\]",
    ),
    "weights as a vector": (
        lambda: dict(ann1=_shaped(((3,), (8,)), ((8, 1), (1,)))),
        r"ann1.layers\[0\].w: need shape \[n_in, n_out\], got \[3\]",
    ),
    "weights of a stacked batch of networks": (
        lambda: dict(ann1=_shaped(((2, 3, 8), (8,)), ((8, 1), (1,)))),
        r"ann1.layers\[0\].w: need shape \[n_in, n_out\], got \[2, 3, 8\]",
    ),
    "offset of the wrong length": (
        lambda: dict(ann1=_shaped(((3, 8), (8,)), ((8, 1), (1,)), offset=np.zeros(4))),
        r"ann1.offset: shape \[4\], need \[3\]",
    ),
    "scale of the wrong length": (
        lambda: dict(ann2=_shaped(((3, 8), (8,)), ((8, 1), (1,)), scale=np.ones(2))),
        r"ann2.scale: shape \[2\], need \[3\]",
    ),
    "no layers": (lambda: dict(ann1=_shaped()), r"ann1.layers: need a non-empty list of \(w, b\) pairs"),
    "a layer that is not a (w, b) pair": (
        lambda: dict(ann1=_net((3, 8, 1))._replace(layers=[(jnp.ones((3, 1)), jnp.ones(1), jnp.ones(1))])),
        r"ann1.layers\[0\]: need a \(w, b\) pair",
    ),
    "a list of layers instead of a Net": (
        lambda: dict(ann1=init_mlp(jax.random.key(0), (3, 8, 1))),
        r"ann1: need a jaxnav.learn._nn.Net \(layers, offset, scale\), got list",
    ),
    "weights as nested Python lists": (
        lambda: dict(ann1=_net((3, 1))._replace(layers=[([[0.1], [0.2], [0.3]], jnp.zeros(1))])),
        r"ann1.layers\[0\].w: need an array of shape \[n_in, n_out\], got list",
    ),
    "a NaN weight": (lambda: dict(ann1=_with_value((0, 0), (1, 2), np.nan)), r"ann1.layers\[0\].w: holds non-finite"),
    "an infinite bias": (lambda: dict(ann2=_with_value((1, 1), 0, np.inf)), r"ann2.layers\[1\].b: holds non-finite"),
    "a NaN input offset": (lambda: dict(ann1=_with_value("offset", 2, np.nan)), r"ann1.offset: holds non-finite"),
    "a zero input scale": (lambda: dict(ann2=_with_value("scale", 1, 0.0)), r"ann2.scale: holds zeros"),
    "float16 weights": (
        lambda: dict(ann1=_cast(_net((3, 8, 1)), jnp.float16)),
        r"ann1.layers\[0\].w dtype: float16 is not supported, expected one of \['float32', 'float64'\]",
    ),
    "a bfloat16 network": (
        lambda: dict(ann2=_cast(_net((3, 8, 1)), jnp.bfloat16)),
        r"ann2.layers\[0\].w dtype: bfloat16 is not supported",
    ),
    "integer weights": (
        lambda: dict(ann1=_cast(_net((3, 8, 1)), jnp.int32)),
        r"ann1.layers\[0\].w dtype: int32 is not supported",
    ),
    "an unknown encoding": (lambda: dict(encoding="polar"), r"encoding: unknown 'polar', expected one of"),
    "an unknown activation": (lambda: dict(act1=("tanh", "relu")), r"act1: unknown activation 'relu'"),
    "three activations for a two-layer network": (
        lambda: dict(act2=("sigmoid", "sigmoid", "sigmoid")),
        r"act2: need \(hidden, output\) activation names",
    ),
    "one activation name instead of a pair": (lambda: dict(act1="tanh"), r"act1: need \(hidden, output\)"),
    "round_direction given as 1": (lambda: dict(round_direction=1), r"round_direction: need True or False, got 1"),
    "fast given as a string": (lambda: dict(fast="yes"), r"fast: need True or False, got 'yes'"),
}


@pytest.mark.parametrize("changes, pattern", list(BAD_NETWORKS.values()), ids=list(BAD_NETWORKS))
def test_mlp_controller_with_bad_networks(changes, pattern):
    args = dict(ann1=_net((3, 8, 1)), ann2=_net((3, 8, 1), seed=1))
    args.update(changes())
    with pytest.raises(jaxnav.JaxnavError, match=pattern):
        MLPController(**args)


def test_replace_checks_like_construction():
    ctl = MLPController(ann1=_net((3, 8, 1)), ann2=_net((3, 8, 1), seed=1))
    with pytest.raises(jaxnav.JaxnavError, match=r"ann2: 2 outputs, need 1"):
        ctl.replace(ann2=_net((3, 8, 2)))
    with pytest.raises(jaxnav.JaxnavError, match=r"ann1: 3 inputs, need 4"):
        ctl.replace(encoding="aware")


def test_misshapen_network_was_silently_wrong_and_is_now_refused():
    """The audit's case: rows 5..7 of the second layer are missing; JAX clamps `w[i]` to row 4."""
    net = _net((3, 8, 1))
    w2, b2 = net.layers[1]
    short = net._replace(layers=[net.layers[0], (w2[:5], b2)])
    clamped = net._replace(layers=[net.layers[0], (jnp.concatenate([w2[:5]] + [w2[4:5]] * 3), b2)])
    x = jnp.array([1.0, 0.3, -0.2])
    # What the unchecked network computes: the result of the clamped one, without an error.
    assert float(nn.net_apply(short, x)[0]) == pytest.approx(float(nn.net_apply(clamped, x)[0]))
    with pytest.raises(jaxnav.JaxnavError, match=r"ann1.layers\[1\].w: shape \[5, 1\]"):
        MLPController(ann1=short, ann2=net)


# ---------------------------------------------------------------- eps_max and the APF gains

BAD_SCALARS = {
    "teacher eps_max 3": (lambda: jaxnav.TeacherController(eps_max=3.0), r"eps_max: need 0 <= eps_max <= pi/2"),
    "teacher eps_max just above pi/2": (
        lambda: jaxnav.TeacherController(eps_max=1.5708),
        r"eps_max: need 0 <= eps_max <= pi/2 \(Theorem 1's condition\), got 1.5708",
    ),
    "teacher eps_max negative": (lambda: jaxnav.TeacherController(eps_max=-0.1), r"eps_max: .*got -0.1"),
    "teacher eps_max a vector": (
        lambda: jaxnav.TeacherController(eps_max=np.array([1.0, 1.2])),
        r"eps_max: need a scalar, .*got an array of shape \[2\]",
    ),
    "teacher eps_max NaN": (lambda: jaxnav.TeacherController(eps_max=float("nan")), r"eps_max: need .*got nan"),
    "teacher eps_max infinite": (lambda: jaxnav.TeacherController(eps_max=jnp.inf), r"eps_max: need .*got inf"),
    "teacher eps_max a string": (lambda: jaxnav.TeacherController(eps_max="1.0"), r"eps_max: need .*got '1.0'"),
    "teacher eps_max a bool": (lambda: jaxnav.TeacherController(eps_max=True), r"eps_max: need .*got the bool True"),
    "teacher eps_max complex": (lambda: jaxnav.TeacherController(eps_max=1 + 0j), r"eps_max: need .*complex128"),
    "teacher eps_max None": (lambda: jaxnav.TeacherController(eps_max=None), r"eps_max: need .*got None"),
    "teacher literal_rule3 a string": (
        lambda: jaxnav.TeacherController(literal_rule3="no"),
        r"literal_rule3: need True or False, got 'no'",
    ),
    "teacher target_aware 1": (
        lambda: jaxnav.TeacherController(target_aware=1),
        r"target_aware: need True or False, got 1",
    ),
    "teacher eps_max 2 by dataclasses.replace": (
        lambda: dataclasses.replace(jaxnav.TeacherController(), eps_max=2.0),
        r"eps_max: need 0 <= eps_max <= pi/2",
    ),
    "apf eps_max 2": (lambda: jaxnav.APFController(eps_max=2.0), r"eps_max: need 0 <= eps_max <= pi/2"),
    "apf eps_max a matrix": (
        lambda: jaxnav.APFController(eps_max=jnp.ones((2, 2))),
        r"eps_max: need a scalar, .*shape \[2, 2\]",
    ),
    "apf k_att negative": (lambda: jaxnav.APFController(k_att=-1.0), r"k_att: need a finite number > 0, got -1"),
    "apf k_att zero": (lambda: jaxnav.APFController(k_att=0.0), r"k_att: need a finite number > 0, got 0"),
    "apf k_att NaN": (lambda: jaxnav.APFController(k_att=np.nan), r"k_att: need a finite number > 0, got nan"),
    "apf eta negative": (lambda: jaxnav.APFController(eta=-4.0), r"eta: need a finite number > 0, got -4"),
    "apf eta zero": (lambda: jaxnav.APFController(eta=0), r"eta: need a finite number > 0, got 0"),
    "apf eta infinite": (lambda: jaxnav.APFController(eta=np.inf), r"eta: need a finite number > 0, got inf"),
    "apf eta a vector": (lambda: jaxnav.APFController(eta=[4.0, 4.0]), r"eta: need a scalar, .*shape \[2\]"),
    "apf rho0 zero": (lambda: jaxnav.APFController(rho0=0.0), r"rho0: need a finite number > 0, got 0"),
    "apf rho0 negative": (lambda: jaxnav.APFController(rho0=-2.0), r"rho0: need a finite number > 0, got -2"),
    "apf rho0 a bool": (lambda: jaxnav.APFController(rho0=True), r"rho0: need .*got the bool True"),
    "apf eta a string": (lambda: jaxnav.APFController(eta="4"), r"eta: need a finite number > 0, got '4'"),
    "mlp eps_max negative": (lambda: _mlp().replace(eps_max=-1.0), r"eps_max: need a finite number >= 0, got -1"),
    "mlp eps_max NaN": (lambda: _mlp().replace(eps_max=jnp.nan), r"eps_max: need a finite number >= 0, got nan"),
    "mlp eps_max a vector": (
        lambda: _mlp().replace(eps_max=jnp.array([1.0, 1.5])),
        r"eps_max: need a scalar, .*shape \[2\]",
    ),
    "mlp eps_max a bool": (lambda: _mlp().replace(eps_max=True), r"eps_max: need .*got the bool True"),
}


def _mlp(encoding="paper", width=8):
    n_in = len(FEATURE_NAMES[encoding])
    return MLPController(ann1=_net((n_in, width, 1)), ann2=_net((n_in, width, 1), seed=1), encoding=encoding)


@pytest.mark.parametrize("build, pattern", list(BAD_SCALARS.values()), ids=list(BAD_SCALARS))
def test_controllers_with_bad_parameters(build, pattern):
    with pytest.raises(jaxnav.JaxnavError, match=pattern):
        build()


def test_traced_vector_eps_max_is_refused():
    with pytest.raises(jaxnav.JaxnavError, match=r"eps_max: need a scalar, got a traced array of shape \[2\]"):
        jax.jit(lambda e: jaxnav.TeacherController(eps_max=e)(None))(jnp.ones(2))


def test_sweep_over_an_eps_max_beyond_pi_half_is_refused_before_any_work(capsys):
    c = jaxnav.WorkspaceConfig(n_obstacles=(1, 1))
    with pytest.raises(jaxnav.JaxnavError, match=r"eps_max: need 0 <= eps_max <= pi/2"):
        jaxnav.sweep(
            {"eps_max": [1.0, 3.0]}, {"teacher": jaxnav.TeacherController()}, n=4, key=jax.random.key(0),
            ws_config=c, steps=64, progress=True,
        )  # fmt: skip
    assert "sweep: [1/2]" not in capsys.readouterr().err  # the valid first value did not run either


@pytest.mark.parametrize("command", ["evaluate", "teach"])
def test_cli_and_api_share_the_eps_max_limit(command, tmp_path, capsys):
    """The CLI states the API's own limit, in the API's words."""
    with pytest.raises(jaxnav.JaxnavError) as api:
        jaxnav.TeacherController(eps_max=1.6)
    limit = str(api.value).split(": ", 1)[1].split(", got")[0]
    code, _, err = run([command, "--eps-max", "1.6", "--out", tmp_path / "x"], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err
    assert limit in err and "got 1.6" in err, err


# ---------------------------------------------------------------- bools where counts belong


@pytest.mark.parametrize(
    "build, pattern",
    [
        (lambda: CFG.replace(steps=True, save_every=0).validate(), r"steps: need an integer >= 1, got the bool True"),
        (lambda: CFG.replace(steps=np.True_, save_every=0).validate(), r"steps: .*got the bool True"),
        (lambda: CFG.replace(steps=100.0).validate(), r"steps: need an integer >= 1, got 100.0"),
        (lambda: CFG.replace(save_every=True).validate(), r"save_every: need an integer >= 0, got the bool True"),
        (lambda: CFG.replace(walls=1).validate(), r"walls: need True or False, got 1"),
        (lambda: CFG.replace(dt=True).validate(), r"dt: need a number, got the bool True"),
        (lambda: jaxnav.sample_workspaces(jax.random.key(0), True), r"n: need an integer .*got the bool True"),
        (lambda: jaxnav.sample_workspaces(jax.random.key(0), np.True_), r"n: .*got the bool True"),
        (
            lambda: jaxnav.sample_workspaces(jax.random.key(0), 4, jaxnav.WorkspaceConfig(n_obstacles=(0, True))),
            r"n_obstacles: need an integer >= 0, got the bool True",
        ),
        (
            lambda: jaxnav.WorkspaceConfig(n_obstacles=(1, 2, 3)).check(),
            r"n_obstacles: need a \(min, max\) pair of integers, got \(1, 2, 3\)",
        ),
        (lambda: jaxnav.WorkspaceConfig(candidates=True).check(), r"candidates: .*got the bool True"),
        (lambda: jaxnav.WorkspaceConfig(max_rounds=False).check(), r"max_rounds: .*got the bool False"),
        (lambda: jaxnav.horizon_steps(make(), CFG, multiple=True), r"multiple: need an integer >= 1, got the bool"),
        (lambda: jaxnav.horizon_steps(make(), CFG, factor=True), r"factor: need a positive horizon factor, got True"),
        (lambda: init_mlp(jax.random.key(0), (3, True, 1)), r"sizes\[1\]: need an integer >= 1, got the bool True"),
        (lambda: init_mlp(jax.random.key(0), (3, 8.0, 1)), r"sizes\[1\]: need an integer >= 1, got 8.0"),
        (lambda: jaxnav.TrainConfig(epochs=True).check(), r"epochs: need an integer >= 1, got the bool True"),
        (lambda: jaxnav.TrainConfig(batch_size=True).check(), r"batch_size: .*got the bool True"),
        (lambda: jaxnav.train_controller(None, width=True), r"width: need an integer >= 1, got the bool True"),
        (lambda: jaxnav.FinetuneConfig(iterations=True).check(), r"iterations: .*got the bool True"),
        (lambda: jaxnav.FinetuneConfig(window=False).check(), r"window: .*got the bool False"),
    ],
    ids=lambda v: None if callable(v) else v.split(":")[0].replace("\\", ""),
)
def test_bools_where_counts_belong(build, pattern):
    with pytest.raises(jaxnav.JaxnavError, match=pattern):
        build()


def test_a_bool_step_count_is_refused_by_rollout():
    with pytest.raises(jaxnav.JaxnavError, match=r"steps: need an integer >= 1, got the bool True"):
        jaxnav.rollout(make(), CTL, CFG.replace(steps=True, save_every=0))


# ---------------------------------------------------------------- what must keep working


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(os.path.dirname(jaxnav.__file__), "networks", "*.npz"))))
def test_shipped_networks_construct_and_run(path):
    ctl, _ = jaxnav.load_mlp(path)
    again = MLPController(ann1=ctl.ann1, ann2=ctl.ann2, eps_max=ctl.eps_max, encoding=ctl.encoding)
    assert again.widths == ctl.widths and ctl.replace(fast=False).fast is False
    out = jaxnav.rollout(make(), ctl, CFG)
    assert np.all(np.isfinite(np.asarray(out.positions))) and np.all(np.isfinite(np.asarray(out.eps)))


def test_a_network_directory_is_shipped():
    assert glob.glob(os.path.join(os.path.dirname(jaxnav.__file__), "networks", "*.npz"))


def _one_obs():
    return jaxnav.observe(
        jnp.array([4.0, 5.0]), jnp.array([20.0, 15.0]), jnp.array([[7.0, 6.0]]), jnp.array([1.0]),
        jnp.array([True]), 0.25, 2.0,
    )  # fmt: skip


@pytest.mark.parametrize("encoding", ENCODINGS)
@pytest.mark.parametrize("width", [10, 32, 64])
def test_built_networks_construct_and_run(width, encoding):
    ctl = _mlp(encoding, width)
    assert ctl.widths == (width, width)
    fast, plain = float(ctl(_one_obs())), float(ctl.replace(fast=False)(_one_obs()))
    assert math.isfinite(fast) and fast == pytest.approx(plain, abs=1e-5)
    if (width, encoding) == (10, "paper"):  # one rollout: compiling wide MLP rollouts takes long
        out = jaxnav.rollout(make(), ctl, CFG)
        assert np.all(np.isfinite(np.asarray(out.positions)))


def test_rule_controllers_accept_their_limits():
    for e in (0.0, 0, 1, math.pi / 2, np.float32(math.pi / 2), jnp.float32(math.pi / 2), np.array(1.2)):
        jaxnav.TeacherController(eps_max=e)
        jaxnav.APFController(eps_max=e)
    jaxnav.APFController(k_att=np.float32(0.5), eta=1, rho0=jnp.array(3.0))
    _mlp().replace(eps_max=2.0)  # a fine-tuned turn scale may exceed pi/2: the turn is clipped


@pytest.mark.slow  # vmap, grad and jit of the rollout, each compiled
def test_traced_eps_max_vmap_grad_and_jit_compile_once():
    # An obstacle just off the straight path, within reach of the horizon, so eps_max matters.
    ws = jaxnav.make_workspaces([[5.0, 12.5]], [[25.0, 12.5]], [[[10.0, 12.8]]], [[1.5]])
    cfg = CFG.replace(dt=0.1, steps=40, save_every=0)
    run = jax.jit(lambda e: jaxnav.rollout(ws, jaxnav.TeacherController(eps_max=e), cfg).positions[:, -1])
    a, b = run(jnp.float32(0.5)), run(jnp.float32(1.5))
    assert run._cache_size() == 1 and not np.array_equal(np.asarray(a), np.asarray(b))
    swept = jax.vmap(lambda e: jaxnav.rollout(ws, jaxnav.TeacherController(eps_max=e), cfg).positions[:, -1])(
        jnp.array([0.5, 1.5], jnp.float32)
    )
    np.testing.assert_allclose(swept, [a, b], rtol=1e-5, atol=1e-5)
    grad = jax.grad(lambda e: jnp.sum(jaxnav.rollout(ws, jaxnav.TeacherController(eps_max=e), cfg).positions))(1.0)
    assert math.isfinite(float(grad)) and float(grad) != 0.0
    y1, y2 = _mlp().outputs(_one_obs())
    mlp = jax.grad(lambda e: _mlp().replace(eps_max=e)(_one_obs()))(1.0)
    assert float(mlp) == pytest.approx(float(y1 * y2))
    apf = jax.grad(lambda g: jaxnav.APFController(eta=g)(_one_obs()))(4.0)
    assert math.isfinite(float(apf))


def test_sweep_over_eps_max_compiles_once():
    c = jaxnav.WorkspaceConfig(n_obstacles=(1, 1))
    res = jaxnav.sweep(
        {"eps_max": [0.5, 1.0, math.pi / 2]}, {"teacher": jaxnav.TeacherController()}, n=4, key=jax.random.key(0),
        ws_config=c, steps=64, chunk_size=4, progress=False,
    )  # fmt: skip
    assert len(res.rows) == 3 and res.compilations <= 1


def test_jax_rebuilds_skip_the_construction_checks():
    """Gradients, tree maps, masks and axis specs hold values a controller would refuse."""
    negated = jax.tree.map(lambda x: -x, jaxnav.APFController())
    assert float(negated.k_att) == -1.0
    axes = jax.tree.map(lambda _: None, jaxnav.TeacherController())
    assert axes.eps_max is None
    stacked = jax.tree.map(lambda *x: jnp.stack(x), _mlp(), _mlp())
    assert stacked.eps_max.shape == (2,)
    for which in ft.TUNE_CHOICES:
        mask = ft.tune_mask(which)(_mlp())
        assert all(isinstance(m, bool) for m in jax.tree.leaves(mask))
    assert jax.tree.leaves(ft.default_trainable(_mlp()))


def test_rollout_refuses_a_trajectory_larger_than_the_memory(monkeypatch):
    import jaxnav._checks

    ws = jaxnav.sample_workspaces(jax.random.key(0), 8, jaxnav.WorkspaceConfig(n_obstacles=(1, 2)))
    cfg = jaxnav.SimConfig(steps=100, save_every=1)
    monkeypatch.setattr(jaxnav._checks, "available_memory", lambda: 1000)  # 8 x 101 x 3 floats need 9,696 B
    with pytest.raises(jaxnav.JaxnavError, match="rollout: 8 episodes x 101 saved instants"):
        jaxnav.rollout(ws, jaxnav.TeacherController(), cfg)
    monkeypatch.setattr(jaxnav._checks, "available_memory", lambda: 10_000)
    assert jaxnav.rollout(ws, jaxnav.TeacherController(), cfg).positions.shape == (8, 101, 2)


def test_reproduce_refuses_an_unwritable_folder_before_any_work():
    from jaxnav.paper._reproduce import reproduce

    with pytest.raises(jaxnav.JaxnavError, match="out_dir /proc/jaxnav-out: cannot write there"):
        reproduce("/proc/jaxnav-out", preset="quick", progress=False)
