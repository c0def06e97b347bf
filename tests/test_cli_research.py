"""The research commands: `jaxnav sweep`, `evaluate --resume/--shares/--distributed`, `jaxnav finetune`.

Compilation dominates: sampling compiles once per (n, WorkspaceConfig), a rollout once
per shape and controller type. So sizes are small and shared where possible: 16
episodes (or chunks of 16) with 6 obstacle slots, 800 steps for the teacher, 64 for the
network. The two processes of the distributed run start with the module and run beside
the in-process tests.
"""

from __future__ import annotations

import csv
import json
import os
import socket
import subprocess
import sys

import jax
import matplotlib.image as mpimg
import numpy as np
import pytest
from _cli import assert_one_line_error, run

import jaxnav
from jaxnav.runs import _io as io

# ----------------------------------------------------------------------------- helpers


def _png(path, min_bytes: int = 10_000):
    assert path.exists() and path.stat().st_size > min_bytes, path
    img = mpimg.imread(path)
    assert img.ndim == 3 and img[..., :3].std() > 0.03
    return img


def _env():
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _summary_fields(path) -> dict:
    record = json.loads(path.read_text())
    return {k: v for k, v in record.items() if k not in ("settings", "versions")}


# The evaluation the scale-out tests share: 32 episodes in chunks of 16. In process it runs with
# --shares 2 (two draws of 16, the sampling kernel of the sweeps), as the distributed run draws them.
EVAL = ["evaluate", "--n", "32", "--obstacles", "6:6", "--seed", "3", "--steps", "800", "--chunk-size", "16"]
SHARED = [*EVAL, "--shares", "2"]


@pytest.fixture(scope="module")
def distributed_run(tmp_path_factory):
    """Two `python -m jaxnav evaluate --distributed` processes on localhost, for
    `test_shares_equal_two_process_distributed_run`."""
    out = tmp_path_factory.mktemp("distributed") / "run"
    coordinator = f"127.0.0.1:{_free_port()}"
    procs = []
    for i in range(2):
        argv = [sys.executable, "-m", "jaxnav", *EVAL, "--distributed", "--coordinator", coordinator]
        argv += ["--num-processes", "2", "--process-id", str(i), "--out", str(out)]
        procs.append(subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env()))
    yield procs, out
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.communicate()


# ----------------------------------------------------------------------------- sweep

# The shapes of EVAL (16-episode chunks, 6 obstacle slots, 800 steps): the teacher's kernel is shared.
SWEEP = ["sweep", "--controllers", "teacher,apf", "--v0", "2,3", "--obstacles", "2,6"]
SWEEP += ["--n", "16", "--seed", "0", "--steps", "800", "--heatmap", "obstacles,v0"]


@pytest.mark.slow  # a sweep end to end; the next test sweeps more axes
def test_sweep_writes_csv_and_plots_and_reruns_skip_everything(tmp_path, capsys):
    out = tmp_path / "sweep"
    code, stdout, err = run([*SWEEP, "--out", out], capsys)
    assert code == 0, err
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 2 * 2
    assert {"controller", "n_obstacles", "v0", "success_rate", "success_ci95_lo", "collision_rate"} <= set(rows[0])
    assert "d_max" not in rows[0]  # only the flags given are axes
    assert {(r["controller"], r["n_obstacles"], r["v0"]) for r in rows} == {
        (c, k, v) for c in ("teacher", "apf") for k in ("2", "6") for v in ("2.0", "3.0")
    }
    record = io.read_json(out / "sweep.json")
    assert record["configurations"] == 8 and record["steps"] == 800
    assert record["compilations"] <= 2  # at most one per controller type, for 8 configurations
    assert f"{record['compilations']} compilation" in stdout
    # The table: a header and one line per configuration, in grid order (controller first).
    table = [line for line in stdout.splitlines() if line.startswith(("teacher", "apf"))]
    assert len(table) == 8 and table[0].split()[:3] == ["teacher", "2", "2"]
    assert stdout.count("success % [95% CI]") == 1
    _png(out / "success_vs_obstacles.png")
    for name in ("teacher", "apf"):
        _png(out / f"heatmap_{name}_n_obstacles_v0.png")
    assert err.count("sweep: [") == 8
    assert "16/16 episodes" in err  # progress per chunk

    code, stdout2, err2 = run([*SWEEP, "--out", out], capsys)
    assert code == 0, err2
    assert err2.count("done earlier, skipped") == 8
    assert "episodes," not in err2  # no chunk was run again
    assert "0 compilations" in stdout2
    with open(out / "sweep.csv") as f:
        assert list(csv.DictReader(f)) == rows


