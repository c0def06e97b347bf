"""Figures: workspaces, paths, speed and Lyapunov curves, the RP arm. Every function draws on a
`matplotlib.figure.Figure` or given axes and leaves the global backend alone.
"""

from jaxnav.viz._plot import (
    arm_figure as arm_figure,
    arm_grid_figure as arm_grid_figure,
    controller_style as controller_style,
    grid_figure as grid_figure,
    legend_handles as legend_handles,
    plot_arm as plot_arm,
    plot_arm_workspace as plot_arm_workspace,
    plot_joints as plot_joints,
    plot_path as plot_path,
    plot_speed_lyapunov as plot_speed_lyapunov,
    plot_trajectories as plot_trajectories,
    plot_workspace as plot_workspace,
    scenario_figure as scenario_figure,
    stall_figure as stall_figure,
)

__all__ = [
    "arm_figure",
    "arm_grid_figure",
    "controller_style",
    "grid_figure",
    "legend_handles",
    "plot_arm",
    "plot_arm_workspace",
    "plot_joints",
    "plot_path",
    "plot_speed_lyapunov",
    "plot_trajectories",
    "plot_workspace",
    "scenario_figure",
    "stall_figure",
]
