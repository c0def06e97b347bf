"""Results written as one unit: faults injected between the writes, a lock, clean-up, a full disk.

The kills are real (SIGKILL of a subprocess, `tests/helpers/unit_writer.py`), injected by
replacing `os.replace` or the `.npz` writer in that process only. The full disk is
simulated (an `OSError(ENOSPC)` from the writer, with part of the file already written)
everywhere, and real (a 256 KiB tmpfs) where the test may mount one.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from _cli import run

from jaxnav import JaxnavError
from jaxnav.runs import _io as io

ROOT = Path(__file__).resolve().parent.parent
WRITER = Path(__file__).parent / "helpers" / "unit_writer.py"
EVAL = ["evaluate", "--n", "24", "--obstacles", "3:3", "--seed", "5", "--steps", "60", "--chunk-size", "8"]


def _env() -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT))  # this checkout's jaxnav
    env.pop("XLA_FLAGS", None)
    return env


def _writer(*args, check: bool = False, **kwargs):
    return subprocess.run(
        [sys.executable, str(WRITER), *map(str, args)],
        capture_output=True,
        text=True,
        env=_env(),
        cwd=ROOT,
        timeout=300,
        check=check,
        **kwargs,
    )


def assert_one_line_error(code, err, *parts):
    assert code == 2, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxnav: error: ") and "Traceback" not in err, err
    for part in parts:
        assert str(part) in lines[0], lines[0]


def _leftovers(directory: Path) -> list[str]:
    """What a run must not leave: stages, our temporary files, a lock file."""
    return sorted(
        str(p.relative_to(directory))
        for p in directory.rglob("*")
        if p.name.startswith(io.STAGE_PREFIX) or p.name == io.LOCK or io._TMP.match(p.name)
    )


def _tag_of(directory: Path) -> str:
    """The run that every published file belongs to; fails on a mix."""
    tags = {
        json.loads((directory / "summary.json").read_text())["tag"],
        bytes(io.load_npz(directory / "episodes.npz")["tag"]).decode(),
        (directory / "figures" / "rows.csv").read_text().splitlines()[1],
    }
    assert len(tags) == 1, f"a mix of runs: {tags}"
    (tag,) = tags
    assert (directory / "old_only.json").exists() == (tag == "old")  # a file of the replaced run is gone
    return tag


# ----------------------------------------------------------------------------- kill between the writes


def test_a_kill_at_any_rename_leaves_the_old_run_or_the_new_one(tmp_path):
    template = tmp_path / "template"
    report = json.loads(_writer("publish-all", template, tmp_path / "k", check=True).stdout)
    assert io.read_run(template)["run_id"] == "run-old" and _tag_of(template) == "old"
    renames = report["renames"]
    assert renames >= 8  # 3 files, the record of the replaced run and run.json staged; then installed
    assert report["ends"] == {str(k): -signal.SIGKILL for k in range(1, renames + 1)}
    outcomes = []
    for kill_at in range(1, renames + 1):
        d = tmp_path / f"k{kill_at}"
        # A reader sees the old complete run or is told that the folder is incomplete, never a mix.
        try:
            seen = io.read_run(d)["run_id"]
        except JaxnavError as e:
            assert "no complete run" in str(e), e
            seen = None
        if seen is not None:
            assert seen == "run-old" and _tag_of(d) == "old"
        # The next writer into the folder finishes a publication cut short or drops an incomplete stage.
        with io.ResultsDir(d):
            pass
        tag = _tag_of(d)
        assert io.read_run(d)["run_id"] == f"run-{tag}"
        assert _leftovers(d) == [], kill_at
        outcomes.append(tag)
    # Killed while staging: the old run; killed once the stage's run.json was written: the new one.
    assert outcomes[0] == "old" and outcomes[-1] == "new"
    assert outcomes == sorted(outcomes, key=["old", "new"].index)  # one switch, at the commit


def test_read_run_refuses_a_file_of_another_run(tmp_path):
    _writer("publish-all", tmp_path / "a", tmp_path / "k", check=True)
    shutil.copytree(tmp_path / "kcount", tmp_path / "b")
    assert io.read_run(tmp_path / "a")["files"].keys() == {
        "episodes.npz",
        "figures/rows.csv",
        "old_only.json",
        "summary.json",
    }
    shutil.copy(tmp_path / "b" / "summary.json", tmp_path / "a" / "summary.json")  # same size, other bytes
    with pytest.raises(JaxnavError, match=r"incomplete or mixed run: summary.json is not that of run run-old"):
        io.read_run(tmp_path / "a")
    io.read_run(tmp_path / "a", verify=False)  # the size alone does not see it
    (tmp_path / "b" / "episodes.npz").unlink()
    with pytest.raises(JaxnavError, match="episodes.npz is missing"):
        io.read_run(tmp_path / "b")
    with pytest.raises(JaxnavError, match=r"no complete run \(no run.json\)"):
        io.read_run(tmp_path)


def test_evaluate_killed_while_publishing_is_finished_by_the_next_run(tmp_path, capsys):
    """The CLI's own unit: the next `evaluate` into the folder reports and finishes the interrupted one."""
    out = tmp_path / "e"
    code, _, err = run([*EVAL, "--out", out, "--quiet"], capsys)
    assert code == 0, err
    first = io.read_run(out)
    assert sorted(first["files"]) == ["episodes.npz", "summary.json"]
    summary = io.read_json(out / "summary.json")
    assert "run_id" not in summary["versions"]  # only run.json names the run
    # A stage whose run.json is written is a complete run, whatever happened to its process.
    stage = out / f"{io.STAGE_PREFIX}run-x"
    stage.mkdir()
    io.write_json(stage / "summary.json", {"tag": "x"})
    io.write_json(stage / io.MANIFEST, dict(run_id="run-x", files={"summary.json": {}}))
    (out / ".summary.json.abcd1234.tmp").write_text("half")
    code, _, err = run([*EVAL, "--seed", "6", "--out", out], capsys)
    assert code == 0, err
    assert "finished publishing the interrupted run run-x" in err and "removed 1 temporary file" in err
    second = io.read_run(out)
    assert second["run_id"] != first["run_id"] and _leftovers(out) == []
    assert io.read_json(out / "summary.json")["settings"]["seed"] == 6


