"""The main job: a tiny preset writes the whole folder, and a rerun with the seed gives the same numbers.

Also the section "Where the paper's rules fail": the stall world, Theorem 1's two
rates on the quick preset's suites, and the fine-tuned network shipped in the package.
"""

import ast
import dataclasses
import importlib.resources
import json
from fnmatch import fnmatch
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxnav
from jaxnav import viz as plot
from jaxnav.cli import main
from jaxnav.paper import _reproduce as reproduce
from jaxnav.runs._io import save_figure
from jaxnav.sim._metrics import LYAPUNOV_TOL

# Width 8: the MLP programs compile in a fraction of width 32's time (one tanh per hidden unit).
TINY = dataclasses.replace(
    reproduce.PRESETS["quick"], n_eval=96, n_teach=12, epochs=2, n_claims=16, paper_epochs=2, width=8, n_suite=32
)


@pytest.fixture()
def tiny(monkeypatch):
    monkeypatch.setitem(reproduce.PRESETS, "tiny", TINY)
    return "tiny"


@pytest.mark.slow
def test_reproduce_writes_the_folder_and_reruns_exactly(tmp_path, tiny):
    a = reproduce.reproduce(tmp_path / "a", preset=tiny, seed=3, progress=False)
    b = reproduce.reproduce(tmp_path / "b", preset=tiny, seed=3, progress=False)
    ja = json.loads((tmp_path / "a" / "results.json").read_text())
    jb = json.loads((tmp_path / "b" / "results.json").read_text())
    assert "run_id" not in ja["versions"]  # the records carry no run id, so reruns write the same bytes
    assert ja == jb and a == b
    assert (tmp_path / "a" / "report.md").read_text() == (tmp_path / "b" / "report.md").read_text()
    for f in (
        "report.md",
        "results.json",
        "point_mass.csv",
        "arm.csv",
        "timings.json",
        "mlp.npz",
        "figures/claims.png",
        "figures/fig7a.png",
        "figures/fig7b.png",
        "figures/fig9a.png",
        "figures/training_loss.png",
        "figures/stall.png",
        "figures/suites.png",
        "suites.csv",
        "suites.json",
        "theorem1_suites.csv",
        "run.json",
    ):
        assert (tmp_path / "a" / f).stat().st_size > 100, f
    assert all(v["held"] for v in ja["claims"].values()), ja["claims"]
    names = [r["controller"] for r in ja["point_mass"]["rows"]]
    assert names[0] == "teacher" and "apf" in names and any(n.startswith("mlp") for n in names)
    assert ja["point_mass"]["rows"][0]["n"] == TINY.n_eval
    assert {"fig7a", "fig7b"} <= set(ja["fig7"]) and ja["fig7"]["fig7a"]["teacher"] == "REACHED"
    su = ja["rules_fail"]["suites"]
    labels = [r["controller"] for r in su["rows"]]
    assert labels[:2] == ["paper teacher", "improved teacher"] and labels[-2:] == ["mlp fine-tuned (aware)", "apf"]
    assert all(r["n"] == TINY.n_suite and "seconds" not in r for r in su["rows"])
    report = (tmp_path / "a" / "report.md").read_text()
    assert "## Where the paper's rules fail" in report and "| L non-increasing % | L → 0 (reached) % |" in report


