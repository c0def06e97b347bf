"""The command line's compilation cache: its folder, `jaxnav cache`, and a rerun that compiles nothing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from _cli import run

from jaxnav.cli import _main as cli
from jaxnav.cli._cache import ENV, cache_dir, cache_entries, enable_compile_cache


def test_cache_dir_from_the_environment(tmp_path):
    for off in ("off", "OFF", "0", " none "):
        assert cache_dir({ENV: off}) is None
    assert cache_dir({ENV: str(tmp_path / "c")}) == tmp_path / "c"
    assert cache_dir({ENV: "~/c"}) == Path.home() / "c"
    assert cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "jaxnav" / "xla"
    assert cache_dir({ENV: "", "XDG_CACHE_HOME": ""}) == Path.home() / ".cache" / "jaxnav" / "xla"


def test_a_cache_jax_already_has_is_kept(tmp_path):
    # The test run's own cache (tests/conftest.py) is set: the command line leaves it alone.
    env = {ENV: str(tmp_path / "c")}
    assert enable_compile_cache(env) == jax.config.jax_compilation_cache_dir
    assert env == {ENV: str(tmp_path / "c")}
    assert not (tmp_path / "c").exists()


def test_benchmark_and_cache_commands_compile_without_it():
    parser = cli.build_parser()
    assert parser.parse_args(["benchmark"]).compile_cache is False
    assert parser.parse_args(["cache"]).compile_cache is False
    assert getattr(parser.parse_args(["evaluate", "--out", "x"]), "compile_cache", True) is True


def test_cache_command_reports_and_clears(tmp_path, capsys, monkeypatch):
    from jaxnav.cli import _cache

    # A cache JAX already has is the folder the commands use, so it is the one shown.
    monkeypatch.setenv(ENV, str(tmp_path / "unused"))
    monkeypatch.setattr(_cache, "_jax_cache_dir", lambda: str(tmp_path / "jax"))
    code, out, _ = run(["cache"], capsys)
    assert code == 0 and out.strip() == f"compilation cache: {tmp_path / 'jax'}: 0 programs, 0.0 MB"
    monkeypatch.setattr(_cache, "_jax_cache_dir", lambda: None)
    monkeypatch.setenv(ENV, str(tmp_path))
    (tmp_path / "k1-cache").write_bytes(b"x" * 300_000)
    (tmp_path / "k2-cache").write_bytes(b"x" * 200_000)
    (tmp_path / "k1-atime").write_bytes(b"12345678")
    (tmp_path / "notes.txt").write_text("not an entry")
    code, out, _ = run(["cache"], capsys)
    assert code == 0 and out.strip() == f"compilation cache: {tmp_path}: 2 programs, 0.5 MB"
    code, out, _ = run(["cache", "--clear"], capsys)
    assert code == 0 and "removed 2 programs" in out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
    assert cache_entries(tmp_path) == [] and cache_entries(tmp_path / "missing") == []
    monkeypatch.setenv(ENV, "off")
    code, out, _ = run(["cache"], capsys)
    assert code == 0 and out.startswith("compilation cache: off")


@pytest.mark.slow  # two CLI processes
def test_a_rerun_reads_its_kernels_back(tmp_path):
    """Two `jaxnav evaluate` processes on a fresh cache folder: the first writes the
    kernels, the second compiles none of them again and writes the same episodes."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT"))}
    env[ENV] = str(tmp_path / "cache")
    # Every program is written, however fast it compiles: with the command line's 0.2 s floor, a
    # program near it is written by whichever run compiles it slower, and the folders then differ.
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    env["JAX_LOG_COMPILES"] = "1"  # JAX then logs each persistent cache hit as a warning
    argv = [sys.executable, "-m", "jaxnav", "evaluate", "--n", "64", "--obstacles", "2:6", "--steps", "400", "--quiet"]
    runs = []
    for i in range(2):
        proc = subprocess.run([*argv, "--out", str(tmp_path / f"run{i}")], env=env, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        runs.append((proc.stderr, sorted(p.name for p in cache_entries(tmp_path / "cache"))))
    (first_log, first_entries), (second_log, second_entries) = runs
    assert first_entries and "Persistent compilation cache hit" not in first_log
    assert second_entries == first_entries
    assert "Persistent compilation cache hit for 'jit__evaluate_impl'" in second_log
    a, b = (np.load(tmp_path / f"run{i}" / "episodes.npz") for i in range(2))
    assert sorted(a.files) == sorted(b.files) and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a.files)
