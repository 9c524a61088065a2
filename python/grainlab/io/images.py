"""Reading a lab's images: projections, flat and dark fields, reconstructed volumes and labels
(TIFF, HDF5, NumPy), and writing volumes and labels as TIFF.

Sources (``source`` of every reader):

* one file: a TIFF (``.tif``, ``.tiff``; a multi-page TIFF is a stack), a NumPy ``.npy``;
* ``"file.h5:/path/to/dataset"``: one dataset of an HDF5 file (``.h5``, ``.hdf5``, ``.hdf``,
  ``.nxs``);
* a glob pattern (``"scan/proj_*.tif"``): every matching file, in natural order (``proj_2``
  before ``proj_10``);
* a list of paths, in the order given.

Axis conventions (those of grainlab, Fiji/ImageJ stacks and spam alike): a stack's first index
is the page.  Projections are ``(n_angles, rows, cols)``: page k is the radiograph at the k-th
angle of the geometry, its rows run along the detector's ``det_v`` and its columns along
``det_u``.  Volumes and labels are ``[z, y, x]``: page k is the slice z = k, rows are y (the
rotation axis e_y) and columns are x; voxel ``[k, j, i]`` is centred at
``origin + (i h_x, j h_y, k h_z)`` (:class:`grainlab.tomo.Volume`).  A volume reconstructed by
RTK (an ITK image of identity direction) and saved as a TIFF stack reads with RTK's origin and
spacing as ``origin`` and ``voxel_size``.
"""
from __future__ import annotations

import glob as _glob
import os
import re

import numpy as np

from ..tomo.preprocess import line_integrals_from_counts
from ..tomo.volume import Volume
from .atomic import atomic_output

__all__ = ["DataFileError", "read_images", "read_projections", "read_volume", "read_labels", "write_tiff"]

_HDF5 = re.compile(r"^(?P<file>.+\.(?:h5|hdf5|hdf|nxs|nx5|he5)):(?P<dataset>.*)$", re.IGNORECASE)
_TIFF = (".tif", ".tiff")


class DataFileError(ValueError):
    """A file that cannot be read as what it should be (names the file and the problem)."""


def _natural_key(path: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path)]


def _files(source) -> list[str]:
    """The file list a source names (see the module docstring)."""
    if isinstance(source, (list, tuple)):
        if not source:
            raise DataFileError("the list of files is empty")
        return [os.fspath(p) for p in source]
    src = os.fspath(source)
    if _HDF5.match(src) or os.path.exists(src):
        return [src]
    if any(ch in src for ch in "*?["):
        found = sorted(_glob.glob(src), key=_natural_key)
        if not found:
            raise FileNotFoundError(f"no file matches {src!r}")
        return found
    raise FileNotFoundError(f"{src}: no such file")


def _read_one(path: str) -> np.ndarray:
    m = _HDF5.match(path)
    if m:
        import h5py

        file, dataset = m.group("file"), m.group("dataset") or "/"
        if not os.path.exists(file):
            raise FileNotFoundError(f"{file}: no such file")
        try:
            with h5py.File(file, "r") as f:
                if dataset not in f:
                    raise DataFileError(f"{file} has no dataset {dataset!r} (it holds: {', '.join(f.keys())})")
                node = f[dataset]
                if not isinstance(node, h5py.Dataset):
                    raise DataFileError(f"{file}:{dataset} is a group, not a dataset")
                return node[()]
        except OSError as err:
            raise DataFileError(f"{file} is not a readable HDF5 file ({err})") from err
    if not os.path.exists(path):
        raise FileNotFoundError(f"{path}: no such file")
    ext = os.path.splitext(path)[1].lower()
    try:
        if ext in _TIFF:
            import tifffile

            return tifffile.imread(path)
        if ext == ".npy":
            return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError, IndexError, KeyError) as err:     # tifffile's TiffFileError is a ValueError
        raise DataFileError(f"{path} could not be read as {ext[1:].upper()} (truncated or not that format: "
                            f"{err})") from err
    raise DataFileError(f"{path}: unknown image format {ext!r} (TIFF, .npy or 'file.h5:/dataset')")


def read_images(source, what: str = "images") -> np.ndarray:
    """Every image of ``source`` as one array: 2-D files are stacked, 3-D files (stacks)
    concatenated along their first axis.  Raises naming the file whose shape breaks the stack."""
    parts, shape, first = [], None, None
    for path in _files(source):
        a = np.asarray(_read_one(path))
        if a.dtype.kind not in "iufb":
            raise DataFileError(f"{path} holds {a.dtype} data, not numbers")
        if a.ndim == 2:
            a = a[None]
        if a.ndim != 3 or a.size == 0:
            raise DataFileError(f"{path} holds an array of shape {a.shape}, not a 2-D image or a stack of them")
        if shape is None:
            shape, first = a.shape[1:], path
        elif a.shape[1:] != shape:
            raise DataFileError(f"{what}: {path} has images of {a.shape[1]}x{a.shape[2]} pixels, {first} of "
                                f"{shape[0]}x{shape[1]}")
        parts.append(a)
    return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=0)


