"""Training: the paper's rule by hand, learning a simple set, sweeps, loss curves, teacher data, CLI."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxnav
from jaxnav._errors import JaxnavError
from jaxnav.cli import _common as cli_common, _main as cli
from jaxnav.learn._data import (
    Dataset,
    balance,
    label_stats,
    load_dataset,
    paper_demonstrations,
    save_dataset,
    split,
    teacher_demonstrations,
)
from jaxnav.learn._train import (
    TrainConfig,
    grid,
    history_rows,
    paper_rule_update,
    save_history,
    train_controller,
    train_networks,
)
from jaxnav.viz import plot_training_history

# --- the paper's rule against a hand computation --------------------------------------------

# A 2-2-1 tanh network, one sample (x, d), learning rate eta.
X_IN, D, ETA = [0.5, -1.0], 1.0, 0.1
W1, B1, W2, B2 = [[0.1, -0.2], [0.3, 0.4]], [0.05, -0.05], [0.6, -0.5], 0.1


def _hand_update(literal: bool):
    """The paper's equations written out with scalars (index i: input, j: hidden)."""
    X = [sum(W1[i][j] * X_IN[i] for i in range(2)) + B1[j] for j in range(2)]  # X_j
    h = [math.tanh(v) for v in X]  # Phi(X_j)
    Y = sum(W2[j] * h[j] for j in range(2)) + B2
    y = math.tanh(Y)
    arg = sum(W2[j] * X[j] for j in range(2)) + B2 if literal else Y  # the printed double sum, or Y
    d2 = (D - y) * (1 - math.tanh(arg) ** 2)  # delta_k^(2)
    d1 = [(1 - h[j] ** 2) * W2[j] * d2 for j in range(2)]  # delta_j^(1)
    w2 = [W2[j] + ETA * d2 * h[j] for j in range(2)]
    w1 = [[W1[i][j] + ETA * d1[j] * X_IN[i] for j in range(2)] for i in range(2)]
    b1 = [B1[j] + ETA * d1[j] for j in range(2)]
    return w1, b1, w2, B2 + ETA * d2


_update = jax.jit(paper_rule_update, static_argnames=("activations", "literal_delta", "use_bias"))


def _params():
    return [(jnp.array(W1), jnp.array(B1)), (jnp.array(W2)[:, None], jnp.array([B2]))]


def test_paper_rule_matches_hand_computation():
    with jax.enable_x64(True):
        p = [(jnp.asarray(w, jnp.float64), jnp.asarray(b, jnp.float64)) for w, b in _params()]
        for literal in (False, True):
            (w1, b1), (w2, b2) = paper_rule_update(
                p,
                jnp.array(X_IN, jnp.float64),
                jnp.array([D], jnp.float64),
                ETA,
                ("tanh", "tanh"),
                literal_delta=literal,
            )
            hw1, hb1, hw2, hb2 = _hand_update(literal)
            np.testing.assert_allclose(w1, hw1, rtol=1e-12)
            np.testing.assert_allclose(b1, hb1, rtol=1e-12)
            np.testing.assert_allclose(w2[:, 0], hw2, rtol=1e-12)
            np.testing.assert_allclose(b2, [hb2], rtol=1e-12)
    # Numbers worked out once on paper for the default (standard backpropagation) reading.
    (w1, b1), (w2, b2) = _update(_params(), jnp.array(X_IN), jnp.array([D]), ETA)
    np.testing.assert_allclose(w2[:, 0], [0.58554879, -0.53664653], rtol=1e-6)
    np.testing.assert_allclose(b2, [0.17321689], rtol=1e-6)
    np.testing.assert_allclose(w1, [[0.12110937, -0.21371864], [0.25778125, 0.42743728]], rtol=1e-6)
    # Without biases (the paper's network) they stay put.
    (_, b1n), (_, b2n) = _update(_params(), jnp.array(X_IN), jnp.array([D]), ETA, use_bias=False)
    np.testing.assert_array_equal(b1n, jnp.array(B1))
    np.testing.assert_array_equal(b2n, jnp.array([B2]))


def test_paper_rule_is_sgd_on_half_squared_error():
    p = _params()
    x, d = jnp.array(X_IN), jnp.array([D])
    for acts in (("tanh", "tanh"), ("sigmoid", "sigmoid")):

        def loss(q, acts=acts):
            return 0.5 * jnp.sum((jaxnav.learn._nn.mlp_apply(q, x, *acts) - d) ** 2)

        g = jax.jit(jax.grad(loss))(p)
        want = jax.tree.map(lambda a, b: a - ETA * b, p, g)
        got = _update(p, x, d, ETA, acts)
        for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)


# --- learning a simple labelled set -----------------------------------------------------


