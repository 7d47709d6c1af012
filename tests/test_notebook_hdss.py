"""The HDSS notebook runs top to bottom without errors (nbclient, kernel python3 of this venv)."""

import os
import sys
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parent.parent / "notebooks" / "hdss.ipynb"


def test_hdss_notebook_executes_without_errors():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    env_python = os.path.dirname(sys.executable)
    os.environ["PATH"] = env_python + os.pathsep + os.environ.get("PATH", "")
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    os.environ.setdefault("MPLBACKEND", "Agg")
    client = NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOK.parent)}})
    t0 = time.time()
    client.execute()  # raises CellExecutionError if any cell errors
    elapsed = time.time() - t0
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
    # every code cell ran, and the replay summary was printed
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "traversal" in text and "HDSS share" in text
    assert elapsed < 240, elapsed
