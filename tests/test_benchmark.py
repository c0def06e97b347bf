"""The benchmark runs end to end on tiny sizes and writes its JSON and plot (no timing is asserted).

The baseline's agreement with the rollout is tested in `test_fastpath.py` (statuses on 10,000 episodes)."""

import json
import stat

import pytest

from jaxnav.benchmark import run_benchmark


@pytest.mark.slow  # about a minute: it compiles every variant and three gradients
def test_tiny_benchmark_writes_json_and_plot(tmp_path):
    res = run_benchmark(
        "quick",
        out=tmp_path / "b.json",
        plot=tmp_path / "b.png",
        log=lambda *a, **k: None,
        batch=64,
        steps=16,
        numpy_steps=4,
        repeats=1,
        batch_sizes=(32,),
        obstacle_counts=(2,),
        step_counts=(8,),
        grad_batch=8,
        grad_steps=8,
        grad_repeats=1,
    )
    on_disk = json.loads((tmp_path / "b.json").read_text())
    assert set(on_disk) >= {"meta", "main", "scaling", "gradients"}
    assert res["main"]["numpy_teacher"]["steps_per_s"]["median"] > 0
    for name in ("mlp10_relative_rollout", "mlp10_relative_plain_rollout", "mlp10_paper_rollout"):
        assert res["main"][name]["steps_per_s"]["median"] > 0  # the fast path beside the plain formulas
    assert (tmp_path / "b.png").stat().st_size > 1000
    assert stat.S_IMODE((tmp_path / "b.png").stat().st_mode) & 0o044  # readable by others, like any file
