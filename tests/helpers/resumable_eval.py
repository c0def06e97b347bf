"""Runs a resumable evaluation; used by tests as a subprocess that can be killed."""

import sys

import jax
import numpy as np

import jaxnav
from jaxnav.resume import evaluate_resumable

run_dir, out_file = sys.argv[1], sys.argv[2]
ws = jaxnav.sample_workspaces(jax.random.key(7), 96, jaxnav.WorkspaceConfig(n_obstacles=(3, 8)))
cfg = jaxnav.SimConfig(steps=1500, save_every=0)
s = evaluate_resumable(ws, jaxnav.TeacherController(), cfg, run_dir=run_dir, chunk_size=8,
                       progress=lambda done, total: print(f"chunk {done}/{total}", flush=True))
np.savez(out_file, **s.episodes._asdict())