# ----------------------------------------------------------------------------- kill during a chunk write


def test_a_kill_during_a_chunk_write_then_resume_is_bit_identical(tmp_path, capsys):
    code, _, err = run([*EVAL, "--out", tmp_path / "plain", "--quiet"], capsys)
    assert code == 0, err
    out = tmp_path / "resumed"
    argv = [*EVAL, "--resume", "--out", out, "--quiet"]
    proc = _writer("chunk-kill", 2, *argv)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    chunks = out / "run" / "chunks"
    assert [p.name for p in chunks.glob("chunk_*.npz")] == ["chunk_00000.npz"]
    assert len([p for p in chunks.iterdir() if io._TMP.match(p.name)]) == 1  # the half-written chunk
    with pytest.raises(JaxnavError, match="no complete run"):
        io.read_run(out)  # nothing was published

    code, _, err = run(argv, capsys)
    assert code == 0, err
    io.read_run(out)
    assert _leftovers(out) == []
    a, b = io.load_npz(tmp_path / "plain" / "episodes.npz"), io.load_npz(out / "episodes.npz")
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    drop = ("settings", "versions")
    sa, sb = (io.read_json(p / "summary.json") for p in (tmp_path / "plain", out))
    assert {k: v for k, v in sa.items() if k not in drop} == {k: v for k, v in sb.items() if k not in drop}


# ----------------------------------------------------------------------------- two writers


def test_a_second_writer_is_refused_in_process_and_the_lock_is_released(tmp_path, capsys):
    out = tmp_path / "busy"
    with io.ResultsDir(out) as first:
        with pytest.raises(JaxnavError, match=f"--out {out}: another jaxnav run is writing there") as e:
            io.ResultsDir(out)
        assert f"pid {os.getpid()} on " in str(e.value) and first.stage.is_dir()  # the holder's stage is kept
        t0 = time.perf_counter()
        code, _, err = run([*EVAL, "--out", out], capsys)
        assert_one_line_error(code, err, f"--out {out}: another jaxnav run is writing there", f"pid {os.getpid()}")
        assert time.perf_counter() - t0 < 10  # refused before any workspace is drawn (no compilation)
    assert not (out / io.LOCK).exists()
    with io.ResultsDir(out, run_id="later") as again:
        assert again.publish() == []


def test_a_second_process_is_refused_and_a_sigkill_leaves_no_stale_lock(tmp_path):
    out = tmp_path / "busy"
    holder = subprocess.Popen(
        [sys.executable, str(WRITER), "hold", str(out)], stdout=subprocess.PIPE, text=True, env=_env(), cwd=ROOT
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        cmd = [sys.executable, "-m", "jaxnav", *EVAL, "--out", str(out)]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=_env(), cwd=ROOT, timeout=300)
        assert_one_line_error(proc.returncode, proc.stderr, str(out), f"pid {holder.pid} on ", "started ")
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
        holder.stdout.close()
    assert (out / io.LOCK).exists()  # left by the kill, but no longer held
    with io.ResultsDir(out) as unit:  # taken over at once; the killed holder's stage is removed
        assert [p.name for p in out.iterdir() if p.name.startswith(io.STAGE_PREFIX)] == [unit.stage.name]
    assert _leftovers(out) == []


def test_the_lock_without_flock_refuses_a_live_holder_and_takes_over_a_dead_one(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "fcntl", None)  # `import fcntl` fails, as where it does not exist
    with io.ResultsDir(tmp_path / "a"):
        with pytest.raises(JaxnavError, match=f"pid {os.getpid()} on "):
            io.ResultsDir(tmp_path / "a")
    assert not (tmp_path / "a" / io.LOCK).exists()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    holder = dict(pid=int(dead.stdout), host=os.uname().nodename, started="2026-01-01T00:00:00Z")
    (tmp_path / "a" / io.LOCK).write_text(json.dumps(holder))
    with io.ResultsDir(tmp_path / "a"):
        assert json.loads((tmp_path / "a" / io.LOCK).read_text())["pid"] == os.getpid()


