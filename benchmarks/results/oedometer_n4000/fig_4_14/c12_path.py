"""Fig. 4.14: C12/C11 (and C23... ) from the stiffness matrix at every stop of a loading run, beside
the path's incremental ratio dsigma2/dsigma1 over the next segment and K0."""
import json
import sys
import time
import grainlab
import grainlab.dem as dem
from grainlab.dem.oedometer import read_run
grainlab.set_num_threads(1)
path = sys.argv[1]
run = read_run(path)
s = run["summary"]
n = len(s["sigma1"])
rows = []
for k in range(n):
    sim = dem.Simulation.load(path, group=f"records/{k:03d}")
    t = time.perf_counter()
    at_rest = False
    try:
        m = dem.elastic_moduli(sim, verify=False)
    except dem.NotInEquilibriumError:
        sim.zero_velocities()      # a barely touching pair still closing: its dashpot, not elasticity
        at_rest = True
        m = dem.elastic_moduli(sim, verify=False)
    ti = m.ti                           # C12: the mean of C12 and C13
    s1 = float(m.stress[0, 0])
    rows.append({"record": k, "sigma1": s1, "sigma2": m.K0 * s1, "K0": m.K0,
                 "C12_over_C11": ti.C12 / ti.C11, "C11": ti.C11, "at_rest": at_rest, "wall_s": time.perf_counter() - t})
for a, b in zip(rows[:-1], rows[1:]):
    a["path_dsigma2_dsigma1"] = (b["sigma2"] - a["sigma2"]) / (b["sigma1"] - a["sigma1"])
print(json.dumps({"run": path, "rows": rows}))
for r in rows:
    print(f"| {r['sigma1']:.3g} | {r['K0']:.3f} | {r['C12_over_C11']:.3f} | {r.get('path_dsigma2_dsigma1', float('nan')):.3f} | {r['at_rest']} |", file=sys.stderr)
