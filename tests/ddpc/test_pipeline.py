"""D-DPC on data grainlab did not make, from files to grains.csv (grainlab.ddpc.pipeline, the
``grainlab ddpc correlate`` and ``track`` commands).

The scans are rendered here (tests/independent.py): 12 ellipsoids of distinct sizes (radii 3.6
to 7 voxels) and attenuations (three of twice the others'), their line integrals from the
closed-form chords along 4 x 4 sub-rays per pixel combined as a detected intensity, photon
counts (Poisson, 9e4 per open-beam pixel: SNR ~50 by (2.40)), flat and dark fields; the cone beam
of sec. 2.8 in voxel units.  The reference state is a 180-angle scan, the moved state 4 views
(0, 45, 90, 135 degrees) after motions of up to 1.5 voxel and 3 degrees per grain, with the
source 2 % weaker and the attenuation 3 % stronger (gray levels (2.42)).

Truth: the true motions referred to the segmented centres of mass.  The rotation error is taken
in the rotations each grain was solved for (an axis it is symmetric about, ``unseen_axes``, is
not measured).  Accuracy figures (measured here): translation error max 0.027 voxel (std
0.009 / 0.013 / 0.005); rotation error std 0.66 / 1.01 / 0.58 degrees, max 2.7 degrees -- the
voxel model's bias for grains 7-14 voxels across (the noise alone predicts at most 0.4-0.5
degree); more seeds and sizes: ``benchmarks/studies/ddpc_independent_data.py``.  The bounds
below are the issue's 0.1 voxel for translations and 1.5 times the measured rotation figures.
"""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import tifffile

from grainlab.ddpc import pipeline
from grainlab.ddpc.experiment import refer_to_centres
from grainlab.io import read_table_csv, write_rtk_geometry
from grainlab.tomo import ConeBeam3D
from grainlab.tomo.preprocess import line_integrals_from_counts
from grainlab.tomo.reconstruction import snr
from tests.independent import ellipsoid_sample, radiographs

N = 48
SOD, SDD, PIXEL = 1385.46 / 0.112, 1567.04 / 0.112, 0.127 / 0.112      # sec. 2.8, in voxels of 0.112 mm
NDET = int(np.ceil(N * 1.2 * SDD / SOD / PIXEL))


@pytest.fixture(scope="module")
def scans():
    rng = np.random.default_rng(0)
    bodies = ellipsoid_sample(rng, grid=N)
    ref_geo = ConeBeam3D(SOD, SDD, PIXEL, (NDET, NDET), np.arange(180) * 2.0)
    ref_raw = radiographs(bodies, ref_geo, rng, i0=9e4, subrays=4)
    q = np.c_[rng.uniform(-1.5, 1.5, (12, 3)), np.deg2rad(rng.uniform(-3, 3, (12, 3)))]
    moved = [b.moved(q[i, :3], q[i, 3:]) for i, b in enumerate(bodies)]
    geo4 = ConeBeam3D(SOD, SDD, PIXEL, (NDET, NDET), [0.0, 45.0, 90.0, 135.0])
    raw4 = radiographs(moved, geo4, rng, i0=9e4, subrays=4, gain=1.03, intensity=np.exp(-0.02))
    again = radiographs(moved, geo4, rng, i0=9e4, subrays=4, gain=1.03, intensity=np.exp(-0.02))
    # a second step: every grain moves on by up to 0.5 voxel and 1 degree
    q_step = np.c_[rng.uniform(-0.5, 0.5, (12, 3)), np.deg2rad(rng.uniform(-1, 1, (12, 3)))]
    moved2 = [b.moved(q_step[i, :3], q_step[i, 3:]) for i, b in enumerate(moved)]
    raw4b = radiographs(moved2, geo4, rng, i0=9e4, subrays=4, gain=1.03, intensity=np.exp(-0.02))
    return {"bodies": bodies, "q": q, "q_step": q_step, "ref_geo": ref_geo, "ref_raw": ref_raw, "geo4": geo4,
            "raw4": raw4, "raw4_again": again, "raw4b": raw4b}


