"""Evaluates fixed workspaces in a process with forced host devices; saves per-episode arrays."""

import sys

import jax
import numpy as np

import jaxnav

out_file, n_dev = sys.argv[1], int(sys.argv[2])
assert jax.local_device_count() == n_dev, jax.devices()
ws = jaxnav.sample_workspaces(jax.random.key(11), 40, jaxnav.WorkspaceConfig(n_obstacles=(2, 8)))
cfg = jaxnav.SimConfig(steps=1200, save_every=0)
arrays = jaxnav.evaluate_arrays(ws, jaxnav.TeacherController(), cfg, chunk_size=16)
np.savez(out_file, **arrays)
