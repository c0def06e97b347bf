"""Atomic file writes, the one way every layer writes a file.

The data is written to a hidden temporary file `.<name>.<random>.tmp` in the target's
directory, flushed and fsync'ed, then moved over the target with `os.replace` (atomic
on POSIX and Windows for one file system), and finally the directory is fsync'ed so
the rename itself is durable. A reader therefore sees either the old file or the
complete new one, never a partial file; if writing fails, the temporary file is
removed and the target is left as it was. The file gets the mode a plain `open`
would give it (`0o666` less the umask), not `mkstemp`'s `0o600`.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from jaxnav._errors import JaxnavError


def _umask() -> int:
    mask = os.umask(0o022)  # the only portable way to read it is to set it
    os.umask(mask)
    return mask


def fsync_dir(directory: Path) -> None:
    """Makes a rename in `directory` durable; a no-op where directories cannot be opened."""
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path, write: Callable, *, binary: bool = True) -> Path:
    """Writes a file atomically.

    Args:
        path: the target file; its directory must exist.
        write: `write(f)` writes the whole content to the open file object `f`.
        binary: open the temporary file in binary (default) or text mode (UTF-8,
            newline translation off, as the csv module wants).

    Returns:
        The target path.

    Raises:
        Whatever `write` raises, or OSError (a missing directory among them); the
        target is then left untouched and no temporary file remains.
    """
    path = Path(path)
    directory = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        mode = "wb" if binary else "w"
        kwargs = {} if binary else dict(encoding="utf-8", newline="")
        with os.fdopen(fd, mode, **kwargs) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    fsync_dir(directory)
    return path


def atomic_write_bytes(path, data: bytes) -> Path:
    """Writes `data` to `path` with `atomic_write`, after checking that the directory exists.

    Args:
        path: the target file.
        data: the whole content.

    Returns:
        The target path.

    Raises:
        JaxnavError: `"<path>: the directory <dir> does not exist"`.
    """
    directory = os.path.dirname(os.path.abspath(os.fspath(path)))
    if not os.path.isdir(directory):
        raise JaxnavError(f"{os.fspath(path)}: the directory {directory} does not exist")
    return atomic_write(path, lambda f: f.write(data))


def atomic_write_text(path, text: str) -> Path:
    """Writes `text` as UTF-8 with `atomic_write_bytes`."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def save_figure(fig, path, *, dpi: int = 150, **savefig_kwargs) -> Path:
    """Saves a matplotlib figure atomically; the format follows the suffix (default PNG).

    Args:
        fig: a `matplotlib.figure.Figure` (any backend, or none).
        path: the target file; its suffix names the format (`.png`, `.pdf`, `.svg`, ...).
        dpi: dots per inch.
        **savefig_kwargs: passed on to `fig.savefig`.

    Returns:
        The target path.
    """
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower() or "png"
    return atomic_write(path, lambda f: fig.savefig(f, format=fmt, dpi=dpi, **savefig_kwargs))
