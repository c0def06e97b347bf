"""Compile once: traced parameters and new workspaces of the same shape reuse the compiled kernels.

`finetune` reuses its compiled optimiser step across calls with the same settings.

Backend compilations are counted with `jax.monitoring` (every XLA compilation, of
any function, reports its duration under one event name), so a recompilation
anywhere on the path of `rollout` or `evaluate` (helpers included) is caught. The
test run shares a persistent compilation cache (`tests/conftest.py`), where a program
another process compiled is read back instead of compiled: such a cache hit counts as
a compilation too.
"""

import contextlib
import dataclasses

import jax
import numpy as np
import pytest
from test_workspace import check_sampled

import jaxnav
from jaxnav.learn._mlp import MLPController
from jaxnav.learn._nn import init_mlp, make_net

COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"
CACHE_HIT_EVENT = "/jax/compilation_cache/cache_hits"
B, K, STEPS = 8, 4, 128
WS_CONFIG = jaxnav.WorkspaceConfig(n_obstacles=(0, K), radius_range=(1.0, 2.5), min_start_target=8.0)


@contextlib.contextmanager
def count_compilations():
    events = []

    def listener(name, secs, **kwargs):
        if name == COMPILE_EVENT:
            events.append(secs)

    def hit_listener(name, **kwargs):
        if name == CACHE_HIT_EVENT:
            events.append(0.0)

    jax.monitoring.register_event_duration_secs_listener(listener)
    jax.monitoring.register_event_listener(hit_listener)
    try:
        yield events
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
        jax.monitoring.unregister_event_listener(hit_listener)


def _mlp(seed: int) -> MLPController:
    k1, k2 = jax.random.split(jax.random.key(seed))
    a1 = make_net(init_mlp(k1, [3, 3, 1]), np.zeros(3, np.float32), np.ones(3, np.float32))
    a2 = make_net(init_mlp(k2, [3, 3, 1]), np.zeros(3, np.float32), np.ones(3, np.float32))
    # Strongly typed leaves, as `load_mlp` and training produce them.
    return jaxnav.strong_leaves(MLPController(ann1=a1, ann2=a2))


def _variants():
    """(name, controller, cfg) triples that must all share one compilation per controller type."""
    cfg = jaxnav.SimConfig(steps=STEPS, save_every=16)
    yield "base", jaxnav.TeacherController(), cfg
    yield "v0", jaxnav.TeacherController(), cfg.replace(v0=2.0)
    yield "d_max", jaxnav.TeacherController(), cfg.replace(d_max=3.5)
    yield "dt", jaxnav.TeacherController(), cfg.replace(dt=0.05)
    yield "radii", jaxnav.TeacherController(), cfg.replace(robot_radius=0.3, target_radius=0.8)
    yield "eps_max", jaxnav.TeacherController(eps_max=1.0), cfg
    yield "apf", jaxnav.APFController(), cfg
    yield "apf eta", dataclasses.replace(jaxnav.APFController(), eta=jaxnav.APFController().eta * 2), cfg
    yield "mlp", _mlp(0), cfg
    yield "mlp weights", _mlp(1), cfg.replace(v0=4.0)


@pytest.mark.parametrize(
    "entry", [pytest.param("rollout", marks=pytest.mark.slow), "evaluate"]
)  # the default run checks evaluate; rollout passes the same parameters as traced leaves
def test_traced_parameters_and_new_workspaces_do_not_recompile(entry):
    run = {
        "rollout": lambda ws, ctl, cfg: jax.block_until_ready(jaxnav.rollout(ws, ctl, cfg)),
        "evaluate": lambda ws, ctl, cfg: jaxnav.evaluate(ws, ctl, cfg),
    }[entry]
    ws = [jaxnav.sample_workspaces(jax.random.key(s), B, WS_CONFIG) for s in range(3)]
    # Warm up: one compilation per controller type (teacher, APF, MLP), and the sampler's.
    for kind in (jaxnav.TeacherController(), jaxnav.APFController(), _mlp(0)):
        run(ws[0], kind, jaxnav.SimConfig(steps=STEPS, save_every=16))
    for name, ctl, cfg in _variants():
        for w in ws:
            with count_compilations() as events:
                run(w, ctl, cfg)
            assert not events, f"{entry}: changing {name} (or the workspaces) compiled {len(events)} time(s)"


def test_small_evaluations_and_new_horizons_share_one_kernel():
    """Small evaluations run in padded queues, a lane per episode: sizes within a power of two
    share one compiled kernel, and an episode's bits do not depend on the size; the queue's
    horizon is traced."""
    ws = jaxnav.sample_workspaces(jax.random.key(7), 100, WS_CONFIG)
    cfg = jaxnav.SimConfig(steps=STEPS, save_every=0)
    ctl = jaxnav.TeacherController()
    whole = jaxnav.evaluate_arrays(ws, ctl, cfg)  # 128 rows
    for n in (40, B, 17, 33):  # 64 rows: the first compiles
        first = jaxnav.Workspace(*(np.asarray(a)[:n] for a in ws))
        with count_compilations() as events:
            part = jaxnav.evaluate_arrays(first, ctl, cfg)
        assert n == 40 or not events, f"an evaluation of {n} episodes compiled {len(events)} time(s)"
        for k, v in part.items():
            np.testing.assert_array_equal(v, whole[k][:n], err_msg=f"{k} of {n} episodes")
    for steps in (STEPS + 64, STEPS + 5, 7):  # whole blocks, a ragged last block, less than a block
        with count_compilations() as events:
            out = jaxnav.evaluate_arrays(ws, ctl, cfg.replace(steps=steps))
        assert not events, f"a horizon of {steps} steps compiled {len(events)} time(s)"
        timeout = out["status"] == jaxnav.Status.TIMEOUT
        np.testing.assert_array_equal(out["time"][timeout], np.float32(steps) * np.float32(cfg.dt))


