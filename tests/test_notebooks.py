"""Every notebook runs top to bottom (with short horizons: BALERO_NOTEBOOK_TEST=1)."""

import os
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))


def test_there_are_three_notebooks():
    assert [p.name[:2] for p in NOTEBOOKS] == ["01", "02", "03"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_top_to_bottom(path, tmp_path, monkeypatch):
    monkeypatch.setenv("BALERO_NOTEBOOK_TEST", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    notebook = nbformat.read(path, as_version=4)
    client = NotebookClient(notebook, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    errors = [o for c in notebook.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    # Each notebook leaves what it promises in its working directory.
    produced = {p.name for p in tmp_path.rglob("*")}
    expected = {"01": {"my-library", "recorded_vs_generated.png"},
                "02": {"template_replay.html", "template_correction_on.html"},
                "03": {"my-recordings", "my-csv-library"}}[path.name[:2]]
    assert expected <= produced, expected - produced
    for html in tmp_path.glob("*.html"):
        assert os.path.getsize(html) > 100_000 and "<html" in html.read_text()[:2000].lower()
