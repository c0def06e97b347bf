"""Every error before the work: outputs probed, sizes checked, one parser and one error handler.

Each bad input is run through `jaxnav.cli.main` in-process, with every function that
does the work of a command (sampling, rollouts, evaluation, training, the benchmark)
replaced by one that fails the test if called: so the error is shown to come before
any computation. Each must give one line `jaxnav: error: ...` on stderr, exit status
2 and no traceback, in under a second. A few run as subprocesses to check the same
from outside, start-up included.
"""

from __future__ import annotations

import importlib
import os
import re
import stat
import subprocess
import sys
import time

import jax
import pytest
from _cli import run

import jaxnav
from jaxnav import _checks as checks
from jaxnav._errors import JaxnavError
from jaxnav.bench import _benchmark as benchmark
from jaxnav.cli import _benchmark as cli_benchmark, _main as cli
from jaxnav.runs import _io as io

# The in-process limit: parsing and the checks take a few milliseconds; the slack is for
# a loaded machine.
SECONDS = 1.0

# Functions that do a command's work; `no_work` makes each fail the test if called.
WORK = [
    ("jaxnav.cli._common", "sample_workspaces"),
    ("jaxnav.cli._common", "sample_shares"),
    ("jaxnav.runs._stream", "StreamRun"),
    ("jaxnav.runs._stream", "iter_workspaces"),
    ("jaxnav.cli._plot", "sample"),
    ("jaxnav.cli._plot", "rollout"),
    ("jaxnav.cli._finetune", "evaluate"),
    ("jaxnav.learn._finetune", "prepare_finetune"),
    ("jaxnav.runs._sweep", "sweep"),
    ("jaxnav.runs._suites", "evaluate_suite"),
    ("jaxnav.learn._finetune", "finetune"),
    ("jaxnav.paper._reproduce", "reproduce"),
    ("jaxnav.learn._data", "teacher_demonstrations"),
    ("jaxnav.learn._data", "load_dataset"),
    ("jaxnav.learn._train", "train_controller"),
    ("jaxnav.learn._record", "SliderRecorder"),
    ("jaxnav.runs._distributed", "initialize"),
    ("jaxnav.runs._distributed", "set_cpu_devices"),
    (benchmark, "run_benchmark"),
]


@pytest.fixture
def no_work(monkeypatch):
    def forbidden(*args, **kwargs):
        raise AssertionError("the command started its work before refusing its input")

    for module, name in WORK:
        # By module object: `jaxnav.sweep` and others are also names of functions in `jaxnav`.
        module = importlib.import_module(module) if isinstance(module, str) else module
        monkeypatch.setattr(module, name, forbidden)


@pytest.fixture
def eight_gb(monkeypatch):
    """8 GB of available memory, whatever the machine has: the memory checks then refuse the same inputs anywhere."""
    monkeypatch.setattr(checks, "available_memory", lambda: 8 * 10**9)


def refused(argv, capsys, match: str) -> str:
    """Runs `jaxnav ARGV` in-process and checks the one-line refusal; returns the line."""
    t0 = time.perf_counter()
    code, out, err = run(argv, capsys)
    elapsed = time.perf_counter() - t0
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxnav: error: "), err
    assert "Traceback" not in err and out == ""
    assert match.lower() in lines[0].lower(), lines[0]
    assert elapsed < SECONDS, f"{elapsed:.2f} s before the refusal"
    return lines[0]


@pytest.fixture
def a_file(tmp_path):
    path = tmp_path / "file"
    path.write_text("x")
    return path


@pytest.fixture
def read_only_dir(tmp_path):
    path = tmp_path / "ro"
    path.mkdir()
    path.chmod(0o500)
    if os.access(path, os.W_OK):  # root writes anywhere
        path.chmod(0o700)
        pytest.skip("the read-only directory is writable here (running as root)")
    yield path
    path.chmod(0o700)


PROC = "/proc/jaxnav-cannot-write-here"


# ----------------------------------------------------------------------------- outputs