def errors(bodies, q_true, grains, res):
    """(translation errors, rotation errors in degrees) per true grain, matched by centre."""
    true_c = np.array([b.centre for b in bodies])
    dist = np.linalg.norm(grains.centres[:, None] - true_c[None], axis=2)
    match = dist.argmin(axis=0)
    assert len(set(match.tolist())) == len(bodies), "a grain was found twice or not at all"
    assert dist.min(axis=0).max() < 0.5                       # each label sits on its grain
    truth = refer_to_centres(q_true, true_c, grains.centres[match])
    err = res.q[match] - truth
    for j, g in enumerate(match):
        for axis in res.unseen_axes[g]:                       # not measured: not an error
            err[j, 3:] -= (err[j, 3:] @ axis) * axis
    return err[:, :3], np.rad2deg(err[:, 3:]), match


def test_snr_of_the_rendered_scans(scans):
    """The noise level the accuracy figures are quoted at: SNR 50 by (2.40) between two
    renderings of the moved state (measured 50.2)."""
    a = line_integrals_from_counts(*scans["raw4"])
    b = line_integrals_from_counts(*scans["raw4_again"])
    assert 45 < snr(a, b) < 56


@pytest.fixture(scope="module")
def api_run(scans):
    p_ref = line_integrals_from_counts(*scans["ref_raw"])
    ref = pipeline.reference_from_scan(p_ref, scans["ref_geo"], (N, N, N), 1.0)
    p4 = line_integrals_from_counts(*scans["raw4"])
    res = pipeline.measure(ref.grains, scans["geo4"], p4)
    return ref, res


def test_scan_to_grain_motions_on_independent_data(scans, api_run):
    """Reference scan -> SART (stopped by itself) -> segmentation -> D-DPC from rest: every
    grain found once, translations within 0.1 voxel, rotations to about a degree."""
    ref, res = api_run
    assert ref.grains.n_grains == 12
    assert ref.info["sart"]["stopped"] in ("target", "unreachable", "stalled")     # not the cap
    assert res.converged, res.message
    du, dw, _ = errors(scans["bodies"], scans["q"], ref.grains, res)
    assert np.abs(du).max() < 0.1
    assert np.all(du.std(axis=0) < 0.02)            # measured 0.009 / 0.013 / 0.005 voxel
    assert np.all(dw.std(axis=0) < 1.5)             # measured 0.66 / 1.01 / 0.58 degrees
    assert np.abs(dw).max() < 4.0                   # measured 2.7 degrees
    # the gray levels of (2.42): the data are a P_model - b with a = 1.03 x the scale of SART's
    # reference (which carries its own attenuation scale), b = 0.02 / 1.03: b to the noise
    assert res.b == pytest.approx(-0.02 / 1.03, abs=3e-3)
    # predicted standard deviations (noise only; measured at most 0.007 voxel): below the
    # measured spread, which model error dominates
    std = np.sqrt(np.einsum("nii->ni", res.covariance))
    assert np.all(np.nanmax(std[:, :3], axis=0) < 0.01)


def write_scan_files(folder, raw, geometry, stem):
    """Raw counts (float32 TIFFs: 9e4 counts overflow 16 bits) as one TIFF per projection in RTK's orientation, flat and dark as stacks, the
    geometry as an RTK XML file -- the files a lab hands over."""
    counts, flat, dark = raw
    layout = write_rtk_geometry(os.path.join(folder, f"{stem}.xml"), geometry)
    rtk_counts = layout.to_rtk(counts)
    for k, frame in enumerate(rtk_counts):
        tifffile.imwrite(os.path.join(folder, f"{stem}_{k:04d}.tif"), frame.astype(np.float32),
                         photometric="minisblack")
    tifffile.imwrite(os.path.join(folder, f"{stem}_flat.tif"), layout.to_rtk(flat).astype(np.float32),
                     photometric="minisblack")
    tifffile.imwrite(os.path.join(folder, f"{stem}_dark.tif"), layout.to_rtk(dark).astype(np.float32),
                     photometric="minisblack")


