"""Readers and writers of grainlab.io on files written by other programs' libraries (tifffile,
h5py, NumPy, meshio), and the atomic writing every writer uses.

Truth: the arrays the files were written from, and Beer-Lambert evaluated here from the raw
counts; every damaged or inconsistent input must raise a named error before anything is returned.
"""
import os

import h5py
import meshio
import numpy as np
import pytest
import tifffile

from grainlab.io import (DataFileError, read_labels, read_projections, read_table_csv, read_volume, write_points_vtu,
                         write_table_csv, write_tiff)
from grainlab.io.atomic import atomic_output
from grainlab.tomo import Parallel3D

EPS32 = float(np.finfo(np.float32).eps)


def imwrite(path, data):
    """tifffile's writer as a lab's software would use it: grayscale pages (without
    photometric, a stack of 3 or 4 frames would be stored as colour planes)."""
    tifffile.imwrite(path, data, photometric="minisblack")


@pytest.fixture
def raw(rng):
    """Photon counts of 12 radiographs 9 x 11, a 5-frame flat and a 4-frame dark stack."""
    dark = rng.uniform(90, 110, (4, 9, 11))
    flat = rng.uniform(900, 1100, (5, 9, 11))
    transmission = rng.uniform(0.05, 1.0, (12, 9, 11))
    counts = dark.mean(0) + transmission * (flat.mean(0) - dark.mean(0))
    return counts, flat, dark, transmission


def write_frames(folder, name, stack):
    paths = []
    for k, frame in enumerate(stack):
        p = os.path.join(folder, f"{name}_{k}.tif")
        imwrite(p, frame.astype(np.float32))
        paths.append(p)
    return paths


def test_projections_from_single_tiffs_in_natural_order_with_flat_and_dark(tmp_path, raw):
    counts, flat, dark, transmission = raw
    write_frames(tmp_path, "proj", counts)                   # proj_0 ... proj_11: proj_10 sorts after proj_9
    imwrite(tmp_path / "flat.tif", flat.astype(np.float32))
    write_frames(tmp_path, "dark", dark)
    p = read_projections(str(tmp_path / "proj_*.tif"), flat=str(tmp_path / "flat.tif"),
                         dark=str(tmp_path / "dark_*.tif"))
    assert p.shape == (12, 9, 11) and p.dtype == np.float32
    f32 = lambda a: a.astype(np.float32).astype(np.float64)              # the files hold float32
    expected = -np.log((f32(counts) - f32(dark).mean(0)) / (f32(flat).mean(0) - f32(dark).mean(0)))
    # float32 counts (relative rounding eps32 / 2 on I, F, D of ~1e3) over a transmission >= 0.05:
    # the log's error is a few eps32 / t
    np.testing.assert_allclose(p, expected, rtol=0, atol=4 * EPS32 / 0.05)
    np.testing.assert_allclose(p, -np.log(transmission), rtol=0, atol=4 * EPS32 / 0.05)
    listed = read_projections([tmp_path / f"proj_{k}.tif" for k in range(12)], flat=tmp_path / "flat.tif",
                              dark=str(tmp_path / "dark_*.tif"))
    np.testing.assert_array_equal(listed, p)


def test_projections_from_a_stack_an_hdf5_dataset_and_npy(tmp_path, raw):
    counts, _, _, _ = raw
    line = -np.log(raw[3]).astype(np.float32)
    imwrite(tmp_path / "stack.tif", line)
    with h5py.File(tmp_path / "scan.h5", "w") as f:
        f.create_dataset("/entry/data", data=line)
    np.save(tmp_path / "scan.npy", line)
    for source in (tmp_path / "stack.tif", f"{tmp_path / 'scan.h5'}:/entry/data", tmp_path / "scan.npy"):
        np.testing.assert_array_equal(read_projections(source), line)
    g = Parallel3D(1.0, (9, 11), np.linspace(0, 180, 12, endpoint=False))
    assert read_projections(tmp_path / "stack.tif", geometry=g).shape == g.projection_shape
    with pytest.raises(DataFileError, match="12 projections of 9x11 pixels do not match the geometry's 4 angles"):
        read_projections(tmp_path / "stack.tif", geometry=Parallel3D(1.0, (9, 11), [0, 45, 90, 135]))
    with pytest.raises(DataFileError, match="no dataset '/entry/missing'"):
        read_projections(f"{tmp_path / 'scan.h5'}:/entry/missing")


