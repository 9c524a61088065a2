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

__all__ = ["table_4_1", "collect", "write_report", "moduli_along_runs", "TOLERANCES"]

#: The issue's agreement bands with Table 4.1 (x0 in absolute fraction, i.e. +-2 %).
TOLERANCES = {"Phi": 0.004, "z": 0.15, "x0": 0.02, "K0": 0.05}
_COLUMNS = ("Phi", "z", "z_star", "x0", "K0")


def _preparations(directories) -> dict:
    """state -> the preparation summaries (``preparations/*.json``) of one or more folders."""
    out = {}
    for directory in directories:
        for f in sorted((Path(directory) / "preparations").glob("*.json")):
            info = json.loads(f.read_text())
            if "x0_3" not in info["measures"]:           # a summary written before they were stored
                info["measures"].update(three_contact_rattlers(f.with_suffix(".h5")))
            out.setdefault(info["state"], []).append(info)
    return out


def three_contact_rattlers(source) -> dict:
    """z, z*, x0 of ``source`` (a Simulation, or the path of a saved one) with grains of fewer
    than 3 contacts counted as rattlers in frictional states (4 in frictionless ones, as always).  Our default (fewer than 2) is the one that matches
    "carrying no force": a frictional grain with 2 nearly opposite contacts does carry force
    (measured: a median 0.23 <F_N> in DLo); the thesis's x0 of 10 % in the L states is met by
    this stricter count, which is reported beside ours."""
    from .network import contact_network, find_rattlers
    from .simulation import Simulation

    sim = source if isinstance(source, Simulation) else Simulation.load(source)
    net = contact_network(sim)
    rattler = find_rattlers(net, 4 if sim.friction == 0 else 3)
    kept = net.subset(~rattler[net.i] & ~rattler[net.j])
    return {"x0_3": float(rattler.mean()), "z_3": kept.coordination(),
            "z_star_3": 2.0 * kept.size / max(1, int(np.sum(~rattler)))}


