"""Elastic moduli: assembly + factorisation + 6 solves, and the sparse solver choice, in one run.

For each size N, the dense frictional packing of benchmarks/dem_packings.py (cached).  Those
packs are relaxed, not equilibrated to the sec. 4.3 criteria, so they are taken with
require_equilibrium=False and min_contacts=3 (the relaxed packs hold a few clusters of 2- and
3-contact grains that are mechanisms; an equilibrated pack has none).  The structure of K~ --
what the timings depend on -- is that of any dense pack of the same size.

Timed, median of --repeat runs (interleaved between solvers):
  assembly   grainlab.dem.stiffness_matrix's C++ assembly of K (CSR, OpenMP)
  factor     factorisation of the Jacobi-scaled K~ (6n - 3 dofs)
  solves     the 6 right-hand sides -L^T of (5.7) and the Schur complement
for PARDISO (MKL, pypardiso), CHOLMOD (SuiteSparse 4.4, cvxopt) and SuperLU (SciPy), and the
relative difference of their C.  One JSON line per (N, solver) and a summary line.

    PYTHONPATH=$PWD/python:$PWD python benchmarks/bench_elasticity.py --sizes 4000,13500
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from dem_packings import dense_packing  # noqa: E402

from grainlab.dem import elasticity as el  # noqa: E402


def scaled_blocks(k: el.StiffnessMatrix):
    """As elastic_moduli does: ground grain 0's translations, Jacobi scaling, K~ and L."""
    g = 6 * k.grains.size
    keep = np.arange(3, g + 6)
    kr = (k.matrix + el._floppy_penalty(k)).tocsr()[keep][:, keep].tocsr()
    s = 1.0 / np.sqrt(kr.diagonal())
    ks = (sp.diags(s) @ kr @ sp.diags(s)).tocsr()
    ng = g - 3
    return ks[:ng, :ng].tocsc(), ks[ng:, :ng], ks[ng:, ng:].toarray(), s[ng:]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="4000,13500")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--superlu-max", type=int, default=4000, help="largest N for SuperLU (slow, memory hungry)")
    args = ap.parse_args()
    summary = {}
    for n in (int(x) for x in args.sizes.split(",")):
        sim = dense_packing(n, verbose=False)
        assembly = []
        for _ in range(args.repeat):
            k = el.stiffness_matrix(sim, require_equilibrium=False, min_contacts=3)
            assembly.append(k.assembly_seconds)
        kt, lmat, kk, unscale = scaled_blocks(k)
        rhs = lmat.T.toarray()
        solvers = [s for s in el.available_solvers() if s != "superlu" or n <= args.superlu_max]
        times = {s: {"factor": [], "solves": []} for s in solvers}
        moduli = {}
        for r in range(args.repeat):
            for name in (solvers if r % 2 == 0 else solvers[::-1]):
                t0 = time.perf_counter()
                factor = el._SOLVER_CLASSES[name](kt)
                t1 = time.perf_counter()
                x = factor.solve(rhs)
                schur = kk - lmat @ x
                t2 = time.perf_counter()
                times[name]["factor"].append(t1 - t0)
                times[name]["solves"].append(t2 - t1)
                moduli[name] = schur * np.outer(1 / unscale, 1 / unscale) / k.volume
                del factor
        ref = moduli[solvers[0]]
        a = statistics.median(assembly)
        for name in solvers:
            f, s = statistics.median(times[name]["factor"]), statistics.median(times[name]["solves"])
            line = {"bench": "elastic_moduli", "n_grains": n, "n_active": int(k.grains.size),
                    "dofs": int(kt.shape[0]), "nnz": int(kt.nnz), "solver": name, "assembly_s": a,
                    "factor_s": f, "solves_s": s, "total_s": a + f + s,
                    "C_rel_diff_vs_" + solvers[0]: float(np.max(np.abs(moduli[name] - ref)) / np.max(np.abs(ref))),
                    "factor_times": times[name]["factor"], "solve_times": times[name]["solves"]}
            print(json.dumps(line), flush=True)
            summary[f"{n}_{name}_total_s"] = a + f + s
        fastest = min(solvers, key=lambda q: summary[f"{n}_{q}_total_s"])
        for name in solvers:
            summary[f"{n}_{name}_vs_{fastest}"] = summary[f"{n}_{name}_total_s"] / summary[f"{n}_{fastest}_total_s"]
    print(json.dumps({"bench": "elastic_moduli_summary", **summary}), flush=True)


if __name__ == "__main__":
    main()