@pytest.mark.slow  # a second CLI sweep; the MLP sweep above runs the same command
def test_sweep_more_axes_quiet_and_default_heatmap(tmp_path, capsys):
    out = tmp_path / "axes"
    # One radius range, the default: the workspaces (and their sampling kernel) are those of the test above.
    argv = ["sweep", "--obstacles", "6", "--radius-ranges", "1:2.5", "--eps-max", "1.0,1.5", "--d-max", "1,2"]
    argv += ["--n", "16", "--steps", "800", "-q", "--out", out]
    code, stdout, err = run(argv, capsys)
    assert code == 0, err
    assert err == ""
    with open(out / "sweep.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 and {r["radius_range"] for r in rows} == {"1.0:2.5"}
    assert "joint limit %" not in stdout
    assert not (out / "success_vs_obstacles.png").exists()  # one obstacle count: nothing to plot against
    _png(out / "heatmap_teacher_d_max_eps_max.png")  # the first two numeric axes with several values


@pytest.mark.slow
def test_sweep_arm(tmp_path, capsys):
    out = tmp_path / "arm"
    argv = ["sweep", "--robot", "arm", "--r1", "4", "--obstacles", "3", "--dt", "0.1,0.2", "--v0", "2,3"]
    argv += ["--radius-ranges", "1:2,0.5:1", "--n", "8", "--steps", "256", "-q", "--out", out]
    code, stdout, err = run(argv, capsys)
    assert code == 0, err
    assert "joint limit %" in stdout
    rows = io.read_json(out / "sweep.json")["rows"]
    assert len(rows) == 8 and all("joint_limit_rate" in r for r in rows)
    assert {tuple(r["radius_range"]) for r in rows} == {(1.0, 2.0), (0.5, 1.0)}
    _png(out / "heatmap_teacher_v0_dt.png")


# ----------------------------------------------------------------------------- evaluate: resume, shares


@pytest.mark.slow  # resume from the CLI; in-process resume is tested in test_scaleout.py
def test_evaluate_resume_rerun_gives_the_same_summary(tmp_path, capsys):
    out = tmp_path / "resumed"
    code, stdout, err = run([*SHARED, "--resume", "--out", out], capsys)
    assert code == 0, err
    assert "resume: 0 finished chunk files" in err
    chunks = sorted((out / "run" / "chunks").glob("chunk_*.npz"))
    assert len(chunks) == 2
    mtimes = [c.stat().st_mtime_ns for c in chunks]
    first = json.loads((out / "summary.json").read_text())
    assert first["settings"]["resume"] is True

    code, stdout2, err2 = run([*SHARED, "--resume", "--out", out], capsys)
    assert code == 0, err2
    assert "resume: 2 finished chunk files" in err2
    assert [c.stat().st_mtime_ns for c in chunks] == mtimes  # skipped, not recomputed
    second = json.loads((out / "summary.json").read_text())
    first["settings"].pop("elapsed_s"), second["settings"].pop("elapsed_s")
    assert second == first
    assert stdout2 == stdout

    # The same run without --resume gives the same summary.
    code, _, err3 = run([*SHARED, "--out", tmp_path / "plain"], capsys)
    assert code == 0, err3
    assert _summary_fields(tmp_path / "plain" / "summary.json") == _summary_fields(out / "summary.json")

    # Other arguments in the same directory are refused, not mixed in.
    code, _, err4 = run([*SHARED, "--seed", "4", "--resume", "--out", out], capsys)
    assert_one_line_error(code, err4, "another run")


def test_shares_draws_the_share_workspaces(tmp_path, capsys):
    code, _, err = run([*SHARED, "-q", "--out", tmp_path / "s"], capsys)
    assert code == 0, err
    arrays = io.load_npz(tmp_path / "s" / "episodes.npz")
    ws = jaxnav.sample_shares(jax.random.key(3), 32, jaxnav.WorkspaceConfig(n_obstacles=(6, 6)), shares=2)
    np.testing.assert_array_equal(arrays["workspace_start"], np.asarray(ws.start))
    np.testing.assert_array_equal(arrays["workspace_centers"], np.asarray(ws.centers))
    assert io.read_json(tmp_path / "s" / "summary.json")["settings"]["shares"] == 2


# ----------------------------------------------------------------------------- mlp controller, finetune


NET = ["--n", "16", "--obstacles", "6:6", "--steps", "64"]  # one sampling and one rollout kernel for the network


def test_evaluate_and_sweep_the_mlp_controller(tiny_net, tmp_path, capsys):
    code, stdout, err = run(
        ["evaluate", "--controller", "mlp", "--params", tiny_net, *NET, "-q", "--out", tmp_path / "e"], capsys
    )
    assert code == 0, err
    record = io.read_json(tmp_path / "e" / "summary.json")
    assert record["settings"]["controller"]["name"] == "mlp"
    assert record["settings"]["controller"]["params"] == str(tiny_net)
    assert record["n"] == 16 and "mlp on 16 workspaces" in stdout
    # The same network in a sweep: the kernel compiled above is reused (its leaves are strongly typed).
    argv = ["sweep", "--controllers", "mlp", "--params", tiny_net, "--v0", "2,3", "--obstacles", "6"]
    code, stdout, err = run([*argv, "--n", "16", "--steps", "64", "-q", "--out", tmp_path / "s"], capsys)
    assert code == 0, err
    assert "0 compilations" in stdout
    rows = io.read_json(tmp_path / "s" / "sweep.json")["rows"]
    assert [(r["controller"], r["v0"]) for r in rows] == [("mlp", 2.0), ("mlp", 3.0)]


@pytest.mark.slow  # fine-tuning end to end from the CLI
def test_finetune_writes_its_files(tiny_net, tmp_path, capsys):
    from jaxnav.learn._netfile import load_mlp

    out = tmp_path / "ft"
    argv = ["finetune", "--params", tiny_net, "--iterations", "2", "--batch", "16", "--steps", "32", "--window", "16"]
    argv += ["--obstacles", "6:6", "--eval-n", "16", "--eval-steps", "64", "--seed", "1", "--out", out]
    code, stdout, err = run(argv, capsys)
    assert code == 0, err
    assert "iteration 2/2" in err
    for name in ("finetuned.npz", "history.json", "history.csv", "learning_curve.png", "finetune.json"):
        assert (out / name).exists(), name
    tuned, meta = load_mlp(out / "finetuned.npz")
    assert meta["info"]["finetuned_from"] == str(tiny_net) and meta["info"]["finetune"]["window"] == 16
    history = io.read_json(out / "history.json")
    assert history["iteration"] == [1, 2] and len(history["loss"]) == 2 and all(np.isfinite(history["loss"]))
    with open(out / "history.csv") as f:
        assert [r["iteration"] for r in csv.DictReader(f)] == ["1", "2"]
    _png(out / "learning_curve.png")
    record = io.read_json(out / "finetune.json")
    assert record["before"]["n"] == record["after"]["n"] == 16
    assert record["settings"]["eval_sim"]["steps"] == 64 and record["settings"]["finetune"]["iterations"] == 2
    assert record["settings"]["finetune"]["batch"] == 16 and record["settings"]["seed"] == 1
    assert record["settings"]["tune"] == "weights"
    assert record["settings"]["eps_max"]["before"] == record["settings"]["eps_max"]["after"]  # not tuned
    lines = stdout.splitlines()
    assert lines[1].split() == ["before", "after"] and lines[2].startswith("success rate")
    # The tuned weights moved, and the tuned file evaluates like any network file.
    before, _ = load_mlp(tiny_net)
    assert not np.array_equal(np.asarray(tuned.ann1.layers[0][0]), np.asarray(before.ann1.layers[0][0]))
    code, stdout, err = run(
        ["evaluate", "--controller", "mlp", "--params", out / "finetuned.npz", *NET, "-q", "--out", tmp_path / "e"],
        capsys,
    )
    assert code == 0, err
    after = record["after"]
    assert _summary_fields(tmp_path / "e" / "summary.json")["n"] == after["n"]


@pytest.mark.slow  # end to end; the pool itself is tested in test_finetune.py
def test_finetune_with_a_pool_of_hard_workspaces(tiny_net, tmp_path, capsys):
    out = tmp_path / "ftp"
    argv = ["finetune", "--params", tiny_net, "--iterations", "2", "--batch", "8", "--steps", "64", "--window", "32"]
    argv += ["--obstacles", "8:8", "--eval-n", "8", "--eval-steps", "64", "--pool-n", "256", "--pool-clearance", "1.0"]
    code, stdout, err = run([*argv, "--w-anchor", "0.5", "--out", out], capsys)
    assert code == 0, err
    record = io.read_json(out / "finetune.json")
    pool = record["settings"]["pool"]
    assert pool["n"] == 256 and 0 < pool["kept"] < 256 and f"pool: {pool['kept']:,} of 256" in err
    assert record["settings"]["finetune"]["w_anchor"] == 0.5


def test_neural_commands_are_registered(capsys):
    for command in ("teach", "train", "record"):
        code, out, _ = run([command, "--help"], capsys)
        assert code == 0 and command in out


# ----------------------------------------------------------------------------- bad arguments

SW = ["sweep", "--n", "4", "--steps", "64"]
EV = ["evaluate", "--n", "4", "--steps", "64"]
FT = ["finetune", "--params", "net.npz"]

BAD = {
    "sweep non-number": ([*SW, "--v0", "1,x", "--out", "x"], "--v0"),
    "sweep negative count": ([*SW, "--obstacles", "5,-1", "--out", "x"], "--obstacles"),
    "sweep empty item": ([*SW, "--d-max", "1,,2", "--out", "x"], "comma-separated"),
    "sweep value twice": ([*SW, "--v0", "2,2", "--out", "x"], "twice"),
    "sweep eps above pi/2": ([*SW, "--eps-max", "1,2", "--out", "x"], "pi/2"),
    "sweep bad radius range": ([*SW, "--radius-ranges", "1:2,3", "--out", "x"], "A:B"),
    "sweep unknown controller": ([*SW, "--controllers", "teacher,nope", "--out", "x"], "unknown controller"),
    "sweep heatmap unknown axis": ([*SW, "--heatmap", "foo,v0", "--out", "x"], "unknown axis"),
    "sweep heatmap same axis": ([*SW, "--heatmap", "v0,v0", "--out", "x"], "differ"),
    "sweep heatmap not swept": ([*SW, "--v0", "2,3", "--heatmap", "d_max,v0", "--out", "x"], "not swept"),
    "sweep infeasible": ([*SW, "--obstacles", "300", "--radius-ranges", "3:4", "--out", "x"], "do not fit"),
    "sweep mlp without params": ([*SW, "--controllers", "mlp", "--out", "x"], "--params"),
    "sweep params without mlp": ([*SW, "--params", "net.npz", "--out", "x"], "--params"),
    "sweep zero n": (["sweep", "--n", "0", "--out", "x"], "--n"),
    "shares do not divide n": ([*EV, "--shares", "3", "--out", "x"], "does not divide"),
    "zero shares": ([*EV, "--shares", "0", "--out", "x"], "--shares"),
    "distributed with shares": ([*EV, "--distributed", "--shares", "2", "--out", "x"], "--shares"),
    "distributed with resume": ([*EV, "--distributed", "--resume", "--out", "x"], "--resume"),
    "coordinator alone": ([*EV, "--coordinator", "127.0.0.1:1234", "--out", "x"], "--distributed"),
    "partial distributed flags": ([*EV, "--distributed", "--coordinator", "h:1", "--out", "x"], "all of"),
    "malformed coordinator": ([*EV, "--distributed", "--coordinator", "nohost", "--out", "x"], "HOST:PORT"),
    "process id too large": (
        [*EV, "--distributed", "--coordinator", "h:1", "--num-processes", "2", "--process-id", "2", "--out", "x"],
        "--process-id",
    ),
    "n not split over processes": (
        [
            "evaluate",
            "--n",
            "5",
            "--distributed",
            "--coordinator",
            "h:1",
            "--num-processes",
            "2",
            "--process-id",
            "0",
            "--out",
            "x",
        ],
        "split evenly",
    ),
    "mlp without params": ([*EV, "--controller", "mlp", "--out", "x"], "--params"),
    "params without mlp": ([*EV, "--params", "net.npz", "--out", "x"], "--params"),
    "missing params file": ([*EV, "--controller", "mlp", "--params", "missing.npz", "--out", "x"], "no such file"),
    "finetune zero window": ([*FT, "--window", "0", "--out", "x"], "--window"),
    "finetune zero iterations": ([*FT, "--iterations", "0", "--out", "x"], "--iterations"),
    "finetune negative lr": ([*FT, "--lr", "-1", "--out", "x"], "--lr"),
    "finetune bad obstacles": ([*FT, "--obstacles", "5:2", "--out", "x"], "MIN:MAX"),
    "finetune unknown tune": ([*FT, "--tune", "everything", "--out", "x"], "--tune"),
    "finetune missing params": (["finetune", "--params", "missing.npz", "--out", "x"], "no such file"),
    "finetune not a network": ([*FT, "--out", "x"], "not a readable"),
    "finetune needs params": (["finetune", "--out", "x"], "--params"),
}


@pytest.mark.parametrize("argv,match", list(BAD.values()), ids=list(BAD))
def test_bad_arguments_one_line_exit_2(argv, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "net.npz").write_bytes(b"not a network file")
    code, out, err = run(argv, capsys)
    assert_one_line_error(code, err, match)
    assert not (tmp_path / "x").exists()


# ----------------------------------------------------------------------------- the distributed run


@pytest.mark.slow  # two CLI processes; the in-process shares are checked in test_scaleout.py
def test_shares_equal_two_process_distributed_run(distributed_run, tmp_path, capsys):
    procs, out = distributed_run
    code, stdout, err = run([*SHARED, "--out", tmp_path / "shares"], capsys)
    assert code == 0, err
    results = [p.communicate(timeout=300) for p in procs]
    for p, (o, e) in zip(procs, results):
        assert p.returncode == 0, e[-3000:]
        assert "success rate" in o and "2 processes" in o  # every process prints the table
    assert "process 1 of 2 done; process 0 writes the files" in results[1][1]
    # Equal statuses (so equal rates); medians equal up to the last bits a different chunk width may change.
    sa, sb = _summary_fields(out / "summary.json"), _summary_fields(tmp_path / "shares" / "summary.json")
    assert sa.keys() == sb.keys()
    for k in sa:
        if isinstance(sa[k], float) and isinstance(sb[k], float):
            assert sa[k] == pytest.approx(sb[k], rel=2e-6, abs=1e-6), k
        else:
            assert sa[k] == sb[k], k
    assert json.loads((out / "summary.json").read_text())["settings"]["distributed"]["processes"] == 2
    a, b = io.load_npz(out / "episodes.npz"), io.load_npz(tmp_path / "shares" / "episodes.npz")
    assert set(a) == set(b)
    for k in a:  # the gathered episodes and workspaces, in process order
        if np.issubdtype(a[k].dtype, np.floating):
            np.testing.assert_allclose(a[k], b[k], rtol=2e-6, atol=1e-6, err_msg=k)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert sorted(p.name for p in out.iterdir()) == ["episodes.npz", "run.json", "summary.json"]
