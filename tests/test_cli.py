"""The command line: evaluate, plot, and one-line errors with exit status 2."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import jax
import matplotlib.image as mpimg
import numpy as np
import pytest
from _cli import assert_one_line_error, run

import jaxnav
from jaxnav.cli import _common as common, _main as cli, _options as options
from jaxnav.runs import _io as io
from jaxnav.sim._status import Status

# ----------------------------------------------------------------------------- evaluate


SUBPROCESS_ARGV = ["evaluate", "--controller", "teacher", "--n", "64", "--obstacles", "2:6", "--seed", "3"]
SUBPROCESS_ARGV += ["--steps", "800", "--dt", "0.1"]


@pytest.fixture(scope="module", autouse=True)
def evaluate_subprocess(tmp_path_factory):
    """`python -m jaxnav evaluate ...`, started when the module starts so that it runs
    beside the in-process tests; `test_evaluate_subprocess` (last) checks it."""
    out = tmp_path_factory.mktemp("subprocess") / "run"
    argv = [sys.executable, "-m", "jaxnav", *SUBPROCESS_ARGV, "--out", str(out)]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    yield proc, out
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


@pytest.mark.slow  # the CLI's evaluate with its chunking; the other evaluate tests here keep one chunk
def test_evaluate_auto_horizon_and_chunks(tmp_path, capsys):
    out = tmp_path / "auto"
    argv = ["evaluate", "--controller", "apf", "--eps-max", "1.2", "--n", "16", "--obstacles", "0:3", "--seed", "5"]
    argv += ["--dt", "0.25", "--horizon-factor", "1", "--chunk-size", "8", "--out", out]
    code, stdout, err = run(argv, capsys)
    assert code == 0, err
    assert "horizon:" in err and "t*" in err
    assert err.count("evaluate: ") == 2  # two chunks of 8
    summary = io.read_json(out / "summary.json")
    s = summary["settings"]
    assert s["steps_auto"] and s["horizon_factor"] == 1.0
    assert s["controller"]["name"] == "apf" and s["controller"]["eps_max"] == 1.2
    # The chosen horizon is horizon_steps of the workspaces that were run.
    arrays = io.load_npz(out / "episodes.npz")
    ws = jaxnav.Workspace(*(arrays[f"workspace_{f}"] for f in jaxnav.Workspace._fields))
    cfg = jaxnav.SimConfig(**s["sim"])
    assert s["sim"]["steps"] == jaxnav.horizon_steps(ws, cfg.replace(steps=1), factor=1.0)
    assert "success rate" in stdout


@pytest.mark.slow  # the arm's kernels from the CLI; the arm's evaluation is tested in test_arm.py
def test_evaluate_arm_quiet(tmp_path, capsys):
    out = tmp_path / "arm"
    argv = ["evaluate", "--robot", "arm", "--r1", "4", "--r-max", "28", "--base", "1,1", "--n", "8"]
    argv += ["--obstacles", "0:3", "--steps", "64", "--quiet", "--out", out]
    code, stdout, err = run(argv, capsys)
    assert code == 0, err
    assert err == ""
    summary = io.read_json(out / "summary.json")
    assert summary["settings"]["robot"] == dict(name="arm", r1=4.0, r_max=28.0, base=[1.0, 1.0])
    assert "joint_limit_rate" in summary
    arrays = io.load_npz(out / "episodes.npz")
    for key in ("workspace_start", "workspace_target"):
        rho = np.linalg.norm(arrays[key] - 1.0, axis=-1)
        assert np.all((rho > 4.0) & (rho <= 32.0))


# ----------------------------------------------------------------------------- plot


def _check_png(path):
    assert path.exists() and path.stat().st_size > 20_000
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 400
    return img


def test_plot_scenario_compares_controllers(tmp_path, capsys):
    out = tmp_path / "figs" / "fig7a.png"  # the parent directory is created
    argv = ["plot", "--scenario", "fig7a", "--controller", "teacher,apf", "--steps", "3000", "--save-every", "5"]
    code, _, err = run([*argv, "--out", out], capsys)
    assert code == 0, err
    assert "teacher: reached 1" in err and "apf:" in err
    _check_png(out)


def test_plot_sampled_workspace(tmp_path, capsys):
    # The shapes of the scenario test above (B = 1, K = 6, 3000 steps): the rollout is not recompiled.
    out = tmp_path / "sampled.png"
    argv = ["plot", "--seed", "1", "--n", "1", "--obstacles", "6:6", "--steps", "3000", "--save-every", "5"]
    code, _, err = run([*argv, "--out", out, "--title", "two sampled"], capsys)
    assert code == 0, err
    _check_png(out)


# ----------------------------------------------------------------------------- factories


def test_make_controller_and_robot():
    ctl = common.make_controller("apf", eps_max=0.5)
    assert isinstance(ctl, jaxnav.APFController) and ctl.eps_max == 0.5
    assert isinstance(common.make_controller("teacher", eps_max=0.5), jaxnav.TeacherController)
    default = common.make_controller("teacher")
    assert default.eps_max == pytest.approx(math.pi / 2)
    with pytest.raises(jaxnav.JaxnavError, match="unknown controller"):
        common.make_controller("nope", eps_max=0.5)
    arm = common.make_robot("arm", r1=2.0, r_max=10.0, base=(1.0, 2.0))
    assert arm == jaxnav.RPArm(r1=2.0, r_max=10.0, base=(1.0, 2.0))
    assert isinstance(common.make_robot("point"), jaxnav.PointMass)


def test_sim_config_without_steps_accepts_any_save_every():
    args = cli.build_parser().parse_args(["plot", "--scenario", "fig7a", "--save-every", "7", "--out", "f.png"])
    cfg = options.sim_config(args, steps=args.steps or args.save_every, save_every=args.save_every)
    assert cfg.save_every == 7 and cfg.steps % 7 == 0
    assert (cfg.dt, cfg.v0, cfg.d_max, cfg.robot_radius, cfg.target_radius) == (0.1, 3.0, 2.0, 0.25, 1.0)


def test_help_and_version(capsys):
    for argv in (["--help"], ["evaluate", "--help"], ["plot", "--help"], ["--version"]):
        code, out, _ = run(argv, capsys)
        assert code == 0 and "jaxnav" in out


# ----------------------------------------------------------------------------- errors

EVAL = ["evaluate", "--n", "4", "--steps", "10"]
PLOT = ["plot", "--scenario", "fig7a"]

BAD = {
    "no command": ([], "required"),
    "unknown command": (["frobnicate"], "invalid choice"),
    "unknown option": ([*EVAL, "--bogus", "--out", "x"], "unrecognized"),
    "missing --out": (EVAL, "--out"),
    "unknown controller": ([*EVAL, "--controller", "mystery", "--out", "x"], "unknown controller"),
    "malformed MIN:MAX": ([*EVAL, "--obstacles", "a:b", "--out", "x"], "MIN:MAX"),
    "MIN > MAX": ([*EVAL, "--obstacles", "5:2", "--out", "x"], "MIN:MAX"),
    "three parts": ([*EVAL, "--obstacles", "1:2:3", "--out", "x"], "MIN:MAX"),
    "negative n": (["evaluate", "--n", "-3", "--out", "x"], "--n"),
    "zero n": (["evaluate", "--n", "0", "--out", "x"], "--n"),
    "non-integer n": (["evaluate", "--n", "2.5", "--out", "x"], "--n"),
    "negative seed": (["evaluate", "--seed", "-1", "--out", "x"], "--seed"),
    "seed of 2^32": (["evaluate", "--seed", str(2**32), "--out", "x"], "2^32"),
    "zero steps": (["evaluate", "--steps", "0", "--out", "x"], "--steps"),
    "zero dt": ([*EVAL, "--dt", "0", "--out", "x"], "--dt"),
    "negative dt": ([*EVAL, "--dt", "-0.1", "--out", "x"], "--dt"),
    "non-finite dt": ([*EVAL, "--dt", "nan", "--out", "x"], "finite"),
    "infinite v0": ([*EVAL, "--v0", "inf", "--out", "x"], "finite"),
    "zero v0": ([*EVAL, "--v0", "0", "--out", "x"], "--v0"),
    "negative d_max": ([*EVAL, "--d-max", "-1", "--out", "x"], "--d-max"),
    "eps_max above pi/2": ([*EVAL, "--eps-max", "2", "--out", "x"], "pi/2"),
    "radius range reversed": ([*EVAL, "--radius-range", "2:1", "--out", "x"], "A:B"),
    "radius range zero": ([*EVAL, "--radius-range", "0:1", "--out", "x"], "A:B"),
    "zero chunk size": ([*EVAL, "--chunk-size", "0", "--out", "x"], "--chunk-size"),
    "unknown robot": ([*EVAL, "--robot", "tank", "--out", "x"], "invalid choice"),
    "malformed base": ([*EVAL, "--robot", "arm", "--base", "1", "--out", "x"], "X,Y"),
    "negative r1": ([*EVAL, "--robot", "arm", "--r1", "-1", "--out", "x"], "--r1"),
    "infeasible: no room": ([*EVAL, "--target-radius", "20", "--out", "x"], "no room"),
    "infeasible: 300 disks": ([*EVAL, "--obstacles", "300:300", "--radius-range", "3:4", "--out", "x"], "do not fit"),
    "plot unknown scenario": (["plot", "--scenario", "fig7c", "--out", "x.png"], "invalid choice"),
    "plot neither source": (["plot", "--out", "x.png"], "--scenario"),
    "plot both sources": ([*PLOT, "--seed", "1", "--out", "x.png"], "either"),
    "plot --n with scenario": ([*PLOT, "--n", "3", "--out", "x.png"], "--seed"),
    "plot too many panels": (["plot", "--seed", "0", "--n", "17", "--out", "x.png"], "at most"),
    "plot bad suffix": ([*PLOT, "--out", "x.txt"], ".png"),
    "plot controller twice": ([*PLOT, "--controller", "teacher,teacher", "--out", "x.png"], "twice"),
    "plot unknown in list": ([*PLOT, "--controller", "teacher,mlp9", "--out", "x.png"], "unknown controller"),
    "plot zero save_every": ([*PLOT, "--save-every", "0", "--out", "x.png"], "--save-every"),
    "plot steps vs save_every": ([*PLOT, "--steps", "10", "--save-every", "3", "--out", "x.png"], "divide"),
}


@pytest.mark.parametrize("argv,match", list(BAD.values()), ids=list(BAD))
def test_bad_arguments_one_line_exit_2(argv, match, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run(argv, capsys)
    assert_one_line_error(code, err, match)
    assert not (tmp_path / "x").exists() and not (tmp_path / "x.png").exists()


def test_out_that_is_a_file(tmp_path, capsys):
    path = tmp_path / "file"
    path.write_text("")
    code, _, err = run([*EVAL, "--out", path], capsys)
    assert_one_line_error(code, err, "not a directory")
    code, _, err = run([*PLOT, "--out", path / "below" / "f.png"], capsys)
    assert_one_line_error(code, err, "not a directory")


def test_infeasible_sampling_after_rounds_names_the_arm(tmp_path, capsys):
    """A request that passes the quick checks but cannot be met fails after the sampling
    rounds (never loops), in one line that points at the arm's reach."""
    argv = ["evaluate", "--robot", "arm", "--r1", "40", "--n", "4", "--obstacles", "0:0", "--out", tmp_path / "a"]
    code, _, err = run(argv, capsys)
    assert_one_line_error(code, err, "could not be drawn")
    assert "arm's reach, 40 < |x - base| < 70" in err


