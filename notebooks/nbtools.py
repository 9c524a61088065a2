"""Shared machinery of the notebook generators (``make_*.py``): cell constructors, stable cell
ids, and execution in a ``python3`` kernel with the notebooks folder as working directory.

If the source tree holds a built extension (``python/grainlab/_core*.so``, the development
build of ``build/dev``), ``python/`` is put first on the kernel's ``PYTHONPATH``; otherwise the
installed grainlab is used.  ``GRAINLAB_NOTEBOOK_SMALL`` is removed from the kernel's
environment so that committed notebooks show the full-size results.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent
REPO = HERE.parent


def md(text: str):
    return new_markdown_cell(text.strip("\n"))


def code(text: str):
    return new_code_cell(text.strip("\n"))


def build(cells) -> nbformat.NotebookNode:
    nb = new_notebook(cells=cells)
    for i, cell in enumerate(nb.cells):          # stable ids: regenerating gives the same file
        cell.id = f"cell-{i:02d}"
    nb.metadata["kernelspec"] = {"display_name": "Python 3 (ipykernel)", "language": "python", "name": "python3"}
    nb.metadata["language_info"] = {"name": "python"}
    return nb


def kernel_env() -> dict:
    env = dict(os.environ)
    env.pop("GRAINLAB_NOTEBOOK_SMALL", None)
    src = REPO / "python"
    if list((src / "grainlab").glob("_core*.so")) + list((src / "grainlab").glob("_core*.pyd")):
        parts = [str(src)] + [os.path.abspath(p) for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]
        env["PYTHONPATH"] = os.pathsep.join(parts)
    return env


def execute(nb: nbformat.NotebookNode, timeout: int = 600) -> None:
    from nbclient import NotebookClient

    client = NotebookClient(nb, timeout=timeout, kernel_name="python3", record_timing=False,
                            resources={"metadata": {"path": str(HERE)}})
    client.execute(env=kernel_env())


def main(cells, notebook: Path, description: str, argv=None, cell_timeout: int = 600) -> int:
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--no-execute", action="store_true", help="write the notebook without executing it")
    parser.add_argument("-o", "--output", type=Path, default=notebook, help="output path (default: %(default)s)")
    args = parser.parse_args(argv)
    nb = build(cells)
    if not args.no_execute:
        t = time.perf_counter()
        execute(nb, cell_timeout)
        print(f"executed in {time.perf_counter() - t:.1f} s")
    nbformat.validate(nb)
    nbformat.write(nb, args.output)
    print(f"wrote {args.output}")
    return 0
