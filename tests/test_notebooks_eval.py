"""The evaluation notebooks run top to bottom in quick mode (nbclient, kernel python3 of this
venv, ASTER_QUICK=1): train_and_evaluate trains the smoke preset, flies Ribbon and draws it;
paper_results shows the shipped results or says which are missing. (No wall time is asserted.)"""

import os
import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

ROOT = Path(__file__).resolve().parent.parent
CACHE = os.environ.get("ASTER_JAX_CACHE", str(ROOT / ".jax_cache"))  # the cache conftest uses


def _execute(name, monkeypatch):
    path = ROOT / "notebooks" / name
    nb = nbformat.read(path, as_version=4)
    monkeypatch.setenv("PATH", os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
    monkeypatch.setenv("ASTER_QUICK", "1")
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    monkeypatch.setenv("ASTER_JAX_CACHE", CACHE)
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend: figures become outputs
    client = NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(path.parent)}})
    client.execute()  # raises CellExecutionError if a cell fails
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs) + "".join(
        o.get("data", {}).get("text/markdown", "") for o in outputs)
    images = sum("image/png" in o.get("data", {}) for o in outputs)
    return text, images


def test_train_and_evaluate_notebook_trains_flies_and_draws(monkeypatch):
    text, images = _execute("train_and_evaluate.ipynb", monkeypatch)
    assert "quick mode: True" in text
    assert "iterations" in text and "ribbon:" in text and "waypoints passed" in text
    assert "4 random tracks" in text and "success" in text and "inverted gates from flight" in text
    assert images >= 2  # training curves and the 3D flight


def test_paper_results_notebook_shows_results_or_says_what_is_missing(monkeypatch):
    text, images = _execute("paper_results.ipynb", monkeypatch)
    assert "results found:" in text
    n_found = int(text.split("results found: ")[1].split("/")[0])
    assert images + text.count("missing: results/") >= 4  # every figure shown or reported missing
    assert n_found >= 0