def test_bad_projection_files_are_named(tmp_path, raw):
    counts, flat, dark, _ = raw
    imwrite(tmp_path / "good.tif", counts.astype(np.float32))
    data = (tmp_path / "good.tif").read_bytes()
    (tmp_path / "cut.tif").write_bytes(data[: len(data) // 2])
    with pytest.raises(DataFileError, match="cut.tif could not be read as TIF"):
        read_projections(tmp_path / "cut.tif")
    with pytest.raises(FileNotFoundError, match="no file matches"):
        read_projections(str(tmp_path / "nothing_*.tif"))
    with pytest.raises(FileNotFoundError, match="no such file"):
        read_projections(tmp_path / "absent.tif")
    imwrite(tmp_path / "small.tif", counts[0, :5].astype(np.float32))
    with pytest.raises(DataFileError, match="small.tif has images of 5x11 pixels"):
        read_projections([tmp_path / "good.tif", tmp_path / "small.tif"])
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(DataFileError, match="unknown image format"):
        read_projections(tmp_path / "notes.txt")
    nan = counts.astype(np.float32).copy()
    nan[3, 2, 1] = np.nan
    imwrite(tmp_path / "nan.tif", nan)
    with pytest.raises(DataFileError, match=r"1 NaN or inf pixels \(first at \(3, 2, 1\)\)"):
        read_projections(tmp_path / "nan.tif")
    imwrite(tmp_path / "flat.tif", flat.astype(np.float32))
    imwrite(tmp_path / "dark.tif", dark.astype(np.float32))
    low = flat.mean(0).astype(np.float32)
    low[4, 5] = 50.0                                         # a flat pixel below the dark field
    imwrite(tmp_path / "badflat.tif", low)
    with pytest.raises(ValueError, match=r"1 flat-field pixels are not above the dark field \(first at row, col "
                                         r"\(4, 5\)\)"):
        read_projections(tmp_path / "good.tif", flat=tmp_path / "badflat.tif", dark=tmp_path / "dark.tif")
    dead = counts.astype(np.float32).copy()
    dead[7, 1, 2] = 10.0                                     # below the dark level: no transmission
    imwrite(tmp_path / "dead.tif", dead)
    with pytest.raises(ValueError, match=r"1 pixels have intensity <= dark field \(first at \(7, 1, 2\)\)"):
        read_projections(tmp_path / "dead.tif", flat=tmp_path / "flat.tif", dark=tmp_path / "dark.tif")
    clipped = read_projections(tmp_path / "dead.tif", flat=tmp_path / "flat.tif", dark=tmp_path / "dark.tif",
                               clip=1e-4)
    assert clipped[7, 1, 2] == pytest.approx(-np.log(1e-4), rel=EPS32)
    with pytest.raises(ValueError, match="dark field without a flat field"):
        read_projections(tmp_path / "good.tif", dark=tmp_path / "dark.tif")
    with pytest.raises(ValueError, match="must match the detector"):
        read_projections(tmp_path / "good.tif", flat=tmp_path / "small.tif")


def test_volume_and_labels_axis_conventions(tmp_path, rng):
    """A stack's page k is z = k, rows are y, columns x; voxel [k, j, i] sits at
    origin + (i, j, k) h.  A multi-page TIFF, a glob of slices and an HDF5 dataset read alike."""
    data = rng.uniform(0, 1, (6, 7, 8)).astype(np.float32)
    imwrite(tmp_path / "vol.tif", data)
    for k, sl in enumerate(data):
        imwrite(tmp_path / f"slice_{k:02d}.tif", sl)
    with h5py.File(tmp_path / "vol.h5", "w") as f:
        f["recon"] = data
    vols = [read_volume(tmp_path / "vol.tif", 0.5, origin=(1.0, 2.0, 3.0)),
            read_volume(str(tmp_path / "slice_*.tif"), 0.5, origin=(1.0, 2.0, 3.0)),
            read_volume(f"{tmp_path / 'vol.h5'}:/recon", 0.5, origin=(1.0, 2.0, 3.0))]
    for v in vols:
        np.testing.assert_array_equal(v.data, data)
        np.testing.assert_array_equal(v.origin, [1.0, 2.0, 3.0])
    centred = read_volume(tmp_path / "vol.tif", (0.5, 0.25, 1.0))
    np.testing.assert_allclose(centred.origin, [-3.5 * 0.5, -3 * 0.25, -2.5 * 1.0])
    labels = np.zeros((6, 7, 8), dtype=np.uint16)
    labels[1:3, 2:5, 3:7] = 4
    labels[4, 0, 0] = 1
    imwrite(tmp_path / "lab.tif", labels)
    np.testing.assert_array_equal(read_labels(tmp_path / "lab.tif", shape=data.shape), labels)
    imwrite(tmp_path / "labf.tif", labels.astype(np.float32))
    assert read_labels(tmp_path / "labf.tif").dtype == np.int32
    imwrite(tmp_path / "frac.tif", labels.astype(np.float32) + 0.5)
    with pytest.raises(DataFileError, match="fractional"):
        read_labels(tmp_path / "frac.tif")
    imwrite(tmp_path / "neg.tif", labels.astype(np.int16) - 1)
    with pytest.raises(DataFileError, match="negative labels"):
        read_labels(tmp_path / "neg.tif")
    with pytest.raises(DataFileError, match=r"the labels have shape \(6, 7, 8\) \[z, y, x\], the volume \(6, 7, 9\)"):
        read_labels(tmp_path / "lab.tif", shape=(6, 7, 9))
    imwrite(tmp_path / "flat2d.tif", data[0])
    with pytest.raises(DataFileError, match="single 2-D image"):
        read_volume(tmp_path / "flat2d.tif", 1.0)


def test_tiff_writer_round_trips_and_keeps_what_exists(tmp_path, rng):
    from grainlab.tomo import Volume

    vol = Volume(rng.uniform(0, 1, (5, 6, 7)).astype(np.float32), 0.112)
    write_tiff(tmp_path / "v.tif", vol)
    with tifffile.TiffFile(tmp_path / "v.tif") as t:
        np.testing.assert_array_equal(t.asarray(), vol.data)
        assert t.imagej_metadata["spacing"] == pytest.approx(0.112)        # what Fiji reads as the z step
    labels = np.arange(5 * 6 * 7).reshape(5, 6, 7) % 300
    write_tiff(tmp_path / "l.tif", labels)
    np.testing.assert_array_equal(read_labels(tmp_path / "l.tif"), labels)
    with pytest.raises(FileExistsError, match="overwrite"):
        write_tiff(tmp_path / "v.tif", vol)
    write_tiff(tmp_path / "v.tif", np.zeros((2, 3, 4), np.float32), overwrite=True)
    assert tifffile.imread(tmp_path / "v.tif").shape == (2, 3, 4)


def test_atomic_output_keeps_the_old_file_when_the_writer_fails(tmp_path):
    target = tmp_path / "result.csv"
    target.write_text("precious")
    with pytest.raises(RuntimeError):
        with atomic_output(target, overwrite=True) as tmp:
            with open(tmp, "w") as f:
                f.write("half")
            raise RuntimeError("killed mid-write")
    assert target.read_text() == "precious"
    assert os.listdir(tmp_path) == ["result.csv"]                     # no temporary left behind
    with pytest.raises(FileNotFoundError, match="does not exist"):
        with atomic_output(tmp_path / "no" / "such" / "dir.csv"):
            pass


def test_csv_and_vtu_tables(tmp_path, rng):
    cols = {"label": np.array([3, 7, 9]), "u_x": np.array([0.1, np.nan, -2.5e-17]),
            "status": ["converged", "translation only", "not observable"]}
    write_table_csv(tmp_path / "t.csv", cols)
    back = read_table_csv(tmp_path / "t.csv")
    np.testing.assert_array_equal(back["label"], [3, 7, 9])
    np.testing.assert_array_equal(back["u_x"], cols["u_x"])               # repr round-trips every float
    assert back["status"] == cols["status"]
    with pytest.raises(FileExistsError):
        write_table_csv(tmp_path / "t.csv", cols)
    with pytest.raises(ValueError, match="different lengths"):
        write_table_csv(tmp_path / "u.csv", {"a": [1, 2], "b": [1]})
    pos = rng.normal(size=(3, 3))
    disp = rng.normal(size=(3, 3))
    write_points_vtu(tmp_path / "g.vtu", pos, [1.0, 2.0, 3.0], displacement=disp, status=np.array([0.0, 1, 3]))
    mesh = meshio.read(tmp_path / "g.vtu")
    np.testing.assert_allclose(mesh.points, pos)
    np.testing.assert_allclose(mesh.point_data["displacement"], disp)
    np.testing.assert_allclose(mesh.point_data["radius"], [1, 2, 3])
