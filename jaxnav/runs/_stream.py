"""Streaming evaluation: any number of sampled episodes with the workspaces and results on disk.

`StreamRun` gives the episodes, results and summary of
`evaluate(sample_shares(key, n, ...), ...)` bit for bit, without holding the batch:

1. The sampling pass draws the workspaces block by block (`iter_workspaces`) into one
   `.npy` file per field under `run_dir/workspaces/`, and the start-target distances
   `d0` that order the queue into another; the slowest obstacle-free `t*`, which sizes
   the horizon, is a running maximum.
2. The queue order, `np.argsort(-d0, kind="stable")` as `run_order` computes it, is
   sorted out of core into `workspaces/order.npy` (`sort_order_file`: a bucket sort
   with boundaries from a sample of `d0`), and read back by contiguous slices. The
   workspace files are then written again in queue order under `workspaces/queue/`
   (`scatter_rows_file`: the order's inverse, then each field, out of core), so that a
   chunk's workspaces are contiguous rows.
3. The evaluation cuts the queue exactly as `evaluate_arrays` does (the same global
   order, the same chunk rows and padding), reads each chunk's workspaces from the
   queue-order files, runs it and writes its results as a chunk file of `RunDir`
   (resumable: a rerun loads the chunks that exist and computes the rest).
4. The summary is `summarize_blocks` over the chunks of `ChunkedEpisodes` (two passes:
   the counts, then the exact medians by a radix selection); `write_episodes` streams
   `episodes.npz` (the episode fields and the workspaces, as `save_episodes` writes
   them) member by member, each field put in episode order through scratch files of
   `BLOCK_ROWS` episodes (`ChunkedEpisodes.write_field`).

Resident memory is one chunk, or one block of `BLOCK_ROWS` rows of the out-of-core passes
(about 40 bytes a row: the sort's buckets, a field's parts; 150 for the rows of the obstacle
centres at 8 slots), whatever the number of episodes: nothing is held per episode up to
`BLOCK_ROWS * MAX_PARTS` episodes (1.3e8), and past that a bucket or part holds
`n / MAX_PARTS` rows. The workspaces, about 130 bytes an episode at 8 obstacle slots, stay
on disk twice (in episode order for `episodes.npz`, in queue order for the chunks) and are
read by seeking (`NpyRows`), not mapped. Because the chunks are the
chunks of the in-memory run, every episode runs in the same queue
position of the same compiled call, which is what makes the results identical to the
last bit (XLA vectorises a chunk's lanes, and the positions past the last full vector
are computed by other instructions).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import math
import shutil
import zipfile
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from jaxnav._errors import JaxnavError
from jaxnav.runs import _io as io
from jaxnav.runs._evaluate import CHUNK_SIZE, chunk_rows, queue_work, run_queue, start_target_distance
from jaxnav.runs._io import read_json
from jaxnav.runs._resume import RunDir, hash_tree
from jaxnav.sim._config import SimConfig
from jaxnav.sim._integrate import batch_devices, check_inputs
from jaxnav.sim._metrics import LYAPUNOV_TOL, Episodes, Summary, summarize_blocks
from jaxnav.sim._options import check_options
from jaxnav.sim._robots import check_robot
from jaxnav.sim._workspace import Workspace, WorkspaceConfig, iter_workspaces

WORKSPACES = "workspaces"
# The queue order, `[n]` episode indices, in `WORKSPACES` beside the workspace files.
ORDER = "order.npy"
# The workspace files again, in queue order (what the chunks read), in this folder of `WORKSPACES`.
QUEUE = "queue"
# Rows per block of the out-of-core passes (the queue order's sort, the queue-order
# workspace files, the episode-order fields of `episodes.npz`): records of 16 to 72 bytes
# a row at 8 obstacle slots, about twice that in flight while a block is cut into parts.
BLOCK_ROWS = 1 << 18
# The most scratch files open at once (the buckets of the sort, the parts of a field), well
# under the usual limit of 1,024 descriptors: past `BLOCK_ROWS * MAX_PARTS` rows (1.3e8)
# each bucket or part holds more rows than a block (2e6 rows, 80 MB, at 1e9 episodes).
MAX_PARTS = 512
# Distances kept from the sampling pass to place the sort's bucket boundaries (512 KB).
SORT_SAMPLE = 1 << 16


class HorizonRows(NamedTuple):
    """The start and target of the episode with the slowest obstacle-free `t*` (`[1, 2]` each).

    What `horizon_steps` reads of a batch: its horizon is that of this one episode.
    """

    start: np.ndarray  # [1, 2]
    target: np.ndarray  # [1, 2]


def _npy_header(f, dtype, shape: tuple) -> None:
    """The header `np.save` (and `np.savez`'s members) writes for a C-order array of `shape` and `dtype`."""
    header = {"descr": np.lib.format.dtype_to_descr(np.dtype(dtype)), "fortran_order": False, "shape": tuple(shape)}
    np.lib.format.write_array_header_1_0(f, header)


class _NpyFile:
    """A `.npy` file of `n` rows written block by block (the header first, as `np.save` writes it)."""

    def __init__(self, path: Path, n: int):
        self.path, self.n, self.rows, self.f = path, n, 0, None

    def append(self, a: np.ndarray) -> None:
        a = np.ascontiguousarray(a)
        if self.f is None:
            self.f = open(self.path, "wb")  # noqa: SIM115 (closed in close())
            _npy_header(self.f, a.dtype, (self.n, *a.shape[1:]))
        self.f.write(a.tobytes())
        self.rows += a.shape[0]

    def close(self) -> None:
        if self.f is not None:
            self.f.close()
        if self.rows != self.n:
            raise JaxnavError(f"{self.path}: wrote {self.rows} rows, expected {self.n}")


@functools.cache
def _malloc_trim():
    """glibc's `malloc_trim`, or None where the C library has none (musl, macOS, Windows)."""
    try:
        return getattr(ctypes.CDLL(None), "malloc_trim", None)
    except (OSError, TypeError):
        return None


def release_freed_memory() -> None:
    """Hands the heap memory freed since the last call back to the system, where glibc can.

    The phases of a streamed run (the sampling blocks and the sort, each chunk, the
    summary's chunks and the episodes file's fields) free arrays of a few to a few tens
    of MB, below glibc's threshold for unmapping them at once; freed, they would stay
    in the resident set beside the next phase's arrays. Called after the sampling pass
    and its sort, after each computed chunk, after the summary and after each field
    written: about one call per chunk, each well under a millisecond.
    """
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


class NpyRows:
    """Contiguous rows of a `.npy` file (C order), read by seeking, never mapped.

    Takes the place of the array for `order[lo:hi]`, a chunk's workspace rows and
    `order.size`: a memory map's faulted-in pages would count in the resident set.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        with open(self.path, "rb") as f:
            version = np.lib.format.read_magic(f)
            read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, fortran, self.dtype = read(f)
            self.offset = f.tell()
        if fortran or not shape:
            raise JaxnavError(f"{self.path}: not a C-order array of rows")
        self.size, self.shape = int(shape[0]), tuple(shape)
        self.row_items = math.prod(shape[1:])

    def __len__(self) -> int:
        return self.size

    def __getitem__(self, s: slice) -> np.ndarray:
        if not isinstance(s, slice) or s.step not in (None, 1):
            raise TypeError("NpyRows reads contiguous slices only")
        lo, hi, _ = s.indices(self.size)
        hi = max(lo, hi)
        with open(self.path, "rb") as f:
            f.seek(self.offset + lo * self.row_items * self.dtype.itemsize)
            a = np.fromfile(f, self.dtype, (hi - lo) * self.row_items)
        if a.size != (hi - lo) * self.row_items:
            raise JaxnavError(f"{self.path}: truncated at row {lo + a.size // max(1, self.row_items)}")
        return a.reshape(hi - lo, *self.shape[1:])


class _Parts:
    """`k` scratch files of records, appended to part by part and read back whole, one at a time."""

    def __init__(self, folder: Path, k: int, dtype):
        self.folder, self.dtype = Path(folder), np.dtype(dtype)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.files = [open(self.folder / f"part_{j:05d}", "wb") for j in range(k)]  # noqa: SIM115 (close())

    def append(self, part: np.ndarray, records: np.ndarray) -> None:
        """Appends `records[i]` to part `part[i]`, keeping their order within each part."""
        s = np.argsort(part, kind="stable")
        records, counts = records[s], np.bincount(part, minlength=len(self.files))
        ends = np.cumsum(counts)
        for j in np.flatnonzero(counts):
            self.files[j].write(records[ends[j] - counts[j] : ends[j]].tobytes())

    def close(self) -> None:
        for f in self.files:
            f.close()

    def read(self, j: int) -> np.ndarray:
        """Part `j`, after `close`; its file is deleted."""
        path = self.folder / f"part_{j:05d}"
        a = np.fromfile(path, self.dtype)
        path.unlink()
        return a

    def remove(self) -> None:
        self.close()
        shutil.rmtree(self.folder, ignore_errors=True)


def _scatter(n: int, blocks, write, scratch: Path, refuse) -> None:
    """Puts `n` rows in place out of core, each at its destination.

    One pass over `blocks` appends each row with its destination to the scratch file
    of its part of the output (`BLOCK_ROWS` consecutive rows, at most `MAX_PARTS`
    parts); then each part in turn is put in place in memory and handed to `write`.

    Args:
        n: rows, >= 1.
        blocks: an iterable of `(rows [m, ...], destinations [m])` (NumPy) that covers
            every destination in `range(n)` once.
        write: `block -> None`, called with the output rows in order, part by part.
        scratch: a folder for the parts, removed afterwards.
        refuse: `(lo, hi) -> str`, the message of the `JaxnavError` raised when the
            destinations do not cover the part `lo:hi` once each (or there is no block).
    """
    per = max(BLOCK_ROWS, -(-n // MAX_PARTS))
    parts = None
    try:
        for v, to in blocks:
            to = np.asarray(to, np.int64)
            if parts is None:
                row_dtype, row_shape = v.dtype, v.shape[1:]
                parts = _Parts(scratch, -(-n // per), [("dest", "<i8"), ("row", v.dtype.str, row_shape)])
            r = np.empty(to.size, parts.dtype)
            r["dest"], r["row"] = to, v
            parts.append(to // per, r)
            del v, to, r
        if parts is None:
            raise JaxnavError(refuse(0, n))
        parts.close()
        for j in range(len(parts.files)):
            r = parts.read(j)
            lo, hi = j * per, min(n, (j + 1) * per)
            block = np.empty((hi - lo, *row_shape), row_dtype)
            seen = np.zeros(hi - lo, bool)
            block[r["dest"] - lo], seen[r["dest"] - lo] = r["row"], True
            if r.size != hi - lo or not seen.all():
                raise JaxnavError(refuse(lo, hi))
            write(block)
            del r, block, seen
    finally:
        if parts is not None:
            parts.remove()


def scatter_rows_file(n: int, rows, dest, out: Path, scratch: Path) -> None:
    """Writes the `.npy` file `out` of `n` rows, row `dest(lo, hi)[i]` being `rows(lo, hi)[i]` (`_scatter`).

    Args:
        n: rows, >= 1.
        rows: `(lo, hi) -> [hi - lo, ...]` source rows `lo:hi` (NumPy), read `BLOCK_ROWS` at a time.
        dest: `(lo, hi) -> [hi - lo]` integer destinations of the same rows, a permutation of `range(n)`.
        out: the `.npy` file written.
        scratch: a folder for the parts, removed afterwards.
    """
    blocks = ((rows(lo, min(n, lo + BLOCK_ROWS)), dest(lo, min(n, lo + BLOCK_ROWS))) for lo in range(0, n, BLOCK_ROWS))
    f = _NpyFile(out, n)
    try:
        _scatter(n, blocks, f.append, scratch, lambda lo, hi: f"{out}: the destinations are not a permutation")
    except BaseException:
        if f.f is not None:  # the file is left as it is, without the row count's check
            f.f.close()
        raise
    f.close()


def sort_order_file(keys: Path, out: Path, scratch: Path, sample: np.ndarray) -> None:
    """Writes `np.argsort(-d0, kind="stable")` of the `[n]` float64 `d0` in the `.npy` file `keys`, out of core.

    A bucket sort: boundaries at quantiles of `sample` (values of `d0`) cut the keys
    `-d0` into about `n / BLOCK_ROWS` buckets (at most `MAX_PARTS`); one pass over the
    file, block by block, appends each key with its index to its bucket's scratch
    file, in index order; then each bucket, in key order, is sorted stably in memory
    and appended to `out`. Equal keys always fall in the same bucket (a key goes
    after every boundary it is not below), so ties keep the index order, as in
    `np.argsort`; a bucket that the sample misjudged is only larger, still correct.

    Args:
        keys: a `.npy` file of `[n]` float64 distances.
        out: the `.npy` file written: `[n]` int32 (int64 from 2^31 rows) episode indices.
        scratch: a folder for the buckets, removed afterwards.
        sample: some of the distances (any, for the boundaries only).
    """
    src = NpyRows(keys)
    n = src.size
    k = max(1, min(MAX_PARTS, -(-n // BLOCK_ROWS)))
    cut = np.sort(-np.asarray(sample, np.float64))
    bounds = np.unique(cut[(np.arange(1, k) * cut.size) // k]) if k > 1 and cut.size else np.zeros(0)
    rec = np.dtype([("key", "<f8"), ("index", "<i8")])
    parts = _Parts(scratch, bounds.size + 1, rec)
    try:
        for lo in range(0, n, BLOCK_ROWS):
            key = -src[lo : lo + BLOCK_ROWS]
            r = np.empty(key.size, rec)
            r["key"], r["index"] = key, np.arange(lo, lo + key.size)
            parts.append(np.searchsorted(bounds, key, side="right"), r)
            del key, r
        parts.close()
        order = _NpyFile(out, n)
        try:
            for j in range(len(parts.files)):
                r = parts.read(j)
                if r.size:
                    idx = r["index"][np.argsort(r["key"], kind="stable")]
                    order.append(idx.astype(np.int32) if n < 2**31 else idx)
                del r
        finally:
            if order.f is not None:
                order.f.close()
        order.close()
    finally:
        parts.remove()


class StreamRun:
    """The sampled workspaces of one streaming evaluation, on disk under `run_dir`.

    Creating it runs the sampling pass (see the module docstring); `evaluate` then
    runs the episodes chunk by chunk, `write_episodes` writes `episodes.npz` and
    `remove` deletes the workspace files (and, unless kept, the chunk files).

    Args:
        run_dir: the run's directory: `workspaces/` (the sampled workspaces, rewritten
            by every run), `manifest.json` and `chunks/` (`RunDir`).
        key: the `jax.random.key` of the draw.
        n: number of episodes, >= 1.
        wcfg: the `WorkspaceConfig` of the draw.
        robot: a `Robot` (None: the point mass).
        shares: draw the episodes as `sample_shares(key, n, wcfg, shares=shares)` does.
        spec: JSON-ready facts that determine the run (seed, options): a `run_dir`
            whose manifest names another `spec` is refused before any sampling.
        replace: a `run_dir` that holds another run (another `spec`, or chunks of
            another fingerprint) is emptied instead of refused (a scratch directory).

    Raises:
        JaxnavError: for a malformed request, an undrawable workspace, or a `run_dir`
            that holds another run.
    """

    def __init__(
        self,
        run_dir,
        key,
        n: int,
        wcfg: WorkspaceConfig,
        robot=None,
        *,
        shares: int = 1,
        spec=None,
        replace: bool = False,
    ):
        self.path = Path(run_dir)
        self.robot = check_robot(robot)
        self.spec, self.replace = spec, bool(replace)
        manifest = self.path / "manifest.json"
        if spec is not None and manifest.exists():
            old = read_json(manifest).get("spec")
            if old is not None and old != spec and self.replace:
                shutil.rmtree(self.path)
            elif old is not None and old != spec:
                raise JaxnavError(
                    f"{self.path}: holds the chunks of another run ({_spec_difference(old, spec)}); "
                    "use another output directory or remove it"
                )
        blocks = iter_workspaces(key, n, wcfg, shares=shares, robot=self.robot)
        self.n = int(n)
        self.store = self.path / WORKSPACES
        shutil.rmtree(self.store, ignore_errors=True)
        self.store.mkdir(parents=True)
        files = {name: _NpyFile(self.store / f"{name}.npy", self.n) for name in Workspace._fields}
        files["d0"] = _NpyFile(self.store / "d0.npy", self.n)
        stride, sample = max(1, self.n // SORT_SAMPLE), []
        best_d, best = -math.inf, None
        lo = 0
        try:
            for block in blocks:
                host = [np.asarray(a) for a in block]
                for name, a in zip(Workspace._fields, host):
                    files[name].append(a)
                m = host[0].shape[0]
                d0 = start_target_distance(host[0], host[1])
                files["d0"].append(d0)
                sample.append(d0[(-lo) % stride :: stride].copy())  # not a view: it would keep the block
                # `horizon_steps` takes the largest t* = d0 (d0 - rT) / (v0 rT) of d0 in the
                # workspaces' dtype; t* rises with d0 (sampled starts lie outside the target,
                # d0 > rT), and rounding keeps that order, so the farthest episode has it.
                d = np.linalg.norm(host[1] - host[0], axis=-1)
                j = int(np.argmax(d))
                if d[j] > best_d:
                    best_d, best = float(d[j]), HorizonRows(host[0][j : j + 1], host[1][j : j + 1])
                lo += m
        finally:
            for f in files.values():
                if f.f is not None:
                    f.f.close()
        for f in files.values():
            f.close()
        self.horizon = best
        # `run_order` (longest first), out of core: the queue order is read from its file.
        sample = np.concatenate(sample)
        sort_order_file(self.store / "d0.npy", self.store / ORDER, self.store / "sort", sample)
        self.d0_sample = -np.sort(-sample)  # every stride-th episode: sorted, its ranks stand for queue positions
        (self.store / "d0.npy").unlink()
        self.order = NpyRows(self.store / ORDER)
        # The workspaces again in queue order, so that a chunk reads contiguous rows: the
        # queue position of every episode (the inverse of the order), then each field.
        position = self.store / "position.npy"
        scratch = self.store / "scatter"
        scatter_rows_file(self.n, lambda lo, hi: np.arange(lo, hi), lambda lo, hi: self.order[lo:hi], position, scratch)
        at = NpyRows(position)
        (self.store / QUEUE).mkdir()
        for name in Workspace._fields:
            src = NpyRows(self.store / f"{name}.npy")
            scatter_rows_file(
                self.n, lambda lo, hi, src=src: src[lo:hi], lambda lo, hi: at[lo:hi], self._queued(name), scratch
            )
        position.unlink()
        release_freed_memory()  # the blocks', the sort's and the scatter's arrays, before the chunks
        self.dtype = str(np.load(self.store / "start.npy", mmap_mode="r").dtype)

    def _queued(self, name: str) -> Path:
        return self.store / QUEUE / f"{name}.npy"

    def rows(self, lo: int, hi: int) -> list:
        """The six workspace arrays of queue positions `lo:hi` (episodes `order[lo:hi]`), read contiguously."""
        return [NpyRows(self._queued(name))[lo:hi] for name in Workspace._fields]

    def workspaces(self, lo: int = 0, hi: int | None = None) -> Workspace:
        """Episodes `lo:hi` in the given order, as NumPy arrays (for checks and small runs)."""
        hi = self.n if hi is None else hi
        return Workspace(
            *(np.load(self.store / f"{name}.npy", mmap_mode="r")[lo:hi].copy() for name in Workspace._fields)
        )

    def fingerprint(self, controller, cfg: SimConfig, chunk_size: int, options=None) -> str:
        """`run_fingerprint` of this run, with the workspaces read from their files (not held).

        The files are read in blocks rather than mapped: mapped pages, once read, would
        count in the resident set until unmapped, all of the workspaces at the end.
        """
        h = hashlib.sha256()
        treedef = jax.tree.flatten(tuple(np.zeros(1) for _ in Workspace._fields))[1]
        h.update(str(treedef).encode())
        for name in Workspace._fields:
            with open(self.store / f"{name}.npy", "rb") as f:
                np.lib.format.read_magic(f)
                shape, _, dtype = np.lib.format.read_array_header_1_0(f)
                h.update(f"{dtype}{shape}".encode())
                while block := f.read(1 << 24):
                    h.update(block)
        n_dev = len(batch_devices(check_options(options)))
        for tree in (controller, cfg, self.robot, int(chunk_size), n_dev, "d0-order"):
            hash_tree(h, tree)
        return h.hexdigest()[:16]

    def evaluate(
        self,
        controller,
        cfg: SimConfig,
        *,
        chunk_size: int = CHUNK_SIZE,
        progress=None,
        lyapunov_tol: float = LYAPUNOV_TOL,
        options=None,
    ) -> Summary:
        """Runs every episode, chunk by chunk, into `run_dir/chunks`; loads the chunks already there.

        Args:
            controller: the controller, as for `evaluate`.
            cfg: a `SimConfig`, as for `evaluate` (its `steps` chosen from `horizon`).
            chunk_size: the most episodes per compiled call, as for `evaluate`.
            progress: None, True or a callable `(done, total)`, as for `evaluate`.
            lyapunov_tol: the tolerance of the Lyapunov check, as for `evaluate`.
            options: `KernelOptions` of the kernel, as for `evaluate`.

        Returns:
            The `Summary` of `evaluate` on the same episodes; its `episodes` is a
            `ChunkedEpisodes` that reads the fields from the chunk files. `loaded`
            then counts the chunks taken from files rather than computed.
        """
        options = check_options(options)
        if isinstance(cfg, SimConfig):
            cfg = cfg.replace(save_every=0)
        check_inputs(Workspace(*self.rows(0, min(self.n, 1))), cfg, self.robot, controller)
        chunk_size = CHUNK_SIZE if chunk_size is None else chunk_size
        fp = self.fingerprint(controller, cfg, chunk_size, options)
        meta = {
            "episodes": self.n,
            "chunk_size": int(chunk_size),
            "devices": len(batch_devices(options)),
            "spec": self.spec,
        }
        manifest = self.path / "manifest.json"
        if self.replace and manifest.exists() and read_json(manifest).get("fingerprint") != fp:
            shutil.rmtree(self.path / "chunks", ignore_errors=True)
            manifest.unlink()
        run = RunDir(self.path, fp, meta)
        self.loaded = 0

        def save(i, lo, hi, arrays):
            run.save(i, lo, hi, arrays)
            release_freed_memory()

        def load(i, lo, hi):
            res = run.load(i, lo, hi)
            self.loaded += res is not None
            return res

        def rows(lo, hi):
            part = self.rows(lo, hi)
            check_inputs(Workspace(*part), cfg, self.robot, controller)
            return part

        size = chunk_rows(self.n, chunk_size, options)
        run_queue(
            rows,
            self.n,
            controller,
            cfg,
            self.robot,
            chunk_size=chunk_size,
            progress=progress,
            on_chunk=save,
            load_chunk=load,
            work=queue_work(self.d0_sample, cfg, n=self.n) if progress else None,
            options=options,
        )
        episodes = ChunkedEpisodes(run, self.order, size, float(cfg.target_radius))
        summary = summarize_blocks(lambda: (ep for _, _, ep in episodes.blocks()), lyapunov_tol, episodes)
        release_freed_memory()  # the chunks the summary read
        return summary

    def write_episodes(self, path, episodes: ChunkedEpisodes) -> Path:
        """Writes `episodes.npz` as `save_episodes(path, episodes, extra=workspaces)` does, one member at a time.

        The members are the eleven `Episodes` fields, then `workspace_<field>` for
        the six workspace arrays (copied from their files), each a `.npy` in an
        uncompressed (ZIP64) archive, as `np.savez` writes them; written atomically.
        """

        def write(f):
            with zipfile.ZipFile(f, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
                for name in Episodes._fields:
                    with zf.open(f"{name}.npy", "w", force_zip64=True) as m:
                        episodes.write_field(m, name, self.store / "parts")
                    release_freed_memory()
                for name in Workspace._fields:
                    with zf.open(f"workspace_{name}.npy", "w", force_zip64=True) as m:
                        with open(self.store / f"{name}.npy", "rb") as src:
                            shutil.copyfileobj(src, m, 1 << 22)

        return io.atomic_write(path, write)

    def remove(self, keep_chunks: bool) -> None:
        """Deletes the workspace and order files; and the whole run directory unless `keep_chunks`.

        The `ChunkedEpisodes` of this run read the order file: read them before.
        """
        shutil.rmtree(self.store if keep_chunks else self.path, ignore_errors=True)


def _spec_difference(old: dict, new: dict) -> str:
    """The first setting in which two specs differ, for the refusal."""
    if isinstance(old, dict) and isinstance(new, dict):
        for k in sorted(set(old) | set(new)):
            if old.get(k) != new.get(k):
                return f"{k} {old.get(k)!r}, this run {new.get(k)!r}"
    return "other settings"


class ChunkedEpisodes:
    """The `Episodes` of a streamed run, read one field at a time from its chunk files.

    Each attribute access (`episodes.status`, `episodes.time_ratio`, ...) reads every
    chunk file and returns the `[B]` array in the given order; the two ratios and the
    infinite clearance are computed per chunk by `Episodes.from_arrays`, element by
    element, so they equal those of the whole batch. Nothing is cached: memory holds
    the fields a caller keeps. `blocks` and `write_field` read the chunks without
    building any `[B]` array (the summary and `episodes.npz` of a streamed run).

    Args:
        run: the `RunDir` whose chunk files hold the results (rows in queue order).
        order: `[B]` queue order, `order[j]` the episode at queue position `j`: an
            array, or the `NpyRows` of a file (read by slices).
        rows: the rows of each chunk (`chunk_rows`).
        target_radius: the target radius the ratios use.
    """

    _fields = Episodes._fields

    def __init__(self, run: RunDir, order: np.ndarray, rows: int, target_radius: float):
        self._run, self._order, self._rows, self._rt = run, order, int(rows), float(target_radius)

    def __getattr__(self, name: str):
        if name in Episodes._fields:
            return self.field(name)
        raise AttributeError(name)

    def __len__(self) -> int:
        return int(self._order.size)

    def blocks(self):
        """Yields `(lo, hi, Episodes)` for each chunk: queue positions `lo:hi`, one chunk file at a time."""
        b = self._order.size
        for i in range(-(-b // self._rows)):
            lo, hi = i * self._rows, min(b, (i + 1) * self._rows)
            arrays = self._run.load(i, lo, hi)
            if arrays is None:
                raise JaxnavError(f"{self._run.path}: chunk {i} is missing or damaged; rerun to recompute it")
            yield lo, hi, Episodes.from_arrays(arrays, self._rt)

    def field(self, name: str) -> np.ndarray:
        """The `[B]` array of one `Episodes` field, in the given order (all of it in memory)."""
        out = None
        for lo, hi, ep in self.blocks():
            v = getattr(ep, name)
            if out is None:
                out = np.empty(self._order.size, v.dtype)
            out[self._order[lo:hi]] = v
        return out

    def write_field(self, f, name: str, scratch: Path) -> None:
        """Writes one field as the `.npy` of its `[B]` array in the given order, out of core.

        The bytes are those of `np.lib.format.write_array(f, self.field(name))`. The
        chunks hold queue order; `_scatter` puts each value at its episode index, one
        part and one chunk in memory.

        Args:
            f: a binary file open for writing.
            name: an `Episodes` field.
            scratch: a folder for the parts, removed afterwards.
        """
        b = self._order.size
        started = False

        def write(block):
            nonlocal started
            if not started:  # the header, once the dtype is known
                _npy_header(f, block.dtype, (b,))
                started = True
            f.write(block.tobytes())

        _scatter(
            b,
            ((getattr(ep, name), self._order[lo:hi]) for lo, hi, ep in self.blocks()),
            write,
            scratch,
            lambda lo, hi: f"{self._run.path}: the chunks do not hold episodes {lo}:{hi} once each",
        )
