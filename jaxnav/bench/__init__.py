"""The benchmark: jaxnav's public functions and kernels against a plain NumPy implementation of the
same work, in one run.
"""

from jaxnav.bench._benchmark import (
    PRESETS as PRESETS,
    numpy_teacher_run as numpy_teacher_run,
    plot_results as plot_results,
    run_benchmark as run_benchmark,
    table as table,
)

__all__ = [
    "PRESETS",
    "numpy_teacher_run",
    "plot_results",
    "run_benchmark",
    "table",
]
