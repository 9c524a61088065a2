"""Elastic moduli: assembly + factorisation + 6 solves, and the sparse solver choice, in one run.

For each size N, the dense frictional packing of benchmarks/dem_packings.py (cached).  Those
packs are relaxed, not equilibrated to the sec. 4.3 criteria, so they are taken with
require_equilibrium=False and min_contacts=3 (the relaxed packs hold a few clusters of 2- and
3-contact grains that are mechanisms; an equilibrated pack has none).  The structure of K~ --
what the timings depend on -- is that of any dense pack of the same size.

Timed, median of --repeat runs, each solver in its own process:
  assembly   grainlab.dem.stiffness_matrix's C++ assembly of K (CSR, OpenMP); the whole call
             (contact network from the engine, rattlers, assembly) is stiffness_matrix_s
  factor     factorisation of the Jacobi-scaled K~ (6n - 3 dofs)
  solves     the 6 right-hand sides -L^T of (5.7) and the Schur complement
for PARDISO (MKL, pypardiso), CHOLMOD (SuiteSparse 4.4, cvxopt) and SuperLU (SciPy), and the
relative difference of their C; total_s = stiffness_matrix_s + factor_s + solves_s.  One JSON
line per (N, solver) and a summary line.

    PYTHONPATH=$PWD/python:$PWD python benchmarks/bench_elasticity.py --sizes 4000,13500
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from dem_packings import dense_packing  # noqa: E402

from grainlab.dem import elasticity as el  # noqa: E402


def scaled_blocks(k: el.StiffnessMatrix):
    """As elastic_moduli does (grain block 0 grounded): K~, L, k scaled, and the strain scale."""
    ks, s, _ = el._scaled_system(k, 0)
    ng = 6 * k.grains.size - 3
    return ks[:ng, :ng].tocsc(), ks[ng:, :ng], ks[ng:, ng:].toarray(), s[ng:]


def worker(n: int, solver: str, repeat: int) -> dict:
    """Time one solver on one size (run in its own process: BLAS/OpenMP thread pools of the
    other solvers, left spinning or holding memory, would otherwise slow it)."""
    sim = dense_packing(n, verbose=False)
    build, assembly = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        k = el.stiffness_matrix(sim, require_equilibrium=False, min_contacts=3)
        build.append(time.perf_counter() - t0)
        assembly.append(k.assembly_seconds)
    kt, lmat, kk, unscale = scaled_blocks(k)
    rhs = lmat.T.toarray()
    factor_t, solve_t = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        factor = el._SOLVER_CLASSES[solver](kt)
        t1 = time.perf_counter()
        x = factor.solve(rhs)
        schur = kk - lmat @ x
        t2 = time.perf_counter()
        factor_t.append(t1 - t0)
        solve_t.append(t2 - t1)
        del factor
    c = schur * np.outer(1 / unscale, 1 / unscale) / k.volume
    a, f, s = statistics.median(assembly), statistics.median(factor_t), statistics.median(solve_t)
    return {"bench": "elastic_moduli", "n_grains": n, "n_active": int(k.grains.size), "dofs": int(kt.shape[0]),
            "nnz": int(kt.nnz), "solver": solver, "assembly_s": a, "stiffness_matrix_s": statistics.median(build),
            "factor_s": f, "solves_s": s, "total_s": statistics.median(build) + f + s, "factor_times": factor_t, "solve_times": solve_t,
            "C11": float(c[0, 0]), "C": c.tolist()}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="4000,13500")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--superlu-max", type=int, default=4000, help="largest N for SuperLU (slow, memory hungry)")
    ap.add_argument("--worker", nargs=2, metavar=("N", "SOLVER"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        print(json.dumps(worker(int(args.worker[0]), args.worker[1], args.repeat)), flush=True)
        return
    summary = {}
    for n in (int(x) for x in args.sizes.split(",")):
        dense_packing(n, verbose=False)          # build the cached pack once, outside the timings
        solvers = [s for s in el.available_solvers() if s != "superlu" or n <= args.superlu_max]
        results = {}
        for name in solvers:
            out = subprocess.run([sys.executable, __file__, "--worker", str(n), name, "--repeat", str(args.repeat)],
                                 check=True, capture_output=True, text=True).stdout
            results[name] = json.loads(out.strip().splitlines()[-1])
        ref = np.array(results[solvers[0]].pop("C"))
        for name in solvers[1:]:
            c = np.array(results[name].pop("C"))
            results[name][f"C_rel_diff_vs_{solvers[0]}"] = float(np.max(np.abs(c - ref)) / np.max(np.abs(ref)))
        fastest = min(solvers, key=lambda q: results[q]["total_s"])
        for name in solvers:
            print(json.dumps(results[name]), flush=True)
            summary[f"{n}_{name}_total_s"] = results[name]["total_s"]
            summary[f"{n}_{name}_vs_{fastest}"] = results[name]["total_s"] / results[fastest]["total_s"]
    print(json.dumps({"bench": "elastic_moduli_summary", **summary}), flush=True)


if __name__ == "__main__":
    main()
