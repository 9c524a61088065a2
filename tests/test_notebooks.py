"""Execute every notebook of ``notebooks/`` (at small size) and fail if any cell errors.

The notebooks are found by globbing, so those of later issues are picked up automatically.
Each runs in a fresh ``python3`` kernel (nbclient) with the notebooks folder as working
directory and ``GRAINLAB_NOTEBOOK_SMALL=1``, which the notebooks read to shrink their studies.
The kernel inherits this process's environment; jupyter_client starts it with this
interpreter (``sys.executable``), so it imports the same grainlab as the tests: an installed one
as is, a development tree (``PYTHONPATH=python``) through the absolute ``PYTHONPATH`` set up by
:func:`kernel_pythonpath` (a relative entry would not survive the kernel's change of directory).
"""
from __future__ import annotations

import os
import re
import site
import sys
from pathlib import Path

import pytest

import grainlab

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
CELL_TIMEOUT_S = 300
ANSI_ESCAPE = re.compile(r"\x1b\[[0-9;]*m")


def kernel_pythonpath() -> str | None:
    """PYTHONPATH for the kernel, or None to leave it unset.

    This process's entries are made absolute (Python resolves a relative entry against the
    working directory at start-up, and the kernel starts in ``notebooks/``).  If grainlab was
    found through a plain ``sys.path`` entry that is not a site directory (a source tree added
    some other way, e.g. by a conftest), that entry is added too.  An installed grainlab needs
    nothing: the kernel runs the same interpreter and finds it in site-packages (which is not
    put on PYTHONPATH, as that would reorder ``sys.path``).
    """
    entries = [os.path.abspath(p) for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    root = os.path.dirname(os.path.dirname(os.path.abspath(grainlab.__file__)))
    site_dirs = {os.path.abspath(p) for p in site.getsitepackages() + [site.getusersitepackages()]}
    if root in map(os.path.abspath, sys.path) and root not in site_dirs and root not in entries:
        entries.insert(0, root)
    return os.pathsep.join(entries) if entries else None


# Older jupyter_core 5.x releases warn, when jupyter_client is imported (by nbclient, here inside
# the test so that this mark applies), that Jupyter's paths move to platformdirs unless
# JUPYTER_PLATFORM_DIRS is set (jupyter/jupyter_core#398).  It is about the user's Jupyter set-up,
# not grainlab, and filterwarnings = error would fail the test on it; the installed jupyter_core
# 5.9.1 no longer emits it, and no other warning reaches this process.
@pytest.mark.filterwarnings("ignore:Jupyter is migrating its paths to use standard platformdirs:DeprecationWarning")
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_executes(path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    from nbclient.exceptions import CellExecutionError

    monkeypatch.setenv("GRAINLAB_NOTEBOOK_SMALL", "1")
    pythonpath = kernel_pythonpath()
    if pythonpath is not None:
        monkeypatch.setenv("PYTHONPATH", pythonpath)

    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                                     resources={"metadata": {"path": str(NOTEBOOK_DIR)}})
    try:
        client.execute()
    except CellExecutionError as exc:
        error = ANSI_ESCAPE.sub("", str(exc))  # nbclient's message holds the cell and its traceback
    else:
        error = None
    if error is not None:
        pytest.fail(f"{path.name}: a cell raised\n{error}", pytrace=False)
