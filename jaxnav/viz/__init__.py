"""Figures: workspaces, paths, speed and Lyapunov curves, the RP arm, stalls, sweeps, test
suites, learning curves and the benchmark. Every function draws on a
`matplotlib.figure.Figure` or on axes it is given, and leaves pyplot and the global
backend alone; save figures with `save_figure` (atomic). The paper's scenarios are data
in `jaxnav.paper`.
"""

from jaxnav._files import save_figure as save_figure
from jaxnav.viz._arm import (
    arm_figure as arm_figure,
    arm_grid_figure as arm_grid_figure,
    arm_instants as arm_instants,
    arm_points as arm_points,
    plot_arm as plot_arm,
    plot_arm_workspace as plot_arm_workspace,
    plot_joints as plot_joints,
)
from jaxnav.viz._bench import benchmark_figure as benchmark_figure
from jaxnav.viz._curves import (
    claims_figure as claims_figure,
    plot_finetune_history as plot_finetune_history,
    plot_training_history as plot_training_history,
)
from jaxnav.viz._stall import stall_figure as stall_figure
from jaxnav.viz._style import (
    STATUS_STYLE as STATUS_STYLE,
    controller_style as controller_style,
    speed_from_positions as speed_from_positions,
)
from jaxnav.viz._suites import FAILURE_COLOURS as FAILURE_COLOURS, suite_figure as suite_figure
from jaxnav.viz._sweep import plot_heatmap as plot_heatmap, plot_success_vs as plot_success_vs
from jaxnav.viz._workspace import (
    grid_figure as grid_figure,
    legend_handles as legend_handles,
    plot_path as plot_path,
    plot_speed_lyapunov as plot_speed_lyapunov,
    plot_trajectories as plot_trajectories,
    plot_workspace as plot_workspace,
    scenario_figure as scenario_figure,
)

__all__ = [
    "FAILURE_COLOURS",
    "STATUS_STYLE",
    "arm_figure",
    "arm_grid_figure",
    "arm_instants",
    "arm_points",
    "benchmark_figure",
    "claims_figure",
    "controller_style",
    "grid_figure",
    "legend_handles",
    "plot_arm",
    "plot_arm_workspace",
    "plot_finetune_history",
    "plot_heatmap",
    "plot_joints",
    "plot_path",
    "plot_speed_lyapunov",
    "plot_success_vs",
    "plot_trajectories",
    "plot_training_history",
    "plot_workspace",
    "save_figure",
    "scenario_figure",
    "stall_figure",
    "suite_figure",
]
