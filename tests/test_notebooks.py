"""Every notebook in notebooks/ runs from top to bottom (nbclient, a fresh kernel).

The notebooks are the project's worked examples; a cell that raises fails the test. Each
runs in a temporary working directory (figures and run folders they write go there) with
this tree's ``jwet`` first on the kernel's path. Marked ``notebooks`` (excluded from the
default run: the existing notebooks pack the tiny scene and run the coupled model, minutes
each on 2 cores; run them with ``python -m pytest -m notebooks tests/test_notebooks.py``).
04_sensitivity.ipynb sets its own sizes to the tiny case (the mini pack, 6-step windows).
"""

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))

#: seconds a single cell may take
CELL_TIMEOUT = 1800


@pytest.mark.notebooks
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors


def test_notebooks_are_found():
    """The glob sees the notebooks (01, 02 and 04 at least), so the test above cannot pass empty."""
    stems = {p.stem for p in NOTEBOOKS}
    assert {"01_grains", "02_injection", "04_sensitivity"} <= stems