class TestOutputIsProbedFirst:
    """An output that cannot be written is refused before the work, naming the user's path."""

    @pytest.mark.parametrize(
        "argv",
        [
            ["evaluate", "--n", "4"],
            ["sweep", "--n", "4"],
            ["suite", "--n", "4"],
            ["reproduce", "--quick"],
        ],
        ids=["evaluate", "sweep", "suite", "reproduce"],
    )
    def test_out_directory_under_proc(self, argv, capsys, no_work):
        line = refused([*argv, "--out", PROC], capsys, f"--out {PROC}: cannot write there")
        assert ".tmp" not in line  # the user's path, not a hidden temporary file

    @pytest.mark.parametrize(
        "argv",
        [
            ["plot", "--scenario", "fig7a", "--out", f"{PROC}/x.png"],
            ["teach", "--out", f"{PROC}/d.npz"],
            ["train", "--data", "d.npz", "--width", "4", "--out", f"{PROC}/n.npz"],
            ["record", "--out", f"{PROC}/r.npz"],
            ["benchmark", "--out", f"{PROC}/b.json"],
        ],
        ids=["plot", "teach", "train", "record", "benchmark"],
    )
    def test_out_file_under_proc(self, argv, capsys, no_work):
        line = refused(argv, capsys, "cannot write there (No such file or directory)")
        assert f"--out {PROC}/" in line and ".tmp" not in line

    def test_finetune_out_under_proc(self, tiny_net, capsys, no_work):
        refused(["finetune", "--params", tiny_net, "--out", PROC], capsys, f"--out {PROC}: cannot write there")

    def test_read_only_directory(self, read_only_dir, capsys, no_work):
        refused(["evaluate", "--n", "4", "--out", read_only_dir / "run"], capsys, "permission denied")

    def test_read_only_directory_for_a_file(self, read_only_dir, capsys, no_work):
        refused(["teach", "--out", read_only_dir / "d.npz"], capsys, "permission denied")

    def test_evaluate_out_is_a_file(self, a_file, capsys, no_work):
        refused(["evaluate", "--n", "4", "--out", a_file], capsys, "it exists and is not a directory")

    def test_sweep_out_below_a_file(self, a_file, capsys, no_work):
        refused(["sweep", "--n", "4", "--out", a_file / "run"], capsys, f"({a_file} is not a directory)")

    def test_teach_out_is_a_directory(self, tmp_path, capsys, no_work):
        refused(["teach", "--out", tmp_path], capsys, "it is a directory, and a file path is expected")

    def test_plot_out_is_a_directory(self, tmp_path, capsys, no_work):
        (tmp_path / "fig.png").mkdir()
        refused(["plot", "--scenario", "fig7a", "--out", tmp_path / "fig.png"], capsys, "it is a directory")

    def test_train_plot_is_a_directory(self, tmp_path, capsys, no_work):
        argv = ["train", "--data", "d.npz", "--width", "4", "--out", tmp_path / "n.npz", "--plot", tmp_path]
        refused(argv, capsys, f"--plot {tmp_path}: cannot write there")

    def test_train_curves_below_a_file(self, tmp_path, a_file, capsys, no_work):
        argv = ["train", "--data", "d.npz", "--width", "4", "--out", tmp_path / "n.npz", "--curves", a_file / "c"]
        refused(argv, capsys, f"--curves {a_file}/c.json: cannot write there")

    def test_benchmark_plot_is_a_directory(self, tmp_path, capsys, no_work):
        argv = ["benchmark", "--out", tmp_path / "b.json", "--plot", tmp_path]
        refused(argv, capsys, f"--plot {tmp_path}: cannot write there")

    def test_teach_out_below_dev_null(self, capsys, no_work):
        refused(["teach", "--out", "/dev/null/d.npz"], capsys, "(/dev/null is not a directory)")


# ----------------------------------------------------------------------------- step counts


