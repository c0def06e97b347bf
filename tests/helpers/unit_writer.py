"""Test helper: a writer of results folders that a test kills at a chosen point (SIGKILL).

    unit_writer.py publish-all TEMPLATE PREFIX
                                            publishes a small run tagged "old" into TEMPLATE and
                                            counts the renames N of a run tagged "new"; then for
                                            KILL_AT = 1..N copies TEMPLATE to PREFIX<KILL_AT> and
                                            publishes "new" into it, killed (SIGKILL) just before
                                            its KILL_AT-th rename. Each run is a child forked
                                            before JAX starts, so each starts its own. Prints
                                            {"renames": N, "ends": {KILL_AT: -signal}} as JSON
    unit_writer.py hold DIR                 takes DIR's lock, prints "locked", sleeps until killed
    unit_writer.py chunk-kill KILL_AT ARGS  runs `jaxnav ARGS` (a resumable evaluate), killing
                                            itself in the middle of writing its KILL_AT-th chunk

The faults are injected by replacing functions in this process only (no environment
variable, no switch in the library).
"""

import os
import signal
import sys
import time

import numpy as np

from jaxnav.runs import _io as io


def _die():
    os.kill(os.getpid(), signal.SIGKILL)


def publish(directory: str, tag: str, kill_at: int) -> None:
    renames = [0]
    real_replace = os.replace

    def replace(src, dst):
        renames[0] += 1
        if renames[0] == kill_at:
            _die()
        return real_replace(src, dst)

    os.replace = replace  # every rename of _files.atomic_write and of the publication
    with io.ResultsDir(directory, run_id=f"run-{tag}") as unit:
        io.write_json(unit.stage / "summary.json", {"tag": tag})
        io.save_npz(unit.stage / "episodes.npz", {"tag": np.frombuffer(tag.encode(), np.uint8)})
        (unit.stage / "figures").mkdir()
        io.write_csv(unit.stage / "figures" / "rows.csv", [{"tag": tag}])
        if tag == "old":
            io.write_json(unit.stage / "old_only.json", {"tag": tag})
        unit.publish()
    return renames[0]


def _forked(run) -> int:
    """Runs `run()` in a forked child; its exit status, or the signal that ended it as a negative number."""
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            code = run()
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    return -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)


def publish_all(template: str, prefix: str) -> None:
    import json
    import shutil

    assert _forked(lambda: publish(template, "old", 0)) > 0
    renames = _forked(lambda: publish(f"{prefix}count", "new", 0))
    ends = {}
    for kill_at in range(1, renames + 1):
        shutil.copytree(template, f"{prefix}{kill_at}")
        ends[kill_at] = _forked(lambda k=kill_at: publish(f"{prefix}{k}", "new", k))
    print(json.dumps(dict(renames=renames, ends=ends)), flush=True)


def hold(directory: str) -> None:
    with io.ResultsDir(directory):
        print("locked", flush=True)
        time.sleep(3600)


def chunk_kill(kill_at: int, argv: list) -> None:
    from jaxnav.cli._main import main

    chunks = [0]
    real_write = io.atomic_write

    def atomic_write(path, write, **kwargs):
        if os.path.basename(os.fspath(path)).startswith("chunk_"):
            chunks[0] += 1
            if chunks[0] == kill_at:

                def partial(f):  # half a file on disk, then the kill
                    f.write(b"PK\x03\x04 a chunk cut short")
                    f.flush()
                    _die()

                return real_write(path, partial, **kwargs)
        return real_write(path, write, **kwargs)

    io.atomic_write = atomic_write  # the writer of every .npz and .json of jaxnav.runs._io
    sys.exit(main(argv))


if __name__ == "__main__":
    mode = sys.argv[1]
    if mode == "publish-all":
        publish_all(sys.argv[2], sys.argv[3])
    elif mode == "hold":
        hold(sys.argv[2])
    elif mode == "chunk-kill":
        chunk_kill(int(sys.argv[2]), sys.argv[3:])
    else:
        raise SystemExit(f"unknown mode {mode!r}")
