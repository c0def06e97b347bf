"""The public facade and the package's layering.

Every name the README and the docs use is importable from `jaxnav`; every subpackage's
`__all__` resolves; no exported name shadows a module; and each module imports only from
its own layer or the layers below it.
"""

import ast
import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import jaxnav

PUBLIC = (
    "make_workspaces sample_workspaces WorkspaceConfig Workspace SimConfig horizon_steps rollout evaluate "
    "TeacherController APFController StraightController MLPController RPArm PointMass Status Summary Episodes "
    "JaxnavError RK4 ButcherTableau rk_step sweep evaluate_resumable teacher_demonstrations paper_demonstrations "
    "Dataset save_dataset load_dataset TrainConfig train_networks train_controller evaluate_networks save_mlp "
    "load_mlp SliderRecorder init_mlp mlp_apply FinetuneConfig finetune evaluate_suite sample_suite Robot KernelOptions"
).split()

SUBPACKAGES = ("sim", "runs", "learn", "env", "viz", "paper", "bench", "cli")

# Layers from the bottom up: a module may import from its own layer and those before it.
# `_errors`, `_checks`, `_files` and `_fast` are the base every layer uses.
LAYERS = (
    ("_errors", "_checks", "_files", "_fast"),
    ("sim",),
    ("viz",),
    ("runs",),
    ("learn", "env"),
    ("paper", "bench"),
    ("cli",),
)
ROOT = Path(jaxnav.__file__).parent


def test_public_names_are_exported():
    missing = [n for n in PUBLIC if not hasattr(jaxnav, n)]
    assert not missing, f"missing from jaxnav/__init__.py: {missing}"
    assert set(PUBLIC) <= set(jaxnav.__all__)


@pytest.mark.parametrize("name", ("jaxnav", *(f"jaxnav.{p}" for p in SUBPACKAGES)))
def test_all_resolves_and_shadows_no_module(name):
    if name == "jaxnav.env":
        pytest.importorskip("gymnax")  # the optional extra `jaxnav[rl]`
    package = importlib.import_module(name)
    assert package.__all__ == sorted(set(package.__all__), key=package.__all__.index), "duplicates in __all__"
    for attr in package.__all__:
        assert hasattr(package, attr), f"{name}.{attr} is in __all__ but missing"
    modules = {m.name for m in pkgutil.iter_modules(package.__path__)}
    shadowed = [a for a in package.__all__ if a in modules and not isinstance(getattr(package, a), type(jaxnav))]
    assert not shadowed, f"{name} exports names that are also its modules: {shadowed}"


def test_the_facade_is_the_subpackages_objects():
    assert jaxnav.evaluate is jaxnav.runs.evaluate
    assert jaxnav.rollout is jaxnav.sim.rollout
    assert jaxnav.finetune is jaxnav.learn.finetune and callable(jaxnav.finetune)
    assert jaxnav.viz.plot_trajectories is importlib.import_module("jaxnav.viz._workspace").plot_trajectories


def test_import_jaxnav_does_not_load_matplotlib():
    code = "import sys, jaxnav; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def _layer(part: str) -> int:
    for i, names in enumerate(LAYERS):
        if part in names:
            return i
    raise AssertionError(f"jaxnav.{part} is in no layer")


def _imports(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("jaxnav"):
            parts = node.module.split(".")
            if len(parts) > 1:
                yield node.lineno, parts[1]
            else:  # `from jaxnav import sim`
                yield from ((node.lineno, a.name) for a in node.names if a.name in {p for ls in LAYERS for p in ls})
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("jaxnav."):
                    yield node.lineno, a.name.split(".")[1]


def test_every_module_imports_only_its_layer_or_below():
    bad = []
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT)
        if rel.name in ("__init__.py", "__main__.py") and len(rel.parts) == 1:  # the facade sits on top
            continue
        own = _layer(rel.parts[0].removesuffix(".py"))
        for line, part in _imports(path):
            if _layer(part) > own:
                bad.append(f"{rel}:{line} imports jaxnav.{part}")
    assert not bad, "imports against the layering:\n" + "\n".join(bad)
