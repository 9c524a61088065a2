"""Generate (and execute) ``notebooks/05_oedometer.ipynb``: the oedometer study of thesis ch. 4
from a campaign's HDF5 files.

Usage, from anywhere::

    GRAINLAB_CAMPAIGN=/path/to/campaign python notebooks/make_05_oedometer.py   # a campaign's results
    python notebooks/make_05_oedometer.py              # runs its own small campaign first
    python notebooks/make_05_oedometer.py --no-execute # write the cells only

A campaign is made by ``grainlab oedometer run`` (see README).  How it is executed (kernel,
PYTHONPATH, full size): see ``notebooks/nbtools.py``.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from nbtools import code, main, md  # noqa: E402

NOTEBOOK = Path(__file__).resolve().parent / "05_oedometer.ipynb"

CELLS = [
    md(r"""
# 05 · Oedometric compression of six initial states (thesis ch. 4)

A campaign (`grainlab oedometer run`, module `grainlab.dem.campaign`) prepares the six initial
states of sec. 4.3 from granular gases, DHi, DHo, DLi, DLo, LLi and LLo
(`grainlab.dem.protocols`).  It then loads them oedometrically with the programs of
`grainlab.dem.oedometer`:
- strain-rate control at $I = 10^{-5}$, $10^{-6}$ on unloading;
- stops at $\sigma_1 = 10\,\mathrm{kPa}\times 10^{k/2}$, each equilibrated under constant $\sigma_1$ and recorded.

Each run is one HDF5 file. This notebook reads a campaign directory and draws:
- Table 4.1 beside the thesis;
- Figs. 4.1–4.10 along the loading;
- Figs. 4.19–4.22 along the cycles.

Set `GRAINLAB_CAMPAIGN` to a campaign directory to use it. Otherwise the notebook first runs a
small campaign itself:
- 2 states (DHi, DLo), 1 sample and the partial cycle to 31.62 kPa;
- N = 300, or N = 150 under `GRAINLAB_NOTEBOOK_SMALL=1`, as set by the test suite.

Figures from a small campaign show the machinery, not the thesis's statistics.
"""),
    code(r"""
import os, time, json, tempfile
from pathlib import Path
import numpy as np
import matplotlib.pyplot as plt
from IPython.display import Markdown, display
from grainlab.dem.campaign import Campaign
from grainlab.dem import report
from grainlab.plotting import oedometer as plots

SMALL = os.environ.get("GRAINLAB_NOTEBOOK_SMALL") == "1"
directory = os.environ.get("GRAINLAB_CAMPAIGN")
if directory is None:
    directory = Path(tempfile.mkdtemp(prefix="grainlab-campaign-"))
    n = 150 if SMALL else 300
    t0 = time.perf_counter()
    campaign = Campaign(directory, "DHi,DLo", samples=1, n=n, programs="cycle:31.62kPa")
    campaign.run(workers=2, progress=False, log=None)
    print(f"small campaign ({n} grains) in {time.perf_counter() - t0:.0f} s: {directory}")
campaign = Campaign.open(directory)
print("states", campaign.states, "seeds", campaign.seeds, "programs", campaign.programs, "N =", campaign.n)
print(json.dumps(campaign.status(), indent=0)[:2000])
"""),
    md(r"""
## Table 4.1: the initial states

Columns:
- $\Phi$, $z$ (force-carrying contacts per grain), $z^* = z/(1-x_0)$ and the rattler fraction $x_0$;
- $K_0 = \sigma_2/\sigma_1$.

A grain is a rattler when it has fewer than 2 force-carrying contacts, after recursive
removal; the threshold is 4 for the frictionless DH states. Each column gives the mean over
the samples, ± their standard deviation, and then the thesis's value.
"""),
    code(r"""
rows = report.table_4_1(directory)
display(Markdown(report.table_markdown(rows)))
for r in rows:
    print(f"{r['state']}: {r['samples']} sample(s), preparation {r['steps_mean']:.3g} steps, "
          f"{r['wall_time_mean'] / 60:.1f} min per sample")
"""),
    md(r"""
## Along the loading curve (Figs. 4.2, 4.3, 4.5, 4.6, 4.8, 4.10)

