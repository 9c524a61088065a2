"""Generate (and execute) ``notebooks/07_real_scans.ipynb``: D-DPC on a lab's files -- TIFF
radiographs with flat and dark fields and RTK geometry files -- from the files to
``grains.csv``, in Python and with ``grainlab ddpc correlate`` / ``track``.

Usage, from anywhere::

    python notebooks/make_07_real_scans.py               # full size (binning 2, 15 grains)
    python notebooks/make_07_real_scans.py --no-execute  # write the cells only

Under ``GRAINLAB_NOTEBOOK_SMALL=1`` (the test suite) a small scan runs (binning 4, 5 grains).
How it is executed (kernel, PYTHONPATH, full size): see ``notebooks/nbtools.py``.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from nbtools import code, main, md  # noqa: E402

NOTEBOOK = Path(__file__).resolve().parent / "07_real_scans.ipynb"

CELLS = [
    md(r"""
# 07 · D-DPC on your own scans: from files to `grains.csv`

A lab hands over files, not arrays: radiographs as TIFF images (raw detector counts), flat and
dark fields, a geometry file per scan, and perhaps a reconstruction with its grain labels. This
notebook walks through D-DPC on such files. So that it runs anywhere, it first **writes the
files itself** — a synthetic syringe sample (ellipsoidal grains in a tube, the sec. 2.8 set-up)
scanned by `grainlab.tomo.scanner` with photon noise, saved as a lab would save it — and then
forgets everything but the files:

1. the files: one TIFF per radiograph, flat and dark fields, RTK `ThreeDCircularProjectionGeometry`
   XML files (the exchange format of CPU cone-beam tools);
2. reading them: `grainlab.io.read_projections` (flat/dark correction), `read_rtk_geometry`;
3. the reference state from its full scan: SART with D-DPC's model, then segmentation
   (`grainlab.ddpc.pipeline.reference_from_scan`);
4. D-DPC of the deformed state from 4 projections, and the result files: `ddpc_result.h5`,
   `grains.csv`, `grains.vtu` (ParaView), a summary figure;
5. the same with the command line, `grainlab ddpc correlate`;
6. a creep series, `grainlab ddpc track` with a TOML config.

`tests/ddpc/test_pipeline.py` runs the same chain on scans rendered independently of grainlab.
"""),
    code(r"""
import json, os, subprocess, sys, tempfile, time
import numpy as np
import tifffile
import matplotlib.pyplot as plt
from IPython.display import Image, display

import grainlab
from grainlab.ddpc.experiment import ExperimentConfig, syringe_sample, reconstruction_grid, refer_to_centres
from grainlab.tomo import scanner as sc
from grainlab.io import write_rtk_geometry

SMALL = os.environ.get("GRAINLAB_NOTEBOOK_SMALL") == "1"
config = ExperimentConfig.quick() if SMALL else ExperimentConfig()   # binning 4 / 2, 5 / 15 grains
lab = tempfile.mkdtemp(prefix="grainlab-lab-")                        # the lab's folder
T0 = time.perf_counter()
print(f"grainlab {grainlab.__version__}; {config.n_grains} grains, {config.voxel_size:.3f} mm voxels")
os.chdir(lab)                 # paths below are relative to the lab's folder, as a user's would be
"""),
    md(r"""
## 1 · The lab's files

The reference state is scanned over 360° (`n_angles` radiographs); the deformed state — every
grain translated by (2.78, 0, −2.12) mm as scan 3 of the thesis, plus a rotation of up to 3° each —
with 4 radiographs at 0°, 45°, 90°, 135°. Each radiograph is a TIFF of photon counts; each scan
has its flat field (open beam) and dark field; each scan has an RTK geometry file.

RTK keeps the pixel grid in the projection images, not in the XML file, and its detector's
columns and rows are oriented so that their cross product points to the source. grainlab's
`ConeBeam3D` has the opposite handedness, so `write_rtk_geometry` describes the detector with
its rows reversed and says so (`layout.flip_rows`); `layout.to_rtk` gives the images in that
orientation, as RTK would have written them.
"""),
    code(r"""
