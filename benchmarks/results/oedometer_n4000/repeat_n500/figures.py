"""Figs. 4.24-4.25 and the per-cycle table from the repeated-cycle summaries in this folder.

    python figures.py            # reads *_repeat*.json, writes fig_4_24_*.png, fig_4_25_*.png
    python figures.py RUN.h5 ... # first writes RUN's summary as <state>_n<N>_s<seed>_repeat<K>.json

A summary is {"state", "n", "seed", "program", "friction", "summary"}: `read_run(...)["summary"]`,
the measures at every stop, in order.
"""
import json
import sys
from pathlib import Path

import numpy as np

from grainlab.plotting.oedometer import figure_panels

HERE = Path(__file__).resolve().parent


def dump(run_file):
    from grainlab.dem.oedometer import read_run
    run = read_run(run_file)
    prog = run["program"]
    state, n, seed = Path(run_file).name.split("_")[:3]        # <state>_n<N>_s<seed>_..., as repeat500.py names it
    n, seed = int(n[1:]), int(seed[1:])
    summary = {k: (np.asarray(v).tolist() if not isinstance(v, list) else v) for k, v in run["summary"].items()}
    summary["branch"] = [b.decode() if isinstance(b, bytes) else str(b) for b in run["summary"]["branch"]]
    out = HERE / f"{state}_n{n}_s{seed}_repeat{prog['cycles']}.json"
    out.write_text(json.dumps({"state": state, "n": n, "seed": seed, "program": prog, "friction": run["friction"],
                               "summary": summary}))
    return out


def main(argv):
    for run_file in argv:
        print("wrote", dump(run_file))
    curves = {}
    for f in sorted(HERE.glob("*_repeat*.json")):
        d = json.loads(f.read_text())
        curves[d["state"]] = {k: np.asarray(v) for k, v in d["summary"].items()}
    print("| state | cycle | Φ at 10 kPa before | Φ at 31.6 MPa | Φ at 10 kPa after | z before | z at peak | z after | K0 at peak | K0 after |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for state, c in curves.items():
        sigma, branch, cycle = c["sigma1"], c["branch"], c["cycle"].astype(int)
        start = 0
        for k in range(cycle.max() + 1):
            mine = np.nonzero(cycle == k)[0]
            peak = mine[np.argmax(sigma[mine])]
            end = mine[-1]
            if branch[end] != "unloading":
                break
            print(f"| {state} | {k + 1} | {c['solid_fraction'][start]:.4f} | {c['solid_fraction'][peak]:.4f} | "
                  f"{c['solid_fraction'][end]:.4f} | {c['coordination'][start]:.2f} | {c['coordination'][peak]:.2f} | "
                  f"{c['coordination'][end]:.2f} | {c['K0'][peak]:.3f} | {c['K0'][end]:.3f} |")
            start = end
    figure_panels(curves, [("solid_fraction", r"$\Phi$", None), ("coordination", "z", None)],
                  HERE / "fig_4_24_repeated_cycles_phi_z.png", "Fig. 4.24, N = 500 (dashed: unloading, thin: reloading)")
    figure_panels(curves, [("K0", r"$K_0$", None)], HERE / "fig_4_25_repeated_cycles_K0.png",
                  "Fig. 4.25, N = 500 (dashed: unloading, thin: reloading)")


if __name__ == "__main__":
    main(sys.argv[1:])
