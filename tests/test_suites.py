"""The hard world suites: determinism, splits, each suite's defining property, evaluation, CLI, sign test."""

from __future__ import annotations

import csv
import json
import math

import jax
import numpy as np
import pytest
from _cli import run
from hypothesis import given, settings, strategies as st

import jaxnav
from jaxnav import viz
from jaxnav._errors import JaxnavError
from jaxnav.runs import _suites as suites
from jaxnav.runs._suites import SUITES, decode_statuses, encode_statuses, paired_sign_test, sample_suite, sign_test_p
from jaxnav.sim import _workspace as workspace
from jaxnav.sim._status import Status
from jaxnav.sim._workspace import validate_geometry

N = 64  # worlds per draw in these tests
BLOCK = 128  # a smaller sampling block: every suite draws and compiles in well under a second


@pytest.fixture(autouse=True)
def small_block(monkeypatch):
    monkeypatch.setattr(workspace, "SAMPLE_BLOCK", BLOCK)


def _arrays(ws):
    return [np.asarray(a) for a in ws]


def _same(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(_arrays(a), _arrays(b)))


def _pairs(ws) -> set:
    """Each world's start and target, as a hashable row (worlds are identified by them)."""
    return {tuple(r) for r in np.concatenate([np.asarray(ws.start), np.asarray(ws.target)], axis=1).tolist()}


def _clearance(p, ws, rt):
    """`[B, K]` clearance of points `p [B, 2]` from every obstacle inflated by `rt` (inf for masked slots)."""
    d = np.linalg.norm(np.asarray(p)[:, None] - np.asarray(ws.centers), axis=-1) - np.asarray(ws.radii) - rt
    return np.where(np.asarray(ws.mask), d, np.inf)


# ----------------------------------------------------------------------------- determinism and splits


@pytest.mark.parametrize("name", list(SUITES))
def test_suite_is_deterministic_and_splits_are_disjoint(name):
    s = SUITES[name]
    a = sample_suite(name, jax.random.key(0), N)
    assert a.batch_size == N
    assert _same(a, sample_suite(name, jax.random.key(0), N))  # same key, same bits
    assert _same(a, sample_suite(name, 0, N))  # an int seed is jax.random.key(seed)
    other = sample_suite(name, jax.random.key(1), N)
    assert not _same(a, other)
    train = sample_suite(name, jax.random.key(0), N, split="train")
    val = sample_suite(name, jax.random.key(0), N, split="val")
    assert _same(a, sample_suite(name, jax.random.key(0), N, split="test"))  # test is the default
    assert not (_pairs(train) & _pairs(a)) and not (_pairs(val) & _pairs(a)) and not (_pairs(train) & _pairs(val))
    # A prefix of a larger draw (over two sampling blocks).
    big = sample_suite(name, jax.random.key(0), BLOCK + 3)
    assert _same(a, big[:N])
    for ws in (a, train, big):
        validate_geometry(ws, robot_radius=s.robot_radius, target_radius=s.target_radius)


def test_suites_draw_different_worlds_for_the_same_key():
    a = sample_suite("default-8", jax.random.key(0), N)
    b = sample_suite("near-target", jax.random.key(0), N)
    assert not (_pairs(a) & _pairs(b))
    # and neither is the plain sampler's draw for that key
    assert not _same(a, jaxnav.sample_workspaces(jax.random.key(0), N))


def test_split_keys_differ():
    keys = {s: np.asarray(jax.random.key_data(suites.split_key("dense-16", 3, s))).tobytes() for s in suites.SPLITS}
    assert len(set(keys.values())) == 3


# ----------------------------------------------------------------------------- defining properties


def test_default_and_dense_suites():
    for name, k in (("default-8", 8), ("dense-16", 16), ("dense-24", 24)):
        s = SUITES[name]
        assert s.world == jaxnav.WorkspaceConfig(n_obstacles=(k, k))
        assert s.sim_config() == jaxnav.SimConfig()
        ws = sample_suite(name, 0, N)
        assert ws.max_obstacles == k and np.asarray(ws.mask).all()
        c, r = np.asarray(ws.centers), np.asarray(ws.radii)
        gap = np.linalg.norm(c[:, :, None] - c[:, None], axis=-1) - r[:, :, None] - r[:, None]
        gap[:, np.arange(k), np.arange(k)] = np.inf
        assert gap.min() >= s.world.obstacle_gap - 1e-5  # non-overlapping, the gap kept


