"""One process of a multi-process evaluation on localhost; saves the gathered arrays."""

import sys

import jax
import numpy as np

from jaxnav.runs import _distributed as distributed

coordinator, n_proc, pid, out_file = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
distributed.initialize(coordinator, n_proc, pid)
import jaxnav  # noqa: E402

cfg = jaxnav.SimConfig(steps=1200, save_every=0)
s = distributed.evaluate_distributed(
    jax.random.key(5), 48, jaxnav.WorkspaceConfig(n_obstacles=(2, 8)), jaxnav.TeacherController(), cfg, chunk_size=16
)
np.savez(out_file, **s.episodes._asdict())
print("summary", s.success_rate, flush=True)
jax.distributed.shutdown()