Means over the samples, with their spread as error bars. Fig. 4.6 shows two estimates from
the anisotropies $\tilde c_2$ (4.12) and $\tilde f_2$ (4.14), drawn dotted and dash-dotted.
Both use (4.17) with the denominator $2 + 6(\tilde c_2 + \tilde f_2)$ that follows from
(4.16); the thesis prints $2+3(\cdot)$ (see `grainlab.dem.measures.k0_estimate`):
- dotted: the first-order $\tilde f_2 = \langle f n_1^2\rangle - \langle n_1^2\rangle$. For
  normal forces on contacts of equal length this estimate is exact.
- dash-dotted: the binned definition (4.14). It neglects the product of the two anisotropies.
"""),
    code(r"""
data = report.collect(directory)
program = "loading" if "loading" in data["curves"] else next(iter(data["curves"]))
loading = {s: report._loading_only(c) for s, c in data["curves"][program].items()}
plots.figure_panels(loading, [("solid_fraction", r"$\Phi$", None), ("coordination", "z", None),
                              ("rattler_fraction", r"$x_0$", None)], title=f"Figs. 4.2-4.3 ({program})")
plots.figure_panels(loading, [("Z2", "Z(2)", None), ("Z13", "Z(1/3)", None)], title="Fig. 4.5")
plots.plot_k0(loading)
plots.figure_panels(loading, [("c2", r"$\tilde c_2$", None), ("f2", r"$\tilde f_2$", None)], title="Figs. 4.8, 4.10")
plt.show()
"""),
    md(r"""
## Equilibration at the stops: the small "creep"

At each stop the strain-rate control is replaced by stress control of $\sigma_1$. The
equilibration then adds a small axial strain and changes $z$. Both are recorded.
"""),
    code(r"""
for s, c in loading.items():
    print(s, "creep strain per stop:", np.array2string(c["creep_strain"][1:], precision=2),
          " dz:", np.array2string((c["z_after"] - c["z_before"])[1:], precision=3))
"""),
    md(r"""
## Micro-structure of the initial states and at the highest stop (Figs. 4.1, 4.4, 4.7, 4.9, 4.17–4.18)

These panels use the first sample of each state.
"""),
    code(r"""
plots.plot_initial_arrays(data["initial"], "gap_over_d1", "z_of_gap", "h / D1", "z(h)", title="Fig. 4.1", logx=True)
plots.plot_initial_arrays(data["initial"], "gap_over_d1", "c2_of_gap", "h / D1", r"$\tilde c_2(h)$",
                          title="Fig. 4.9 (initial states)", logx=True)
plots.plot_initial_arrays(data["peak"], "force_pdf_edges", "force_pdf", r"$f = F_N/\langle F_N\rangle$", "pdf",
                          title="Fig. 4.4 (highest stop)", centres=True)
state = "DLo" if "DLo" in data["initial"] else next(iter(data["initial"]))
plots.plot_fabric_histogram(data["initial"][state], title=f"Fig. 4.7: {state}, initial state")
if "mobilisation_mean" in data["peak"][state]:
    plots.plot_mobilisation(data["peak"][state], title=f"Figs. 4.17-4.18: {state}, highest stop")
plt.show()
"""),
    md(r"""
## Cycles (Figs. 4.19, 4.21, 4.22)

Unloading branches are dashed with open markers. According to the thesis:
- $\Phi$ is nearly reversible on a cycle, but $z$ is not;
- $K_0$ exceeds 1 on unloading in the well-coordinated DH states.
"""),
    code(r"""
cycles = {p: c for p, c in data["curves"].items() if any((np.asarray(x["branch"]) == "unloading").any() for x in c.values())}
for prog, curves in cycles.items():
    plots.figure_panels(curves, [("void_ratio", "e", None), ("coordination", "z", None)], title=f"Fig. 4.19 ({prog})")
    plots.figure_panels(curves, [("K0", r"$K_0$", plots.K0_ESTIMATES)], title=f"Fig. 4.21 ({prog})")
    plots.figure_panels(curves, [("c2", r"$\tilde c_2$", None), ("f2", r"$\tilde f_2$", None)], title=f"Fig. 4.22 ({prog})")
    for s, c in curves.items():
        b = np.asarray(c["branch"])
        print(f"{prog} {s}: Phi {c['solid_fraction'][0]:.4f} -> {c['solid_fraction'][-1]:.4f}, "
              f"z {c['coordination'][0]:.3f} -> {c['coordination'][-1]:.3f}, K0 after unloading {c['K0'][-1]:.3f}")
plt.show()
"""),
]


if __name__ == "__main__":
    sys.exit(main(CELLS, NOTEBOOK, __doc__, cell_timeout=3600))