def test_single_output_files_are_locked_and_their_stale_temporary_files_removed(tmp_path, capsys):
    target = tmp_path / "net.npz"
    ours, other = tmp_path / ".net.npz.k3j_9x0a.tmp", tmp_path / ".net.npz.tmp"
    for p in (ours, other, tmp_path / ".other.npz.abcdefgh.tmp"):
        p.write_text("x")
    with io.ResultFile(target):
        assert not ours.exists() and other.exists() and (tmp_path / ".other.npz.abcdefgh.tmp").exists()
        with pytest.raises(JaxnavError, match=f"--out {target}: another jaxnav run"):
            io.ResultFile(target)
        code, _, err = run(["teach", "--n-workspaces", "2", "--out", target], capsys)
        assert_one_line_error(code, err, f"--out {target}: another jaxnav run is writing there")
    assert sorted(p.name for p in tmp_path.iterdir()) == [".net.npz.tmp", ".other.npz.abcdefgh.tmp"]


def test_only_our_leftovers_are_cleaned(tmp_path):
    d = tmp_path / "d"
    d.mkdir()
    keep = [d / "notes.tmp", d / ".notes.tmp", d / ".x.abc.tmp", d / ".jaxnav-stage", d / "sub" / "a.json"]
    drop = [d / ".summary.json.a1b2c3d4.tmp", d / "sub" / ".b.csv.zz_9abcd.tmp", d / ".jaxnav-probe.qwertyui.tmp"]
    for p in keep + drop:
        p.parent.mkdir(exist_ok=True)
        p.write_text("x")
    (d / f"{io.STAGE_PREFIX}20260101T000000Z-deadbeef").mkdir()  # a stage without run.json
    with io.ResultsDir(d):
        pass
    assert all(p.exists() for p in keep) and not any(p.exists() for p in drop)
    assert _leftovers(d) == []


# ----------------------------------------------------------------------------- a full disk


def _no_space_in_episodes(monkeypatch):
    """The `.npz` writer runs out of room after part of the file is written (ENOSPC)."""
    real = io.atomic_write

    def atomic_write(path, write, **kwargs):
        if Path(path).name != "episodes.npz":
            return real(path, write, **kwargs)

        def full(f):
            f.write(b"PK\x03\x04 part of the file")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        return real(path, full, **kwargs)

    monkeypatch.setattr(io, "atomic_write", atomic_write)


def test_a_full_disk_is_one_line_and_publishes_nothing(tmp_path, capsys, monkeypatch):
    out = tmp_path / "full"
    code, _, err = run([*EVAL, "--out", out, "--quiet"], capsys)
    assert code == 0, err
    before = io.read_run(out)
    _no_space_in_episodes(monkeypatch)
    code, _, err = run([*EVAL, "--seed", "6", "--out", out, "--quiet"], capsys)
    assert_one_line_error(code, err, f"--out {out}: cannot write the results (No space left on device)")
    assert io.read_run(out)["run_id"] == before["run_id"]  # the old run, whole
    assert io.read_json(out / "summary.json")["settings"]["seed"] == 5 and _leftovers(out) == []


@contextlib.contextmanager
def _tiny_tmpfs(path: Path, size: str):
    path.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.decode().strip()}")
    try:
        yield path
    finally:
        subprocess.run(["umount", str(path)], check=False)


def test_a_real_full_disk_where_a_tmpfs_can_be_mounted(tmp_path, capsys):
    with _tiny_tmpfs(tmp_path / "disk", "256k") as disk:
        out = disk / "e"
        code, _, err = run([*EVAL, "--out", out, "--quiet"], capsys)
        assert code == 0, err
        before = io.read_run(out)
        code, _, err = run([*EVAL, "--n", "4096", "--out", out, "--quiet"], capsys)  # an episodes.npz of 0.4 MB
        assert_one_line_error(code, err, f"--out {out}: cannot write the results (No space left on device)")
        assert io.read_run(out)["run_id"] == before["run_id"] and _leftovers(out) == []


# ----------------------------------------------------------------------------- the run record


def test_every_result_records_the_run(tmp_path, capsys):
    out = tmp_path / "e"
    code, _, err = run([*EVAL, "--out", out, "--quiet"], capsys)
    assert code == 0, err
    manifest = io.read_run(out)
    record = io.read_json(out / "summary.json")["versions"]
    assert manifest["versions"] == {"run_id": manifest["run_id"], **record} == io.run_info(manifest["run_id"])
    assert record == io.run_info()
    assert record["x64"] is False and record["dtype"] == "float32" and record["platform"] == "cpu"
    assert record["devices"] >= 1 and record["jaxnav"]
