"""One evaluation kernel, its options a static argument, and the `Robot` protocol.

- `KernelOptions` is frozen, hashable, validated, and reaches the kernel: every
  switch gives the same statuses, the exact ones (store mode, unrolling) the same bits,
  and a non-default value compiles a kernel of its own while the defaults reuse one.
- `evaluate`, `evaluate_resumable`, `sweep`, `evaluate_suite` and fine-tuning's
  evaluation all run `jaxnav.runs._evaluate.evaluation_kernel`.
- `PointMass`, `RPArm` and a robot written here satisfy `jaxnav.Robot`; anything
  else is refused; `arm=` still works with a `DeprecationWarning`.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.runs import _evaluate
from jaxnav.sim import _integrate
from jaxnav.sim._options import DEFAULT_OPTIONS, KernelOptions

CFG = jaxnav.SimConfig(steps=96, save_every=0)
WS_CONFIG = jaxnav.WorkspaceConfig(n_obstacles=(3, 6))


def _ws(n=24, seed=0, **kw):
    return jaxnav.sample_workspaces(jax.random.key(seed), n, WS_CONFIG, **kw)


# ---------------------------------------------------------------- KernelOptions


def test_options_are_frozen_hashable_and_exported():
    a, b = KernelOptions(), jaxnav.KernelOptions()
    assert a == b and hash(a) == hash(b) and jaxnav.sim.KernelOptions is KernelOptions
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.store = "none"
    assert a.replace(pack=False) != a and a.replace(pack=False).pack is False
    assert a.compiler_options() == _integrate.COMPILER_OPTIONS
    assert a.replace(vector_width=None, region_copy_insertion=False).compiler_options() == {}


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("store", "copy", "store: need one of cond, divide, none"),
        ("pack", 1, "pack: need True or False"),
        ("scalarize", "yes", "scalarize: need True or False"),
        ("devices", 2, "devices: need 'auto' or 1"),
        ("devices", True, "devices: need 'auto' or 1"),
        ("unroll", 0, "unroll: need an integer >= 1"),
        ("unroll_min_batch", 2.0, "unroll_min_batch: need an integer >= 1"),
        ("vector_width", -256, "vector_width: need None or a positive"),
    ],
)
def test_bad_options_are_refused(field, value, match):
    with pytest.raises(jaxnav.JaxnavError, match=match):
        KernelOptions(**{field: value})


def test_options_argument_must_be_kernel_options():
    ws = _ws(4)
    for call in (jaxnav.rollout, jaxnav.evaluate_arrays):
        with pytest.raises(jaxnav.JaxnavError, match="options: expected a jaxnav.KernelOptions, got dict"):
            call(ws, jaxnav.TeacherController(), CFG, options=dict(store="none"))


def test_unroll_is_resolved_per_call():
    o = KernelOptions(unroll=3, unroll_min_batch=100)
    assert o.for_call(100, nested=False).unroll == 3
    assert o.for_call(99, nested=False).unroll == 1
    assert o.for_call(10_000, nested=True).unroll == 1
    assert o.for_call(99, nested=False).replace(unroll=3) == o


@pytest.mark.slow  # six more compilations of the rollout, one per switch
def test_every_switch_gives_the_same_statuses_and_the_exact_ones_the_same_bits():
    ws = _ws(300, seed=1)
    ctl = jaxnav.TeacherController()
    ref = jaxnav.rollout(ws, ctl, CFG)
    assert ref.status.shape == (300,)
    # Unrolling applies from `unroll_min_batch` episodes: 1 makes these 300 unroll.
    exact = {"store": dict(store="divide"), "unroll": dict(unroll=2, unroll_min_batch=1)}
    approximate = {
        "store_none": dict(store="none"),
        "pack": dict(pack=False),
        "scalarize": dict(scalarize=False),
        "vector_width": dict(vector_width=None),
    }
    for field, changes in {**exact, **approximate}.items():
        out = jaxnav.rollout(ws, ctl, CFG, options=KernelOptions(**changes))
        np.testing.assert_array_equal(np.asarray(out.status), np.asarray(ref.status), err_msg=field)
        for f in ("positions", "time", "path_length", "min_clearance", "final_distance", "max_abs_eps"):
            a, b = np.asarray(getattr(out, f)), np.asarray(getattr(ref, f))
            if field in exact:
                np.testing.assert_array_equal(a, b, err_msg=f"{field}: {f}")
            else:
                np.testing.assert_allclose(a, b, rtol=2e-5, atol=2e-5, err_msg=f"{field}: {f}")


@pytest.mark.slow  # two rollout compilations of a deeper network
def test_a_two_hidden_layer_mlp_rolls_out_the_same_with_and_without_the_scalariser():
    from jaxnav.learn._mlp import MLPController
    from jaxnav.learn._nn import init_mlp, make_net

    k1, k2 = jax.random.split(jax.random.key(7))
    ctl = MLPController(make_net(init_mlp(k1, (3, 12, 12, 1))), make_net(init_mlp(k2, (3, 12, 12, 1))))
    ws = _ws(64, seed=4)
    ref = jaxnav.rollout(ws, ctl, CFG, options=KernelOptions(scalarize=False))
    out = jaxnav.rollout(ws, ctl, CFG)
    np.testing.assert_array_equal(np.asarray(out.status), np.asarray(ref.status))
    for f in ("positions", "eps", "time", "path_length", "min_clearance", "final_distance"):
        np.testing.assert_allclose(np.asarray(getattr(out, f)), np.asarray(getattr(ref, f)), rtol=2e-5, atol=2e-5)


def test_options_are_static_the_defaults_share_one_compilation():
    ws = _ws(8, seed=2)
    ctl = jaxnav.TeacherController()
    kernel = _integrate.rollout_kernel(DEFAULT_OPTIONS)
    assert kernel is _integrate.rollout_kernel(KernelOptions())  # the benchmark times this very jit
    jaxnav.rollout(ws, ctl, CFG)
    n = kernel._cache_size()
    jaxnav.rollout(ws, ctl, CFG, options=KernelOptions())
    assert kernel._cache_size() == n
    jaxnav.rollout(ws, ctl, CFG, options=KernelOptions(store="divide"))
    assert kernel._cache_size() == n + 1  # a static argument: another program
    # Other XLA options: a jit of their own, the default one untouched.
    other = KernelOptions(vector_width=256)
    assert _integrate.rollout_kernel(other) is not kernel
    jaxnav.rollout(ws, ctl, CFG, options=other)
    assert kernel._cache_size() == n + 1 and _integrate.rollout_kernel(other)._cache_size() == 1


def test_one_device_option_equals_the_default_on_one_device():
    ws = _ws(40, seed=3)
    a = jaxnav.evaluate_arrays(ws, jaxnav.APFController(), CFG)
    b = jaxnav.evaluate_arrays(ws, jaxnav.APFController(), CFG, options=KernelOptions(devices=1))
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert len(_integrate.batch_devices(KernelOptions(devices=1))) == 1
    assert _integrate.batch_mesh().axis_names == (_integrate.BATCH_AXIS,)


def test_no_module_switches_are_left():
    from jaxnav.bench import _benchmark
    from jaxnav.sim import _robots

    for mod in (_integrate, _robots, _evaluate, _benchmark):
        assert not hasattr(mod, "_TUNING"), mod.__name__
    assert not hasattr(_robots, "_eval_split") and not hasattr(_robots, "SMALL")  # the scalariser moved
    from jaxnav._fast import scalarize

    f = scalarize.scalarized(lambda x, w: jnp.tanh(w @ x))
    x, w = jnp.arange(3.0), jnp.ones((4, 3)) / 7
    np.testing.assert_allclose(f(x, w), jnp.tanh(w @ x), rtol=1e-6)


# ---------------------------------------------------------------- one evaluation kernel


@pytest.fixture()
def kernel_calls(monkeypatch):
    calls = []
    real = _evaluate.evaluation_kernel

    def recording(options=DEFAULT_OPTIONS):
        kernel = real(options)

        def run(*args, **kw):
            ws, cfg = args[0], args[2]
            if len(args) > 4 and args[4] is not None:  # a queue's horizon, traced
                cfg = cfg.replace(steps=int(args[4]))
            rows = ws[0].shape[0] // len(_integrate.batch_devices(options))
            lanes = _evaluate.chunk_slots(np.asarray(ws[0]), np.asarray(ws[1]), cfg, rows)
            calls.append(kw.get("slots") == lanes if kw.get("slots") is not None else None)
            return kernel(*args, **kw)

        return run

    monkeypatch.setattr(_evaluate, "evaluation_kernel", recording)
    return calls


@pytest.mark.slow  # every evaluation entry point once
def test_every_evaluation_entry_point_runs_the_one_kernel(kernel_calls, tmp_path):
    from jaxnav.learn import _finetune
    from jaxnav.runs import _distributed

    ws, ctl = _ws(16, seed=4), jaxnav.TeacherController()
    entries = {
        "evaluate": lambda: jaxnav.evaluate(ws, ctl, CFG),
        "evaluate_resumable": lambda: jaxnav.evaluate_resumable(ws, ctl, CFG, run_dir=tmp_path / "run"),
        "evaluate_distributed": lambda: _distributed.evaluate_distributed(jax.random.key(0), 8, WS_CONFIG, ctl, CFG),
        "sweep": lambda: jaxnav.sweep(
            {"v0": [1.0, 2.0]},
            {"teacher": ctl},
            n=8,
            key=jax.random.key(1),
            ws_config=WS_CONFIG,
            steps=64,
            progress=False,
        ),
        "evaluate_suite": lambda: jaxnav.evaluate_suite(
            {"paper": ctl}, suites=["near-target"], n=4, key=0, progress=False
        ),
        "finetune hard_workspaces": lambda: _finetune.hard_workspaces(ctl, ws, CFG),
    }
    for name, call in entries.items():
        before = len(kernel_calls)
        call()
        assert len(kernel_calls) > before, f"{name} did not run the evaluation kernel"
    assert set(kernel_calls) == {True}  # the length-aware queue, `chunk_slots` lanes, by default
    jaxnav.evaluate_arrays(ws, ctl, CFG, length_aware=False)
    assert kernel_calls[-1] is None


@pytest.mark.slow  # a sweep per controller; test_sweep.py counts a sweep's compilations
def test_sweep_counts_the_compilations_of_the_kernel_it_runs():
    ctls = {"teacher": jaxnav.TeacherController(), "apf": jaxnav.APFController()}
    kw = dict(n=8, ws_config=WS_CONFIG, steps=64, chunk_size=8, progress=False)
    # A K no other test uses, so the first sweep compiles (one program per controller type).
    c = dataclasses.replace(WS_CONFIG, n_obstacles=(7, 7))
    r = jaxnav.sweep({"v0": [1.0, 1.5, 2.0]}, ctls, key=jax.random.key(2), **{**kw, "ws_config": c})
    assert r.compilations == 2
    r2 = jaxnav.sweep({"v0": [2.5]}, ctls, key=jax.random.key(3), **{**kw, "ws_config": c})
    assert r2.compilations == 0


# ---------------------------------------------------------------- the Robot protocol


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Offset:
    """A robot written against the protocol alone: a point mass whose state is its position minus `shift`."""

    shift: float = 1.0

    @property
    def n_artificial(self):
        return 0

    @property
    def has_joints(self):
        return False

    def reach(self):
        return None

    def init_state(self, start):
        return start - self.shift

    def position(self, state):
        return state + self.shift

    def state_velocity(self, state, vel):
        return vel

    def obstacles(self, centers, radii, mask):
        return centers, radii, mask

    def limit_violated(self, state):
        return jnp.zeros((), bool)

    def joints(self, state):
        return None

    def validate(self, ws, cfg):
        pass


def test_both_robots_and_a_new_one_satisfy_the_protocol():
    assert jaxnav.Robot is jaxnav.sim.Robot
    for robot in (jaxnav.PointMass(), jaxnav.RPArm(), Offset()):
        assert isinstance(robot, jaxnav.Robot)
    assert (jaxnav.PointMass().n_artificial, jaxnav.RPArm().n_artificial) == (0, 1)
    assert (jaxnav.PointMass().has_joints, jaxnav.RPArm().has_joints) == (False, True)
    assert jaxnav.PointMass().reach() is None
    assert jaxnav.RPArm(r1=2.0, r_max=9.0, base=(1, 2)).reach() == jaxnav.sim.Reach(2.0, 9.0, (1.0, 2.0))
    with pytest.raises(jaxnav.JaxnavError, match="r_max"):
        jaxnav.RPArm(r_max=0.0).reach()


def test_a_protocol_robot_runs_like_the_point_mass():
    ws = _ws(16, seed=5)
    ctl = jaxnav.TeacherController()
    a = jaxnav.rollout(ws, ctl, CFG)
    b = jaxnav.rollout(ws, ctl, CFG, robot=Offset(shift=2.0))
    np.testing.assert_array_equal(np.asarray(a.status), np.asarray(b.status))
    np.testing.assert_allclose(np.asarray(a.positions), np.asarray(b.positions), atol=1e-4)
    assert b.joints is None


@pytest.mark.parametrize("bad", [object(), "arm", dict(r1=5.0, r_max=30.0)])
def test_anything_else_is_refused_as_a_robot(bad):
    ws = _ws(4)
    for call in (jaxnav.rollout, jaxnav.evaluate):
        with pytest.raises(jaxnav.JaxnavError, match="robot: expected a jaxnav.Robot"):
            call(ws, jaxnav.TeacherController(), CFG, robot=bad)


def test_the_arm_defaults_are_written_once():
    arm = jaxnav.RPArm()
    assert (arm.r1, arm.r_max, arm.base) == (jaxnav.sim.ARM_R1, jaxnav.sim.ARM_R_MAX, jaxnav.sim.ARM_BASE)
    assert (arm.r1, arm.r_max, arm.base) == (5.0, 30.0, (0.0, 0.0))  # the paper's fig. 9 arm


def test_arm_keyword_still_works_with_a_deprecation_warning():
    from jaxnav.runs import _distributed

    arm = jaxnav.RPArm()
    new = _ws(12, seed=6, robot=arm)
    with pytest.warns(DeprecationWarning, match="sample_workspaces: arm= is deprecated, pass robot= instead"):
        old = _ws(12, seed=6, arm=arm)
    for a, b in zip(new, old):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    rho = np.linalg.norm(np.asarray(new.start), axis=-1)
    assert np.all((rho > arm.r1) & (rho < arm.r1 + arm.r_max))  # drawn inside the arm's reach
    key = jax.random.key(7)
    with pytest.warns(DeprecationWarning, match="sample_shares: arm= is deprecated"):
        shares = jaxnav.sim.sample_shares(key, 8, WS_CONFIG, shares=2, arm=arm)
    np.testing.assert_array_equal(
        np.asarray(shares.start), np.asarray(jaxnav.sim.sample_shares(key, 8, WS_CONFIG, shares=2, robot=arm).start)
    )
    with pytest.warns(DeprecationWarning, match="process_share: arm= is deprecated"):
        _distributed.process_share(key, 8, WS_CONFIG, arm=arm)
    with pytest.raises(jaxnav.JaxnavError, match="pass the robot as robot= only"):
        _ws(4, robot=arm, arm=arm)
    # The point mass as a robot draws the same workspaces as no robot.
    np.testing.assert_array_equal(np.asarray(_ws(8, robot=jaxnav.PointMass()).start), np.asarray(_ws(8).start))


@pytest.mark.slow  # arm kernels for both entry points
def test_arm_evaluate_and_rollout_agree_through_the_protocol():
    arm = jaxnav.RPArm(r1=4.0, r_max=25.0, base=(2.0, 1.0))
    ws = _ws(20, seed=8, robot=arm)
    cfg = CFG.replace(steps=128)
    out = jaxnav.rollout(ws, jaxnav.TeacherController(), cfg.replace(save_every=32), robot=arm)
    ev = jaxnav.evaluate_arrays(ws, jaxnav.TeacherController(), cfg, robot=arm)
    np.testing.assert_array_equal(np.asarray(out.status), ev["status"])
    assert out.joints.shape == (20, 5, 2) and math.isfinite(float(np.max(ev["time"])))