def test_near_target_targets_lie_within_d_max_of_an_inflated_obstacle():
    s = SUITES["near-target"]
    cfg = s.sim_config()
    assert cfg.target_radius == 0.5 and s.world.target_max_clearance == pytest.approx(cfg.d_max - 0.5)
    ws = sample_suite("near-target", 0, 4 * N)
    clear = _clearance(ws.target, ws, s.robot_radius).min(axis=1)  # of the target centre
    assert clear.max() <= cfg.d_max + 1e-5
    assert clear.min() >= s.world.clearance + s.target_radius - 1e-5
    # The plain sampler puts many targets farther out: the bound is what makes the suite.
    plain = jaxnav.sample_workspaces(jax.random.key(0), 4 * N, jaxnav.WorkspaceConfig(target_radius=0.5))
    assert (_clearance(plain.target, plain, s.robot_radius).min(axis=1) > cfg.d_max).mean() > 0.3


def test_target_max_clearance_is_checked():
    with pytest.raises(JaxnavError, match="target_max_clearance"):
        jaxnav.WorkspaceConfig(target_max_clearance=0.1).check()  # below `clearance`
    with pytest.raises(JaxnavError, match="at least one obstacle"):
        jaxnav.WorkspaceConfig(n_obstacles=(0, 4), target_max_clearance=2.0).check()


def test_overlapping_suite_has_overlaps_and_its_settings():
    s = SUITES["overlapping"]
    cfg = s.sim_config()
    assert (cfg.target_radius, cfg.robot_radius, cfg.v0) == (0.5, 0.2, 4.0)
    ws = sample_suite("overlapping", 0, N)
    c, r = np.asarray(ws.centers), np.asarray(ws.radii)
    assert r.min() >= 0.5 - 1e-6 and r.max() <= 2.5 + 1e-6 and ws.max_obstacles == 8
    gap = np.linalg.norm(c[:, :, None] - c[:, None], axis=-1) - r[:, :, None] - r[:, None]
    gap[:, np.arange(8), np.arange(8)] = np.inf
    assert (gap.min(axis=(1, 2)) < 0).mean() > 0.5  # most worlds have overlapping disks
    for p, extra in ((ws.start, 0.0), (ws.target, s.target_radius)):
        assert _clearance(p, ws, s.robot_radius).min() - extra >= 0.5 - 1e-5


def test_clusters_suite_groups_overlapping_disks():
    s = SUITES["clusters"]
    w = s.world
    ws = sample_suite("clusters", 0, N)
    assert ws.max_obstacles == w.n_clusters * w.disks_per_cluster
    c = np.asarray(ws.centers).reshape(N, w.n_clusters, w.disks_per_cluster, 2)
    r = np.asarray(ws.radii).reshape(N, w.n_clusters, w.disks_per_cluster)
    mid = c.mean(axis=2, keepdims=True)  # the disks of a cluster lie within 2 spreads of each other
    assert np.linalg.norm(c - mid, axis=-1).max() <= 2 * w.spread + 1e-5
    gap = np.linalg.norm(c[:, :, :, None] - c[:, :, None], axis=-1) - r[..., :, None] - r[..., None, :]
    i = np.arange(w.disks_per_cluster)
    gap[..., i, i] = np.inf
    assert (gap.min(axis=(2, 3)) < 0).mean() > 0.5  # most clusters have overlapping disks


def test_narrow_gaps_suite_has_one_closed_row_with_narrow_gaps():
    s = SUITES["narrow-gaps"]
    w = s.world
    ws = sample_suite("narrow-gaps", 0, 4 * N)
    diameter = 2 * s.robot_radius
    h = w.size[1]
    for i in range(ws.batch_size):
        m = np.asarray(ws.mask[i])
        c, r = np.asarray(ws.centers[i])[m], np.asarray(ws.radii[i])[m]
        order = np.argsort(c[:, 1])
        c, r = c[order], r[order]
        assert np.allclose(c[:, 0], c[0, 0])  # one vertical row
        x_row = c[0, 0]
        gaps = np.linalg.norm(np.diff(c, axis=0), axis=-1) - r[:-1] - r[1:]
        assert gaps.min() >= w.gap_range[0] * diameter - 1e-4
        assert gaps.max() <= w.gap_range[1] * diameter + 1e-4
        assert c[0, 1] - r[0] <= 1e-5 and c[-1, 1] + r[-1] >= h - 1e-4  # no way round the row
        sx, tx = float(ws.start[i, 0]), float(ws.target[i, 0])
        assert (sx - x_row) * (tx - x_row) < 0  # start and target on opposite sides
    side = np.sign(np.asarray(ws.start[:, 0]) - np.asarray(ws.centers[:, 0, 0]))
    assert 0.2 < (side < 0).mean() < 0.8  # mirrored about half the time


