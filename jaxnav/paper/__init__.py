"""The paper's experiments: the scenarios of its figures as data, the claims and `reproduce`, which
regenerates every table and figure.
"""

from jaxnav.paper._reproduce import PRESETS as PRESETS, check_claims as check_claims, reproduce as reproduce
from jaxnav.paper._scenarios import STALL as STALL, stall_world as stall_world
from jaxnav.viz._plot import (
    SCENARIOS as SCENARIOS,
    fig7_scenarios as fig7_scenarios,
    fig7_workspaces as fig7_workspaces,
    fig9_scenarios as fig9_scenarios,
    fig9_workspaces as fig9_workspaces,
)

__all__ = [
    "PRESETS",
    "SCENARIOS",
    "STALL",
    "check_claims",
    "fig7_scenarios",
    "fig7_workspaces",
    "fig9_scenarios",
    "fig9_workspaces",
    "reproduce",
    "stall_world",
]