def read_projections(source, flat=None, dark=None, clip: float | None = None, geometry=None,
                     dtype=np.float32) -> np.ndarray:
    """Projections ``(n_angles, rows, cols)`` from files.

    With a ``flat`` field the images are raw radiographs and become line integrals
    ``-log((I - dark) / (flat - dark))`` (:func:`grainlab.tomo.preprocess.line_integrals_from_counts`);
    ``flat`` and ``dark`` are sources as well, one frame or a stack (averaged); ``dark``
    defaults to 0.  Without ``flat`` the stored values are taken as projections already.
    ``clip`` floors the transmission of pixels with no signal instead of raising.  With a
    ``geometry`` the stack must have its projection shape.  Non-finite pixels are an error.
    """
    images = read_images(source, "projections").astype(np.float64)
    if not np.all(np.isfinite(images)):
        bad = ~np.isfinite(images)
        raise DataFileError(f"the projections hold {int(bad.sum())} NaN or inf pixels (first at "
                            f"{tuple(int(i) for i in np.argwhere(bad)[0])})")
    if geometry is not None:
        expected = tuple(geometry.projection_shape)
        if images.shape != expected:
            raise DataFileError(f"{images.shape[0]} projections of {images.shape[1]}x{images.shape[2]} pixels do not "
                                f"match the geometry's {expected[0]} angles of {expected[1]}x{expected[2]}")
    if flat is None:
        if dark is not None:
            raise ValueError("a dark field without a flat field: give the flat field too, or neither")
        return images.astype(dtype)
    f = read_images(flat, "flat field")
    d = None if dark is None else read_images(dark, "dark field")
    return line_integrals_from_counts(images, f, d, clip=clip, dtype=dtype)


def read_volume(source, voxel_size, origin=None, dtype=np.float32) -> Volume:
    """A reconstructed volume ``[z, y, x]`` (a multi-page TIFF, a glob or list of 2-D slices
    taken as z = 0, 1, ..., an HDF5 dataset or a ``.npy``) on the grid of ``voxel_size``
    (scalar or (h_x, h_y, h_z)) and ``origin`` (centre of voxel [0, 0, 0], (x, y, z); default:
    the grid centred on the rotation axis, as RTK's applications centre theirs)."""
    data = read_images(source, "volume slices")
    if data.shape[0] == 1:
        raise DataFileError("the volume is a single 2-D image; a 3-D volume needs a stack of slices")
    data = data.astype(dtype)
    if not np.all(np.isfinite(data)):
        raise DataFileError(f"the volume holds {int(np.sum(~np.isfinite(data)))} NaN or inf voxels")
    return Volume(data, voxel_size, origin)


def read_labels(source, shape=None) -> np.ndarray:
    """A label image ``[z, y, x]`` (0 = background, 1..n grains; spam, Fiji/MorphoLibJ and
    scikit-image write them so) as int32; with ``shape`` it must match (e.g. the volume's).
    Float files holding whole numbers are accepted; negative or fractional labels are not."""
    lab = read_images(source, "label slices")
    if lab.shape[0] == 1:
        raise DataFileError("the labels are a single 2-D image; a 3-D label image needs a stack of slices")
    if lab.dtype.kind == "f":
        if not np.all(np.isfinite(lab)) or np.any(lab != np.rint(lab)):
            raise DataFileError("the label image holds fractional or non-finite values: labels are whole numbers")
    if lab.dtype.kind == "b":
        lab = lab.astype(np.uint8)
    if lab.min() < 0:
        raise DataFileError(f"the label image holds negative labels (min {lab.min()}); 0 is the background")
    if lab.max() > np.iinfo(np.int32).max:
        raise DataFileError(f"label {lab.max()} does not fit an int32")
    if shape is not None and lab.shape != tuple(shape):
        raise DataFileError(f"the labels have shape {lab.shape} [z, y, x], the volume {tuple(shape)}")
    return lab.astype(np.int32)


def write_tiff(path, data, voxel_size=None, overwrite: bool = False) -> None:
    """A volume ([z, y, x] floats; a :class:`Volume` carries its voxel size) or a label image
    (integers) as a multi-page TIFF that Fiji opens with its voxel size (ImageJ hyperstack;
    labels above 65 535 as a plain 32-bit TIFF).  Written atomically; an existing file is kept
    unless ``overwrite``."""
    import tifffile

    if isinstance(data, Volume):
        voxel_size = data.voxel_size if voxel_size is None else voxel_size
        data = data.data
    a = np.asarray(data)
    if a.ndim not in (2, 3) or a.size == 0:
        raise ValueError(f"write_tiff takes a 2-D image or a [z, y, x] stack, got shape {a.shape}")
    if a.dtype.kind in "iub":
        if a.min() < 0:
            raise ValueError("negative labels cannot be written as an unsigned TIFF")
        a = a.astype(np.uint16 if a.max() < 2 ** 16 else np.uint32)
    else:
        a = a.astype(np.float32)
    options = {}
    imagej = a.dtype != np.uint32
    if voxel_size is not None:
        h = np.broadcast_to(np.asarray(voxel_size, dtype=np.float64).reshape(-1), (3,))
        options["resolution"] = (1.0 / h[0], 1.0 / h[1])
        if imagej:
            options["metadata"] = {"spacing": float(h[2]), "unit": "unit", "axes": "ZYX" if a.ndim == 3 else "YX"}
    elif imagej:
        options["metadata"] = {"axes": "ZYX" if a.ndim == 3 else "YX"}
    with atomic_output(path, overwrite) as tmp:
        tifffile.imwrite(tmp, a, imagej=imagej, photometric="minisblack", **options)
