"""Monte Carlo runs built on the simulator: chunked and length-aware evaluation, streamed,
resumable and multi-process runs, parameter sweeps, the named hard-world suites and result files.
"""

from jaxnav.runs._distributed import (
    allgather as allgather,
    evaluate_distributed as evaluate_distributed,
    gather_workspaces as gather_workspaces,
    horizon_pairs as horizon_pairs,
    initialize as initialize,
    set_cpu_devices as set_cpu_devices,
)
from jaxnav.runs._evaluate import (
    CHUNK_SIZE as CHUNK_SIZE,
    Progress as Progress,
    chunk_rows as chunk_rows,
    evaluate as evaluate,
    evaluate_arrays as evaluate_arrays,
    run_order as run_order,
    run_queue as run_queue,
)
from jaxnav.runs._io import (
    ResultFile as ResultFile,
    ResultsDir as ResultsDir,
    load_episodes as load_episodes,
    read_run as read_run,
    run_info as run_info,
    save_episodes as save_episodes,
)
from jaxnav.runs._resume import RunDir as RunDir, evaluate_resumable as evaluate_resumable
from jaxnav.runs._stream import ChunkedEpisodes as ChunkedEpisodes, StreamRun as StreamRun
from jaxnav.runs._suites import (
    SUITES as SUITES,
    SignTest as SignTest,
    Suite as Suite,
    SuiteResult as SuiteResult,
    evaluate_suite as evaluate_suite,
    get_suite as get_suite,
    paired_sign_test as paired_sign_test,
    sample_suite as sample_suite,
    sign_test_table as sign_test_table,
    suite_table as suite_table,
)
from jaxnav.runs._sweep import (
    SweepResult as SweepResult,
    check_grid as check_grid,
    expand_grid as expand_grid,
    sweep as sweep,
)
from jaxnav.sim._metrics import EPISODE_FIELDS as EPISODE_FIELDS

__all__ = [
    "CHUNK_SIZE",
    "ChunkedEpisodes",
    "EPISODE_FIELDS",
    "Progress",
    "ResultFile",
    "ResultsDir",
    "RunDir",
    "SUITES",
    "SignTest",
    "StreamRun",
    "Suite",
    "SuiteResult",
    "SweepResult",
    "allgather",
    "check_grid",
    "chunk_rows",
    "evaluate",
    "evaluate_arrays",
    "evaluate_distributed",
    "evaluate_resumable",
    "evaluate_suite",
    "expand_grid",
    "gather_workspaces",
    "get_suite",
    "horizon_pairs",
    "initialize",
    "load_episodes",
    "paired_sign_test",
    "read_run",
    "run_info",
    "run_order",
    "run_queue",
    "sample_suite",
    "save_episodes",
    "set_cpu_devices",
    "sign_test_table",
    "suite_table",
    "sweep",
]
