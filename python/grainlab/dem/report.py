"""Tables and figures of thesis chapter 4 from a campaign directory (:mod:`.campaign`).

:func:`table_4_1` compares the prepared initial states with Table 4.1 (mean and sample-to-
sample spread over the seeds); :func:`collect` averages the run summaries of each state and
program over the samples; :func:`write_report` writes the tables (Markdown + JSON) and the
figures (PNG) that ``grainlab oedometer report`` produces.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .oedometer import read_run
from .protocols import STATES, TABLE_4_1

__all__ = ["table_4_1", "collect", "write_report", "TOLERANCES"]

#: The issue's agreement bands with Table 4.1 (x0 in absolute fraction, i.e. +-2 %).
TOLERANCES = {"Phi": 0.004, "z": 0.15, "x0": 0.02, "K0": 0.05}
_COLUMNS = ("Phi", "z", "z_star", "x0", "K0")


def _preparations(directory: Path) -> dict:
    out = {}
    for f in sorted((directory / "preparations").glob("*.json")):
        info = json.loads(f.read_text())
        out.setdefault(info["state"], []).append(info)
    return out


def table_4_1(directory) -> list[dict]:
    """One row per prepared state: mean, std (over samples) and thesis value of each column,
    the number of samples, N, and whether each mean lies within :data:`TOLERANCES`."""
    preps = _preparations(Path(directory))
    rows = []
    for state in STATES:
        infos = preps.get(state)
        if not infos:
            continue
        row = {"state": state, "samples": len(infos), "n": sorted({i["n"] for i in infos}),
               "wall_time_mean": float(np.mean([i["wall_time"] for i in infos])),
               "steps_mean": float(np.mean([i["steps"] for i in infos]))}
        for col in _COLUMNS:
            v = np.array([i["measures"][col] for i in infos], float)
            row[col] = float(v.mean())
            row[col + "_std"] = float(v.std(ddof=1)) if v.size > 1 else float("nan")
            row[col + "_thesis"] = TABLE_4_1[state][col]
            if col in TOLERANCES:
                row[col + "_within"] = bool(abs(row[col] - TABLE_4_1[state][col]) <= TOLERANCES[col])
        rows.append(row)
    return rows


def table_markdown(rows) -> str:
    head = ("| state | samples | N | Phi (thesis) | z (thesis) | z* (thesis) | x0 % (thesis) | K0 (thesis) |\n"
            "|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        def cell(col, scale=1.0, digits=3):
            std = r[col + "_std"]
            spread = "" if not np.isfinite(std) else f" ± {std * scale:.{digits}f}"
            mark = "" if r.get(col + "_within", True) else " ✗"
            return f"{r[col] * scale:.{digits}f}{spread} ({r[col + '_thesis'] * scale:g}){mark}"
        lines.append(f"| {r['state']} | {r['samples']} | {','.join(map(str, r['n']))} | {cell('Phi', digits=4)} | "
                     f"{cell('z', digits=2)} | {cell('z_star', digits=2)} | {cell('x0', 100.0, 1)} | {cell('K0', digits=3)} |")
    return head + "\n".join(lines) + "\n\n± = sample-to-sample standard deviation; ✗ = outside the issue's band " \
        "(Phi ±0.004, z ±0.15, x0 ±2 %, K0 ±0.05).\n"


def collect(directory) -> dict:
    """program -> state -> the run summaries averaged over samples (``<key>_std`` the spread),
    and ``initial``: state -> the record-0 arrays of the first sample (z(h), fabric ...),
    ``peak``: state -> the arrays at the highest stop of the first sample."""
    directory = Path(directory)
    by = {}
    first = {}
    for f in sorted((directory / "runs").glob("*.h5")):
        run = read_run(f)
        meta = run["metadata"]
        by.setdefault(meta["program"], {}).setdefault(meta["state"], []).append(run)
    curves = {}
    for prog, states in by.items():
        curves[prog] = {}
        for state, runs in states.items():
            runs = sorted(runs, key=lambda r: r["metadata"]["seed"])
            first.setdefault(state, runs[0])
            keys = [k for k in runs[0]["summary"] if k != "branch"]
            lengths = {len(r["summary"]["target"]) for r in runs}
            if len(lengths) != 1:
                raise ValueError(f"{state} {prog}: samples with different numbers of records")
            c = {"branch": runs[0]["summary"]["branch"], "samples": len(runs)}
            for k in keys:
                stack = np.array([r["summary"][k] for r in runs], float)
                c[k] = stack.mean(axis=0)
                c[k + "_std"] = stack.std(axis=0, ddof=1) if len(runs) > 1 else np.zeros(stack.shape[1])
            curves[prog][state] = c
    initial = {s: r["records"][0] for s, r in first.items()}
    peak = {}
    for s, r in first.items():
        k = int(np.argmax(r["summary"]["target"]))
        peak[s] = r["records"][k]
    return {"curves": curves, "initial": initial, "peak": peak, "first_runs": first}


def write_report(directory, output=None) -> dict:
    """Tables and figures of the campaign in ``directory`` into ``output`` (default
    ``directory/report``); returns {"table": rows, "files": [...]}."""
    from ..plotting import oedometer as plots

    directory = Path(directory)
    out = Path(output) if output is not None else directory / "report"
    out.mkdir(parents=True, exist_ok=True)
    files = []
    rows = table_4_1(directory)
    if rows:
        (out / "table_4_1.md").write_text(table_markdown(rows))
        (out / "table_4_1.json").write_text(json.dumps(rows, indent=1))
        files += [out / "table_4_1.md", out / "table_4_1.json"]
    data = collect(directory)
    for prog, curves in data["curves"].items():
        tag = prog.replace(":", "-").replace(".", "p")
        loading = {s: _loading_only(c) for s, c in curves.items()}
        specs = [
            ("fig_4_2_solid_fraction", [("solid_fraction", r"$\Phi$", None)], "Fig. 4.2"),
            ("fig_4_3_coordination", [("coordination", "z", None), ("rattler_fraction", r"$x_0$", None)], "Fig. 4.3"),
            ("fig_4_5_force_moments", [("Z2", "Z(2)", None), ("Z13", "Z(1/3)", None)], "Fig. 4.5"),
            ("fig_4_8_fabric_c2", [("c2", r"$\tilde c_2$", None)], "Fig. 4.8"),
            ("fig_4_10_force_anisotropy_f2", [("f2", r"$\tilde f_2$", None)], "Fig. 4.10"),
            ("creep_strain", [("creep_strain", "axial strain of the equilibration", None),
                              ("z_after", "z after equilibration", "z_before")], "equilibration at the stops"),
        ]
        for name, panels, title in specs:
            path = out / f"{name}_{tag}.png"
            plots.figure_panels(loading, panels, path, f"{title} ({prog}, loading)", unloading=False)
            files.append(path)
        path = out / f"fig_4_6_K0_{tag}.png"
        plots.plot_k0(loading, path)
        files.append(path)
        if any((np.asarray(c["branch"]) == "unloading").any() for c in curves.values()):
            for name, panels, title in [
                ("fig_4_19_cycle_e_z", [("void_ratio", "e", None), ("coordination", "z", None)], "Fig. 4.19"),
                ("fig_4_21_cycle_K0", [("K0", r"$K_0$", plots.K0_ESTIMATES)], "Fig. 4.21 (dotted, dash-dot: (4.17))"),
                ("fig_4_22_cycle_c2_f2", [("c2", r"$\tilde c_2$", None), ("f2", r"$\tilde f_2$", None)], "Fig. 4.22"),
            ]:
                path = out / f"{name}_{tag}.png"
                plots.figure_panels(curves, panels, path, f"{title} ({prog}; dashed: unloading)")
                files.append(path)
    if data["initial"]:
        init = data["initial"]
        for name, args in [
            ("fig_4_1_z_of_gap", ("gap_over_d1", "z_of_gap", "h / D1", "z(h)", "Fig. 4.1 (initial states)")),
            ("fig_4_9_c2_of_gap", ("gap_over_d1", "c2_of_gap", "h / D1", r"$\tilde c_2(h)$", "Fig. 4.9 (initial states)")),
        ]:
            path = out / f"{name}.png"
            plots.plot_initial_arrays(init, *args[:4], path=path, title=args[4], logx=True)
            files.append(path)
        path = out / "fig_4_4_force_pdf_peak.png"
        plots.plot_initial_arrays(data["peak"], "force_pdf_edges", "force_pdf", r"$f = F_N/\langle F_N\rangle$", "pdf",
                                  path=path, title="Fig. 4.4 (highest stop)", centres=True)
        files.append(path)
        state = "DLo" if "DLo" in init else next(iter(init))
        path = out / f"fig_4_7_fabric_{state}.png"
        plots.plot_fabric_histogram(init[state], path, f"Fig. 4.7: |n1| histogram, {state} initial state")
        files.append(path)
        frictional = {s: a for s, a in data["peak"].items() if "mobilisation_mean" in a}
        if frictional:
            state = "DLo" if "DLo" in frictional else next(iter(frictional))
            path = out / f"fig_4_17_18_mobilisation_{state}.png"
            plots.plot_mobilisation(frictional[state], path, f"Figs. 4.17-4.18: {state}, highest stop")
            files.append(path)
    return {"table": rows, "files": [str(f) for f in files]}


def _loading_only(c):
    b = np.asarray(c["branch"])
    keep = (b == "loading") | (b == "initial")
    if np.asarray(c.get("cycle", np.zeros(b.size))).size == b.size:
        keep &= np.asarray(c["cycle"]) == 0
    return {k: (np.asarray(v)[keep] if isinstance(v, np.ndarray) and v.shape[:1] == b.shape else v)
            for k, v in c.items()}
