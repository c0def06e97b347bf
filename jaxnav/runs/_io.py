"""Result files, written atomically (a temporary file, then a rename).

Every writer here goes through `jaxnav._files.atomic_write` (re-exported here): the
data is written to a hidden temporary file in the target's directory, fsync'ed and
renamed over the target, so a reader sees either the old file or the complete new
one, never a partial file; if writing fails, the target is left as it was.

Formats:
    JSON: `write_json` / `read_json`. NaN and infinities become `null` (strict
        JSON); NumPy scalars and arrays, tuples and paths are converted.
    NPZ: `save_npz` / `load_npz` (`np.savez`, loaded with `allow_pickle=False`),
        and `save_episodes` / `load_episodes` for `jaxnav.Episodes`.
    CSV: `write_csv`, rows of mappings or sequences.
    PNG (any matplotlib format): `save_figure` (from `jaxnav._files`).

Before any work, every command calls `probe_output` on its output directory or
file: it creates the directory and writes and removes a probe file there, so that an
output that cannot be written fails in a second rather than after the run.

A results folder is published as one unit by `ResultsDir` (a staging folder, then a
manifest `run.json` naming every file with its SHA-256 and the run id, see its
docstring), under a lock that refuses a second writer; `read_run` tells a complete run
from an incomplete or mixed one. A single output file is one unit already (one
rename); `ResultFile` gives it the same lock and clean-up. `run_info` is the block of
facts (run id, versions, platform, devices, dtype, x64) that every result records.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import hashlib
import io
import json
import math
import os
import platform
import re
import secrets
import shutil
import socket
import tempfile
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import jax
import numpy as np

from jaxnav._errors import JaxnavError
from jaxnav._files import atomic_write as atomic_write, fsync_dir, save_figure as save_figure
from jaxnav.sim._metrics import Episodes


def _first_non_dir(path: Path) -> Path | None:
    """`path` or the nearest of its parents that exists and is not a directory, if any."""
    for p in (path, *path.parents):
        if p.exists():
            return None if p.is_dir() else p
    return None


def probe_output(path, kind: str = "dir", flag: str = "--out") -> Path:
    """Makes sure that results can be written to `path`, before any work is done.

    Creates the directory (`kind="dir"`) or the file's parent directory (`kind="file"`),
    then writes and removes a hidden probe file in it.

    Args:
        path: the output directory or file, as the user gave it.
        kind: "dir" for an output directory, "file" for an output file.
        flag: the option that gave `path`, for the message.

    Returns:
        `path` as a `Path`.

    Raises:
        JaxnavError: `"<flag> <path>: cannot write there (<reason>)"`, naming the
            user's path: it or a parent is a file, a file path names a directory, or
            the directory cannot be created or written.
    """
    if kind not in ("dir", "file"):
        raise JaxnavError(f"probe_output: kind must be 'dir' or 'file', got {kind!r}")
    text = os.fspath(path)
    path = Path(text)

    def fail(reason: str):
        return JaxnavError(f"{flag} {text}: cannot write there ({reason})")

    if not text:
        raise fail("an empty path")
    if kind == "file":
        if text.endswith(("/", os.sep)) or path.is_dir():
            raise fail("it is a directory, and a file path is expected")
        directory = path.parent
    else:
        directory = path
    blocker = _first_non_dir(directory)
    if blocker is not None:
        raise fail("it exists and is not a directory" if blocker == path else f"{blocker} is not a directory")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".jaxnav-probe.", suffix=".tmp", dir=directory)
        try:
            os.write(fd, b"\0")
        finally:
            os.close(fd)
            with contextlib.suppress(OSError):
                os.unlink(probe)
    except OSError as e:
        raise fail(e.strerror or type(e).__name__) from None
    return path


# ----------------------------------------------------------------------------- JSON


def to_jsonable(obj):
    """A copy of `obj` that `json.dumps(..., allow_nan=False)` accepts.

    Non-finite floats become None; NumPy scalars become Python numbers, arrays and
    tuples become lists, paths become strings, enums their value; mappings keep
    their (stringified) keys.
    """
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (str, bool)) or obj is None:
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, int):
        return int(obj)  # also IntEnum -> plain int
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    if isinstance(obj, (np.ndarray, np.generic)) or hasattr(obj, "__array__"):  # NumPy and JAX
        return to_jsonable(np.asarray(obj).tolist())
    raise TypeError(f"to_jsonable: cannot convert {type(obj).__name__} to JSON")


def write_json(path, obj, *, indent: int = 2) -> Path:
    """Writes `obj` as strict JSON (NaN -> null), atomically, with a final newline."""
    text = json.dumps(to_jsonable(obj), indent=indent, allow_nan=False) + "\n"
    return atomic_write(path, lambda f: f.write(text.encode("utf-8")))


def read_json(path):
    """Reads a JSON file; a malformed file raises `JaxnavError` naming it."""
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise JaxnavError(f"{path}: not valid JSON ({e})") from None


# ----------------------------------------------------------------------------- NPZ


def save_npz(path, arrays: Mapping[str, np.ndarray]) -> Path:
    """Saves named arrays with `np.savez`, atomically. Object arrays are refused."""
    arrays = {str(k): np.asarray(v) for k, v in arrays.items()}
    for k, v in arrays.items():
        if v.dtype == object:
            raise JaxnavError(f"save_npz: array {k!r} has dtype object, which cannot be loaded safely")
    return atomic_write(path, lambda f: np.savez(f, **arrays))


def load_npz(path) -> dict[str, np.ndarray]:
    """Loads every array of an NPZ file into memory (`allow_pickle=False`).

    Raises:
        FileNotFoundError: if there is no such file.
        JaxnavError: if the file is not a readable NPZ archive of plain arrays.
    """
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise
    except Exception as e:  # ValueError (pickled data), zipfile.BadZipFile, EOFError, OSError
        raise JaxnavError(f"{path}: not a readable .npz file ({type(e).__name__}: {e})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise JaxnavError(f"{path}: not an .npz archive (a single .npy array?)")
    try:
        with data:
            return {k: data[k] for k in data.files}
    except Exception as e:  # a corrupt member
        raise JaxnavError(f"{path}: corrupt .npz file ({type(e).__name__}: {e})") from None


def save_episodes(path, episodes, *, extra: Mapping[str, np.ndarray] | None = None) -> Path:
    """Saves per-episode arrays as NPZ, atomically.

    Args:
        path: the target file.
        episodes: a `jaxnav.Episodes` or a mapping of `[B]` arrays.
        extra: more arrays to keep beside them (say the workspaces); their names
            must not clash with the episode fields. `load_episodes` ignores them,
            `load_npz` returns everything.
    """
    arrays = episodes._asdict() if hasattr(episodes, "_asdict") else dict(episodes)
    clash = sorted(set(arrays) & set(extra or {}))
    if clash:
        raise JaxnavError(f"save_episodes: extra arrays clash with episode fields: {', '.join(clash)}")
    return save_npz(path, {**arrays, **(extra or {})})


def load_episodes(path) -> Episodes:
    """Loads what `save_episodes` wrote back into a `jaxnav.Episodes`.

    Raises:
        JaxnavError: if a field is missing or the arrays are not all `[B]`.
    """
    arrays = load_npz(path)
    missing = [f for f in Episodes._fields if f not in arrays]
    if missing:
        raise JaxnavError(f"{path}: not an episodes file, missing {', '.join(missing)}")
    shapes = {f: arrays[f].shape for f in Episodes._fields}
    if len(set(shapes.values())) != 1 or len(shapes["status"]) != 1:
        raise JaxnavError(f"{path}: episode arrays must all have shape [B], got {shapes}")
    return Episodes(**{f: arrays[f] for f in Episodes._fields})


# ----------------------------------------------------------------------------- CSV


def write_csv(path, rows: Iterable, fieldnames: Sequence[str] | None = None) -> Path:
    """Writes rows as CSV with a header, atomically.

    Args:
        path: the target file.
        rows: mappings (keys are columns; `fieldnames` defaults to the first row's
            keys) or sequences (then `fieldnames` is required).
        fieldnames: the column order.
    """
    rows = list(rows)
    if fieldnames is None:
        if rows and not isinstance(rows[0], Mapping):
            raise JaxnavError("write_csv: fieldnames are required for rows that are not mappings")
        fieldnames = list(rows[0]) if rows else []
    buf = io.StringIO(newline="")
    if rows and isinstance(rows[0], Mapping):
        writer = csv.DictWriter(buf, fieldnames=list(fieldnames))
        writer.writeheader()
        writer.writerows(rows)
    else:
        writer = csv.writer(buf)
        writer.writerow(fieldnames)
        writer.writerows(rows)
    text = buf.getvalue()
    return atomic_write(path, lambda f: f.write(text), binary=False)


# ----------------------------------------------------------------------------- results as one unit

MANIFEST = "run.json"
"""The published manifest of a results folder (`jaxnav/runs/_resume.py` keeps its own
`manifest.json` of a resumable run's chunks, in `DIR/run/`)."""

LOCK = ".jaxnav.lock"
STAGE_PREFIX = ".jaxnav-stage."
_REPLACES = ".replaces.json"  # in a stage: the files of the run it replaces, to remove on install
# `atomic_write`'s temporary files (`.<name>.<8 random characters of mkstemp>.tmp`) and
# `probe_output`'s probes: the only stray files that a killed jaxnav run leaves.
_TMP = re.compile(r"^\..+\.[a-z0-9_]{8}\.tmp$")
# A write that failed for want of room or of a writable device: a one-line error, not a crash.
_WRITE_ERRORS = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO}
_STAGE = re.compile(r"^" + re.escape(STAGE_PREFIX) + r"[0-9A-Za-z-]+$")


