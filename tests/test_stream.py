"""Streaming evaluation (`jaxnav.runs._stream`, `jaxnav evaluate`): the same episodes, results and
summary as the in-memory `evaluate`, resumable after SIGKILL, and memory flat in `n`.

Chunk sizes are chosen so that chunks are not a multiple of the vector width: the last
queue positions of a chunk are computed by other instructions than the rest, so equality
to the last bit holds only if every episode runs in the same position as in memory.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import jax
import numpy as np
import pytest
from _cli import run as run_cli
from hypothesis import HealthCheck, given, settings, strategies as st

import jaxnav
from jaxnav.runs import _io as io
from jaxnav.runs._resume import run_fingerprint
from jaxnav.runs._stream import StreamRun
from jaxnav.sim._config import horizon_steps
from jaxnav.sim._robots import check_robot
from jaxnav.sim._workspace import SAMPLE_BLOCK, iter_workspaces

HELPERS = Path(__file__).parent / "helpers"
ROOT = Path(__file__).parents[1]
WCFG = jaxnav.WorkspaceConfig(n_obstacles=(3, 7))


def _env(**extra):
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    # The subprocesses import this checkout's jaxnav, whatever is installed.
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env.update(extra)
    return env


def _assert_same_npz(a, b):
    a, b = io.load_npz(a), io.load_npz(b)
    assert list(a) == list(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_iter_workspaces_concatenates_to_sample_shares():
    n = SAMPLE_BLOCK + 5
    blocks = list(iter_workspaces(jax.random.key(1), n, WCFG))
    assert [b.batch_size for b in blocks] == [SAMPLE_BLOCK, 5]
    ws = jaxnav.sample_workspaces(jax.random.key(1), n, WCFG)
    for name in jaxnav.Workspace._fields:
        got = np.concatenate([np.asarray(getattr(b, name)) for b in blocks])
        np.testing.assert_array_equal(got, np.asarray(getattr(ws, name)), err_msg=name)
    shared = list(iter_workspaces(jax.random.key(1), 10, WCFG, shares=2))
    ref = jaxnav.sample_shares(jax.random.key(1), 10, WCFG, shares=2)
    np.testing.assert_array_equal(np.concatenate([np.asarray(b.centers) for b in shared]), np.asarray(ref.centers))
    with pytest.raises(jaxnav.JaxnavError, match="divide"):
        iter_workspaces(jax.random.key(1), 10, WCFG, shares=3)


@pytest.mark.parametrize("block, max_parts", [(1 << 18, 512), (64, 4), (64, 512)])
def test_scatter_rows_file_puts_every_row_at_its_destination(tmp_path, monkeypatch, block, max_parts):
    """Out of core in blocks of `block` rows and at most `max_parts` parts (4: parts of more rows
    than a block), for rows of any shape; a destination list that is not a permutation is refused."""
    import jaxnav.runs._stream as stream

    monkeypatch.setattr(stream, "BLOCK_ROWS", block)
    monkeypatch.setattr(stream, "MAX_PARTS", max_parts)
    n = 700
    dest = np.random.default_rng(0).permutation(n)
    for name, a in {"c": np.arange(n * 6, dtype=np.float32).reshape(n, 3, 2), "m": np.arange(n) % 3 == 0}.items():
        out = tmp_path / f"{name}.npy"
        stream.scatter_rows_file(n, lambda lo, hi, a=a: a[lo:hi], lambda lo, hi: dest[lo:hi], out, tmp_path / "s")
        want = np.empty_like(a)
        want[dest] = a
        got = np.load(out)
        assert got.dtype == a.dtype and got.shape == a.shape
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(stream.NpyRows(out)[100:450], want[100:450])
        assert not (tmp_path / "s").exists()
    twice = dest.copy()
    twice[5] = twice[6]
    with pytest.raises(jaxnav.JaxnavError, match="not a permutation"):
        stream.scatter_rows_file(
            n, lambda lo, hi: np.arange(lo, hi), lambda lo, hi: twice[lo:hi], tmp_path / "x.npy", tmp_path / "s"
        )


def test_npy_rows_refuses_a_truncated_file(tmp_path):
    from jaxnav.runs._stream import NpyRows, _NpyFile

    f = _NpyFile(tmp_path / "c.npy", 700)
    f.append(np.zeros((700, 3), np.float32))
    f.close()
    path = tmp_path / "c.npy"
    path.write_bytes(path.read_bytes()[:-8])
    with pytest.raises(jaxnav.JaxnavError, match="truncated"):
        NpyRows(path)[600:700]


@pytest.mark.parametrize("shares", [1, 2])
def test_stream_equals_in_memory(tmp_path, shares, monkeypatch):
    n, chunk = 300, 64  # 5 chunks of 60 rows, not a multiple of 8
    import jaxnav.runs._stream as stream

    # The out-of-core passes in small blocks: the order sorted in 10 buckets (4 with shares, capped
    # by MAX_PARTS) from a sample of every 18th distance; each field written in 10 (4) parts.
    monkeypatch.setattr(stream, "BLOCK_ROWS", 32)
    monkeypatch.setattr(stream, "MAX_PARTS", 4 if shares == 2 else 256)
    monkeypatch.setattr(stream, "SORT_SAMPLE", 16)
    parts = []
    monkeypatch.setattr(stream._Parts, "__init__", _spy(stream._Parts.__init__, parts))
    key = jax.random.key(5)
    ctl, cfg0 = jaxnav.TeacherController(), jaxnav.SimConfig(save_every=0)
    run = StreamRun(tmp_path / "run", key, n, WCFG, shares=shares)
    ws = jaxnav.sample_shares(key, n, WCFG, shares=shares)
    # The horizon from the running maximum is the horizon of the whole batch.
    assert horizon_steps(run.horizon, cfg0, factor=2.0) == horizon_steps(ws, cfg0, factor=2.0)
    cfg = cfg0.replace(steps=horizon_steps(ws, cfg0, factor=2.0))
    for name, a in run.workspaces()._asdict().items():
        np.testing.assert_array_equal(a, np.asarray(getattr(ws, name)), err_msg=name)
    assert run.fingerprint(ctl, cfg, chunk) == run_fingerprint(ws, ctl, cfg, check_robot(None), chunk)

    got = run.evaluate(ctl, cfg, chunk_size=chunk)
    assert len(list((tmp_path / "run" / "chunks").glob("chunk_*.npz"))) == 5 and run.loaded == 0
    ref = jaxnav.evaluate(ws, ctl, cfg, chunk_size=chunk)
    assert got.to_dict() == ref.to_dict()
    for name in jaxnav.Episodes._fields:
        np.testing.assert_array_equal(got.episodes.field(name), getattr(ref.episodes, name), err_msg=name)

    run.write_episodes(tmp_path / "episodes.npz", got.episodes)
    extra = {f"workspace_{k}": np.asarray(v) for k, v in ws._asdict().items()}
    io.save_episodes(tmp_path / "ref.npz", ref.episodes, extra=extra)
    _assert_same_npz(tmp_path / "episodes.npz", tmp_path / "ref.npz")
    with zipfile.ZipFile(tmp_path / "episodes.npz") as a, zipfile.ZipFile(tmp_path / "ref.npz") as b:
        for name in b.namelist():
            assert a.read(name) == b.read(name), name  # each member's bytes, header included
    k = 4 if shares == 2 else 10
    # The sort, the queue positions, each workspace field in queue order, then each episode field.
    assert parts == [k] * (2 + len(jaxnav.Workspace._fields) + len(jaxnav.Episodes._fields)), parts
    assert not (tmp_path / "run" / "workspaces" / "sort").exists()
    assert not (tmp_path / "run" / "workspaces" / "scatter").exists()
    assert not (tmp_path / "run" / "workspaces" / "parts").exists()

    # A second run loads every chunk and gives the same summary.
    again = StreamRun(tmp_path / "run", key, n, WCFG, shares=shares)
    assert again.evaluate(ctl, cfg, chunk_size=chunk).to_dict() == ref.to_dict() and again.loaded == 5
    again.remove(keep_chunks=True)
    assert not (tmp_path / "run" / "workspaces").exists() and (tmp_path / "run" / "chunks").is_dir()
    again.remove(keep_chunks=False)
    assert not (tmp_path / "run").exists()


def _spy(init, calls):
    """`_Parts.__init__` that records each part count."""

    def spied(self, folder, k, dtype):
        calls.append(k)
        init(self, folder, k, dtype)

    return spied


def _sorted_by_file(tmp_path, d0, sample, monkeypatch, block, max_parts):
    import jaxnav.runs._stream as stream

    monkeypatch.setattr(stream, "BLOCK_ROWS", block)
    monkeypatch.setattr(stream, "MAX_PARTS", max_parts)
    np.save(tmp_path / "d0.npy", d0)
    stream.sort_order_file(tmp_path / "d0.npy", tmp_path / "order.npy", tmp_path / "sort", sample)
    assert not (tmp_path / "sort").exists()
    order = np.load(tmp_path / "order.npy")
    assert order.dtype == np.int32
    return order


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.lists(st.sampled_from([0.0, 0.5, 1.0, 1.5, 2.0, 7.25]) | st.floats(0, 20), min_size=1, max_size=200),
    st.integers(1, 64),
    st.integers(1, 9),
    st.integers(0, 2**32 - 1),
)
def test_sort_order_file_is_the_stable_argsort(tmp_path_factory, monkeypatch, d0, block, max_parts, seed):
    tmp = tmp_path_factory.mktemp("sort")
    d0 = np.array(d0, np.float64)
    rng = np.random.default_rng(seed)
    sample = d0[rng.random(d0.size) < 0.3]  # any sample: it places the boundaries only
    got = _sorted_by_file(tmp, d0, sample, monkeypatch, block, max_parts)
    np.testing.assert_array_equal(got, np.argsort(-d0, kind="stable"))


@pytest.mark.parametrize(
    "d0, sample",
    [
        # Ties by index, the tied value a boundary: every 2.0 lands in one bucket.
        (np.array([2.0, 1.0, 2.0, 3.0, 2.0, 2.0, 1.0, 2.0, 3.0, 2.0] * 7), np.array([1.0, 2.0, 2.0, 2.0, 3.0])),
        (np.full(100, 4.5), np.full(10, 4.5)),  # all equal: one bucket of everything
        (np.arange(100.0)[::-1] % 13, np.zeros(0)),  # no sample: one bucket
        (np.linspace(0, 1, 101), np.array([5.0, 6.0])),  # a sample outside the values
    ],
)
def test_sort_order_file_ties_across_buckets(tmp_path, monkeypatch, d0, sample):
    got = _sorted_by_file(tmp_path, d0, sample, monkeypatch, block=8, max_parts=6)
    np.testing.assert_array_equal(got, np.argsort(-d0, kind="stable"))


def test_npy_rows_reads_slices_without_the_whole(tmp_path):
    from jaxnav.runs._stream import NpyRows

    a = np.arange(30, dtype=np.int32).reshape(10, 3)
    np.save(tmp_path / "a.npy", a)
    rows = NpyRows(tmp_path / "a.npy")
    assert rows.size == len(rows) == 10
    for lo, hi in [(0, 10), (3, 7), (9, 10), (5, 5), (8, 20)]:
        np.testing.assert_array_equal(rows[lo:hi], a[lo:hi])
    with pytest.raises(TypeError):
        rows[::2]


def test_stream_refuses_another_run_before_sampling(tmp_path, monkeypatch):
    key, spec = jax.random.key(0), {"seed": 0}
    run = StreamRun(tmp_path, key, 8, WCFG, spec=spec)
    run.evaluate(jaxnav.TeacherController(), jaxnav.SimConfig(steps=64), chunk_size=8)
    import jaxnav.runs._stream as stream

    monkeypatch.setattr(stream, "iter_workspaces", lambda *a, **k: pytest.fail("sampled before refusing"))
    with pytest.raises(jaxnav.JaxnavError, match="another run .*seed 0, this run 1"):
        StreamRun(tmp_path, key, 8, WCFG, spec={"seed": 1})
    monkeypatch.undo()
    # A scratch directory (replace=True) is emptied instead.
    StreamRun(tmp_path, key, 8, WCFG, spec={"seed": 1}, replace=True)
    assert not (tmp_path / "manifest.json").exists()


def test_stream_returns_freed_memory_after_each_phase(tmp_path, monkeypatch):
    import jaxnav.runs._stream as stream

    calls = []
    monkeypatch.setattr(stream, "_malloc_trim", lambda: lambda pad: calls.append(pad))
    run = StreamRun(tmp_path, jax.random.key(0), 40, WCFG)
    assert calls == [0]  # after the sampling pass
    summary = run.evaluate(jaxnav.TeacherController(), jaxnav.SimConfig(steps=16), chunk_size=16)
    assert len(calls) == 1 + 3 + 1  # and after each of the 3 chunks computed, and the summary
    run.write_episodes(tmp_path / "e.npz", summary.episodes)
    assert len(calls) == 5 + len(jaxnav.Episodes._fields)
    monkeypatch.setattr(stream, "_malloc_trim", lambda: None)  # a C library without malloc_trim
    stream.release_freed_memory()


EVAL = ["evaluate", "--n", "90", "--chunk-size", "20", "--obstacles", "3:7", "--seed", "2", "--horizon-factor", "2"]


def test_cli_evaluate_equals_in_memory_evaluate(tmp_path, capsys):
    code, _, err = run_cli([*EVAL, "--out", tmp_path / "o"], capsys)
    assert code == 0, err
    assert "episodes/s" in err and "s left" in err  # progress with the rate and the time left
    # Published as one unit with its manifest; the scratch folder, stage and lock are gone.
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["episodes.npz", "run.json", "summary.json"]
    assert sorted(io.read_run(tmp_path / "o")["files"]) == ["episodes.npz", "summary.json"]  # hashes checked
    ws = jaxnav.sample_workspaces(jax.random.key(2), 90, WCFG)
    cfg0 = jaxnav.SimConfig(save_every=0)
    cfg = cfg0.replace(steps=horizon_steps(ws, cfg0, factor=2.0))
    ref = jaxnav.evaluate(ws, jaxnav.TeacherController(), cfg, chunk_size=20)
    record = io.read_json(tmp_path / "o" / "summary.json")
    assert {k: record[k] for k in ref.to_dict()} == json.loads(json.dumps(io.to_jsonable(ref.to_dict())))
    episodes = io.load_episodes(tmp_path / "o" / "episodes.npz")
    for name in jaxnav.Episodes._fields:
        np.testing.assert_array_equal(getattr(episodes, name), getattr(ref.episodes, name), err_msg=name)

    code, _, err = run_cli([*EVAL, "-q", "--out", tmp_path / "q"], capsys)
    assert code == 0 and err == ""  # --quiet: no progress


def test_cli_evaluate_refuses_a_full_disk(tmp_path, capsys, monkeypatch):
    import shutil as shutil_module

    from jaxnav.cli import _common

    usage = shutil_module.disk_usage(tmp_path)
    monkeypatch.setattr(_common.shutil, "disk_usage", lambda p: usage._replace(free=10**6))
    code, out, err = run_cli(["evaluate", "--n", "100000", "--out", tmp_path / "o"], capsys)
    assert code == 2 and out == "" and len(err.splitlines()) == 1, err
    assert "GB of disk" in err and "--n 100,000" in err
    assert list((tmp_path / "o").iterdir()) == []  # nothing sampled, staged or published; the lock released


def test_cli_evaluate_takes_the_lock_before_sampling(tmp_path, capsys, monkeypatch):
    import jaxnav.runs._stream as stream

    out = tmp_path / "o"
    monkeypatch.setattr(stream, "iter_workspaces", lambda *a, **k: pytest.fail("sampled before the lock"))
    with io.ResultsDir(out):  # another writer holds the folder
        code, _, err = run_cli([*EVAL, "--out", out], capsys)
    assert code == 2 and len(err.splitlines()) == 1 and "another jaxnav run is writing there" in err, err
    assert not (out / ".jaxnav-stream").exists()


def test_the_clean_up_keeps_the_scratch_folder_and_removes_its_half_written_files(tmp_path, capsys):
    """A killed run's scratch folder is state (a rerun resumes from it); only our `.tmp` files in it go."""
    argv = [*EVAL, "-q", "--out", tmp_path / "o"]
    scratch = tmp_path / "o" / ".jaxnav-stream"
    assert not io._STAGE.match(scratch.name) and not io._TMP.match(scratch.name)
    chunks = scratch / "chunks"
    chunks.mkdir(parents=True)
    (chunks / ".chunk_00003.npz.abcd1234.tmp").write_bytes(b"PK half a chunk")
    (chunks / "chunk_00003.npz").write_bytes(b"a chunk of that run")
    io.write_json(scratch / "manifest.json", {"spec": {"seed": -1}})
    with io.ResultsDir(tmp_path / "o"):
        pass  # the clean-up on entry, under the lock
    assert sorted(p.name for p in chunks.iterdir()) == ["chunk_00003.npz"] and (scratch / "manifest.json").exists()
    code, _, err = run_cli(argv, capsys)  # the scratch of another run (another spec): replaced, then removed
    assert code == 0, err
    assert not scratch.exists()
    io.read_run(tmp_path / "o")


