"""Generate (and execute) ``notebooks/03_experiment.ipynb``: the sec. 2.8 experiment on the
synthetic scanner (SART, segmentation, D-DPC with 4 projections, baselines, Tables 2.3-2.5).

Usage, from anywhere::

    GRAINLAB_EXPERIMENT=/path/to/dir python notebooks/make_03_experiment.py  # reuse / write a run there
    python notebooks/make_03_experiment.py               # default run (binning 2) in a temporary folder
    python notebooks/make_03_experiment.py --no-execute  # write the cells only

Under ``GRAINLAB_NOTEBOOK_SMALL=1`` (the test suite) the small ``--quick`` configuration runs.
How it is executed (kernel, PYTHONPATH, full size): see ``notebooks/nbtools.py``.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from nbtools import code, main, md  # noqa: E402

NOTEBOOK = Path(__file__).resolve().parent / "03_experiment.ipynb"

CELLS = [
    md(r"""
# 03 · The sec. 2.8 experiment: from radiographs to grain motions

The thesis validated D-DPC on 15 limestone grains in a 10 mm polypropylene syringe, scanned in a
laboratory cone beam (source–object 1385.46 mm, source–detector 1567.04 mm, 127 µm pixels,
0.112 mm per voxel):
- scans 1 and 2 of the same state;
- scan 3 after a 3.5 mm translation in Oxz.

Here the scanner is `grainlab.tomo.scanner`: the sample is analytic (ellipsoids and a tube),
moved exactly, and its radiographs are exact line integrals with Poisson noise and a source
drift. They are made **not** by the voxel model that D-DPC uses. The pipeline
(`grainlab.ddpc.experiment.run_experiment`, CLI `grainlab ddpc experiment`) is:
1. SART of the full scan 1 (352 angles), stopped by the discrepancy principle on the noise of scans 1–2,
   with the projection model D-DPC uses (Joseph's interpolated voxels by default; the system
   matrix of SART is the D-DPC model at $q = 0$, (2.38));
2. segmentation (Perona–Malik, Otsu without the container, distance map, h-maxima seeds, watershed);
3. D-DPC from $q_0 = 0$ with 4 projections (0°, 45°, 90°, 135°) of scans 2, 3 and 4
   (scan 4 adds random per-grain rotations ≤ 3°, which the thesis did not test);
4. the baselines of Table 2.5 (ID-Track-like, DV-DIC-like) on a full reconstruction of scan 3.
"""),
    code(r"""
import os, json, tempfile, time
import matplotlib.pyplot as plt
from IPython.display import Markdown, display
from grainlab.ddpc.experiment import ExperimentConfig, run_experiment, tables_markdown, load_reference
from grainlab.plotting import plot_accuracy, plot_reconstruction

SMALL = os.environ.get("GRAINLAB_NOTEBOOK_SMALL") == "1"
workdir = os.environ.get("GRAINLAB_EXPERIMENT") or tempfile.mkdtemp(prefix="grainlab-experiment-")
if SMALL:
    config = ExperimentConfig.quick()
else:
    saved = os.path.join(workdir, "results.json")
    config = ExperimentConfig.from_dict(json.load(open(saved))["config"]) if os.path.exists(saved) else ExperimentConfig()
t0 = time.perf_counter()
results = run_experiment(config, workdir=workdir, log=None)
print(f"{workdir}: {time.perf_counter() - t0:.0f} s this time; binning {config.binning} "
      f"({config.voxel_size:.3f} mm voxels), {config.n_grains} grains")
print("noise:", json.dumps(results["noise"]))
print("SART scan 1:", json.dumps(results["sart_scan1"]))
print("segmentation:", json.dumps(results["segmentation"]))
"""),
    md(r"""
## Reconstruction and segmentation (Figs. 2.18, 2.20)

SART stops when the relative residual $\epsilon$ (2.39) reaches the noise level, or when it
no longer improves: the voxel model's discretisation error of the analytic sample can lie
above the noise. The segmentation is compared with the exact labels: each true grain gets
its best label, which yields the Dice coefficient and the splits and merges.
"""),
    code(r"""
rec, seg, _ = load_reference(os.path.join(workdir, "reference.h5"), config)
plot_reconstruction(rec["scan1"], seg["scan1"].labels, seg["scan1"].container)
plt.show()
"""),
    md(r"""
## Tables 2.3–2.5

Each cell gives the mean (standard deviation) over the grains. The "error" rows are measured
against the applied motion. This motion is referred to each grain's segmented centre of mass,
which is D-DPC's centre of rotation. Our voxels are `binning` × 0.112 mm, so the translations
in voxels are smaller than the thesis's by that factor.
"""),
    code(r"""
display(Markdown(tables_markdown(results)))
"""),
    md(r"""
## Accuracy against the number of projections and the photon count

The vertical axis $y$ (the rotation axis) is the weak direction of the thesis's chord model.
The beam is nearly parallel, so its rays almost never cross horizontal voxel faces, and the
projection of a voxel grain is a staircase in the vertical sub-voxel position (sec. 3.3). The
thesis found the same, with its largest translation errors along $Y$. Joseph's model
interpolates the voxels along each ray, so its projection moves continuously with the grain:
with it the $y$ error is as small as the others (`ExperimentConfig(method="jacobs")` runs the
chord model for comparison). The rotation errors are largest for the grains closest to spheres
or spheroids: these grains are homogeneous, so a rotation about a near-symmetry axis changes
their projections very little, and small model errors move it far.

One such model error is the sampling of each pixel. A lumped beam samples a pixel at one point,
so moving a voxelised grain by a fraction of a voxel changes how its edges are sampled, and
D-DPC explains that change with rotations of the most symmetric grains. The default run
therefore models each pixel by 2 × 2 sub-rays, in D-DPC (the integrated beam (3.27)) and in
SART (its linear form, the mean of the sub-ray line integrals), and scans with 4 × 4. On
scan 3 this brings the rotation errors from 1.0 / 2.8 / 2.0° to within 1° (the quick run
below keeps the lumped beam: at 0.448 mm voxels a pixel is as wide as a voxel and the linear
form no longer fits the data). `benchmarks/study_subvoxel_phase.py` measures how the accuracy
depends on where the translation lands between voxels.
"""),
    code(r"""
plot_accuracy(results)
plt.show()
for k, v in results["timing"].items():
    print(f"{k:>20s}: {v:7.1f} s")
"""),
]


if __name__ == "__main__":
    sys.exit(main(CELLS, NOTEBOOK, __doc__, cell_timeout=3600))