def test_the_counter_sees_a_recompilation():
    """Static sizes do recompile, and the counter notices: the test above can fail."""
    ws = jaxnav.sample_workspaces(jax.random.key(0), B, WS_CONFIG)
    cfg = jaxnav.SimConfig(steps=STEPS, save_every=16)
    jax.block_until_ready(jaxnav.rollout(ws, jaxnav.TeacherController(), cfg))
    with count_compilations() as events:
        jax.block_until_ready(jaxnav.rollout(ws, jaxnav.TeacherController(), cfg.replace(steps=STEPS + 16)))
    assert events


def test_workspace_settings_share_one_compiled_draw():
    """Sizes, radii, gaps, clearances and the arm's reach are traced in the sampler: only the obstacle
    count, the candidates, and which constraints apply compile a draw of their own."""
    from jaxnav.sim._workspace import _sample_round_jit

    def draws(config, robot=None):
        before = _sample_round_jit._cache_size()
        ws = jaxnav.sample_workspaces(jax.random.key(3), B, config, robot=robot)
        return _sample_round_jit._cache_size() - before, ws

    draws(WS_CONFIG)
    for change in (
        dict(radius_range=(0.5, 0.9)),
        dict(size=(41.0, 33.0), margin=2.0),
        dict(obstacle_gap=1.5, clearance=0.1, robot_radius=0.4, target_radius=0.6, min_start_target=12.0),
    ):
        config = dataclasses.replace(WS_CONFIG, **change)
        new, ws = draws(config)
        assert new == 0, change
        check_sampled(ws, config, B)  # drawn with the new values, not the compiled ones
    # The arm's reach is a constraint of its own (one compilation), its dimensions are values.
    assert draws(WS_CONFIG, jaxnav.RPArm())[0] == 1
    assert draws(WS_CONFIG, jaxnav.RPArm(r1=4.0, r_max=25.0, base=(12.0, 0.0)))[0] == 0


def test_top_level_rollout_equals_nested_rollout():
    """`rollout` on concrete arrays runs a jit with COMPILER_OPTIONS; inside a user's jit
    it runs the plain one. Same statuses, floats up to the vectorisation's last bits."""
    ws = jaxnav.sample_workspaces(jax.random.key(3), B, WS_CONFIG)
    cfg = jaxnav.SimConfig(steps=STEPS, save_every=16)
    top = jaxnav.rollout(ws, jaxnav.TeacherController(), cfg)
    nested = jax.jit(lambda ws, cfg: jaxnav.rollout(ws, jaxnav.TeacherController(), cfg))(ws, cfg)
    np.testing.assert_array_equal(np.asarray(top.status), np.asarray(nested.status))
    for name in ("positions", "eps", "time", "path_length", "min_clearance", "final_distance"):
        np.testing.assert_allclose(
            np.asarray(getattr(top, name)), np.asarray(getattr(nested, name)), rtol=2e-6, atol=1e-6, err_msg=name
        )


@pytest.mark.slow  # two fine-tuning runs; the rollout and evaluate cases above count compilations in the default run
def test_a_second_finetune_call_reuses_the_compiled_step():
    """`finetune` compiles its optimiser step once per setting: new weights, seed or iteration count reuse it."""
    from jaxnav.learn import _finetune as ft

    fc = ft.FinetuneConfig(iterations=1, batch=4, steps=16, window=8)
    ft.finetune(_mlp(0), jax.random.key(0), fc=fc, progress=False)
    with count_compilations() as events:
        tuned, hist = ft.finetune(_mlp(1), jax.random.key(1), fc=dataclasses.replace(fc, iterations=2), progress=False)
    assert len(hist["loss"]) == 2 and all(np.isfinite(hist["loss"]))
    assert events == [], f"{len(events)} compilations in the second call"
    assert not np.array_equal(np.asarray(tuned.ann1.layers[0][0]), np.asarray(_mlp(1).ann1.layers[0][0]))


@pytest.mark.slow  # two more compilations of the optimiser step
def test_an_array_valued_finetune_setting_compiles_a_step_of_its_own():
    """An array cannot be a static key: that call compiles a step of its own, with the same result."""
    from jaxnav.learn import _finetune as ft

    fc = ft.FinetuneConfig(iterations=2, batch=4, steps=16, window=8)
    tuned, hist = ft.finetune(_mlp(1), jax.random.key(1), fc=fc, progress=False)
    as_array = dataclasses.replace(fc, lr=jax.numpy.asarray(fc.lr))
    with count_compilations() as events:
        again, hist2 = ft.finetune(_mlp(1), jax.random.key(1), fc=as_array, progress=False)
    assert len(events) >= 1
    assert hist2["loss"] == hist["loss"]
    for a, b in zip(jax.tree.leaves(again), jax.tree.leaves(tuned)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