sample = syringe_sample(config)
rng = np.random.default_rng(7)
moved = sample.rigid_motion(config.translation)
q_rot = np.zeros((config.n_grains, 6))
q_rot[:, 3:] = np.deg2rad(rng.uniform(-3, 3, (config.n_grains, 3)))
moved = moved.move_grains(q_rot)
h = config.voxel_size
geometries = {"reference": sc.thesis_geometry(np.arange(config.n_angles) * 360.0 / config.n_angles, config.binning),
              "moved": sc.thesis_geometry([0.0, 45.0, 90.0, 135.0], config.binning)}
for name, state in (("reference", sample), ("moved", moved)):
    folder = name
    os.makedirs(folder)
    scan = sc.Scanner(geometries[name], i0=config.i0, frames=config.frames, voxel_size=h,
                      subrays=config.scan_subrays).scan(state, rng, intensity=0.99 if name == "moved" else 1.0)
    layout = write_rtk_geometry(os.path.join(folder, "geometry.xml"), geometries[name])
    for k, frame in enumerate(layout.to_rtk(scan.counts)):
        tifffile.imwrite(os.path.join(folder, f"proj_{k:04d}.tif"), frame.astype(np.float32), photometric="minisblack")
    tifffile.imwrite(os.path.join(folder, "flat.tif"), layout.to_rtk(scan.flat[None])[0].astype(np.float32))
    tifffile.imwrite(os.path.join(folder, "dark.tif"), layout.to_rtk(scan.dark[None])[0].astype(np.float32))
pixel = geometries["moved"].pixel_size[0]
print("pixel size", pixel, "mm; detector", geometries["moved"].detector_shape, "; RTK layout:", layout)
print(sorted(os.listdir("moved")))
print(open(os.path.join("moved", "geometry.xml")).read()[:700], "...")
"""),
    md(r"""
## 2 · Reading them

`read_projections` takes TIFF files (a glob in natural order, a list, a multi-page TIFF) or
`"file.h5:/dataset"`, and with a flat field turns counts into line integrals
$-\log((I - D)/(F - D))$; pixels without signal or a flat field at the dark level are errors that
say how many and where. `read_rtk_geometry` maps RTK's nine parameters per projection onto
grainlab's per-angle vectors in the sample frame (RTK's fixed frame *is* grainlab's: no axis is
swapped). The geometry read back describes the same rays as the one the scan was made with.
"""),
    code(r"""
from grainlab.io import read_projections, read_rtk_geometry

moved_dir = "moved"
p4 = read_projections(os.path.join(moved_dir, "proj_*.tif"), flat=os.path.join(moved_dir, "flat.tif"),
                      dark=os.path.join(moved_dir, "dark.tif"))
g4 = read_rtk_geometry(os.path.join(moved_dir, "geometry.xml"), p4.shape[1:], pixel)
print(p4.shape, p4.dtype, f"line integrals {p4.min():.3f} .. {p4.max():.3f}")
o1, d1, _ = g4.rays(); o0, d0, _ = geometries["moved"].rays()
print("largest difference of the rays (source, direction) after the row flip:",
      np.abs(o1 - o0[:, ::-1]).max(), np.abs(d1 - d0[:, ::-1]).max())
fig, axes = plt.subplots(1, 4, figsize=(12, 3.2))
for ax, img, t in zip(axes, p4, (0, 45, 90, 135)):
    ax.imshow(img, cmap="gray_r"); ax.set_title(f"{t}° (RTK orientation)"); ax.axis("off")
plt.show()
"""),
    md(r"""
## 3 · The reference state: SART and segmentation