class TestStepCountsOverflowUpFront:
    """Step counts beyond the integrator's int32 counter are refused before sampling, not in XLA."""

    @pytest.mark.parametrize(
        "argv",
        [
            ["evaluate", "--n", "4", "--steps", "1000000000000", "--out", "o"],
            ["plot", "--scenario", "fig7a", "--steps", "2147483648", "--out", "o.png"],
            ["sweep", "--n", "4", "--steps", "1000000000000", "--out", "o"],
            ["teach", "--steps", "10000000000", "--out", "o.npz"],
            ["finetune", "--params", "n.npz", "--steps", "1000000000000", "--out", "o"],
            ["finetune", "--params", "n.npz", "--eval-steps", "1000000000000", "--out", "o"],
            ["benchmark", "--steps", "1000000000000"],
        ],
        ids=["evaluate", "plot", "sweep", "teach", "finetune", "finetune-eval", "benchmark"],
    )
    def test_huge_steps(self, argv, capsys, no_work, tmp_path, monkeypatch):
        monkeypatch.chdir(tmp_path)
        refused(argv, capsys, "need at most 2,147,483,647 steps")
        assert os.listdir(tmp_path) == []  # refused before the output was made

    @pytest.mark.parametrize(
        "argv",
        [
            ["evaluate", "--n", "4", "--dt", "1e-9"],
            ["evaluate", "--n", "4", "--horizon-factor", "1e308"],
            ["evaluate", "--n", "4", "--v0", "1e-300"],
            ["evaluate", "--n", "4", "--target-radius", "1e-300"],
            ["sweep", "--n", "4", "--dt", "0.1,1e-9"],
            ["plot", "--seed", "1", "--dt", "1e-9"],
            ["teach", "--dt", "1e-9"],
        ],
        ids=["evaluate-dt", "evaluate-factor", "evaluate-v0", "evaluate-target", "sweep-dt", "plot-dt", "teach-dt"],
    )
    def test_horizon_beyond_the_counter(self, argv, capsys, no_work, tmp_path):
        out = tmp_path / ("o.npz" if argv[0] == "teach" else "o.png" if argv[0] == "plot" else "o")
        line = refused([*argv, "--out", out], capsys, "horizon: a horizon of")
        assert "that the integrator counts" in line and "--dt" in line
        assert not out.exists()

    def test_finetune_eval_horizon(self, tiny_net, capsys, no_work, tmp_path):
        refused(["finetune", "--params", tiny_net, "--dt", "1e-9", "--out", tmp_path / "o"], capsys, "horizon:")

    def test_api_step_count(self):
        with pytest.raises(JaxnavError, match="more than the 2,147,483,647"):
            jaxnav.SimConfig(steps=2**31).validate()

    def test_api_horizon_is_an_error_not_an_overflow(self):
        ws = jaxnav.sample_workspaces(jax.random.key(0), 2, jaxnav.WorkspaceConfig(n_obstacles=(0, 0)))
        with pytest.raises(JaxnavError, match="horizon: a horizon of"):
            jaxnav.horizon_steps(ws, jaxnav.SimConfig(dt=1e-9))
        with pytest.raises(JaxnavError, match="inf steps"):
            jaxnav.horizon_steps(ws, jaxnav.SimConfig(), factor=1e308)


# ----------------------------------------------------------------------------- memory


class TestMemoryUpFront:
    """Arrays that cannot fit are refused with their size in GB, before any is made."""

    def test_evaluate_n(self, capsys, no_work, eight_gb, tmp_path):
        # A streamed run keeps nothing per episode up to 1.3e8 episodes; past that its blocks
        # grow by n / 512 rows of 48 bytes: 10^11 episodes need about 9.4 GB.
        line = refused(
            ["evaluate", "--n", "100000000000", "--out", tmp_path / "o"],
            capsys,
            "--n 100,000,000,000: needs about 9.4 GB",
        )
        assert "GB of memory, more than the 8.0 GB available" in line
        assert not (tmp_path / "o").exists()

    def test_evaluate_n_beyond_any_machine(self, capsys, no_work, tmp_path):
        refused(["evaluate", "--n", "10000000000000", "--out", tmp_path / "o"], capsys, "GB of memory")

    def test_plot_trajectories(self, capsys, no_work, eight_gb, tmp_path):
        argv = ["plot", "--seed", "1", "--n", "16", "--steps", "100000000", "--out", tmp_path / "o.png"]
        refused(argv, capsys, "trajectories of 16 episodes x 100,000,000 steps saved every 1: needs about 19.2 GB")

    def test_plot_trajectories_of_the_arm(self, capsys, no_work, eight_gb, tmp_path):
        argv = ["plot", "--scenario", "fig9a", "--steps", "1000000000", "--out", tmp_path / "o.png"]
        refused(argv, capsys, "needs about 20.0 GB")  # 5 floats a saved instant: gripper, turn angle, joints

    def test_sweep_n(self, capsys, no_work, eight_gb, tmp_path):
        argv = ["sweep", "--n", "10000000", "--obstacles", "4,8,16", "--steps", "64", "--out", tmp_path / "o"]
        refused(argv, capsys, "for each of 3 obstacle setting(s): needs about")

    def test_suite_n(self, capsys, no_work, eight_gb, tmp_path):
        refused(["suite", "--n", "100000000", "--out", tmp_path / "o"], capsys, "worlds for each of 7 suite(s)")

    def test_teach_chunk(self, capsys, no_work, eight_gb, tmp_path):
        argv = ["teach", "--chunk", "100000", "--n-workspaces", "100000", "--steps", "100000", "--out", tmp_path / "d"]
        refused(argv, capsys, "teach: 100,000 workspaces per call x 100,000 steps recorded every 1: needs about")

    def test_finetune_eval_n(self, tiny_net, capsys, no_work, eight_gb, tmp_path):
        argv = ["finetune", "--params", tiny_net, "--eval-n", "100000000", "--out", tmp_path / "o"]
        refused(argv, capsys, "--eval-n, --val-n, --pool-n and --batch: needs about")

    def test_benchmark_batch(self, capsys, no_work, eight_gb, tmp_path):
        refused(["benchmark", "--batch", "100000000", "--out", tmp_path / "b.json"], capsys, "--batch 100,000,000:")

    def test_check_memory_api(self, eight_gb):
        checks.check_memory(8 * 10**9, "fits")
        with pytest.raises(
            JaxnavError, match=r"^big: needs about 9.0 GB of memory, more than the 8.0 GB available; x$"
        ):
            checks.check_memory(9 * 10**9, "big", hint="x")

    def test_available_memory_is_known_here(self):
        assert checks.available_memory() > 0


