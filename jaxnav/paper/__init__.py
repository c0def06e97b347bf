"""The paper's experiments: the scenarios of its figures as data, the claims and `reproduce`, which
regenerates every table and figure.
"""

from jaxnav.paper._reproduce import PRESETS as PRESETS, check_claims as check_claims, reproduce as reproduce
from jaxnav.paper._scenarios import (
    FIG7 as FIG7,
    FIG7_SIZE as FIG7_SIZE,
    FIG9 as FIG9,
    FIG9_ARM as FIG9_ARM,
    SCENARIOS as SCENARIOS,
    STALL as STALL,
    Scenario as Scenario,
    fig7_scenarios as fig7_scenarios,
    fig7_workspaces as fig7_workspaces,
    fig9_arm as fig9_arm,
    fig9_scenarios as fig9_scenarios,
    fig9_workspaces as fig9_workspaces,
    stall_world as stall_world,
)

__all__ = [
    "FIG7",
    "FIG7_SIZE",
    "FIG9",
    "FIG9_ARM",
    "PRESETS",
    "SCENARIOS",
    "STALL",
    "Scenario",
    "check_claims",
    "fig7_scenarios",
    "fig7_workspaces",
    "fig9_arm",
    "fig9_scenarios",
    "fig9_workspaces",
    "reproduce",
    "stall_world",
]
