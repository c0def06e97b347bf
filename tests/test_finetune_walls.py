"""Fine-tuning with walls and the aware encoding: gradients through the wall selection, the
failures selection rule, and the whole pipeline (train split, val selection) on a small size."""

import importlib.util
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav.learn import _finetune as ft
from jaxnav.learn._mlp import MLPController
from jaxnav.learn._nn import init_mlp, make_net
from jaxnav.runs._suites import SUITES, sample_suite
from jaxnav.sim import _workspace as workspace

ROOT = Path(__file__).resolve().parents[1]


def _aware(seed=0, width=3):
    k1, k2 = jax.random.split(jax.random.key(seed))
    return MLPController(make_net(init_mlp(k1, (4, width, 1))), make_net(init_mlp(k2, (4, width, 1))), encoding="aware")


@pytest.mark.slow  # float64 compilations of the walled loss and its gradient
def test_gradient_through_the_walls_matches_finite_differences_float64():
    with jax.enable_x64(True):
        ctl = jax.tree.map(lambda x: jnp.asarray(x, jnp.float64), _aware())
        ws = jaxnav.make_workspaces(
            [[1.2, 6.0], [3.0, 23.6]], [[1.5, 20.0], [25.0, 23.0]], [[[8.0, 12.0]], [[14.0, 20.0]]], [[1.5], [2.0]]
        )
        ws = tuple(jnp.asarray(a, jnp.float64) if a.dtype != bool else a for a in ws)
        cfg = jaxnav.SimConfig(dt=0.1, steps=40, save_every=0, walls=True)
        fc = ft.FinetuneConfig(steps=40, window=40, margin=3.0, softness=0.5)
        loss = jax.jit(lambda c: ft.batch_loss(c, ws, cfg, fc))
        plain = jax.jit(lambda c: ft.batch_loss(c, ws, cfg.replace(walls=False), fc))
        assert abs(float(loss(ctl)) - float(plain(ctl))) > 1e-6  # the walls change the closed loop
        g = jax.tree.leaves(jax.jit(jax.grad(loss))(ctl))
        leaves, treedef = jax.tree.flatten(ctl)
        rng = np.random.default_rng(1)
        for li in (0, 1, 4, 5):
            leaf = np.asarray(leaves[li])
            idx = tuple(rng.integers(0, s) for s in leaf.shape)
            h = 1e-6
            plus, minus = leaf.copy(), leaf.copy()
            plus[idx] += h
            minus[idx] -= h
            lp = loss(jax.tree.unflatten(treedef, leaves[:li] + [jnp.asarray(plus)] + leaves[li + 1 :]))
            lm = loss(jax.tree.unflatten(treedef, leaves[:li] + [jnp.asarray(minus)] + leaves[li + 1 :]))
            np.testing.assert_allclose(np.asarray(g[li])[idx], (lp - lm) / (2 * h), rtol=1e-5, atol=1e-9)


def test_failures_selection_counts_every_failure():
    start = ((0.90, 0.80), (0.05, 0.10))  # (successes per set, collisions per set)
    best = ((0.95, 0.85), (0.05, 0.10))
    fewer_collisions = ((0.91, 0.81), (0.00, 0.05))  # fewer collisions, fewer successes than `best`
    assert ft._better(fewer_collisions, best, start, "collisions")
    assert not ft._better(fewer_collisions, best, start, "failures")
    assert ft._better(best, fewer_collisions, start, "failures")
    assert not ft._better(((0.89, 0.99), (0.0, 0.0)), start, start, "collisions")  # below the start on one set
    with pytest.raises(jaxnav.JaxnavError, match="select"):
        ft.finetune(_aware(), jax.random.key(0), select="best")


@pytest.mark.slow  # end to end; the walls' gradient is checked above, the pool and validation in test_finetune.py
def test_finetune_with_walls_on_the_suites_train_split(monkeypatch):
    monkeypatch.setattr(workspace, "SAMPLE_BLOCK", 64)
    names = ("default-8", "near-target")
    parts = [sample_suite(s, 0, 8, split="train") for s in names]
    pool = jaxnav.Workspace(*(jnp.concatenate(c) for c in zip(*parts)))
    base = jaxnav.SimConfig(walls=True)
    val = []
    for s in names:
        vws = sample_suite(s, 0, 16, split="val")
        vcfg = SUITES[s].sim_config(base)
        val.append((vws, vcfg.replace(steps=jaxnav.horizon_steps(vws, vcfg, 1.0), save_every=0)))
    fc = ft.FinetuneConfig(iterations=2, batch=4, steps=60, window=30, lr=1e-2)
    ctl = jaxnav.strong_leaves(_aware())
    tuned, hist = ft.finetune(
        ctl,
        jax.random.key(1),
        cfg=base.replace(target_radius=0.5),
        ws_config=jaxnav.WorkspaceConfig(),
        fc=fc,
        val=val,
        val_every=1,
        pool=pool,
        pool_fraction=1.0,
        select="failures",
        progress=False,
    )
    assert len(hist["loss"]) == 2 and np.all(np.isfinite(hist["loss"]))
    assert hist["val_iteration"] == [0, 1, 2] and len(hist["val_success"][0]) == 2
    best = hist["best_iteration"]
    sums = [sum(s) for s in hist["val_success"]]
    assert sums[best] == max(sums) and sums.index(max(sums)) == best  # the first iterate with the most successes
    if best == 0:
        assert all(bool(jnp.all(a == b)) for a, b in zip(jax.tree.leaves(tuned), jax.tree.leaves(ctl)))


@pytest.mark.slow
def test_study_script_quick(tmp_path):
    spec = importlib.util.spec_from_file_location("finetune_walls", ROOT / "experiments" / "finetune_walls.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["finetune_walls"] = mod
    spec.loader.exec_module(mod)
    out = tmp_path / "fw.json"
    assert mod.main(["--quick", "--suites", "default-8,near-target", "--out", str(out)]) == 0
    for name in ("fw.json", "fw.md", "fw.png", "mlp_aware_imitation.npz", "mlp_aware_finetuned.npz"):
        assert (tmp_path / name).exists()
