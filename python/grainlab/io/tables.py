"""Per-grain tables for other programs: CSV (a spreadsheet, pandas, MATLAB) and VTU point clouds
(ParaView: grain centres with vector fields, Glyph by ``radius``)."""
from __future__ import annotations

import csv

import numpy as np

from .atomic import atomic_output
from .mesh import write_grains_vtu

__all__ = ["write_table_csv", "read_table_csv", "write_points_vtu"]


def _columns(columns: dict) -> tuple[list[str], int]:
    names = list(columns)
    if not names:
        raise ValueError("a table needs at least one column")
    lengths = {len(np.atleast_1d(v)) for v in columns.values()}
    if len(lengths) != 1:
        raise ValueError(f"columns of different lengths: {sorted(lengths)}")
    return names, lengths.pop()


def write_table_csv(path, columns: dict, overwrite: bool = False) -> None:
    """One row per entry of the (equal-length) ``columns``, header = their names; floats with
    17 significant digits (round-trip exact), NaN written as ``nan``.  Atomic."""
    names, n = _columns(columns)
    values = [np.atleast_1d(np.asarray(columns[k])) for k in names]
    with atomic_output(path, overwrite) as tmp:
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(names)
            for i in range(n):
                row = []
                for v in values:
                    x = v[i]
                    if isinstance(x, (float, np.floating)):
                        row.append(repr(float(x)))
                    elif isinstance(x, (np.integer, int, np.bool_, bool)):
                        row.append(str(int(x)))
                    else:
                        row.append(str(x))
                w.writerow(row)


def read_table_csv(path) -> dict:
    """A CSV written by :func:`write_table_csv`: columns as float arrays where every entry is a
    number, else as lists of strings."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        raise ValueError(f"{path} is empty")
    header, body = rows[0], rows[1:]
    out = {}
    for k, name in enumerate(header):
        col = [r[k] for r in body]
        try:
            out[name] = np.array([float(x) for x in col])
        except ValueError:
            out[name] = col
    return out


def write_points_vtu(path, positions, radii, overwrite: bool = False, **point_data) -> None:
    """Points (grain centres) with a ``radius`` and any (N,) or (N, 3) numeric fields as a VTU
    (meshio), atomically."""
    with atomic_output(path, overwrite) as tmp:
        write_grains_vtu(tmp, positions, radii, **point_data)