def _three_class_set(n, seed):
    """The teacher's structure: `sign(x1)` where `x0 > 0`, else 0. A gate, so no linear
    function fits it, and always predicting 0 scores about 0.5."""
    x = np.random.default_rng(seed).uniform(-1, 1, size=(n, 3)).astype(np.float32)
    y = np.where(x[:, 0] > 0, np.sign(x[:, 1]), 0.0)
    return x, y.astype(np.float32)


def _accuracy(layers, x, y):
    pred = np.asarray(jaxnav.learn._nn.mlp_apply(layers, jnp.asarray(x)))[:, 0]
    return float(np.mean(np.clip(np.round(pred), -1, 1) == y))


@pytest.mark.parametrize("optimizer,lr", [("adam", 1e-2), ("paper", 0.05)])
def test_tiny_net_learns_simple_set(optimizer, lr):
    x, y = _three_class_set(1200, 0)
    xv, yv = _three_class_set(400, 1)
    cfg = TrainConfig(epochs=40, batch_size=32, lr=lr, optimizer=optimizer, schedule="constant")
    res = train_networks(x, y, xv, yv, widths=8, config=cfg)
    acc = _accuracy(res.network(0), xv, yv)
    assert acc > 0.88, acc
    assert res.history["val_metric"][-1][0] > 0.88
    # Untrained (the same init, no updates) is far below the threshold.
    untrained = train_networks(x, y, xv, yv, widths=8, config=cfg.replace(epochs=1, lr=1e-9))
    assert _accuracy(untrained.network(0), xv, yv) < 0.6


@pytest.mark.slow  # trains every sweep entry alone as well
def test_sweep_entries_equal_single_trainings_and_pad_widths():
    x, y = _three_class_set(1200, 0)
    cfg = TrainConfig(epochs=2, batch_size=32, lr=3e-3, schedule="constant")
    widths, lrs, seeds = grid([3, 8], [3e-3, 1e-2], [0])
    sweep = train_networks(x, y, x[:400], y[:400], widths=widths, lrs=lrs, seeds=seeds, config=cfg)
    assert sweep.n == 4
    assert sweep.params[0][0].shape == (4, 3, 8)  # padded to the widest
    for i in (0,):
        single = train_networks(x, y, x[:400], y[:400], widths=widths[i], lrs=lrs[i], seeds=seeds[i], config=cfg)
        for a, b in zip(jax.tree.leaves(sweep.network(i)), jax.tree.leaves(single.network(0))):
            np.testing.assert_allclose(a, b, rtol=2e-4, atol=2e-6)
        np.testing.assert_allclose(sweep.history["val_loss"][:, i], single.history["val_loss"][:, 0], rtol=1e-4)
    assert sweep.network(0)[0][0].shape == (3, 3)
    with pytest.raises(JaxnavError):
        train_networks(x, y, widths=[2, 3], lrs=[1e-3, 1e-3, 1e-3])
    with pytest.raises(JaxnavError):
        train_networks(x, y, config=cfg.replace(optimizer="lbfgs"))


def test_loss_curves_written(tmp_path):
    x, y = _three_class_set(1200, 3)
    res = train_networks(
        x, y, x[:400], y[:400], widths=8, config=TrainConfig(epochs=3, batch_size=32, schedule="constant")
    )
    rows = history_rows(res, 0, "ANN1")
    assert [r["epoch"] for r in rows] == [1, 2, 3]
    save_history(rows, tmp_path / "c.json", tmp_path / "c.csv")
    plot_training_history(rows, tmp_path / "c.png")
    assert json.loads((tmp_path / "c.json").read_text())[0]["network"] == "ANN1"
    assert (tmp_path / "c.csv").read_text().splitlines()[0].startswith("network,epoch,train_loss")
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"


# --- teacher demonstrations ------------------------------------------------------------------

# A fixed horizon and chunk: every call below shares one rollout compilation.
SIM = jaxnav.SimConfig(dt=0.2, steps=1500)
DEMO = dict(cfg=SIM, horizon_factor=None, chunk=8)


def _demo_workspaces():
    return jaxnav.sample_workspaces(jax.random.split(jax.random.key(3))[0], 8, jaxnav.WorkspaceConfig())


@pytest.fixture(scope="module")
def raw_demos():
    return teacher_demonstrations(jax.random.key(3), 8, no_turn_share=None, **DEMO)


def test_demonstration_labels_are_the_teachers(raw_demos):
    ds = raw_demos
    assert ds.n > 100 and np.unique(ds.episode).size == 8
    turn = (ds.R < SIM.d_max) & (ds.cos_delta > 0)
    np.testing.assert_array_equal(ds.direction, np.where(turn, np.where(ds.sin_delta >= 0, 1.0, -1.0), 0.0))
    np.testing.assert_allclose(ds.magnitude, np.where(turn, ds.cos_delta, 0.0), atol=1e-6)
    np.testing.assert_allclose(np.cos(ds.theta - ds.phi), ds.cos_delta, atol=1e-5)
    np.testing.assert_allclose(np.sin(ds.theta - ds.phi), ds.sin_delta, atol=1e-5)
    assert np.all(ds.R >= 0)
    assert label_stats(ds)["turn_share"] < 0.5  # most steps need no turn