@pytest.mark.slow  # a CLI process killed and rerun; tests/test_results_unit.py resumes after kills in process
def test_cli_sigkill_then_rerun_is_bit_identical(tmp_path):
    argv = [*EVAL[:2], "200", *EVAL[3:], "-q"]  # 10 chunks of 20
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, str(HELPERS / "stream_eval.py"), *argv, "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=_env(JAXNAV_TEST_STALL_AT="3"),
    )
    chunks = out / ".jaxnav-stream" / "chunks"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if chunks.is_dir() and len(list(chunks.glob("chunk_*.npz"))) >= 3:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = {f.name: f.stat().st_mtime_ns for f in chunks.glob("chunk_*.npz")}
    assert len(before) == 3 and not (out / "summary.json").exists()

    rerun = subprocess.run(
        [sys.executable, "-m", "jaxnav", *argv[:-1], "--out", str(out)],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
    )
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    assert "resume: 3 finished chunk files" in rerun.stderr
    assert not (out / ".jaxnav-stream").exists()
    assert sorted(io.read_run(out)["files"]) == ["episodes.npz", "summary.json"]

    # The uninterrupted run: the in-memory evaluation of the same episodes.
    ws = jaxnav.sample_workspaces(jax.random.key(2), 200, WCFG)
    cfg0 = jaxnav.SimConfig(save_every=0)
    cfg = cfg0.replace(steps=horizon_steps(ws, cfg0, factor=2.0))
    ref = jaxnav.evaluate(ws, jaxnav.TeacherController(), cfg, chunk_size=20)
    record = io.read_json(out / "summary.json")
    assert {k: record[k] for k in ref.to_dict()} == json.loads(json.dumps(io.to_jsonable(ref.to_dict())))
    extra = {f"workspace_{k}": np.asarray(v) for k, v in ws._asdict().items()}
    io.save_episodes(tmp_path / "ref.npz", ref.episodes, extra=extra)
    _assert_same_npz(out / "episodes.npz", tmp_path / "ref.npz")


def _peak_rss(argv) -> int:
    """Peak resident set of `python -m jaxnav ARGV` in a subprocess, bytes."""
    argv = [str(a) for a in argv]
    proc = subprocess.Popen([sys.executable, "-m", "jaxnav", *argv], env=_env(), stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    return usage.ru_maxrss * 1024  # KiB on Linux


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="ru_maxrss in KiB is Linux's")
def test_memory_is_flat_in_n(tmp_path):
    # Short horizons: the episodes time out fast; what grows with n is what is kept per episode.
    argv = ["evaluate", "--steps", "32", "-q", "--chunk-size", "4096"]
    small = _peak_rss([*argv, "--n", "20000", "--out", tmp_path / "small"])
    large = _peak_rss([*argv, "--n", "200000", "--out", tmp_path / "large"])
    # In memory the 180,000 more episodes take about 0.64 KB each (115 MB); streamed, nothing is
    # kept per episode (docs/evaluate.md). The difference is the allocators' pools, which fill
    # over the first dozens of sampled blocks (about 60 MB here) and then stay.
    assert large - small < 100 * 2**20, (small, large)