def table_4_1(directory, *more) -> list[dict]:
    """One row per prepared state: mean, std (over samples) and thesis value of each column,
    the number of samples, N, and whether each mean lies within :data:`TOLERANCES`.

    ``more``: further folders whose ``preparations/*.json`` join the samples, e.g. the
    summaries of campaigns run on other machines or in other sessions (the JSON files alone
    suffice: they hold every column).  A sample (state, N, seed) found twice is an error."""
    preps = _preparations([directory, *more])
    for state, infos in preps.items():
        keys = [(i["n"], i["seed"]) for i in infos]
        if len(set(keys)) != len(keys):
            raise ValueError(f"{state}: the same sample (N, seed) appears in more than one folder")
    rows = []
    for state in STATES:
        infos = preps.get(state)
        if not infos:
            continue
        row = {"state": state, "samples": len(infos), "n": sorted({i["n"] for i in infos}),
               "wall_time_mean": float(np.mean([i["wall_time"] for i in infos])),
               "steps_mean": float(np.mean([i["steps"] for i in infos]))}
        for col in ("x0_3", "z_3", "z_star_3"):
            v = np.array([i["measures"][col] for i in infos], float)
            row[col] = float(v.mean())
            row[col + "_std"] = float(v.std(ddof=1)) if v.size > 1 else float("nan")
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
    head = ("| state | samples | N | Phi (thesis) | z (thesis) | z* (thesis) | x0 % (thesis) | K0 (thesis) "
            "| z, z*, x0 % with < 3 contacts as rattlers |\n"
            "|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in rows:
        def cell(col, scale=1.0, digits=3):
            std = r[col + "_std"]
            spread = "" if not np.isfinite(std) else f" ± {std * scale:.{digits}f}"
            mark = "" if r.get(col + "_within", True) else " ✗"
            return f"{r[col] * scale:.{digits}f}{spread} ({r[col + '_thesis'] * scale:g}){mark}"
        lines.append(f"| {r['state']} | {r['samples']} | {','.join(map(str, r['n']))} | {cell('Phi', digits=4)} | "
                     f"{cell('z', digits=2)} | {cell('z_star', digits=2)} | {cell('x0', 100.0, 1)} | {cell('K0', digits=3)} | "
                     f"{r['z_3']:.2f}, {r['z_star_3']:.2f}, {100 * r['x0_3']:.1f} |")
    return head + "\n".join(lines) + "\n\n± = sample-to-sample standard deviation; ✗ = outside the issue's band " \
        "(Phi ±0.004, z ±0.15, x0 ±2 %, K0 ±0.05).  Rattlers: fewer than 2 force-carrying contacts " \
        "(4 without friction), recursively; the last column counts 2-contact grains as rattlers too.\n"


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


MODULI_KEYS = ("C11", "C22", "C12", "C23", "C44", "C55")


def moduli_along_runs(directory, cache=None) -> dict:
    """Elastic moduli (5.7) of every recorded state of every run: run name -> {"sigma1",
    "K0", "branch", C11 ... C55 (Pa), "agreement"} (nan where the state has a floppy mode).
    Results are cached in ``cache`` (JSON, default ``directory/moduli.json``) by run file."""
    import h5py

    from .elasticity import FloppyModeError, NotInEquilibriumError, elastic_moduli
    from .simulation import Simulation

    directory = Path(directory)
    cache = Path(cache) if cache is not None else directory / "moduli.json"
    known = json.loads(cache.read_text()) if cache.exists() else {}
    for f in sorted((directory / "runs").glob("*.h5")):
        if f.stem in known:
            continue
        with h5py.File(f, "r") as h:
            names = sorted(h["records"])
            meta = json.loads(h.attrs["metadata"])
            branches = [json.loads(h["records"][name].attrs["record"])["branch"] for name in names]
        rows = {k: [] for k in ("sigma1", "K0", "branch", "agreement", *MODULI_KEYS)}
        rows["branch"] = branches
        for name in names:
            sim = Simulation.load(f, group=f"records/{name}")
            sig = sim.stress()
            rows["sigma1"].append(float(sig[0, 0]))
            rows["K0"].append(float(0.5 * (sig[1, 1] + sig[2, 2]) / sig[0, 0]))
            try:
                m = elastic_moduli(sim)
                ti = m.ti
                for k in MODULI_KEYS:
                    rows[k].append(float(getattr(ti, k)))
                rows["agreement"].append(float(m.agreement))
            except (FloppyModeError, NotInEquilibriumError):
                for k in (*MODULI_KEYS, "agreement"):
                    rows[k].append(float("nan"))
        known[f.stem] = {"metadata": meta, **rows}
        cache.write_text(json.dumps(known))
    return known


def _moduli_curves(moduli: dict, program: str) -> dict:
    """state -> means over samples of the moduli along ``program`` (loading branch of cycle 0)."""
    by = {}
    for run in moduli.values():
        if run["metadata"]["program"] == program:
            by.setdefault(run["metadata"]["state"], []).append(run)
    out = {}
    for state, runs in by.items():
        c = {"branch": np.array(runs[0]["branch"])}
        for k in ("sigma1", "K0", *MODULI_KEYS):
            stack = np.array([r[k] for r in runs], float)
            c[k] = np.nanmean(stack, axis=0)
            c[k + "_std"] = np.nanstd(stack, axis=0, ddof=1) if len(runs) > 1 else np.zeros(stack.shape[1])
        c["C12_over_C11"] = c["C12"] / c["C11"]
        c["C11_over_C22"] = c["C11"] / c["C22"]
        c["C55_over_C44"] = c["C55"] / c["C44"]
        out[state] = c
    return out


def write_report(directory, output=None, moduli: bool = False, more_preparations=()) -> dict:
    """Tables and figures of the campaign in ``directory`` into ``output`` (default
    ``directory/report``); with ``moduli`` also the elastic moduli of every recorded state
    (Figs. 4.14, 4.23, 5.1, 5.5, 5.6; cached in ``directory/moduli.json``).
    Returns {"table": rows, "files": [...]}."""
    from ..plotting import oedometer as plots

    directory = Path(directory)
    out = Path(output) if output is not None else directory / "report"
    out.mkdir(parents=True, exist_ok=True)
    files = []
    rows = table_4_1(directory, *more_preparations)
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
        if all("K0_normal" in c for c in loading.values()):     # runs made before the measure lack it
            specs.append(("fig_4_6_K0_normal_forces", [("K0", r"$K_0$", None), ("K0_normal", r"$K_0$ of the normal forces", None)],
                          "K0 with and without the tangential forces' share"))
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
        if any(np.max(np.asarray(c.get("cycle", [0]))) > 0 for c in curves.values()):
            for name, panels, title in [
                ("fig_4_24_repeated_cycles_phi_z", [("solid_fraction", r"$\Phi$", None), ("coordination", "z", None)],
                 "Fig. 4.24"),
                ("fig_4_25_repeated_cycles_K0", [("K0", r"$K_0$", None)], "Fig. 4.25"),
            ]:
                path = out / f"{name}_{tag}.png"
                plots.figure_panels(curves, panels, path, f"{title} ({prog}; dashed: unloading, thin: reloading)")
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
    if moduli:
        mod = moduli_along_runs(directory)
        for prog in data["curves"]:
            tag = prog.replace(":", "-").replace(".", "p")
            curves = _moduli_curves(mod, prog)
            path = out / f"fig_4_23_5_1_moduli_{tag}.png"
            plots.figure_panels(curves, [("C11", r"$C_{11}$ (Pa)", None), ("C12", r"$C_{12}$ (Pa)", None),
                                         ("C22", r"$C_{22}$ (Pa)", None)], path, f"Figs. 4.23, 5.1 ({prog})")
            files.append(path)
            path = out / f"fig_5_5_5_6_anisotropy_{tag}.png"
            plots.figure_panels(curves, [("C11_over_C22", r"$C_{11}/C_{22}$", None),
                                         ("C55_over_C44", r"$C_{55}/C_{44}$", None)], path, f"Figs. 5.5, 5.6 ({prog})")
            files.append(path)
            path = out / f"fig_4_14_K0_vs_C12_C11_{tag}.png"
            plots.plot_k0_versus_ratio(curves, path)
            files.append(path)
    return {"table": rows, "files": [str(f) for f in files]}


def _loading_only(c):
    b = np.asarray(c["branch"])
    keep = (b == "loading") | (b == "initial")
    if np.asarray(c.get("cycle", np.zeros(b.size))).size == b.size:
        keep &= np.asarray(c["cycle"]) == 0
    return {k: (np.asarray(v)[keep] if isinstance(v, np.ndarray) and v.shape[:1] == b.shape else v)
            for k, v in c.items()}