def new_run_id() -> str:
    """A fresh run id: the UTC start time and 8 random hex digits, e.g. `20261218T195400Z-1a2b3c4d`."""
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()) + "-" + secrets.token_hex(4)


def run_info(run_id: str | None = None) -> dict:
    """What a result depends on besides its inputs; every result records it.

    The records themselves (`summary.json`, `results.json`, ...) carry no run id, so
    two runs with the same inputs on the same set-up write the same bytes; the run id
    is in the folder's `run.json`, which binds each file to the run by its hash.

    Args:
        run_id: the run's id (`ResultsDir.run_id`) for the manifest; None leaves it out.

    Returns:
        A JSON-ready dict: `run_id` (where given), the versions of jaxnav, JAX, NumPy
        and Python, `platform` (`backend`, the same) and `devices` (local device
        count), `processes`, the `x64` flag (`jax.config.jax_enable_x64`; the samplers
        draw the same worlds either way, the simulation runs in the other precision)
        and `dtype`, the default float type.
    """
    from jaxnav import __version__  # the facade above this layer is loaded by the time a run writes

    run = {} if run_id is None else {"run_id": run_id}
    return dict(
        **run,
        jaxnav=__version__,
        jax=jax.__version__,
        numpy=np.__version__,
        python=platform.python_version(),
        platform=jax.default_backend(),
        backend=jax.default_backend(),
        devices=jax.local_device_count(),
        processes=jax.process_count(),
        x64=bool(jax.config.jax_enable_x64),
        dtype=str(jax.numpy.zeros(()).dtype),
    )


