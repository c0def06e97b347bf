"""Resumable evaluations: every finished chunk is a file, a rerun skips what is done.

A run directory holds `manifest.json` (a fingerprint of everything that
determines the results) and `chunks/chunk_NNNNN.npz`, each written atomically.
A rerun with the same inputs loads the chunks that exist and computes only the
rest; since each chunk's result depends only on its own episodes, the final
arrays are bit-identical to an uninterrupted run. A directory that holds a
different run is refused rather than mixed.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import jax
import numpy as np

from jaxnav._errors import JaxnavError
from jaxnav.runs._evaluate import CHUNK_SIZE, evaluate_arrays
from jaxnav.runs._io import load_npz, read_json, save_npz, write_json
from jaxnav.sim._integrate import batch_devices
from jaxnav.sim._metrics import EPISODE_FIELDS, LYAPUNOV_TOL, Episodes, Summary, summarize
from jaxnav.sim._options import DEFAULT_OPTIONS, KernelOptions, check_options
from jaxnav.sim._robots import check_robot


def fingerprint(*trees) -> str:
    """SHA-256 over the structure, dtypes, shapes and bytes of pytrees (hex, 16 chars)."""
    h = hashlib.sha256()
    for tree in trees:
        hash_tree(h, tree)
    return h.hexdigest()[:16]


def hash_tree(h, tree) -> None:
    """Feeds one pytree to the hash `h` as `fingerprint` does: its structure, then each leaf's dtype, shape, bytes."""
    leaves, treedef = jax.tree.flatten(tree)
    h.update(str(treedef).encode())
    for leaf in leaves:
        a = np.asarray(leaf)
        h.update(f"{a.dtype}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())


def run_fingerprint(ws, controller, cfg, robot, chunk_size: int, options: KernelOptions = DEFAULT_OPTIONS) -> str:
    """The fingerprint of a resumable evaluation: its inputs, chunking and the number of devices it runs on.

    "d0-order" stands for the order in which `evaluate_arrays` runs the episodes
    (by `d0`, longest first): chunk files hold rows of that order.
    """
    return fingerprint(tuple(ws), controller, cfg, robot, int(chunk_size), len(batch_devices(options)), "d0-order")


class RunDir:
    """A directory of finished chunks for one set of inputs.

    Args:
        path: the directory (created if missing).
        fp: the inputs' fingerprint.
        meta: extra JSON-ready facts kept in the manifest.

    Raises:
        JaxnavError: if `path` already holds a run with another fingerprint.
    """

    def __init__(self, path, fp: str, meta: dict | None = None):
        self.path = Path(path)
        self.chunks = self.path / "chunks"
        self.chunks.mkdir(parents=True, exist_ok=True)
        for stale in self.chunks.glob(".chunk_*.tmp"):  # left by a process killed mid-write
            stale.unlink(missing_ok=True)
        manifest = self.path / "manifest.json"
        if manifest.exists():
            stored = read_json(manifest)
            old = stored.get("fingerprint")
            if old != fp:
                # Name the recorded facts that changed (the device count, the chunk size, ...),
                # so a refusal says why, not only that the fingerprints differ.
                changed = [f"{k} {stored[k]} -> {v}" for k, v in (meta or {}).items() if k in stored and stored[k] != v]
                why = f"; this run differs in {', '.join(changed)}" if changed else ""
                raise JaxnavError(
                    f"{self.path}: holds the chunks of another run (fingerprint {old}, this run {fp}{why}); "
                    "use another output directory or remove it"
                )
        else:
            write_json(manifest, {"fingerprint": fp, **(meta or {})})
        self.fp = fp

    def _file(self, i: int) -> Path:
        return self.chunks / f"chunk_{i:05d}.npz"

    def load(self, i: int, lo: int, hi: int) -> dict | None:
        """The arrays of chunk `i` if a complete file for rows `lo:hi` exists, else None."""
        f = self._file(i)
        if not f.exists():
            return None
        try:
            arrays = load_npz(f)
        except JaxnavError:
            return None  # a damaged file is recomputed, never trusted
        if int(arrays.get("_lo", -1)) != lo or int(arrays.get("_hi", -1)) != hi:
            return None
        if any(k not in arrays or arrays[k].shape != (hi - lo,) for k in EPISODE_FIELDS):
            return None
        return {k: arrays[k] for k in EPISODE_FIELDS}

    def save(self, i: int, lo: int, hi: int, arrays: dict) -> None:
        save_npz(self._file(i), {**arrays, "_lo": np.int64(lo), "_hi": np.int64(hi)})

    def done(self) -> int:
        """Number of chunk files present."""
        return len(list(self.chunks.glob("chunk_*.npz")))


def evaluate_resumable(
    ws,
    controller,
    cfg,
    robot=None,
    *,
    run_dir,
    chunk_size: int = CHUNK_SIZE,
    progress=None,
    lyapunov_tol: float = LYAPUNOV_TOL,
    options: KernelOptions | None = None,
) -> Summary:
    """`jaxnav.evaluate` that keeps each finished chunk in `run_dir` and skips it on a rerun.

    Args:
        ws: a `Workspace` batch, as for `evaluate`.
        controller: the controller, as for `evaluate`.
        cfg: a `SimConfig`, as for `evaluate`.
        robot: a `Robot`: None, `PointMass()` or `RPArm(...)`, as for `evaluate`.
        chunk_size: the most episodes per compiled call, as for `evaluate`.
        progress: None, True or a callable, as for `evaluate`.
        lyapunov_tol: the tolerance of the Lyapunov check, as for `evaluate`.
        options: `KernelOptions` of the evaluation kernel, as for `evaluate`.
        run_dir: directory for the manifest and chunk files.

    Returns:
        The `Summary`, bit-identical to an uninterrupted `evaluate` with the same chunking.

    Raises:
        JaxnavError: for bad input, or if `run_dir` holds a different run.
    """
    robot = check_robot(robot)
    options = check_options(options)
    fp = run_fingerprint(ws, controller, cfg, robot, chunk_size, options)
    meta = {"episodes": ws.batch_size, "chunk_size": int(chunk_size), "devices": len(batch_devices(options))}
    run = RunDir(run_dir, fp, meta)
    arrays = evaluate_arrays(
        ws,
        controller,
        cfg,
        robot,
        chunk_size=chunk_size,
        progress=progress,
        on_chunk=run.save,
        load_chunk=run.load,
        options=options,
    )
    return summarize(Episodes.from_arrays(arrays, float(cfg.target_radius)), lyapunov_tol)