`reference_from_scan` reconstructs the full scan with D-DPC's own projection model (Joseph's, 2 × 2
sub-rays: one system matrix, (2.38)), stopping at the discrepancy target — 1.05 × the noise level it
estimates from the scan itself — or as soon as the decay of the residual shows that target out of
reach. It then segments the grains (Perona–Malik, three-class Otsu for the container, distance
map, one seed per h-dome, watershed) and adds the container as one more body. With a `workdir`
both are cached, and the volume and labels are written as Fiji stacks.
"""),
    code(r"""
from grainlab.ddpc import pipeline
from grainlab.plotting import plot_reconstruction

ref_dir = "reference"
p_ref, g_ref = pipeline.load_state(os.path.join(ref_dir, "proj_*.tif"), os.path.join(ref_dir, "geometry.xml"),
                                   pixel_size=pixel, flat=os.path.join(ref_dir, "flat.tif"),
                                   dark=os.path.join(ref_dir, "dark.tif"))
grid = reconstruction_grid(config)
work = "results"
os.makedirs(work)
reference = pipeline.reference_from_scan(p_ref, g_ref, grid.shape, h, workdir=work, n_grains=config.n_grains,
                                         container=True, air_columns=config.air_columns, log=print)
print(reference.grains)
plot_reconstruction(reference.volume, reference.labels)
plt.show()
"""),
    md(r"""
## 4 · D-DPC of the deformed state, and the result files

`pipeline.measure` runs `grainlab.ddpc.correlate` from rest in two passes (translations, then all
six dofs); the container's rotation about its own axis is invisible and held. The defaults are the
model that holds on real scans: Joseph's interpolated voxels, 2 × 2 integrated sub-rays, the
analytic Jacobian, the gray-level gain and offset (2.42), the noise level estimated from the
projections, and rotations held about any axis a grain is (nearly) symmetric about.
`write_results` writes the HDF5 result (with its inputs), the CSV table, the VTU point cloud and a
figure.
"""),
    code(r"""
res = pipeline.measure(reference.grains, g4, p4, container=reference.container_index)
print(res.message, "after", res.iterations, "iterations;", {s: res.status.count(s) for s in set(res.status)})
files = pipeline.write_results("results", res, reference.grains, g4, p4)
print(json.dumps(files, indent=1))
with open(files["csv"]) as f:
    for line in f.readlines()[:4]:
        print(line.rstrip()[:160])
display(Image(files["png"]))
"""),
    md(r"""