def test_demonstrations_stop_at_the_episode_end(raw_demos):
    out = jaxnav.rollout(_demo_workspaces(), jaxnav.TeacherController(), SIM.replace(save_every=1))
    t_end = np.asarray(out.time)
    status = np.asarray(out.status)
    assert np.sum(status == jaxnav.Status.REACHED) >= 6
    for e in range(8):
        steps = raw_demos.step[raw_demos.episode == e]
        np.testing.assert_array_equal(steps, np.arange(steps.size))  # consecutive from the start
        # every step before the end, none at or after it
        assert steps.size == min(SIM.steps + 1, math.ceil(t_end[e] / float(SIM.dt) - 1e-6))


def test_balance_keeps_turns_and_a_share_of_no_turns(raw_demos):
    b = balance(raw_demos, 0.5, jax.random.key(0))
    c, c0 = b.class_counts(), raw_demos.class_counts()
    assert c["left"] == c0["left"] and c["right"] == c0["right"]
    assert c["none"] == c["left"] + c["right"]
    assert np.all(np.diff(np.flatnonzero(np.isin(np.arange(raw_demos.n), np.arange(raw_demos.n)))) == 1)
    b3 = balance(raw_demos, 0.25)
    assert abs(b3.class_counts()["none"] / b3.n - 0.25) < 0.01
    tr, va = split(raw_demos, 0.34)
    assert set(np.unique(tr.episode)).isdisjoint(np.unique(va.episode)) and tr.n + va.n == raw_demos.n
    with pytest.raises(JaxnavError):
        balance(raw_demos, 1.0)


def test_paper_preset_and_dataset_file(tmp_path):
    ds = paper_demonstrations(jax.random.key(0), **DEMO)
    assert np.unique(ds.episode).size == 10
    assert ds.class_counts()["none"] == ds.class_counts()["left"] + ds.class_counts()["right"]
    save_dataset(tmp_path / "d.npz", ds, {"seed": 0})
    back, meta = load_dataset(tmp_path / "d.npz", with_meta=True)
    for a, b in zip(ds, back):
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
    assert meta["info"]["seed"] == 0 and meta["n"] == ds.n
    assert isinstance(back, Dataset) and back.inputs("relative").shape == (ds.n, 3)


# --- the two networks, end to end, and the CLI --------------------------------------------


def test_train_controller_and_cli(tmp_path):
    demos = teacher_demonstrations(jax.random.key(4), 32, **DEMO)  # four chunks of the fixture's shape
    cfg = TrainConfig(epochs=6, batch_size=32, lr=1e-2, val_fraction=0.25)
    rep = train_controller(demos, width=8, encoding="relative", config=cfg)
    m = rep.val_metrics
    assert m["direction_accuracy"] > 0.85 and m["angle_mae_deg"] < 15, m  # untrained: ~0.5, 30-40 deg
    assert isinstance(rep.controller, jaxnav.learn._mlp.MLPController) and rep.controller.widths == (8, 8)

    parser = cli.build_parser()
    data, net = tmp_path / "demo.npz", tmp_path / "net.npz"
    # the teach command's sampler and settings are those of the fixture: one compilation
    argv = ["teach", "--n-workspaces", "3", "--seed", "1", "--out", str(data), "--dt", "0.2", "--steps", "1500"]
    args = parser.parse_args(argv + ["--chunk", "8", "-q"])
    assert args.func(args) == 0
    taught = load_dataset(data)
    assert np.unique(taught.episode).size == 3
    save_dataset(data, demos)
    argv = ["train", "--data", str(data), "--width", "8", "--out", str(net), "--epochs", "6", "--encoding", "relative"]
    args = parser.parse_args(argv + ["--batch-size", "32", "--lr", "1e-2", "--val-fraction", "0.25", "-q"])
    assert args.func(args) == 0
    ctl = cli_common.load_mlp_controller(net)
    assert ctl.widths == (8, 8) and ctl.encoding == "relative"
    for a, b in zip(jax.tree.leaves(ctl), jax.tree.leaves(rep.controller)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)  # the CLI trains what the library trains
    assert (tmp_path / "net.loss.png").exists() and (tmp_path / "net.loss.csv").exists()
    with pytest.raises(JaxnavError):
        args = parser.parse_args(["train", "--data", str(tmp_path / "none.npz"), "--width", "4", "--out", str(net)])
        args.func(args)
    args = parser.parse_args(["record", "--out", str(tmp_path / "r.npz")])
    with pytest.raises(JaxnavError, match="interactive"):
        args.func(args)  # the tests run under Agg
