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
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np

from jaxnav._errors import JaxnavError
from jaxnav._files import atomic_write as atomic_write, save_figure as save_figure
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