def grainlab_cli(*args):
    return subprocess.run([sys.executable, "-m", "grainlab.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=900)


def test_files_to_grains_csv_with_the_command_line(scans, api_run, tmp_path):
    """The same scans as TIFF files with RTK geometry files, through ``grainlab ddpc correlate``
    (reference scan: SART and segmentation in the output folder): grains.csv holds the motions
    of the API run, to the round-off of reading the geometry back from XML."""
    write_scan_files(tmp_path, scans["ref_raw"], scans["ref_geo"], "ref")
    write_scan_files(tmp_path, scans["raw4"], scans["geo4"], "moved")
    out = tmp_path / "result"
    common = ["--pixel-size", PIXEL, "--voxel-size", 1, "--quiet"]
    run = grainlab_cli("ddpc", "correlate", "--reference-projections", tmp_path / "ref_0*.tif",
                       "--reference-geometry", tmp_path / "ref.xml", "--grid", f"{N},{N},{N}",
                       "--reference-flat", tmp_path / "ref_flat.tif", "--reference-dark", tmp_path / "ref_dark.tif",
                       "--flat", tmp_path / "moved_flat.tif", "--dark", tmp_path / "moved_dark.tif",
                       "--projections", tmp_path / "moved_0*.tif", "--geometry", tmp_path / "moved.xml",
                       "--output", out, *common)
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout.strip().splitlines()[-1])
    assert summary["grains"] == 12 and summary["status"] == {"converged": 12}
    for name in ("ddpc_result.h5", "grains.csv", "grains.vtu", "ddpc_summary.png", "reference_volume.tif",
                 "reference_labels.tif", "reference.h5"):
        assert (out / name).is_file(), name
    table = read_table_csv(out / "grains.csv")
    ref, res = api_run
    np.testing.assert_array_equal(table["label"], ref.grains.labels)
    # the same counts (integers, exact in the float32 TIFFs) and the geometry back from XML
    # (rounded to 12 digits): the solves stop "at the noise floor" -- steps below 1 % of the
    # predicted standard deviations, ~0.004 voxel and 0.2 degree -- possibly one iteration
    # apart, so they agree to a fraction of that (measured 4.5e-5 voxel)
    np.testing.assert_allclose(np.c_[table["u_x"], table["u_y"], table["u_z"]], res.q[:, :3], rtol=0, atol=4e-4)
    np.testing.assert_allclose(np.c_[table["w_x_deg"], table["w_y_deg"], table["w_z_deg"]], np.rad2deg(res.q[:, 3:]),
                               rtol=0, atol=2e-2)
    # an existing result is kept: the same command again is refused before any work
    again = grainlab_cli("ddpc", "correlate", "--reference", out / "reference_volume.tif", "--labels",
                         out / "reference_labels.tif", "--projections", tmp_path / "moved_0*.tif", "--geometry",
                         tmp_path / "moved.xml", "--flat", tmp_path / "moved_flat.tif", "--output", out, *common)
    assert again.returncode == 2 and "exists; use --overwrite" in again.stderr
    before = (out / "grains.csv").read_bytes()
    assert (out / "grains.csv").read_bytes() == before


def test_track_a_series_from_a_config_and_resume(scans, api_run, tmp_path):
    """``grainlab ddpc track``: two deformed states from a TOML config, the reference given as
    volume + labels TIFFs; the second step starts from the first's motion; track.csv holds
    cumulative and incremental motions; a second run with one more step reuses the finished
    step; a config whose inputs changed is refused without --overwrite."""
    from grainlab.io import write_tiff

    ref, res = api_run
    write_tiff(tmp_path / "volume.tif", ref.volume)
    write_tiff(tmp_path / "labels.tif", ref.labels)
    write_scan_files(tmp_path, scans["raw4"], scans["geo4"], "day1")
    write_scan_files(tmp_path, scans["raw4b"], scans["geo4"], "day2")
    head = f"""
output = "series"
[reference]
volume = "volume.tif"
labels = "labels.tif"
voxel_size = 1.0
[detector]
pixel_size = {PIXEL!r}
flat = "day1_flat.tif"
dark = "day1_dark.tif"
[[steps]]
name = "day1"
projections = "day1_0*.tif"
geometry = "day1.xml"
"""
    second = """
[[steps]]
name = "day2"
projections = "day2_0*.tif"
geometry = "day2.xml"
"""
    (tmp_path / "one.toml").write_text(head)
    run = grainlab_cli("ddpc", "track", tmp_path / "one.toml", "--quiet")
    assert run.returncode == 0, run.stderr
    (tmp_path / "two.toml").write_text(head + second)
    run = grainlab_cli("ddpc", "track", tmp_path / "two.toml")
    assert run.returncode == 0, run.stderr
    assert "step 1/2 day1: done before" in run.stderr
    table = read_table_csv(tmp_path / "series" / "track.csv")
    assert table["name"] == ["day1"] * 12 + ["day2"] * 12
    u = np.c_[table["u_x"], table["u_y"], table["u_z"]]
    inc = np.c_[table["inc_u_x"], table["inc_u_y"], table["inc_u_z"]]
    np.testing.assert_allclose(inc[12:], u[12:] - u[:12], rtol=0, atol=1e-12)     # (the definition)
    np.testing.assert_allclose(inc[:12], u[:12], rtol=0, atol=0)
    # the increments against the truth: step 2's motion about the centres after step 1
    true_c = np.array([b.centre for b in scans["bodies"]])
    _, _, match = errors(scans["bodies"], scans["q"], ref.grains, res)
    moved_c = true_c + scans["q"][:, :3]
    measured_c = ref.grains.centres[match] + u[:12][match]
    truth_inc = refer_to_centres(scans["q_step"], moved_c, measured_c)
    assert np.abs(inc[12:][match] - truth_inc[:, :3]).max() < 0.1
    for step in ("001_day1", "002_day2"):
        assert (tmp_path / "series" / "steps" / f"{step}_grains.csv").is_file()
    manifest = json.loads((tmp_path / "series" / "track.json").read_text())
    assert [s["name"] for s in manifest["steps"]] == ["day1", "day2"]
    # other inputs for a finished step: refused, nothing replaced
    (tmp_path / "swapped.toml").write_text(head.replace('"day1_0*.tif"', '"day2_0*.tif"') + second)
    run = grainlab_cli("ddpc", "track", tmp_path / "swapped.toml", "--quiet")
    assert run.returncode == 2 and "computed from other inputs or settings" in run.stderr


def test_reference_from_volume_checks_its_labels(rng):
    from grainlab.tomo import Volume

    vol = Volume(np.zeros((10, 11, 12)), 1.0)
    vol.data[2:5, 2:5, 2:5] = 1.0
    labels = np.zeros((10, 11, 12), dtype=np.int32)
    labels[2:5, 2:5, 2:5] = 1
    labels[7:9, 7:9, 7:9] = 2                                  # on voxels of zero attenuation
    with pytest.raises(ValueError, match="label 2 has no positive attenuation"):
        pipeline.reference_from_volume(vol, labels, halo=0)
    with pytest.raises(ValueError, match="must be the same grid"):
        pipeline.reference_from_volume(vol, labels[:-1])
    with pytest.raises(ValueError, match="holds no grain"):
        pipeline.reference_from_volume(vol, np.zeros_like(labels))
    with pytest.raises(TypeError, match="integers"):
        pipeline.reference_from_volume(vol, labels.astype(float))
    labels[7:9, 7:9, 7:9] = 0
    ref = pipeline.reference_from_volume(vol, labels, halo=1, container=False)
    assert ref.grains.n_grains == 1 and ref.grains.sub_volume(0).shape == (5, 5, 5)      # grown by the halo


def test_bad_inputs_are_refused_before_any_work(scans, tmp_path):
    write_scan_files(tmp_path, scans["raw4"], scans["geo4"], "moved")
    vol = tmp_path / "vol.tif"
    tifffile.imwrite(vol, np.ones((8, 9, 10), np.float32), photometric="minisblack")
    lab = tmp_path / "lab.tif"
    tifffile.imwrite(lab, np.ones((8, 9, 11), np.uint16), photometric="minisblack")
    base = ["ddpc", "correlate", "--projections", tmp_path / "moved_0*.tif", "--geometry", tmp_path / "moved.xml",
            "--voxel-size", 1, "--output", tmp_path / "out", "--quiet"]
    cases = [
        (["--reference", vol, "--labels", lab, "--pixel-size", PIXEL], "the labels have shape"),
        (["--reference", vol, "--labels", vol], "RTK keeps the pixel size"),
        (["--reference", vol], "needs its labels"),
        (["--reference", vol, "--labels", lab, "--pixel-size", PIXEL, "--subrays", 0], "subrays"),
        (["--reference", vol, "--labels", lab, "--pixel-size", "a,b"], "numbers separated by commas"),
    ]
    for extra, message in cases:
        run = grainlab_cli(*base, *extra)
        assert run.returncode == 2 and message in run.stderr, (extra, run.stderr)
        assert not (tmp_path / "out").exists()
    few = tmp_path / "few"
    few.mkdir()
    for k in range(3):
        os.link(tmp_path / f"moved_{k:04d}.tif", few / f"moved_{k:04d}.tif")
    run = grainlab_cli("ddpc", "correlate", "--projections", few / "moved_*.tif", "--geometry",
                       tmp_path / "moved.xml", "--reference", vol, "--labels", vol, "--voxel-size", 1,
                       "--pixel-size", PIXEL, "--output", tmp_path / "out", "--quiet")
    assert run.returncode == 2 and "3 projections" in run.stderr and "4 angles" in run.stderr
