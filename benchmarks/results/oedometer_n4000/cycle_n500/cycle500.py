"""A thesis program (default: the full cycle 10 kPa -> 31.6 MPa at I = 1e-5 -> 10 kPa at I = 1e-6;
or a partial one, e.g. cycle:316.2kPa) on a fresh preparation: cycle500.py STATE N SEED [PROGRAM]."""
import json, sys, time
import grainlab
from grainlab.dem import protocols
from grainlab.dem.oedometer import run_program
state, n, seed = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
grainlab.set_num_threads(1)
base = f"/work/dlexp/cyc500/{state}_n{n}_s{seed}"
t0 = time.perf_counter()
log = lambda m: print(f"{time.perf_counter() - t0:8.1f} s  {m}", flush=True)
if state.startswith("DL"):      # the DL stages start from the finished DHi stages
    protocols.share_dhi_stages(f"/work/dlexp/cyc500/DHi_n{n}_s{seed}.prep", base + ".prep")
prep = protocols.prepare(state, n, seed, workdir=base + ".prep", progress=False)
log(f"prepared {state}: {prep.steps} steps")
prog = sys.argv[4] if len(sys.argv) > 4 else "cycle"
res = run_program(prep.simulation, prog, base + "_" + prog.replace(":", "-") + ".h5", progress=False, log=log,
                  metadata={"state": state, "n": n, "seed": seed})
print(json.dumps({"state": state, "n": n, "wall_s": time.perf_counter() - t0, "steps": res.steps}), flush=True)