def test_bad_argument_subprocess(tmp_path):
    argv = [sys.executable, "-m", "jaxnav", "evaluate", "--dt", "0", "--out", str(tmp_path / "o")]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == ["jaxnav: error: argument --dt: must be positive, got 0"]
    assert proc.stdout == ""


def test_evaluate_subprocess(evaluate_subprocess):
    proc, out = evaluate_subprocess
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    assert "success rate" in stdout and "episodes" in stdout
    assert "evaluate: 64/64 episodes" in stderr  # progress, one line per chunk

    summary = json.loads((out / "summary.json").read_text())  # strict JSON: NaN was written as null
    assert summary["n"] == 64
    for field in ("success_rate", "collision_rate", "out_of_bounds_rate", "timeout_rate", "numerical_rate"):
        assert 0.0 <= summary[field] <= 1.0
    rates = sum(summary[f"{k}_rate"] for k, _ in jaxnav.sim._metrics.RATE_FIELDS)
    assert rates == pytest.approx(1.0)
    lo, hi = summary["success_ci95"]
    assert lo <= summary["success_rate"] <= hi
    for field in ("time_ratio_median", "path_length_ratio_median", "min_clearance_min", "lyapunov_monotone_rate"):
        assert field in summary
    settings = summary["settings"]
    assert settings["argv"] == [*SUBPROCESS_ARGV, "--out", str(out)]
    assert settings["controller"]["name"] == "teacher" and settings["seed"] == 3 and settings["n"] == 64
    assert settings["sim"]["steps"] == 800 and settings["sim"]["dt"] == 0.1 and not settings["steps_auto"]
    assert settings["workspace"]["n_obstacles"] == [2, 6]
    assert summary["versions"]["jax"] == jax.__version__
    assert summary["versions"]["jaxnav"] == jaxnav.__version__
    assert summary["versions"]["dtype"] == "float32" and summary["versions"]["x64"] is False
    assert summary["versions"]["devices"] >= 1 and summary["versions"]["processes"] == 1

    episodes = io.load_episodes(out / "episodes.npz")
    assert episodes.status.shape == (64,)
    assert set(np.unique(episodes.status)) <= {int(s) for s in Status}
    assert np.mean(episodes.status == Status.REACHED) == pytest.approx(summary["success_rate"])
    arrays = io.load_npz(out / "episodes.npz")
    assert arrays["workspace_start"].shape == (64, 2) and arrays["workspace_centers"].shape == (64, 6, 2)
    assert [p.name for p in out.iterdir() if p.name.endswith(".tmp")] == []
