"""`jaxnav cache`: the compiled programs the command line keeps between runs.

Every `jaxnav` command is a new process in which XLA compiles each simulation kernel
it calls, and for a small run most of the time goes there. So every command except
`benchmark` (which measures compile times) points JAX's persistent compilation
cache at one folder, and a later run with the same programs reads the
executables back instead of compiling them. A cached executable is the one XLA
compiled, so the results are the same bits.

The folder is `$JAXNAV_COMPILE_CACHE`, or `$XDG_CACHE_HOME/jaxnav/xla`
(`~/.cache/jaxnav/xla` without `XDG_CACHE_HOME`); `JAXNAV_COMPILE_CACHE=off`
turns the cache off. A cache that JAX already has (`JAX_COMPILATION_CACHE_DIR`)
is used as it is, and is then the folder `jaxnav cache` shows and clears. The folder
grows by about 0.1 MB per compiled kernel and is never pruned: `jaxnav cache --clear`
empties it. The library itself (`import jaxnav`) sets no JAX option; a notebook
can turn JAX's cache on in the same way (`jax.config.update("jax_compilation_cache_dir", ...)`).
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

ENV = "JAXNAV_COMPILE_CACHE"
OFF = ("off", "0", "false", "no", "none")
# Programs that compile faster than this are not written: reading one back costs about as much.
MIN_COMPILE_SECS = 0.2
_SUFFIXES = ("-cache", "-atime")


def cache_dir(environ=None) -> Path | None:
    """The command line's cache folder, or None when `JAXNAV_COMPILE_CACHE` turns it off.

    Args:
        environ: the environment to read (default `os.environ`).
    """
    environ = os.environ if environ is None else environ
    value = environ.get(ENV, "").strip()
    if value.lower() in OFF:
        return None
    if value:
        return Path(value).expanduser()
    base = environ.get("XDG_CACHE_HOME", "").strip()
    return (Path(base) if base else Path.home() / ".cache") / "jaxnav" / "xla"


def _jax_cache_dir():
    """The folder of JAX's own persistent cache in this process, or None."""
    return jax.config.jax_compilation_cache_dir


def folder_in_use(environ=None) -> Path | None:
    """The folder the commands compile into: a cache JAX already has, else `cache_dir()`."""
    current = _jax_cache_dir()
    return Path(current) if current else cache_dir(environ)


def enable_compile_cache(environ=None) -> str | None:
    """Points JAX's persistent compilation cache at `cache_dir()`, for this process and its children.

    Leaves a cache that JAX already has alone, and does nothing when the cache is off or
    its folder cannot be created (the command then compiles as without it).

    Args:
        environ: the environment to read and to pass on to worker processes
            (default `os.environ`).

    Returns:
        The folder in use, or None.
    """
    environ = os.environ if environ is None else environ
    current = _jax_cache_dir()
    if current:
        return str(current)
    path = cache_dir(environ)
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    environ["JAX_COMPILATION_CACHE_DIR"] = str(path)
    if "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS" not in environ:
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECS)
        environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = str(MIN_COMPILE_SECS)
    return str(path)


def cache_entries(path: Path) -> list[Path]:
    """The files of a compilation cache folder (executables and their access times)."""
    if not path.is_dir():
        return []
    return sorted(p for p in path.iterdir() if p.is_file() and p.name.endswith(_SUFFIXES))


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "cache",
        help="where the command line keeps compiled programs, and how much",
        description="Shows the folder of the compilation cache that every command but `benchmark` uses "
        f"(${ENV}, default $XDG_CACHE_HOME/jaxnav/xla; {ENV}=off turns it off), its entries and size.",
    )
    p.add_argument("--clear", action="store_true", help="remove the cached programs")
    p.set_defaults(func=run, compile_cache=False)


def run(args) -> int:
    """The `cache` handler: prints the folder, its entries and size; `--clear` removes them."""
    path = folder_in_use()
    if path is None:
        print(f"compilation cache: off ({ENV}={os.environ.get(ENV)})")
        return 0
    entries = cache_entries(path)
    programs = sum(p.name.endswith("-cache") for p in entries)
    size = sum(p.stat().st_size for p in entries)
    if args.clear:
        for p in entries:
            p.unlink(missing_ok=True)
        print(f"compilation cache: {path}: removed {programs} programs ({size / 1e6:.1f} MB)")
        return 0
    print(f"compilation cache: {path}: {programs} programs, {size / 1e6:.1f} MB")
    return 0