Since the files were made here, the truth is known: the applied motion, referred to each
segmented centre of mass (D-DPC's centre of rotation). Errors in voxels and degrees; the rotation
error is taken in the rotations each grain was solved for (a grain symmetric about an axis,
`res.unseen_axes`, or a translation-only one does not measure its rotation about it):
"""),
    code(r"""
from grainlab.tomo.segmentation import quality
_, truth_labels = sample.voxelise(grid.shape, h, grid.origin, supersample=1)
truth_labels = np.where(truth_labels <= config.n_grains, truth_labels, 0)
match = quality(reference.labels, truth_labels).matched - 1
true_c = np.array([g.center for g in sample.grains])
q_true = refer_to_centres(sample.grain_motions(moved), true_c, reference.grains.centres[match])
err = res.q[match] - q_true
for j, g in enumerate(match):
    if res.status[g] == "translation only":
        err[j, 3:] = np.nan
    for axis in res.unseen_axes[g]:
        err[j, 3:] -= (err[j, 3:] @ axis) * axis
print("status per grain:", [res.status[g] for g in match])
print("translation error [voxel]  mean", (err[:, :3].mean(0) / h).round(3), " std", (err[:, :3].std(0) / h).round(3))
print("rotation error [deg]       mean", np.rad2deg(np.nanmean(err[:, 3:], axis=0)).round(2),
      " std", np.rad2deg(np.nanstd(err[:, 3:], axis=0)).round(2))
"""),
    md(r"""
## 5 · The same from the command line

Every setting is an option and a key of a TOML config file. Here the reference comes as the
volume and labels the run above wrote (a reconstruction from elsewhere — RTK, spam, Fiji — comes
the same way); an existing result is never replaced without `--overwrite`.
"""),
    code(r"""
cmd = [sys.executable, "-m", "grainlab.cli", "ddpc", "correlate",
       "--reference", os.path.join(work, "reference_volume.tif"), "--labels", os.path.join(work, "reference_labels.tif"),
       "--voxel-size", str(h), "--container",
       "--projections", os.path.join(moved_dir, "proj_*.tif"), "--geometry", os.path.join(moved_dir, "geometry.xml"),
       "--pixel-size", str(pixel), "--flat", os.path.join(moved_dir, "flat.tif"), "--dark", os.path.join(moved_dir, "dark.tif"),
       "--output", "cli-results", "--quiet"]
print("grainlab ddpc correlate " + " ".join(cmd[5:]))
run = subprocess.run(cmd, capture_output=True, text=True)
print(run.stderr, run.stdout)
"""),
    md(r"""
## 6 · A creep series

`grainlab ddpc track CONFIG` runs D-DPC on each deformed state of a series in order, each
warm-started from the previous one, and writes per step the result files, and for the series
`track.csv` with cumulative and incremental motions. A killed run resumes after its last finished
step. Here the second state adds a further small motion.
"""),
    code(r"""
moved2 = moved.rigid_motion([0.02, -0.05, 0.03])
folder = "moved2"
os.makedirs(folder)
scan = sc.Scanner(geometries["moved"], i0=config.i0, frames=config.frames, voxel_size=h,
                  subrays=config.scan_subrays).scan(moved2, rng, intensity=0.99)
layout = write_rtk_geometry(os.path.join(folder, "geometry.xml"), geometries["moved"])
for k, frame in enumerate(layout.to_rtk(scan.counts)):
    tifffile.imwrite(os.path.join(folder, f"proj_{k:04d}.tif"), frame.astype(np.float32), photometric="minisblack")
tifffile.imwrite(os.path.join(folder, "flat.tif"), layout.to_rtk(scan.flat[None])[0].astype(np.float32))
tifffile.imwrite(os.path.join(folder, "dark.tif"), layout.to_rtk(scan.dark[None])[0].astype(np.float32))
config_text = f'''
output = "series"
[reference]
volume = "results/reference_volume.tif"
labels = "results/reference_labels.tif"
voxel_size = {h!r}
container = true
[detector]
pixel_size = {pixel!r}
[[steps]]
name = "step-1"
projections = "moved/proj_*.tif"
geometry = "moved/geometry.xml"
flat = "moved/flat.tif"
dark = "moved/dark.tif"
[[steps]]
name = "step-2"
projections = "moved2/proj_*.tif"
geometry = "moved2/geometry.xml"
flat = "moved2/flat.tif"
dark = "moved2/dark.tif"
'''
with open("creep.toml", "w") as f:
    f.write(config_text)
run = subprocess.run([sys.executable, "-m", "grainlab.cli", "ddpc", "track", "creep.toml", "--quiet"],
                     capture_output=True, text=True)
summary = json.loads(run.stdout)
print(run.stderr, {k: v for k, v in summary.items() if k != "output"})     # output: the folder, absolute
from grainlab.io import read_table_csv
track = read_table_csv(os.path.join("series", "track.csv"))
step2 = np.array(track["step"]) == 2
print("step 2, incremental translation [mm] over the grains: mean",
      np.round([np.mean(np.asarray(track[c])[step2][:-1]) for c in ("inc_u_x", "inc_u_y", "inc_u_z")], 4),
      "(applied: 0.02, -0.05, 0.03)")
print(f"notebook ran in {time.perf_counter() - T0:.0f} s")
"""),
]


if __name__ == "__main__":
    sys.exit(main(CELLS, NOTEBOOK, __doc__, cell_timeout=3600))
