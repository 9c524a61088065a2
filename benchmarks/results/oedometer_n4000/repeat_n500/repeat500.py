"""Repeated full cycles (Figs. 4.24-4.25) on N = 500, continuing a finished first cycle:
repeat500.py STATE [CYCLES]; resumable (run again to continue)."""
import json, sys, time
import grainlab
from grainlab.dem.oedometer import run_program
state = sys.argv[1]
cycles = int(sys.argv[2]) if len(sys.argv) > 2 else 4
grainlab.set_num_threads(1)
first = f"/work/dlexp/cyc500/{state}_n500_s0_cycle.h5"
out = f"/work/dlexp/rep500/{state}_n500_s0_repeat{cycles}.h5"
t0 = time.perf_counter()
log = lambda m: print(f"{time.perf_counter() - t0:8.1f} s  {m}", flush=True)
res = run_program(None, f"repeat:31.62MPa:{cycles}", out, continue_from=first, progress=False, log=log)
print(json.dumps({"state": state, "cycles": cycles, "wall_s": time.perf_counter() - t0, "steps": res.steps}), flush=True)