# ----------------------------------------------------------------------------- benchmark


class TestBenchmarkOptions:
    """`jaxnav benchmark` parses with the CLI's own checks; no option is silently changed."""

    @pytest.mark.parametrize(
        "argv,match",
        [
            (["--batch", "0"], "argument --batch: need an integer >= 1, got 0"),
            (["--repeats", "-1"], "argument --repeats: need an integer >= 1, got -1"),
            (["--repeats", "0"], "argument --repeats: need an integer >= 1, got 0"),
            (["--cpu-devices", "0"], "argument --cpu-devices: need an integer >= 1, got 0"),
            (["--cpu-devices", "100000"], "need at most 1024 devices"),
            (["--batch", "1.5"], "need an integer >= 1, got '1.5'"),
            (["--steps", "0"], "argument --steps: need an integer >= 1"),
            (["--quick", "--full"], "not allowed with argument"),
            (["--bogus"], "unrecognized arguments: --bogus"),
        ],
        ids=[
            "batch-0",
            "repeats-neg",
            "repeats-0",
            "devices-0",
            "devices-huge",
            "batch-float",
            "steps-0",
            "both",
            "bogus",
        ],
    )
    def test_bad_option(self, argv, match, capsys, no_work, tmp_path, monkeypatch):
        monkeypatch.chdir(tmp_path)
        refused(["benchmark", *argv], capsys, match)
        assert os.listdir(tmp_path) == []

    def test_script_entry_point_shares_the_handler(self, capsys, no_work):
        """`python experiments/benchmark.py` calls `jaxnav.cli._benchmark.main`: the same parser and handler."""
        with pytest.raises(SystemExit) as e:
            cli_benchmark.main(["--repeats", "-1"])
        assert e.value.code == 2
        assert capsys.readouterr().err == "jaxnav: error: argument --repeats: need an integer >= 1, got -1\n"

    def test_help_lists_its_options(self, capsys):
        with pytest.raises(SystemExit) as e:
            cli.main(["benchmark", "--help"])
        assert e.value.code == 0
        out = capsys.readouterr().out
        assert all(f in out for f in ("--batch", "--steps", "--repeats", "--cpu-devices", "--out", "--plot"))


# ----------------------------------------------------------------------------- one parser


