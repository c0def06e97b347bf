"""Resumable runs, sharding over forced host devices, and two processes on localhost."""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxnav
import jaxnav.runs._io
from jaxnav.runs import _distributed as distributed
from jaxnav.runs._resume import RunDir, evaluate_resumable, run_fingerprint
from jaxnav.sim._metrics import EPISODE_FIELDS

HELPERS = Path(__file__).parent / "helpers"


def _env(**extra):
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    env.update(extra)
    return env


def _same(a, b):
    for k in EPISODE_FIELDS:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]), err_msg=k)


def _equal_up_to_vector_width(a, b):
    """Same statuses; floats equal up to the last bits that XLA's vectorisation width may change."""
    np.testing.assert_array_equal(np.asarray(a["status"]), np.asarray(b["status"]))
    for k in EPISODE_FIELDS:
        np.testing.assert_allclose(np.asarray(a[k]), np.asarray(b[k]), rtol=2e-6, atol=1e-6, err_msg=k)


@pytest.mark.slow  # a killed process; in-process resume is tested below, a killed CLI run in test_stream.py
def test_sigkill_then_resume_equals_uninterrupted(tmp_path):
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, str(HELPERS / "resumable_eval.py"), str(run), str(tmp_path / "a.npz")],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=_env(JAXNAV_TEST_STALL_AT="3"),
    )
    deadline = time.time() + 240
    while time.time() < deadline:
        if len(list((run / "chunks").glob("chunk_*.npz"))) >= 3 if (run / "chunks").exists() else False:
            break
        if proc.poll() is not None:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be killed; make it longer"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = len(list((run / "chunks").glob("chunk_*.npz")))
    assert done_before == 3
    assert not (tmp_path / "a.npz").exists()
    # No partial chunk file: every chunk file present loads (a killed write leaves only a hidden temp file).
    for f in (run / "chunks").glob("chunk_*.npz"):
        jaxnav.runs._io.load_npz(f)
    before = {f.name: f.stat().st_mtime_ns for f in (run / "chunks").glob("chunk_*.npz")}

    resumed = subprocess.run(
        [sys.executable, str(HELPERS / "resumable_eval.py"), str(run), str(tmp_path / "a.npz")],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    after = {f.name: f.stat().st_mtime_ns for f in (run / "chunks").glob("chunk_*.npz")}
    assert len(after) == 12
    assert not list((run / "chunks").glob(".*.tmp"))  # stale temporary files were cleaned up
    assert all(after[k] == t for k, t in before.items())  # finished chunks were skipped, not rewritten

    fresh = subprocess.run(
        [sys.executable, str(HELPERS / "resumable_eval.py"), str(tmp_path / "fresh"), str(tmp_path / "b.npz")],
        capture_output=True,
        text=True,
        env=_env(),
        timeout=300,
    )
    assert fresh.returncode == 0, fresh.stderr[-2000:]
    _same(np.load(tmp_path / "a.npz"), np.load(tmp_path / "b.npz"))


def test_resume_in_process_and_mismatch_refused(tmp_path):
    ws = jaxnav.sample_workspaces(jax.random.key(2), 24, jaxnav.WorkspaceConfig(n_obstacles=(2, 5)))
    cfg = jaxnav.SimConfig(steps=800, save_every=0)
    ref = jaxnav.evaluate(ws, jaxnav.TeacherController(), cfg, chunk_size=8)
    calls = []
    s1 = evaluate_resumable(
        ws, jaxnav.TeacherController(), cfg, run_dir=tmp_path, chunk_size=8, progress=lambda d, t: calls.append(d)
    )
    assert (
        RunDir(
            tmp_path,
            run_fingerprint(ws, jaxnav.TeacherController(), cfg, jaxnav.PointMass(), 8),
        ).done()
        == 3
    )
    s2 = evaluate_resumable(ws, jaxnav.TeacherController(), cfg, run_dir=tmp_path, chunk_size=8)
    assert s1.to_dict() == s2.to_dict() == ref.to_dict()
    _same(s2.episodes._asdict(), ref.episodes._asdict())
    # A damaged chunk is recomputed, not trusted.
    (tmp_path / "chunks" / "chunk_00001.npz").write_bytes(b"garbage")
    s3 = evaluate_resumable(ws, jaxnav.TeacherController(), cfg, run_dir=tmp_path, chunk_size=8)
    _same(s3.episodes._asdict(), ref.episodes._asdict())
    with pytest.raises(jaxnav.JaxnavError, match="another run"):
        evaluate_resumable(ws, jaxnav.TeacherController(eps_max=1.0), cfg, run_dir=tmp_path, chunk_size=8)
    # A refusal names the recorded facts that changed (refused before any work).
    with pytest.raises(jaxnav.JaxnavError, match=r"another run .*differs in chunk_size 8 -> 12\)"):
        evaluate_resumable(ws, jaxnav.TeacherController(), cfg, run_dir=tmp_path, chunk_size=12)
    manifest = tmp_path / "manifest.json"
    record = json.loads(manifest.read_text())
    n_dev = record["devices"]
    manifest.write_text(json.dumps({**record, "fingerprint": "0" * 16, "devices": n_dev + 3}))
    with pytest.raises(jaxnav.JaxnavError, match=rf"differs in devices {n_dev + 3} -> {n_dev}\)"):
        evaluate_resumable(ws, jaxnav.TeacherController(), cfg, run_dir=tmp_path, chunk_size=8)


@pytest.mark.slow  # a subprocess with four host devices
def test_four_host_devices_equal_one(tmp_path):
    out = tmp_path / "four.npz"
    r = subprocess.run(
        [sys.executable, str(HELPERS / "sharded_eval.py"), str(out), "4"],
        capture_output=True,
        text=True,
        timeout=300,
        env=_env(XLA_FLAGS="--xla_force_host_platform_device_count=4"),
    )
    assert r.returncode == 0, r.stderr[-3000:]
    ws = jaxnav.sample_workspaces(jax.random.key(11), 40, jaxnav.WorkspaceConfig(n_obstacles=(2, 8)))
    one = jaxnav.evaluate_arrays(
        ws, jaxnav.TeacherController(), jaxnav.SimConfig(steps=1200, save_every=0), chunk_size=16
    )
    # Each device runs a quarter of the chunk, a narrower vector than one device's whole chunk.
    _equal_up_to_vector_width(np.load(out), one)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# `evaluate_distributed` over two localhost processes is also checked, end to end, by
# tests/test_cli_research.py::test_shares_equal_two_process_distributed_run (the CLI's
# `--distributed` run against the same shares in one process): this copy runs with `-m slow`.
@pytest.mark.slow
def test_two_processes_equal_one(tmp_path):
    coord = f"127.0.0.1:{_free_port()}"
    procs = [
        subprocess.Popen(
            [sys.executable, str(HELPERS / "distributed_eval.py"), coord, "2", str(i), str(tmp_path / f"p{i}.npz")],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=_env(),
        )
        for i in range(2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-3000:]
    a, b = np.load(tmp_path / "p0.npz"), np.load(tmp_path / "p1.npz")
    _same(a, b)  # every process holds the whole gathered result
    ws = jaxnav.sample_shares(jax.random.key(5), 48, jaxnav.WorkspaceConfig(n_obstacles=(2, 8)), shares=2)
    cfg = jaxnav.SimConfig(steps=1200, save_every=0)
    one = jaxnav.evaluate(ws, jaxnav.TeacherController(), cfg, chunk_size=16)
    _equal_up_to_vector_width(a, one.episodes._asdict())
    assert a["status"].shape == (48,)


def test_process_share_is_plain_sampling_in_one_process():
    ws = distributed.process_share(jax.random.key(3), 10)
    ref = jaxnav.sample_workspaces(jax.random.fold_in(jax.random.key(3), 0), 10)
    for x, y in zip(ws, ref):
        np.testing.assert_array_equal(x, y)
    with pytest.raises(jaxnav.JaxnavError, match="shares"):
        jaxnav.sample_shares(jax.random.key(0), 7, shares=2)


_DEVICES = (
    "import jax; from jaxnav.runs._distributed import set_cpu_devices; set_cpu_devices({n}); print(jax.device_count())"
)


@pytest.mark.parametrize(
    "n, env, expected", [(None, {}, os.cpu_count() or 1), (3, {}, 3), (3, {"JAX_NUM_CPU_DEVICES": "2"}, 2)]
)
def test_set_cpu_devices(n, env, expected):
    """One XLA CPU device per core by default; an explicit setting of the user's wins."""
    r = subprocess.run(
        [sys.executable, "-c", _DEVICES.format(n=n)],
        capture_output=True,
        text=True,
        timeout=120,
        env=_env(JAX_PLATFORMS="cpu", **env),
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert int(r.stdout.split()[-1]) == expected
