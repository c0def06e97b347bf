"""jaxnav: a differentiable, batched JAX simulator of a neural navigation controller.

The package is layered; each layer imports only the ones above it:

- `jaxnav.sim`: the simulator (configuration, workspaces, robots, controllers, solver, integrator).
- `jaxnav.runs`: Monte Carlo evaluation, resumable and multi-process runs, sweeps, suites.
- `jaxnav.learn`: the MLPs, demonstrations, training and fine-tuning through rollouts.
- `jaxnav.env`: the task as a gymnax environment (the optional extra `jaxnav[rl]`).
- `jaxnav.viz`: figures; `jaxnav.paper`: the paper's scenarios, claims and `reproduce`;
  `jaxnav.bench`: the benchmark; `jaxnav.cli`: the command line.

The names below are the everyday API; `jaxnav.viz`, `jaxnav.paper`, `jaxnav.bench`,
`jaxnav.cli` and `jaxnav.env` load on first use, so `import jaxnav` does not import
matplotlib or gymnax.
"""

import importlib as _importlib

from jaxnav import learn as learn, runs as runs, sim as sim
from jaxnav._errors import JaxnavError as JaxnavError
from jaxnav.learn import (
    Dataset as Dataset,
    FinetuneConfig as FinetuneConfig,
    MLPController as MLPController,
    Net as Net,
    SliderRecorder as SliderRecorder,
    TrainConfig as TrainConfig,
    evaluate_networks as evaluate_networks,
    finetune as finetune,
    init_mlp as init_mlp,
    load_dataset as load_dataset,
    load_mlp as load_mlp,
    mlp_apply as mlp_apply,
    paper_demonstrations as paper_demonstrations,
    save_dataset as save_dataset,
    save_mlp as save_mlp,
    teacher_demonstrations as teacher_demonstrations,
    train_controller as train_controller,
    train_networks as train_networks,
)
from jaxnav.runs import (
    SUITES as SUITES,
    Suite as Suite,
    SweepResult as SweepResult,
    evaluate as evaluate,
    evaluate_arrays as evaluate_arrays,
    evaluate_resumable as evaluate_resumable,
    evaluate_suite as evaluate_suite,
    paired_sign_test as paired_sign_test,
    sample_suite as sample_suite,
    sweep as sweep,
)
from jaxnav.sim import (
    EULER as EULER,
    RK4 as RK4,
    APFController as APFController,
    ButcherTableau as ButcherTableau,
    Episodes as Episodes,
    KernelOptions as KernelOptions,
    Observation as Observation,
    ObstacleTerm as ObstacleTerm,
    PointMass as PointMass,
    Robot as Robot,
    RolloutOutput as RolloutOutput,
    RPArm as RPArm,
    SimConfig as SimConfig,
    Status as Status,
    StraightController as StraightController,
    Summary as Summary,
    TeacherController as TeacherController,
    Workspace as Workspace,
    WorkspaceConfig as WorkspaceConfig,
    final_episode as final_episode,
    horizon_steps as horizon_steps,
    make_workspaces as make_workspaces,
    observe as observe,
    obstacle_free_time as obstacle_free_time,
    obstacle_sum as obstacle_sum,
    pad_obstacles as pad_obstacles,
    rk_step as rk_step,
    rollout as rollout,
    rollout_episode as rollout_episode,
    sample_shares as sample_shares,
    sample_workspaces as sample_workspaces,
    strong_leaves as strong_leaves,
    summarize as summarize,
    wilson_interval as wilson_interval,
)

__version__ = "0.1.0"

_LAZY = ("bench", "cli", "env", "paper", "viz")


def __getattr__(name):
    if name in _LAZY:
        return _importlib.import_module(f"jaxnav.{name}")
    raise AttributeError(f"module 'jaxnav' has no attribute {name!r}")


__all__ = [
    "APFController",
    "ButcherTableau",
    "Dataset",
    "EULER",
    "Episodes",
    "FinetuneConfig",
    "JaxnavError",
    "KernelOptions",
    "MLPController",
    "Net",
    "Observation",
    "ObstacleTerm",
    "PointMass",
    "Robot",
    "RK4",
    "RPArm",
    "RolloutOutput",
    "SUITES",
    "SimConfig",
    "SliderRecorder",
    "Status",
    "StraightController",
    "Suite",
    "Summary",
    "SweepResult",
    "TeacherController",
    "TrainConfig",
    "Workspace",
    "WorkspaceConfig",
    "bench",
    "cli",
    "evaluate",
    "evaluate_arrays",
    "evaluate_networks",
    "evaluate_resumable",
    "evaluate_suite",
    "final_episode",
    "finetune",
    "horizon_steps",
    "init_mlp",
    "learn",
    "load_dataset",
    "load_mlp",
    "make_workspaces",
    "mlp_apply",
    "observe",
    "obstacle_sum",
    "obstacle_free_time",
    "pad_obstacles",
    "paired_sign_test",
    "paper",
    "paper_demonstrations",
    "rk_step",
    "rollout",
    "rollout_episode",
    "runs",
    "sample_shares",
    "sample_suite",
    "sample_workspaces",
    "save_dataset",
    "save_mlp",
    "sim",
    "strong_leaves",
    "summarize",
    "sweep",
    "teacher_demonstrations",
    "train_controller",
    "train_networks",
    "viz",
    "wilson_interval",
]
