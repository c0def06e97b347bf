"""Fine-tuning through rollouts: gradients against finite differences, masking, truncation."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.learn import _finetune as ft
from jaxnav.learn._mlp import MLPController
from jaxnav.learn._nn import init_mlp, make_net


# Width 3: tracing and compiling the forward kernels (the validation's evaluations) grows with
# the number of hidden units (the scalariser writes one tanh per unit), and nothing here
# depends on the width.
def _mlp(seed=0, width=3, encoding="relative"):
    k1, k2 = jax.random.split(jax.random.key(seed))
    return MLPController(
        make_net(init_mlp(k1, (3, width, 1))), make_net(init_mlp(k2, (3, width, 1))), encoding=encoding
    )


def _ws():
    return jaxnav.make_workspaces(
        [[3.0, 12.0], [4.0, 19.0]],
        [[27.0, 12.5], [28.5, 17.0]],
        [[[12.0, 12.3], [20.0, 11.0]], [[15.0, 18.5], [22.0, 16.0]]],
        [[2.0, 1.5], [2.5, 1.5]],
    )


def test_gradient_matches_finite_differences_float64():
    with jax.enable_x64(True):
        ctl = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), _mlp())
        ws = tuple(jax.tree.map(lambda x: jnp.asarray(x, jnp.float64) if x.dtype != bool else x, tuple(_ws())))
        cfg = jaxnav.SimConfig(dt=0.1, steps=40, save_every=0)
        fc = ft.FinetuneConfig(steps=40, window=40, margin=3.0, softness=0.5)
        # Jitted, so that the sixteen finite-difference evaluations share one compilation.
        loss = jax.jit(lambda c: ft.batch_loss(c, ws, cfg, fc))
        g = jax.jit(jax.grad(loss))(ctl)
        leaves, treedef = jax.tree.flatten(ctl)
        gl = jax.tree.leaves(g)
        rng = np.random.default_rng(0)
        checked = 0
        for li in (0, 1, 4, 5):  # weights and biases of both layers of ANN1 and ANN2
            leaf = np.asarray(leaves[li])
            for _ in range(2):
                idx = tuple(rng.integers(0, s) for s in leaf.shape)
                h = 1e-6
                plus, minus = leaf.copy(), leaf.copy()
                plus[idx] += h
                minus[idx] -= h
                lp = loss(jax.tree.unflatten(treedef, leaves[:li] + [jnp.asarray(plus)] + leaves[li + 1 :]))
                lm = loss(jax.tree.unflatten(treedef, leaves[:li] + [jnp.asarray(minus)] + leaves[li + 1 :]))
                fd = (lp - lm) / (2 * h)
                np.testing.assert_allclose(np.asarray(gl[li])[idx], fd, rtol=1e-5, atol=1e-9)
                checked += 1
        assert checked == 8
        assert float(optax_norm(g)) > 0


def optax_norm(tree):
    return jnp.sqrt(sum(jnp.sum(x**2) for x in jax.tree.leaves(tree)))


@pytest.mark.slow  # three float64 compilations of the loss's gradient
def test_truncation_changes_the_gradient_not_the_loss_and_remat_changes_neither():
    """Truncation cuts the graph at window starts: same forward value, a different (shorter-range) gradient.

    Rematerialisation (`remat`) changes memory only: the same gradient.
    """
    with jax.enable_x64(True):
        # The teacher's eps_max is a differentiable leaf; truncation does not depend on the controller.
        ctl = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), jaxnav.TeacherController(eps_max=1.4))
        ws = tuple(jax.tree.map(lambda x: jnp.asarray(x, jnp.float64) if x.dtype != bool else x, tuple(_ws())))
        cfg = jaxnav.SimConfig(dt=0.1, steps=30, save_every=0)
        out = {}
        for window in (30, 5):
            fc = ft.FinetuneConfig(steps=30, window=window, margin=3.0, softness=0.5)
            out[window] = jax.value_and_grad(lambda c, fc=fc: ft.batch_loss(c, ws, cfg, fc))(ctl)
        np.testing.assert_allclose(out[30][0], out[5][0], rtol=1e-13)
        # Rematerialisation changes memory, not the loss or the gradient.
        no_remat = ft.FinetuneConfig(steps=30, window=5, margin=3.0, softness=0.5, remat=False)
        loss, g = jax.value_and_grad(lambda c: ft.batch_loss(c, ws, cfg, no_remat))(ctl)
        np.testing.assert_allclose(loss, out[5][0], rtol=1e-13)
        for a, b in zip(jax.tree.leaves(out[5][1]), jax.tree.leaves(g)):
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-14)
        diff = max(
            float(np.abs(np.asarray(a - b)).max())
            for a, b in zip(jax.tree.leaves(out[30][1]), jax.tree.leaves(out[5][1]))
        )
        assert diff > 1e-6


# The step settings of every `finetune` call below on the default simulation: one compiled
# step (the iteration count is not part of it). Large steps: some iterates worsen, which the
# validation test needs.
FC = ft.FinetuneConfig(iterations=3, batch=8, steps=60, window=20, lr=0.05)


@pytest.mark.slow  # a fine-tuning run; its gradient is checked above
def test_finetune_updates_only_network_weights():
    ctl = _mlp(1)
    fc = FC
    tuned, hist = ft.finetune(ctl, jax.random.key(0), fc=fc, progress=False)
    assert len(hist["loss"]) == 3 and all(np.isfinite(hist["loss"]))
    assert np.abs(np.asarray(tuned.ann1.layers[0][0] - ctl.ann1.layers[0][0])).max() > 0
    np.testing.assert_array_equal(tuned.ann1.offset, ctl.ann1.offset)
    np.testing.assert_array_equal(tuned.ann2.scale, ctl.ann2.scale)
    assert float(tuned.eps_max) == float(np.float32(ctl.eps_max))


@pytest.mark.slow  # a fine-tuning run with two validation sets
def test_validation_selects_an_iterate_and_never_worse_than_the_start():
    ctl = _mlp(1)
    fc = dataclasses.replace(FC, iterations=4)
    wcfg = jaxnav.WorkspaceConfig()
    sets = [
        (jaxnav.sample_workspaces(jax.random.key(5 + i), 64, wcfg), jaxnav.SimConfig(steps=600, save_every=0))
        for i in range(2)
    ]
    tuned, hist = ft.finetune(ctl, jax.random.key(0), fc=fc, val=sets, val_every=2, progress=False)
    assert hist["val_iteration"] == [0, 2, 4]
    succ, coll = np.array(hist["val_success"]), np.array(hist["val_collision"])  # [validations, sets]
    eligible = np.all(succ >= succ[0], axis=1)
    best = hist["val_iteration"].index(hist["best_iteration"])
    assert eligible[best] and coll[best].sum() == coll[eligible].sum(axis=1).min()
    # The returned controller is the selected iterate: evaluating it again gives its recorded rates.
    again = [float(jaxnav.evaluate(ws, tuned, c).success_rate) for ws, c in sets]
    assert again == hist["val_success"][best]
    with pytest.raises(jaxnav.JaxnavError, match="val_every"):
        ft.finetune(ctl, jax.random.key(0), fc=fc, val=sets[:1], val_every=0, progress=False)


@pytest.mark.slow  # a fine-tuning run with the anchor term
def test_anchor_term_is_zero_at_the_start_and_grows_with_the_change():
    ws = tuple(_ws())
    cfg = jaxnav.SimConfig(dt=0.1, steps=60, save_every=0)
    # The anchor term alone (every other weight 0), one compilation for both points.
    only = ft.FinetuneConfig(steps=60, window=30, w_progress=0.0, w_time=0.0, w_clearance=0.0, w_anchor=5.0)
    start = _mlp(0)
    moved = jax.tree.map(lambda x: x * 1.3, start)
    anchor = jax.jit(jax.value_and_grad(lambda c, ref: ft.batch_loss(c, ws, cfg, only, None, ref)))
    # At the reference itself the anchor adds nothing, and its gradient vanishes there.
    value, grad = anchor(start, start)  # zero up to float32 round-off between two fused evaluations
    assert float(value) < 1e-12
    assert max(float(np.abs(np.asarray(g)).max()) for g in jax.tree.leaves(grad)) < 1e-6
    # Away from it the anchor costs something and pulls back.
    value, grad = anchor(moved, start)
    assert float(value) > 1e-4 and max(float(np.abs(np.asarray(g)).max()) for g in jax.tree.leaves(grad)) > 0
    with pytest.raises(jaxnav.JaxnavError, match="reference"):
        ft.batch_loss(start, ws, cfg, only)


def test_pool_batches_visit_every_pool_row_once_per_pass():
    pool = tuple(np.arange(10 * k).reshape(10, k) for k in (2, 2, 6, 3, 3, 2))
    key = jax.random.key(0)
    rows = np.concatenate([ft._pool_batch(pool, key, it, 4)[0][:, 0] // 2 for it in range(5)])  # 20 rows: 2 passes
    assert sorted(rows[:10]) == list(range(10)) and sorted(rows[10:]) == list(range(10))
    assert list(rows[:10]) != list(range(10))  # shuffled
    np.testing.assert_array_equal(
        rows, np.concatenate([ft._pool_batch(pool, key, it, 4)[0][:, 0] // 2 for it in range(5)])
    )


def test_hard_workspaces_keep_collisions_and_near_misses():
    # Episode 0 drives straight into an obstacle, episode 1 passes it with 0.05 of
    # clearance, episode 2 has a free path.
    ws = jaxnav.make_workspaces(
        [[3.0, 12.0], [3.0, 12.0], [3.0, 12.0]],
        [[27.0, 12.0], [27.0, 12.0], [27.0, 12.0]],
        [[[15.0, 12.0]], [[15.0, 14.55]], [[15.0, 20.0]]],
        [[2.0], [2.0], [2.0]],
    )
    cfg = jaxnav.SimConfig(steps=2000, save_every=0, robot_radius=0.5)
    hard, summary = ft.hard_workspaces(jaxnav.StraightController(), ws, cfg, clearance=0.1)
    np.testing.assert_allclose(np.asarray(hard.centers)[:, 0, 1], [12.0, 14.55], rtol=1e-6)
    assert summary.n == 3 and summary.collision_rate == pytest.approx(1 / 3)


def test_every_training_batch_is_fresh_draws_then_pool_rows():
    wcfg = jaxnav.WorkspaceConfig()
    pool = jaxnav.sample_workspaces(jax.random.key(9), 5, wcfg)
    key = jax.random.key(0)
    batches = list(ft._training_batches(key, 8, 3, wcfg, pool=pool, pool_fraction=0.5))
    assert len(batches) == 3 and all(a.shape[0] == 8 for b in batches for a in b)
    # The fresh halves are consecutive rows of one sampler draw (4 rows an iteration) ...
    group = ft.SAMPLE_BLOCK // 4
    drawn = [np.asarray(a) for a in jaxnav.sample_workspaces(jax.random.fold_in(key, 0), group * 4, wcfg)]
    pool = [np.asarray(a) for a in pool]
    pool_key = jax.random.fold_in(key, 2**31 - 1)
    for it, b in enumerate(batches):
        rows = ft._pool_batch(tuple(pool), pool_key, it, 4)
        for j, col in enumerate(b):
            np.testing.assert_array_equal(col[:4], drawn[j][4 * it : 4 * it + 4])
            # ... and the other halves go through the pool in passes (`_pool_batch`).
            np.testing.assert_array_equal(col[4:], rows[j])
    without = list(ft._training_batches(key, 8, 2, wcfg))
    np.testing.assert_array_equal(without[1][0], drawn[0][8:16])
    only = next(iter(ft._training_batches(key, 8, 1, wcfg, pool=tuple(pool), pool_fraction=1.0)))
    assert set(map(tuple, only[0])) <= set(map(tuple, pool[0]))
    with pytest.raises(jaxnav.JaxnavError, match="pool_fraction"):
        ft._training_batches(key, 8, 3, wcfg, pool=tuple(pool), pool_fraction=1.5)
    with pytest.raises(jaxnav.JaxnavError, match="pool_fraction"):
        ft.finetune(_mlp(2), key, fc=FC, pool=tuple(pool), pool_fraction=1.5, progress=False)


@pytest.mark.slow  # a fine-tuning run; the batches it trains on are checked above
def test_finetune_with_a_pool_mixes_it_into_every_batch():
    ctl = _mlp(2)
    fc = FC
    pool = jaxnav.sample_workspaces(jax.random.key(9), 5, jaxnav.WorkspaceConfig())
    tuned, hist = ft.finetune(ctl, jax.random.key(0), fc=fc, pool=pool, pool_fraction=0.5, progress=False)
    assert len(hist["loss"]) == 3 and all(np.isfinite(hist["loss"]))
    assert jax.tree.structure(tuned) == jax.tree.structure(ctl)
    assert any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(tuned.ann1), jax.tree.leaves(ctl.ann1)))


def test_a_failed_episode_keeps_paying_its_last_cost():
    # Straight towards the target through an obstacle: a collision early in the horizon.
    ws = tuple(_ws())
    cfg = jaxnav.SimConfig(dt=0.1, steps=200, save_every=0)
    ctl = jaxnav.StraightController()
    held = ft.FinetuneConfig(steps=200, window=50)
    dropped = ft.FinetuneConfig(steps=200, window=50, hold_failures=False)
    out = jaxnav.rollout(jaxnav.make_workspaces(*[np.asarray(a) for a in ws[:4]]), ctl, cfg)
    assert list(np.asarray(out.status)) == [jaxnav.Status.COLLIDED] * 2
    # Without holding, colliding early would save the time cost of the remaining steps.
    assert float(ft.batch_loss(ctl, ws, cfg, held)) > float(ft.batch_loss(ctl, ws, cfg, dropped)) + 0.1


def test_min_barrier_is_the_barrier_of_the_closest_approach():
    # Straight along y = 12 past an obstacle whose inflated edge is 0.05 away at x = 15
    # (centre 14.55, radius 2, robot 0.5); the walls are further than 2 everywhere.
    ws = jaxnav.make_workspaces([[3.0, 12.0]], [[27.0, 12.0]], [[[15.0, 14.55]]], [[2.0]])
    cfg = jaxnav.SimConfig(dt=0.05, steps=600, save_every=0, robot_radius=0.5)
    ctl = jaxnav.StraightController()
    fc = ft.FinetuneConfig(steps=600, window=100, w_progress=0.0, w_time=0.0, w_clearance=1.0)
    by_min = dataclasses.replace(fc, barrier="min", margin=0.3, softness=0.05)
    loss = float(ft.batch_loss(ctl, tuple(ws), cfg, by_min))
    c_min = 0.3 - 0.05 * np.log(np.expm1(loss / 0.05))
    # Sampled every <= 3 * 0.05 of path, the closest sample is within 0.0011 of the true 0.05.
    assert 0.05 - 1e-4 <= c_min <= 0.0512
    # The mean barrier over the whole pass is much smaller: most steps are far away.
    mean = float(ft.batch_loss(ctl, tuple(ws), cfg, dataclasses.replace(by_min, barrier="mean")))
    assert mean < 0.25 * loss
    with pytest.raises(jaxnav.JaxnavError, match="barrier"):
        dataclasses.replace(fc, barrier="max").check()
    with pytest.raises(jaxnav.JaxnavError, match="w_time"):
        dataclasses.replace(fc, w_time=-1.0).check()


@pytest.mark.slow  # one fine-tuning run per mask
def test_tune_masks_move_only_what_they_name():
    ctl = jaxnav.strong_leaves(_mlp(3))
    fc = ft.FinetuneConfig(iterations=3, batch=8, steps=40, window=20, lr=1e-2, margin=3.0)
    only_scale, hist = ft.finetune(ctl, jax.random.key(4), fc=fc, trainable=ft.tune_mask("eps_max"), progress=False)
    assert float(only_scale.eps_max) != float(ctl.eps_max)
    assert hist["eps_max"][-1] == float(only_scale.eps_max) and len(hist["eps_max"]) == 3
    for a, b in zip(jax.tree.leaves((only_scale.ann1, only_scale.ann2)), jax.tree.leaves((ctl.ann1, ctl.ann2))):
        np.testing.assert_array_equal(a, b)
    # The other masks, leaf by leaf (finetune applies any mask the same way).
    outputs = ft.tune_mask("outputs")(ctl)
    assert outputs.ann1.layers == [(False, False), (True, True)] == outputs.ann2.layers
    assert outputs.eps_max is False and outputs.ann1.scale is False
    both = ft.tune_mask("weights+eps_max")(ctl)
    assert both.eps_max is True and both.ann2.layers == [(True, True), (True, True)] and both.ann2.offset is False
    assert ft.tune_mask("weights")(ctl) == ft.default_trainable(ctl)
    with pytest.raises(jaxnav.JaxnavError, match="tune"):
        ft.tune_mask("everything")
    with pytest.raises(jaxnav.JaxnavError, match="MLPController"):
        ft.tune_mask("eps_max")(jaxnav.TeacherController())


@pytest.mark.slow  # a second compilation of the update; the mixed batch above is the usual path
def test_finetune_with_batches_from_the_pool_only():
    fc = ft.FinetuneConfig(iterations=2, batch=8, steps=40, window=20)
    pool = jaxnav.sample_workspaces(jax.random.key(9), 5, jaxnav.WorkspaceConfig())
    ctl = _mlp(2)
    only_pool, hist = ft.finetune(ctl, jax.random.key(1), fc=fc, pool=pool, pool_fraction=1.0, progress=False)
    assert jax.tree.structure(only_pool) == jax.tree.structure(ctl) and all(np.isfinite(hist["loss"]))


def test_the_loss_rolls_out_without_the_scalariser(monkeypatch):
    """`episode_loss` builds its dynamics, the anchor's too, with `GRADIENT_OPTIONS`."""
    assert ft.GRADIENT_OPTIONS.scalarize is False
    seen = []
    real = ft.episode_dynamics

    def spy(ws1, controller, cfg, robot, options):
        seen.append(options.scalarize)
        return real(ws1, controller, cfg, robot, options)

    monkeypatch.setattr(ft, "episode_dynamics", spy)
    ctl = _mlp(1)
    cfg = jaxnav.SimConfig(dt=0.1, steps=8, save_every=0)
    fc = ft.FinetuneConfig(steps=8, window=4, w_anchor=1.0)
    jax.make_jaxpr(ft.batch_loss, static_argnums=(2, 3, 4))(ctl, tuple(_ws()), cfg, fc, None, ctl)
    assert seen == [False, False]
