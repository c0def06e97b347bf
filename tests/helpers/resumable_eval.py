"""Runs a resumable evaluation; used by tests as a subprocess that can be killed."""

import os
import sys
import time

import jax
import numpy as np

import jaxnav
from jaxnav.runs._resume import evaluate_resumable

run_dir, out_file = sys.argv[1], sys.argv[2]
ws = jaxnav.sample_workspaces(jax.random.key(7), 96, jaxnav.WorkspaceConfig(n_obstacles=(3, 8)))
cfg = jaxnav.SimConfig(steps=1500, save_every=0)
# With JAXNAV_TEST_STALL_AT=N the run stalls after its N-th chunk is on disk, so that a test
# can SIGKILL it part-way however fast this machine computes the chunks.
STALL_AT = int(os.environ.get("JAXNAV_TEST_STALL_AT", "0"))


def progress(done, total):
    print(f"chunk {done}/{total}", flush=True)
    if STALL_AT and done >= 8 * STALL_AT:
        time.sleep(3600)


s = evaluate_resumable(ws, jaxnav.TeacherController(), cfg, run_dir=run_dir, chunk_size=8, progress=progress)
np.savez(out_file, **s.episodes._asdict())
