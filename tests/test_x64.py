"""The same key draws the same worlds with and without x64.

The samplers draw and test in float32 whatever JAX's default float, so switching
`JAX_ENABLE_X64` on changes the dtype of the workspaces (float64 copies) but not the
worlds. The x64 side runs in a subprocess, since x64 is fixed when JAX starts.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Each entry draws worlds from one sampler: uniform, the gap row (with its mirror flip),
# the arm's reach, clusters, targets near an obstacle.
DRAWS = {
    "uniform": "jaxnav.sample_workspaces(jax.random.key(3), 300, jaxnav.WorkspaceConfig(n_obstacles=(2, 10)))",
    "gap-row": "sample_suite('narrow-gaps', 5, 64, split='train')",
    "arm": "jaxnav.sample_workspaces(4, 100, jaxnav.WorkspaceConfig(n_obstacles=(2, 4)), robot=jaxnav.RPArm())",
    "clusters": "sample_suite('clusters', 5, 64, split='train')",
    "near-target": "sample_suite('near-target', 5, 64, split='train')",
}

# Prints the digest of the float32 values of the worlds drawn, and their dtype.
SCRIPT = """
import hashlib, sys
import jax, numpy as np
import jaxnav
from jaxnav.runs import sample_suite

h = hashlib.sha256()
for expr in sys.argv[1:]:
    ws = eval(expr)
    for a in (ws.start, ws.target, ws.centers, ws.radii, ws.size):
        h.update(np.asarray(a).astype(np.float32).tobytes())
    h.update(np.asarray(ws.mask).tobytes())
print(h.hexdigest(), np.asarray(ws.start).dtype)
"""


def _digest(x64: bool, draws) -> list[str]:
    env = {**os.environ, "JAX_ENABLE_X64": "1" if x64 else "0", "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-c", SCRIPT, *(DRAWS[d] for d in draws)]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout.split()


@pytest.mark.parametrize(
    "draws",
    [
        pytest.param(("uniform", "gap-row"), id="uniform-and-gap-row", marks=pytest.mark.slow),
        pytest.param(("arm", "clusters", "near-target"), id="arm-clusters-near-target", marks=pytest.mark.slow),
    ],
)
def test_x64_draws_the_same_worlds(draws):
    digest32, dtype32 = _digest(False, draws)
    digest64, dtype64 = _digest(True, draws)
    assert (dtype32, dtype64) == ("float32", "float64")
    assert digest64 == digest32
