"""Every notebook runs top to bottom (small sizes), as a user would run it."""

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


def test_there_are_notebooks():
    assert {p.stem for p in NOTEBOOKS} >= {"01_quickstart", "02_reproduce_paper", "03_finetune"}


# Every notebook is a slow case: the reproduce notebook runs the whole pipeline (about two
# minutes), the fine-tuning one about 30 s of training and the quick start 30 s of
# simulations and plots. The default run covers the pipeline with `tests/test_reproduce.py`'s
# tiny preset, fine-tuning with `tests/test_finetune.py`, and the quick start's calls with
# the API tests.
@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, tmp_path, monkeypatch):
    monkeypatch.setenv("JAXNAV_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors
    assert os.environ["JAXNAV_NOTEBOOK_SMALL"] == "1"
