"""The benchmark runs end to end on tiny sizes and writes its JSON and plot (no timing is asserted).

The baseline's agreement with the rollout is tested in `test_fastpath.py` (statuses on 10,000 episodes)."""

import json
import stat

import pytest

from jaxnav.bench._benchmark import run_benchmark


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
        public_obstacles=(2,),
        monte_carlo_n=(48,),
    )
    on_disk = json.loads((tmp_path / "b.json").read_text())
    assert set(on_disk) >= {"meta", "main", "public", "monte_carlo", "scaling", "gradients"}
    public = res["public"][0]
    for name in ("teacher_rollout", "teacher_evaluate", "apf_evaluate", "mlp10_evaluate"):
        assert public[name]["ratio_vs_numpy_teacher"]["median"] > 0 and public[name]["first_call_s"] > 0
    mc = res["monte_carlo"][0]
    assert mc["episodes"] == 48 and mc["teacher_queued"]["episodes_per_s"]["median"] > 0
    assert mc["apf_speedup"]["median"] > 0
    assert res["main"]["numpy_teacher"]["steps_per_s"]["median"] > 0
    for name in ("mlp10_relative_rollout", "mlp10_relative_plain_rollout", "mlp10_paper_rollout"):
        assert res["main"][name]["steps_per_s"]["median"] > 0  # the fast path beside the plain formulas
    assert (tmp_path / "b.png").stat().st_size > 1000
    assert stat.S_IMODE((tmp_path / "b.png").stat().st_mode) & 0o044  # readable by others, like any file