def test_sampler_configs_are_checked():
    with pytest.raises(JaxnavError, match="gap_range"):
        suites.GapRowConfig(gap_range=(0.0, 1.0)).check()
    with pytest.raises(JaxnavError, match="row_x"):
        suites.GapRowConfig(row_x=(10.0, 40.0)).check()
    with pytest.raises(JaxnavError, match="n_clusters"):
        suites.ClusterConfig(n_clusters=0).check()
    with pytest.raises(JaxnavError, match="differs from the world"):
        suites.Suite("x", 1, "", jaxnav.WorkspaceConfig(target_radius=0.5))


def test_sim_config_keeps_the_base_but_the_suite_settings():
    s = SUITES["overlapping"]
    base = jaxnav.SimConfig(dt=0.05, d_max=1.5, steps=7, walls=True)
    cfg = s.sim_config(base)
    assert (cfg.dt, cfg.d_max, cfg.steps, cfg.walls) == (0.05, 1.5, 7, True)
    assert (cfg.target_radius, cfg.robot_radius, cfg.v0) == (0.5, 0.2, 4.0)
    ws = sample_suite("overlapping", 0, 8)
    assert s.horizon(ws) == jaxnav.horizon_steps(ws, s.sim_config(), 2.0)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda: sample_suite("nope", 0, 4), "unknown suite 'nope'"),
        (lambda: sample_suite("default-8", 0, 4, split="dev"), "split"),
        (lambda: sample_suite("default-8", 0, 0), "n: need an integer >= 1, got 0"),
        (lambda: sample_suite("default-8", 0, 2.5), "integer"),
        (lambda: suites.evaluate_suite({}, suites=["default-8"], n=4), "entries"),
        (lambda: suites.evaluate_suite({"t": jaxnav.TeacherController()}, suites=["nope"], n=4), "unknown suite"),
        (lambda: suites.evaluate_suite({"t": jaxnav.TeacherController()}, suites=[], n=4), "at least one suite"),
        (lambda: suites.evaluate_suite({"t": (jaxnav.TeacherController(), 1)}, n=4), "walls must be True"),
        (lambda: suites.evaluate_suite({"t": jaxnav.TeacherController()}, horizon_factor=0, n=4), "horizon_factor"),
        (lambda: suites.named_entries(["paper", "nope"]), "unknown controller 'nope'"),
    ],
)
def test_bad_inputs(call, match):
    with pytest.raises(JaxnavError, match=match):
        call()


# ----------------------------------------------------------------------------- evaluation


