"""Execute every notebook in notebooks/ (small sizes) and check that it runs.

Each ``notebooks/*.ipynb`` is executed in memory with nbclient -- the committed
file (with its saved outputs) is never rewritten -- with ``MI_SHPROD_NB_FAST=1``
in the kernel's environment (the notebooks shrink their sizes then) and the
notebooks folder as working directory (so ``import _nbutil`` works).

The kernel is always the interpreter running the tests: a temporary
``python3`` kernelspec whose argv starts with ``sys.executable`` is handed to
the kernel manager, so a ``python3`` kernelspec installed elsewhere on the
machine (user or system Jupyter dirs, pointing at another Python) cannot be
picked up instead. Only ``pip install -e .[test]`` is needed (ipykernel,
nbclient, nbformat).
"""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NB_DIR = Path(__file__).resolve().parent.parent.parent / "notebooks"
NOTEBOOKS = sorted(p.name for p in NB_DIR.glob("*.ipynb"))
CELL_TIMEOUT = 600  # seconds per cell
MAX_BYTES = 300_000  # a committed notebook, outputs included


@pytest.fixture(scope="session")
def kernel_dir(tmp_path_factory):
    """A kernelspec folder holding ``python3`` -> this interpreter's ipykernel."""
    root = tmp_path_factory.mktemp("kernels")
    spec = root / "python3"
    spec.mkdir()
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (test interpreter)",
        "language": "python",
    }))
    return root


def _kernel_env():
    env = dict(os.environ)
    env["MI_SHPROD_NB_FAST"] = "1"
    # figures as inline PNG outputs even where CI sets MPLBACKEND=Agg
    env["MPLBACKEND"] = "module://matplotlib_inline.backend_inline"
    return env


def _has_output(cell) -> bool:
    for out in cell.get("outputs", []):
        kind = out.get("output_type")
        if kind == "stream" and out.get("text", "").strip():
            return True
        if kind in ("execute_result", "display_data") and out.get("data"):
            return True
    return False


def test_notebooks_found():
    assert NOTEBOOKS, f"no notebooks in {NB_DIR}"


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_committed_notebook_is_small(name):
    # saved outputs stay compact (figures through _nbutil.show_figure / show_png)
    size = (NB_DIR / name).stat().st_size
    assert size < MAX_BYTES, f"{name}: {size} bytes (limit {MAX_BYTES})"


@pytest.mark.slow
@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs(name, kernel_dir):
    from jupyter_client.kernelspec import KernelSpecManager
    from jupyter_client.manager import KernelManager
    from nbclient.exceptions import CellExecutionError

    path = NB_DIR / name
    original = path.read_bytes()
    nb = nbformat.read(path, as_version=4)
    km = KernelManager(kernel_name="python3",
                       kernel_spec_manager=KernelSpecManager(kernel_dirs=[str(kernel_dir)]))
    client = nbclient.NotebookClient(
        nb, km=km, kernel_name="python3", timeout=CELL_TIMEOUT, allow_errors=False,
        resources={"metadata": {"path": str(NB_DIR)}})
    try:
        client.execute(env=_kernel_env())
    except CellExecutionError as e:  # show the failing cell's traceback, not nbclient's internals
        pytest.fail(f"{name}: a cell raised\n{e}", pytrace=False)

    code_cells = [c for c in nb.cells if c.cell_type == "code" and c.source.strip()]
    assert code_cells, f"{name}: no code cells"
    assert not any(o.get("output_type") == "error" for c in code_cells for o in c.get("outputs", []))
    assert _has_output(code_cells[-1]), f"{name}: the last code cell produced no output"
    assert path.read_bytes() == original, f"{name}: executing it rewrote the committed notebook"