def sha256_file(path) -> str:
    """The SHA-256 of a file's bytes (hex)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class _Lock:
    """An exclusive lock on `path` for one writer; refuses a second at once.

    With `fcntl.flock` (POSIX), the lock belongs to the open file and the OS drops it
    when the process dies, so a SIGKILL leaves no stale lock: the next writer takes the
    file over. Where `fcntl` is missing, the file is created with `O_EXCL` and holds the
    holder's pid; a file whose pid is dead on this host is taken over. The file holds
    the holder (pid, host, start time) for the refusal, and is removed on release,
    while still held; a writer that locked a file removed in between tries again.
    """

    def __init__(self, path: Path, what: str):
        self.path, self.what, self.fd = path, what, None
        self.holder = dict(
            pid=os.getpid(), host=socket.gethostname(), started=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        )
        try:
            import fcntl
        except ImportError:  # not POSIX
            fcntl = None
        for _ in range(100):
            fd = self._try_flock(fcntl) if fcntl is not None else self._try_exclusive()
            if fd is not None:
                self.fd = fd
                break
        else:
            raise JaxnavError(f"{what}: cannot take the lock {path}")
        os.ftruncate(self.fd, 0)
        os.write(self.fd, (json.dumps(self.holder) + "\n").encode())
        with contextlib.suppress(OSError):
            os.fsync(self.fd)

    def _refuse(self, text: str):
        try:
            h = json.loads(text)
            who = f"pid {h['pid']} on {h['host']}, started {h['started']}"
        except (ValueError, KeyError, TypeError):
            who = "holder unknown"
        return JaxnavError(
            f"{self.what}: another jaxnav run is writing there ({who}); wait for it to end or choose another folder"
        )

    def _try_flock(self, fcntl) -> int | None:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            text = os.read(fd, 4096).decode(errors="replace")
            os.close(fd)
            raise self._refuse(text) from None
        try:
            same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if not same:  # the previous holder removed the file after we opened it: lock the new one
            os.close(fd)
            return None
        return fd

    def _try_exclusive(self) -> int | None:
        try:
            return os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            pass
        try:
            text = self.path.read_text()
            h = json.loads(text)
            alive = h.get("host") != socket.gethostname() or _pid_alive(int(h["pid"]))
        except FileNotFoundError:
            return None
        except (ValueError, KeyError, TypeError, OSError):
            text, alive = "", True
        if alive:
            raise self._refuse(text)
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()  # its holder died
        return None

    def release(self) -> None:
        if self.fd is None:
            return
        with contextlib.suppress(OSError):
            self.path.unlink()
        os.close(self.fd)
        self.fd = None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


def _stale_tmp(directory: Path, pattern=_TMP) -> list[Path]:
    """Our temporary files under `directory` (any depth, links not followed)."""
    found = []
    for root, dirs, files in os.walk(directory):
        dirs[:] = [d for d in dirs if not _STAGE.match(d)]
        found += [Path(root) / f for f in files if pattern.match(f)]
    return found


def _manifest_files(path: Path) -> dict:
    """The `files` of the manifest `path`, or {} if it is missing or unreadable."""
    try:
        files = read_json(path).get("files", {})
    except (OSError, JaxnavError, AttributeError):
        return {}
    return files if isinstance(files, dict) else {}


def _install(directory: Path, stage: Path) -> None:
    """Moves a committed stage (one that holds its `run.json`) into `directory`.

    The old manifest goes first, so that from the first rename to the last the folder
    holds no `run.json` and reads as incomplete; the new one comes last. Each step
    can be repeated, so an install cut short is finished by `_recover`.
    """
    new = _manifest_files(stage / MANIFEST)
    replaces = _manifest_files(stage / _REPLACES)
    (directory / MANIFEST).unlink(missing_ok=True)
    fsync_dir(directory)
    for rel in new:
        src = stage / rel
        if src.exists():  # not moved yet
            (directory / rel).parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, directory / rel)
            fsync_dir((directory / rel).parent)
    for rel in replaces:
        if rel not in new:  # a file of the replaced run that this one does not have
            with contextlib.suppress(OSError):
                (directory / rel).unlink()
    os.replace(stage / MANIFEST, directory / MANIFEST)
    fsync_dir(directory)
    shutil.rmtree(stage, ignore_errors=True)


def _recover(directory: Path) -> list[str]:
    """Under the lock: finishes a publication cut short, removes the rest that a killed run left.

    A stage with its `run.json` was complete when its run was killed while moving its
    files in: the move is finished, so the folder holds that run. A stage without one
    never was complete and is removed, as are our temporary files.

    Returns:
        What was done, one line each, for the log.
    """
    done = []
    stages = sorted(p for p in directory.iterdir() if p.is_dir() and _STAGE.match(p.name))
    for stage in stages:
        if (stage / MANIFEST).is_file():
            _install(directory, stage)
            done.append(f"finished publishing the interrupted run {stage.name[len(STAGE_PREFIX) :]}")
        else:
            shutil.rmtree(stage, ignore_errors=True)
            done.append(f"removed the incomplete run {stage.name[len(STAGE_PREFIX) :]}")
    stale = _stale_tmp(directory)
    for f in stale:
        f.unlink(missing_ok=True)
    if stale:
        done.append(f"removed {len(stale)} temporary file{'s' * (len(stale) != 1)} of a killed run")
    return done


class ResultsDir:
    """A results folder written as one unit, by one writer at a time.

    A run writes its files into a hidden staging folder `DIR/.jaxnav-stage.<run id>/`
    (`stage`), then `publish` hashes them, writes the manifest `stage/run.json`
    (every file with its SHA-256 and size, the run id and `run_info`) and moves the
    files into `DIR`, the manifest last. Why both a stage and a manifest: a kill before
    the stage's manifest is written leaves `DIR` as it was (the old complete run); the
    stage's manifest, written atomically, is the moment the new run is complete, and a
    move cut short after it is finished by the next writer (`_recover`), so `DIR` ends
    as the new complete run. While files move, `DIR` holds no `run.json`, and
    `read_run` refuses it as incomplete: files of two runs are never mixed silently.
    The stage sits in `DIR` so that each move is a rename on one file system.

    The lock `DIR/.jaxnav.lock` (`fcntl.flock`, released by the OS when the process
    dies) is taken on entry, before any work, and refuses a second writer at once.
    Under it, what a killed run left (stages, our `.<name>.<random>.tmp` files) is
    cleaned up or finished. Files that the run writes directly into `path` (say a
    resumable run's chunks) are state, not results; they are not in the unit. Files
    of the replaced run that the new one does not write are removed on publishing.

    Use as a context manager; leaving it without `publish` removes the stage, so an
    error publishes nothing. An `OSError` of a full disk, a quota, a read-only or
    failing device inside becomes a one-line `JaxnavError` that names the folder.

    Args:
        path: the results folder (created).
        flag: the option that named it, for messages.
        run_id: the run's id (default `new_run_id()`).
        log: called with a line for each thing the clean-up did (default: nothing).

    Raises:
        JaxnavError: the folder cannot be written (`probe_output`), or another run holds it.
    """

    def __init__(self, path, *, flag: str = "--out", run_id: str | None = None, log=None):
        self.path = probe_output(path, "dir", flag)
        self.flag = flag
        self.run_id = run_id or new_run_id()
        self._lock = _Lock(self.path / LOCK, f"{flag} {os.fspath(path)}")
        try:
            for line in _recover(self.path):
                if log is not None:
                    log(f"{os.fspath(path)}: {line}")
            self.stage = self.path / f"{STAGE_PREFIX}{self.run_id}"
            self.stage.mkdir()
        except BaseException:
            self._lock.release()
            raise
        self.published = False

    def __enter__(self) -> ResultsDir:
        return self

    def __exit__(self, kind, error, tb) -> None:
        self.close()
        if isinstance(error, OSError) and error.errno in _WRITE_ERRORS:
            reason = error.strerror or str(error)
            raise JaxnavError(
                f"{self.flag} {self.path}: cannot write the results ({reason}); nothing was published"
            ) from None

    def final(self, staged) -> Path:
        """The published path of a file written to `staged` (a path in `stage`)."""
        return self.path / Path(staged).relative_to(self.stage)

    def publish(self) -> list[Path]:
        """Publishes every file written to `stage` as one unit; returns their published paths."""
        if self.published:
            raise JaxnavError(f"{self.path}: this run was published already")
        files = {}
        for root, dirs, names in os.walk(self.stage):
            dirs.sort()
            for name in sorted(names):
                f = Path(root) / name
                rel = f.relative_to(self.stage).as_posix()
                if rel in (MANIFEST, _REPLACES) or _TMP.match(name):
                    continue
                files[rel] = dict(sha256=sha256_file(f), bytes=f.stat().st_size)
        write_json(self.stage / _REPLACES, dict(files=_manifest_files(self.path / MANIFEST)))
        manifest = dict(
            run_id=self.run_id,
            published=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            files=files,
            versions=run_info(self.run_id),
        )
        write_json(self.stage / MANIFEST, manifest)  # the commit: from here the run is complete
        _install(self.path, self.stage)
        self.published = True
        return [self.path / rel for rel in files]

    def close(self) -> None:
        """Removes an unpublished stage and releases the lock (also on leaving the `with` block)."""
        if self._lock.fd is None:
            return
        try:
            if not self.published and not (self.stage / MANIFEST).is_file():
                shutil.rmtree(self.stage, ignore_errors=True)
        finally:
            self._lock.release()


class ResultFile:
    """The lock and clean-up of `ResultsDir` for a single output file, which one rename publishes whole.

    The lock is `.<name>.jaxnav.lock` beside the file; our temporary files of that name
    (`.<name>.<random>.tmp`, left by a killed run) are removed on entry.

    Args:
        path: the output file (its directory is created).
        flag: the option that named it, for messages.

    Raises:
        JaxnavError: the file cannot be written (`probe_output`), or another run holds it.
    """

    def __init__(self, path, *, flag: str = "--out"):
        self.path = probe_output(path, "file", flag)
        directory = self.path.parent
        self._lock = _Lock(directory / f".{self.path.name}.jaxnav.lock", f"{flag} {os.fspath(path)}")
        mine = re.compile(r"^\." + re.escape(self.path.name) + r"\.[a-z0-9_]{8}\.tmp$")
        for f in directory.iterdir():
            if mine.match(f.name):
                f.unlink(missing_ok=True)

    def __enter__(self) -> ResultFile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Releases the lock."""
        self._lock.release()


def read_run(path, *, verify: bool = True) -> dict:
    """The manifest of the complete run in a results folder, after checking its files.

    Args:
        path: the results folder.
        verify: check every listed file's SHA-256 (else only that it exists with its size).

    Returns:
        The manifest (`run_id`, `published`, `files`, `versions`).

    Raises:
        JaxnavError: `"<path>: no complete run ..."` if there is no manifest (never
            published, or a publication cut short), or `"<path>: incomplete or mixed
            run ..."` naming the first file that is missing or differs from the manifest.
    """
    path = Path(path)
    manifest = path / MANIFEST
    if not manifest.is_file():
        pending = [p.name for p in path.glob(STAGE_PREFIX + "*") if (p / MANIFEST).is_file()] if path.is_dir() else []
        why = "a publication was cut short; the next run into it finishes it" if pending else "no run.json"
        raise JaxnavError(f"{path}: no complete run ({why})")
    record = read_json(manifest)
    files = record.get("files") if isinstance(record, dict) else None
    if not isinstance(files, dict) or "run_id" not in record:
        raise JaxnavError(f"{manifest}: not a jaxnav run manifest")
    for rel, meta in files.items():
        f = path / rel
        if not f.is_file() or f.stat().st_size != meta.get("bytes"):
            raise JaxnavError(
                f"{path}: incomplete or mixed run: {rel} is missing or not that of run {record['run_id']}"
            )
        if verify and sha256_file(f) != meta.get("sha256"):
            raise JaxnavError(f"{path}: incomplete or mixed run: {rel} is not that of run {record['run_id']}")
    return record