@pytest.fixture(scope="module")
def small_result():
    """The paper teacher and the improved one on 24 near-target worlds (two compilations)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(workspace, "SAMPLE_BLOCK", BLOCK)
        entries = suites.named_entries(["paper", "improved"])
        return suites.evaluate_suite(entries, suites=["near-target"], n=24, key=jax.random.key(5))


def test_evaluate_suite_matches_evaluate_on_the_same_worlds(small_result):
    res = small_result
    assert [r["controller"] for r in res.rows] == ["paper", "improved"]
    ws = sample_suite("near-target", jax.random.key(5), 24, split="test")
    s = SUITES["near-target"]
    steps = s.horizon(ws)
    for row in res.rows:
        ctl, walls = suites.named_entries([row["controller"]])[row["controller"]]
        cfg = s.sim_config().replace(steps=steps, walls=walls)
        ref = jaxnav.evaluate(ws, ctl, cfg)
        status = res.statuses["near-target"][row["controller"]]
        assert np.array_equal(status, np.asarray(ref.episodes.status))
        assert row["steps"] == steps and row["n"] == 24 and row["walls"] == walls
        assert row["success_rate"] == pytest.approx(ref.success_rate)
        assert (row["success_lo"], row["success_hi"]) == pytest.approx(ref.success_ci95)
        total = row["success_rate"] + sum(row[f"{f}_rate"] for f in suites.FAILURES)
        assert total == pytest.approx(1.0)
        assert row["success_lo"] <= row["success_rate"] <= row["success_hi"]


def test_suite_result_writers(small_result, tmp_path):
    res = small_result
    paths = res.write(tmp_path, extra={"note": "x"})
    assert [p.name for p in paths] == ["suite.md", "suite.csv", "suite.json", "suite.png"]
    md = (tmp_path / "suite.md").read_text()
    assert "| near-target v1 | paper | no | 24 |" in md and "sign test" in md
    with open(tmp_path / "suite.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["controller"] for r in rows] == ["paper", "improved"]
    data = json.loads((tmp_path / "suite.json").read_text())
    assert data["note"] == "x" and data["split"] == "test"
    st_ = data["statuses"]["near-target"]
    np.testing.assert_array_equal(decode_statuses(st_["paper"]), res.statuses["near-target"]["paper"])
    t = paired_sign_test(decode_statuses(st_["paper"]), decode_statuses(st_["improved"]))
    assert data["sign_tests"][0] == dict(suite="near-target", a="paper", b="improved", **t._asdict())
    assert (tmp_path / "suite.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_figure_with_perfect_and_zero_rates():
    """Shares of exactly 0 and 1 (Wilson bounds at the ends) must give non-negative error bars."""
    rows = []
    for label, k in (("all", 300), ("none", 0)):
        row = dict(suite="s", version=1, controller=label, walls=False, n=300)
        for name in ("success", *suites.FAILURES):
            kk = k if name == "success" else (300 - k if name == "timeout" else 0)
            lo, hi = jaxnav.wilson_interval(kk, 300)
            row.update({f"{name}_rate": kk / 300, f"{name}_lo": lo, f"{name}_hi": hi})
        rows.append(row)
    fig = viz.suite_figure(rows, failures=suites.FAILURES)
    assert len(fig.axes) == 2
    fig.savefig(__import__("io").BytesIO(), format="png")
    assert "| s v1 | all | no | 300 | 100.0 [98.7, 100.0] |" in suites.suite_table(rows)


# ----------------------------------------------------------------------------- sign test


@pytest.mark.parametrize(
    "a_only, b_only, p",
    [
        (0, 0, 1.0),
        (0, 5, 2 / 32),  # 2 * (1/2)^5
        (5, 0, 0.0625),
        (1, 9, 2 * 11 / 1024),  # 2 * (C(10,0) + C(10,1)) / 2^10
        (2, 8, 2 * 56 / 1024),  # 2 * (1 + 10 + 45) / 2^10
        (3, 3, 1.0),  # 2 * 42/64 > 1
        (1, 1, 1.0),
        (0, 1, 1.0),
        (4, 16, 2 * (1 + 20 + 190 + 1140 + 4845) / 2**20),  # 0.01181793...
    ],
)
def test_sign_test_p_known_values(a_only, b_only, p):
    assert sign_test_p(a_only, b_only) == pytest.approx(p, rel=1e-12)


def test_sign_test_large_counts_and_statuses():
    assert sign_test_p(2000, 2000) == 1.0
    assert 0 < sign_test_p(1800, 2200) < 1e-9  # exact integer arithmetic, no overflow
    assert sign_test_p(0, 2000) < 1e-300  # 2 / 2^2000 underflows quietly
    r, c, t = Status.REACHED, Status.COLLIDED, Status.TIMEOUT
    a = [r, r, r, c, t, r]
    b = [r, c, t, r, t, t]
    res = paired_sign_test(a, b)
    assert (res.a_only, res.b_only) == (3, 1)
    assert res.p_value == pytest.approx(2 * 5 / 16)
    with pytest.raises(JaxnavError, match="one shape"):
        paired_sign_test(a, b[:3])
    with pytest.raises(JaxnavError, match="one shape"):
        paired_sign_test([], [])


# ----------------------------------------------------------------------------- Wilson interval at the ends


def test_wilson_interval_is_exact_at_the_ends():
    assert jaxnav.wilson_interval(300, 300)[1] == 1.0
    assert jaxnav.wilson_interval(0, 300)[0] == 0.0
    z = 1.959963984540054
    assert jaxnav.wilson_interval(1, 1) == (pytest.approx(1 / (1 + z**2), rel=1e-12), 1.0)  # n / (n + z^2)
    with pytest.raises(JaxnavError, match="0 <= k <= n"):
        jaxnav.wilson_interval(4, 3)


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 10**7).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_wilson_interval_brackets_the_share(kn):
    k, n = kn
    lo, hi = jaxnav.wilson_interval(k, n)
    assert 0.0 <= lo <= k / n <= hi <= 1.0
    if k == 0:
        assert lo == 0.0
    if k == n:
        assert hi == 1.0
    assert math.isfinite(lo) and math.isfinite(hi)


# ----------------------------------------------------------------------------- CLI


@pytest.fixture(scope="module")
def tiny_net(tmp_path_factory):
    """A randomly initialised 3-3-1 / 3-3-1 network file."""
    from jaxnav.learn._mlp import MLPController
    from jaxnav.learn._netfile import save_mlp
    from jaxnav.learn._nn import init_mlp, make_net

    k1, k2 = jax.random.split(jax.random.key(0))
    ctl = MLPController(ann1=make_net(init_mlp(k1, (3, 3, 1))), ann2=make_net(init_mlp(k2, (3, 3, 1))))
    path = tmp_path_factory.mktemp("net") / "tiny.npz"
    save_mlp(path, ctl)
    return path


@pytest.mark.slow  # the suite command end to end; the suites are evaluated in-process above
def test_cli_suite_end_to_end(tmp_path, capsys, tiny_net):
    out = tmp_path / "run"
    argv = ["suite", "--controllers", "paper", "--mlp", f"net={tiny_net}+walls", "--suites", "default-8"]
    argv += ["--n", "12", "--seed", "3", "--out", out]
    code, stdout, err = run(argv, capsys)
    assert code == 0, err
    assert "| default-8 v1 | paper | no | 12 |" in stdout and "| default-8 v1 | net | yes | 12 |" in stdout
    assert {p.name for p in out.iterdir()} == {"suite.md", "suite.csv", "suite.json", "suite.png", "run.json"}
    data = json.loads((out / "suite.json").read_text())
    assert data["seed"] == 3 and data["command"][:2] == ["jaxnav", "suite"]
    assert data["controllers"]["net"] == {"walls": True, "type": "MLPController"}
    ws = sample_suite("default-8", jax.random.key(3), 12)
    steps = SUITES["default-8"].horizon(ws)
    ref = jaxnav.evaluate(ws, jaxnav.TeacherController(), SUITES["default-8"].sim_config().replace(steps=steps))
    assert data["statuses"]["default-8"]["paper"] == encode_statuses(ref.episodes.status)
    np.testing.assert_array_equal(decode_statuses(data["statuses"]["default-8"]["paper"]), ref.episodes.status)
    assert "suite: default-8" in err  # progress on stderr


@pytest.mark.parametrize(
    "args, match",
    [
        (["--controllers", "paper,teacher"], "unknown controller 'teacher'"),
        (["--controllers", "paper,paper"], "twice"),
        (["--suites", "dense-99"], "unknown suite 'dense-99'"),
        (["--n", "0"], "need an integer >= 1"),
        (["--seed", "-1"], "need an integer >= 0"),
        (["--horizon-factor", "0"], "must be positive"),
        (["--split", "dev"], "invalid choice"),
        (["--mlp", "nofile"], "LABEL=FILE"),
        (["--controllers", "paper", "--mlp", "paper=x.npz"], "used twice"),
        (["--mlp", "a=missing.npz"], "no such file"),
    ],
)
def test_cli_suite_bad_arguments(tmp_path, capsys, args, match):
    out = tmp_path / "never"
    code, stdout, err = run(["suite", *args, "--out", out], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxnav: error: ") and match in lines[0]
    assert not out.exists()  # refused before creating anything


def test_cli_suite_out_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    code, _, err = run(["suite", "--n", "4", "--out", f / "sub"], capsys)
    assert code == 2 and "is not a directory" in err


def test_statuses_encode_as_one_digit_per_world_and_back():
    codes = np.array([0, 1, 2, 3, 4, 5, 0, 4], np.int8)
    assert encode_statuses(codes) == "01234504"
    np.testing.assert_array_equal(decode_statuses("01234504"), codes)
    assert encode_statuses(np.zeros(0, np.int8)) == "" and decode_statuses("").shape == (0,)
    with pytest.raises(jaxnav.JaxnavError, match="codes must be 0-9"):
        encode_statuses(np.array([0, 12]))