def test_reproduce_cli_bad_arguments(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "--out", str(tmp_path / "x"), "--quick", "--full"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxnav: error:")
    (tmp_path / "file").write_text("x")
    with pytest.raises(SystemExit) as e:
        main(["reproduce", "--out", str(tmp_path / "file")])
    assert e.value.code == 2


def test_stall_world_paper_rules_stop_short_target_aware_rules_reach(tmp_path):
    ws, cfg, outs, facts = reproduce.stall_rollouts()
    paper, aware = facts["paper teacher"], facts["target-aware teacher"]
    assert paper["status"] == "TIMEOUT" and 0.6 < paper["final_distance"] < 0.8
    assert paper["max_lyapunov_rise"] <= LYAPUNOV_TOL  # L never rose ...
    o = outs["paper teacher"]
    d = np.linalg.norm(np.asarray(o.positions[0]) - np.asarray(ws.target[0]), axis=-1)
    d0 = d[0]
    L = 0.5 * (float(cfg.v0) * (d / d0) ** 2) ** 2
    half = L.shape[0] // 2
    l_edge = 0.5 * (float(cfg.v0) * (float(cfg.target_radius) / d0) ** 2) ** 2
    assert np.ptp(L[half:]) < 1e-3 * L[half] and L[-1] > 2 * l_edge  # ... but stays flat, above its target value
    assert paper["final_lyapunov"] == pytest.approx(L[-1], rel=1e-3)
    assert aware["status"] == "REACHED" and aware["final_distance"] <= float(cfg.target_radius) + 1e-3
    fig = plot.stall_figure(ws, outs, cfg, title="stall")
    assert len(fig.axes) == 4 and any("L = v^2/2" in ax.get_ylabel() for ax in fig.axes)  # workspace, d, L, eps
    assert save_figure(fig, tmp_path / "stall.png").stat().st_size > 1000


@pytest.mark.slow  # the quick preset's rules section
def test_rules_section_of_the_quick_preset_rates_theorem1_in_two_halves():
    pr = reproduce.PRESETS["quick"]
    entries = {k: v for k, v in reproduce.suite_entries({}, None).items() if k in ("paper teacher", "improved teacher")}
    key = jax.random.fold_in(jax.random.key(0), 6)
    parts = [reproduce.suite_part(label, e, key, pr.suites, pr.n_suite) for label, e in entries.items()]
    merged = reproduce.merge_suite_parts([p[0] for p in parts])
    theorem1 = [r for p in parts for r in p[1]]
    stall = reproduce.stall_rollouts()[3]
    res = reproduce.rules_fail_results(stall, merged, theorem1, pr.n_suite, {"seed": 0}, "0" * 64)
    json.dumps(res)  # JSON-ready
    rates = {(r["suite"], r["controller"]): r for r in theorem1}
    paper, improved = rates[("near-target", "paper teacher")], rates[("near-target", "improved teacher")]
    assert paper["n"] == pr.n_suite
    assert paper["lyapunov_nonincreasing_rate"] >= 0.99 and paper["reached_rate"] < 0.8  # the counterexample
    assert paper["stalled_rate"] > 0.15 and improved["reached_rate"] > 0.95
    row = next(r for r in res["suites"]["rows"] if r["controller"] == "paper teacher")
    assert row["success_rate"] == paper["reached_rate"] and "seconds" not in row
    text = "\n".join(reproduce.rules_fail_report(res))
    assert text.startswith("## Where the paper's rules fail")
    assert "| L non-increasing % | L → 0 (reached) % | stalled % |" in text
    assert "![stall](figures/stall.png)" in text and "![suites](figures/suites.png)" in text
    assert "| near-target v1 | paper teacher | no |" in text and "experiments/finetune_walls.py" in text


def test_the_shipped_fine_tuned_network_loads_as_an_aware_mlp():
    res = reproduce.finetuned_network_path()
    assert res.is_file()
    ctl, digest = reproduce.finetuned_mlp()
    assert isinstance(ctl, jaxnav.MLPController) and ctl.encoding == "aware"
    assert ctl.ann1.sizes[0] == ctl.ann2.sizes[0] == 4 and len(digest) == 64
    with importlib.resources.as_file(res) as path:
        assert jaxnav.load_mlp(path)[0].encoding == "aware"
    # pyproject ships it: the file matches a package-data pattern of the jaxnav package.
    text = (Path(__file__).parents[1] / "pyproject.toml").read_text()
    section = text.split("[tool.setuptools.package-data]", 1)[1].split("\n[", 1)[0]
    line = next(x for x in section.splitlines() if x.replace(" ", "").startswith("jaxnav="))
    patterns = ast.literal_eval(line.split("=", 1)[1].strip())
    assert any(fnmatch(reproduce.FINETUNED_NETWORK, p) for p in patterns)