class TestOneParserOneHandler:
    """Every subcommand `jaxnav --help` lists refuses through the same one-line handler."""

    # Each command with its required options, so that the unknown option is what is refused.
    COMMANDS = {
        "evaluate": ["--out", "o"],
        "plot": ["--out", "o.png"],
        "sweep": ["--out", "o"],
        "finetune": ["--params", "n.npz", "--out", "o"],
        "reproduce": ["--out", "o"],
        "benchmark": [],
        "teach": ["--out", "d.npz"],
        "train": ["--data", "d.npz", "--width", "4", "--out", "n.npz"],
        "record": ["--out", "r.npz"],
        "suite": ["--out", "o"],
    }

    def test_help_lists_every_command(self, capsys):
        with pytest.raises(SystemExit):
            cli.main(["--help"])
        out = capsys.readouterr().out
        assert all(c in out for c in self.COMMANDS)

    @pytest.mark.parametrize("command", list(COMMANDS))
    def test_unknown_option(self, command, capsys, no_work, tmp_path, monkeypatch):
        monkeypatch.chdir(tmp_path)
        argv = [command, *self.COMMANDS[command], "--no-such-option"]
        refused(argv, capsys, "unrecognized arguments: --no-such-option")
        assert os.listdir(tmp_path) == []

    def test_unknown_command(self, capsys, no_work):
        refused(["evaluat"], capsys, "invalid choice: 'evaluat'")

    def test_shares_that_do_not_divide_n(self, capsys, no_work, tmp_path):
        refused(
            ["evaluate", "--n", "10", "--shares", "3", "--out", tmp_path / "o"], capsys, "--shares: 3 does not divide"
        )
        assert not (tmp_path / "o").exists()

    @pytest.mark.parametrize(
        "argv,match",
        [
            (["teach", "--seed", "-1", "--out", "d.npz"], "argument --seed: need an integer >= 0"),
            (["train", "--seed", str(2**64), "--data", "d", "--width", "4", "--out", "n"], "need a seed below 2^32"),
            (["teach", "--robot-radius", "nan", "--out", "d.npz"], "argument --robot-radius: need a finite number"),
        ],
        ids=["teach-seed", "train-seed", "teach-radius"],
    )
    def test_neural_commands_share_the_validators(self, argv, match, capsys, no_work, tmp_path, monkeypatch):
        monkeypatch.chdir(tmp_path)
        refused(argv, capsys, match)

    @pytest.mark.slow  # five CLI processes; tests/test_cli.py refuses in one
    def test_subprocesses(self, tmp_path):
        """From outside: status 2, exactly one line on stderr, no traceback, in a few seconds."""
        cases = {
            "steps": ["evaluate", "--n", "4", "--steps", "1000000000000", "--out", str(tmp_path / "a")],
            "dt": ["evaluate", "--n", "4", "--dt", "1e-9", "--out", str(tmp_path / "b")],
            "repeats": ["benchmark", "--repeats", "-1"],
            "teach-dir": ["teach", "--out", str(tmp_path)],
            "proc": ["plot", "--scenario", "fig7a", "--out", f"{PROC}/x.png"],
        }
        t0 = time.perf_counter()
        procs = {
            name: subprocess.Popen(
                [sys.executable, "-m", "jaxnav", *argv],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                cwd=tmp_path,
            )
            for name, argv in cases.items()
        }
        results = {name: (*p.communicate(timeout=120), p.returncode) for name, p in procs.items()}
        elapsed = time.perf_counter() - t0
        for name, (out, err, code) in results.items():
            assert code == 2, (name, err)
            assert len(err.splitlines()) == 1 and err.startswith("jaxnav: error: "), (name, err)
            assert "Traceback" not in err and out == "", (name, err)
        # Five interpreters at once, each importing JAX (about 2 s alone on two cores), and no work.
        assert elapsed < 30, f"{elapsed:.1f} s"


# ----------------------------------------------------------------------------- probe_output


class TestProbeOutput:
    """`jaxnav.runs._io.probe_output` itself."""

    def test_creates_the_directory_and_leaves_nothing(self, tmp_path):
        path = tmp_path / "a" / "b"
        assert io.probe_output(path) == path
        assert path.is_dir() and os.listdir(path) == []

    def test_creates_the_parent_of_a_file(self, tmp_path):
        path = tmp_path / "a" / "f.json"
        io.probe_output(str(path), "file")
        assert path.parent.is_dir() and not path.exists() and os.listdir(path.parent) == []

    def test_an_existing_file_may_be_replaced(self, tmp_path):
        path = tmp_path / "f.json"
        path.write_text("old")
        path.chmod(stat.S_IRUSR)  # atomic writes rename over it: the directory's permission is what counts
        io.probe_output(path, "file")
        assert path.read_text() == "old"

    def test_names_the_flag(self, tmp_path):
        with pytest.raises(
            JaxnavError, match=rf"^--plot {re.escape(str(tmp_path))}/: cannot write there \(it is a dir"
        ):
            io.probe_output(f"{tmp_path}/", "file", "--plot")

    def test_empty_path_and_bad_kind(self):
        with pytest.raises(JaxnavError, match="an empty path"):
            io.probe_output("")
        with pytest.raises(JaxnavError, match="kind must be 'dir' or 'file'"):
            io.probe_output("x", "folder")
