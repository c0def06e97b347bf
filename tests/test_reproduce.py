"""The main job: a tiny preset writes the whole folder, and a rerun with the seed gives the same numbers."""

import dataclasses
import json

import pytest

from jaxnav import reproduce
from jaxnav.cli import main

# Width 8: the MLP programs compile in a fraction of width 32's time (one tanh per hidden unit).
TINY = dataclasses.replace(
    reproduce.PRESETS["quick"], n_eval=96, n_teach=12, epochs=2, n_claims=16, paper_epochs=2, width=8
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
    ):
        assert (tmp_path / "a" / f).stat().st_size > 100, f
    assert all(v["held"] for v in ja["claims"].values()), ja["claims"]
    names = [r["controller"] for r in ja["point_mass"]["rows"]]
    assert names[0] == "teacher" and "apf" in names and any(n.startswith("mlp") for n in names)
    assert ja["point_mass"]["rows"][0]["n"] == TINY.n_eval
    assert {"fig7a", "fig7b"} <= set(ja["fig7"]) and ja["fig7"]["fig7a"]["teacher"] == "REACHED"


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
