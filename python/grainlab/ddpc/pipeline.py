"""D-DPC on a user's scans: from files to per-grain motions (thesis sec. 2.8).

The steps, each usable on its own (the CLI ``grainlab ddpc correlate`` and ``grainlab ddpc
track`` run them from a config, :mod:`grainlab.ddpc.settings`):

1. :func:`load_state` -- projections (raw radiographs with flat and dark fields, or line
   integrals) and their geometry (an RTK XML file or a grainlab HDF5 file), checked against
   each other;
2. the reference state: :func:`reference_from_volume` (a reconstruction and its labels, e.g. from
   RTK, spam or Fiji) or :func:`reference_from_scan` (SART of the full scan with the D-DPC model,
   :func:`grainlab.tomo.sart`; segmentation, :func:`grainlab.tomo.segment`; both cached);
3. :func:`measure` -- :func:`grainlab.ddpc.correlate` from rest in two passes (translations,
   then all dofs), or warm-started;
4. :func:`write_results` -- ``ddpc_result.h5`` (motions, covariances, status, inputs),
   ``grains.csv`` (:func:`grain_table`), ``grains.vtu`` (ParaView) and a summary PNG;
5. :func:`track` -- a series of deformed states, each warm-started from the previous one, with
   cumulative and incremental motions, resumable after a kill.
"""
from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ..io.atomic import atomic_output, check_target
from ..io.images import read_labels, read_projections, read_volume
from ..io.tables import write_points_vtu, write_table_csv
from ..tomo.geometry import Geometry
from ..tomo.reconstruction import SartResult, air_offset, noise_from_differences, sart
from ..tomo.segmentation import segment
from ..tomo.volume import Volume
from .correlate import STATUS, CorrelationResult, correlate
from .grains import GrainSet

__all__ = ["load_geometry", "load_state", "Reference", "reference_from_volume", "reference_from_scan",
           "measure", "grain_table", "result_paths", "write_results", "incremental_motion", "track",
           "run_correlate"]

#: File names in an output folder.
RESULT_FILES = {"h5": "ddpc_result.h5", "csv": "grains.csv", "vtu": "grains.vtu", "png": "ddpc_summary.png"}


# -- inputs -------------------------------------------------------------------------------------
def load_geometry(path, detector_shape, pixel_size=None, detector_origin=None) -> Geometry:
    """The geometry of projections of ``detector_shape`` (rows, cols): an RTK
    ThreeDCircularProjectionGeometry XML file (which needs the ``pixel_size``, kept by RTK in
    the projection images, and the ``detector_origin`` if the images are not centred) or a
    grainlab HDF5 file holding a ``/geometry`` group (:func:`grainlab.io.save_projections`)."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such geometry file")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".xml":
        from ..io.rtk import read_rtk_geometry

        if pixel_size is None:
            raise ValueError(f"{path} is an RTK geometry: RTK keeps the pixel size in the projection images, so give "
                             "it (pixel_size, --pixel-size)")
        return read_rtk_geometry(path, tuple(detector_shape), pixel_size, detector_origin)
    if ext in (".h5", ".hdf5"):
        import h5py

        from ..io.hdf5 import geometry_from_group

        try:
            with h5py.File(path, "r") as f:
                if "geometry" not in f:
                    raise ValueError(f"{path} holds no /geometry group (write one with grainlab.io.save_projections)")
                geometry = geometry_from_group(f["geometry"])
        except OSError as err:
            raise ValueError(f"{path} is not a readable HDF5 file ({err})") from err
        if tuple(geometry.vectors().detector_shape) != tuple(detector_shape):
            raise ValueError(f"the geometry in {path} is for a {geometry.vectors().detector_shape} detector, the "
                             f"projections have {tuple(detector_shape)} pixels")
        return geometry
    raise ValueError(f"{path}: unknown geometry format {ext!r} (an RTK .xml or a grainlab .h5)")


def load_state(projections, geometry, pixel_size=None, detector_origin=None, flat=None, dark=None,
               clip=None) -> tuple[np.ndarray, Geometry]:
    """(projections, geometry) of one state from files, checked: as many projections as
    angles, the detector shape of the geometry, finite values."""
    p = read_projections(projections, flat=flat, dark=dark, clip=clip)
    g = load_geometry(geometry, p.shape[1:], pixel_size, detector_origin)
    if p.shape != tuple(g.projection_shape):
        raise ValueError(f"{p.shape[0]} projections of {p.shape[1]}x{p.shape[2]} pixels for a geometry of "
                         f"{g.projection_shape[0]} angles of {g.projection_shape[1]}x{g.projection_shape[2]}")
    return p, g


# -- the reference state ------------------------------------------------------------------------
@dataclass
class Reference:
    """The reference state: the volume, its grain labels, the :class:`GrainSet` D-DPC moves,
    whether the last body is the container (all other positive voxels), and how it was made."""

    volume: Volume
    labels: np.ndarray
    grains: GrainSet
    container: bool = False
    info: dict = field(default_factory=dict)

    @property
    def container_index(self) -> int | None:
        return self.grains.n_grains - 1 if self.container else None


def reference_from_volume(volume: Volume, labels, halo: int = 1, container: bool = False,
                          info: dict | None = None) -> Reference:
    """Grains of a reconstructed ``volume`` and its ``labels`` (same shape [z, y, x], 0 =
    background).  ``halo`` grows every label into the unlabelled voxels by that many voxels
    (the partial-volume rim a threshold leaves out moves with the grain); ``container`` adds
    every other positive voxel as one more body (container wall, residual background)."""
    from skimage.segmentation import expand_labels

    if not isinstance(volume, Volume):
        raise TypeError(f"volume must be a grainlab.tomo.Volume, got {type(volume).__name__}")
    lab = np.asarray(labels)
    if lab.shape != volume.shape:
        raise ValueError(f"the labels have shape {lab.shape} and the volume {volume.shape} ([z, y, x]): they must "
                         "be the same grid")
    if not np.issubdtype(lab.dtype, np.integer):
        raise TypeError(f"labels must be integers, got dtype {lab.dtype}")
    if lab.min() < 0:
        raise ValueError("labels must be >= 0 (0 = background)")
    if lab.max() == 0:
        raise ValueError("the label image holds no grain (every voxel is 0)")
    if int(halo) != halo or halo < 0:
        raise ValueError(f"halo must be a non-negative integer, got {halo!r}")
    grown = lab.astype(np.int32)
    if halo > 0:
        grown = np.where(grown == 0, expand_labels(grown, distance=int(halo)), grown).astype(np.int32)
    if container:
        rest = (grown == 0) & (volume.data > 0)
        if not rest.any():
            raise ValueError("nothing of the volume lies outside the grains: no container body")
        grown[rest] = int(grown.max()) + 1
    grains = GrainSet.from_labels(volume.data, grown, volume.voxel_size, volume.origin)
    return Reference(volume, lab.astype(np.int32), grains, bool(container), dict(info or {}))


def _fingerprint(*parts) -> str:
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            h.update(str(p.dtype).encode() + str(p.shape).encode())
            h.update(np.ascontiguousarray(p).tobytes())
        else:
            h.update(json.dumps(p, sort_keys=True, default=str).encode())
    return h.hexdigest()[:32]


def _geometry_arrays(geometry: Geometry) -> list:
    vg = geometry.vectors()
    return [a for a in (vg.det_center, vg.det_u, vg.det_v, vg.source, vg.ray_direction) if a is not None]


def reference_from_scan(projections, geometry: Geometry, grid_shape, voxel_size, origin=None, workdir=None,
                        n_grains: int | None = None, container: bool = False, halo: int = 1,
                        method: str = "joseph", subrays: int = 2, iterations: int = 50, subsets: int = 16,
                        target: float | None = None, air_columns: int = 0, progress: bool = False,
                        log=None) -> Reference:
    """Reconstruct (SART) and segment the reference state from its full scan.

    SART uses D-DPC's projection model (``method``, ``subrays``: one system matrix, (2.38)) and
    stops at the discrepancy ``target`` -- by default 1.05 times the noise level estimated from
    the scan itself (:func:`grainlab.tomo.reconstruction.noise_from_differences`) -- or where
    that target is out of reach, or at the cap.  The segmentation seeds ``n_grains`` grains if
    given, else the most stable count.  With a ``workdir`` the reconstruction (a ``sart-*.h5``
    checkpoint while it runs: a killed run resumes from it) and the result (``reference.h5``,
    reused when the same inputs come again) are cached there, and the volume and labels written as ``reference_volume.tif`` and
    ``reference_labels.tif`` (Fiji stacks, [z, y, x]; a later run can take them as
    ``--reference`` / ``--labels``).
    """
    t0 = time.perf_counter()
    say = log or (lambda *_: None)
    p = np.asarray(projections, dtype=np.float32)
    grid = Volume(np.zeros(tuple(int(n) for n in grid_shape), dtype=np.float32), voxel_size, origin)
    settings = {"grid": list(grid.shape), "voxel_size": grid.voxel_size.tolist(), "origin": grid.origin.tolist(),
                "n_grains": n_grains, "container": bool(container), "halo": int(halo), "method": method,
                "subrays": int(subrays), "iterations": int(iterations), "subsets": int(subsets), "target": target,
                "air_columns": int(air_columns)}
    key = _fingerprint(p, *_geometry_arrays(geometry), settings)
    cache = None if workdir is None else os.path.join(workdir, "reference.h5")
    if cache is not None and os.path.exists(cache):
        cached = _load_reference(cache, key)
        if cached is not None:
            say(f"reference: reused {cache}")
            return cached
    if air_columns:
        p = p - air_offset(p, air_columns)[:, None, None]
    noise = noise_from_differences(p)
    if target is None:
        target = 1.05 * noise * np.sqrt(p.size) / float(np.linalg.norm(p.astype(np.float64)))
    # the checkpoint is named after the inputs, so another reconstruction in the same folder
    # never meets it; it goes once reference.h5 holds the result
    checkpoint = None if workdir is None else os.path.join(workdir, f"sart-{key[:12]}.h5")
    say(f"reference: SART of {p.shape[0]} projections on a {'x'.join(map(str, grid.shape))} grid "
        f"({method}, {subrays}x{subrays} sub-rays, target epsilon {100 * target:.3g} %)")
    rec: SartResult = sart(p, geometry, grid, iterations=iterations, subsets=min(int(subsets), p.shape[0]),
                           target=target, method=method, subrays=subrays, checkpoint=checkpoint, progress=progress)
    say(f"reference: {rec.message} ({rec.seconds:.0f} s)")
    t1 = time.perf_counter()
    seg = segment(rec.volume, container=container, n_grains_in_region=n_grains)
    say(f"reference: {seg.n_grains} grains segmented (h = {seg.h:.3g} voxels, threshold {seg.threshold:.4g}; "
        f"{time.perf_counter() - t1:.0f} s)")
    info = {"source": "scan", "sart": {"passes": rec.iterations, "epsilon": rec.epsilon[-1], "stopped": rec.stopped,
                                       "message": rec.message, "target": float(target), "seconds": rec.seconds,
                                       "noise_sigma": noise},
            "segmentation": {"n_grains": seg.n_grains, "h": seg.h, "threshold": seg.threshold},
            "halo": int(halo), "seconds": time.perf_counter() - t0, "fingerprint": key}
    ref = reference_from_volume(rec.volume, seg.labels, halo=halo, container=container, info=info)
    if cache is not None:
        from ..io.images import write_tiff

        _save_reference(cache, ref, key)
        # for a look in Fiji / ParaView, and to give to a later run as --reference / --labels
        write_tiff(os.path.join(workdir, "reference_volume.tif"), ref.volume, overwrite=True)
        write_tiff(os.path.join(workdir, "reference_labels.tif"), ref.labels, voxel_size=ref.volume.voxel_size,
                   overwrite=True)
        os.remove(checkpoint)
    return ref


def _save_reference(path, ref: Reference, key: str) -> None:
    import h5py

    with atomic_output(path, overwrite=True) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = "grainlab.ddpc.reference/1"
            f.attrs["fingerprint"] = key
            f.attrs["info"] = json.dumps(ref.info, default=float)
            f.attrs["container"] = ref.container
            d = f.create_dataset("volume", data=ref.volume.data, compression="gzip")
            d.attrs["voxel_size"] = ref.volume.voxel_size
            d.attrs["origin"] = ref.volume.origin
            f.create_dataset("labels", data=ref.labels, compression="gzip")


def _load_reference(path, key: str) -> Reference | None:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("fingerprint", "") != key:
                return None
            d = f["volume"]
            vol = Volume(d[()], d.attrs["voxel_size"], d.attrs["origin"])
            labels = f["labels"][()]
            info = json.loads(f.attrs["info"])
            container = bool(f.attrs["container"])
    except (OSError, KeyError, ValueError):
        return None                     # an unreadable cache is rebuilt, never trusted
    return reference_from_volume(vol, labels, halo=int(info["halo"]), container=container, info=info)


# -- measuring ----------------------------------------------------------------------------------
def measure(grains: GrainSet, geometry: Geometry, projections, q0=None, sigma: float | None = None,
            two_pass: bool = True, container: int | None = None, max_iterations: int = 60,
            progress: bool = False, **options) -> CorrelationResult:
    """D-DPC of one state (:func:`correlate` with ``options``).

    From rest (``q0`` None or zero) with ``two_pass``: translations first (rotations held), then
    all dofs -- a poor start is mostly a translation, and rotations let loose before the grains
    sit near their footprints invite secondary minima (Fig. 2.11).  ``container``: index of an
    axisymmetric container body whose rotation about e_y (its axis, invisible) is held.
    ``sigma`` None: estimated from the projections (:func:`noise_from_differences`).
    """
    n = grains.n_grains
    nd = grains.n_dofs
    hold = np.zeros((n, nd), dtype=bool)
    if container is not None:
        hold[container, 4 if nd == 6 else 2] = True
    if sigma is None:
        sigma = noise_from_differences(projections)
        if not sigma > 0:
            sigma = None        # noise-free (synthetic) data: the misfit sets the covariance
    from_rest = q0 is None or not np.any(np.asarray(q0))
    if two_pass and from_rest:
        rot = np.zeros(nd, dtype=bool)
        rot[grains.ndim:] = True
        first = correlate(grains, geometry, projections, q0=q0, sigma=sigma, max_iterations=max_iterations,
                          fixed=hold | rot, progress=progress, **options)
        q0 = first.q
    res = correlate(grains, geometry, projections, q0=q0, sigma=sigma, max_iterations=max_iterations,
                    fixed=hold if hold.any() else None, progress=progress, **options)
    if two_pass and from_rest:
        res.timing["first_pass_seconds"] = first.seconds
        res.timing["first_pass_iterations"] = first.iterations
        res.seconds += first.seconds
    return res


def grain_table(result: CorrelationResult, grains: GrainSet, q=None, covariance=None) -> dict:
    """One row per grain: label, reference centre, motion (u in length units, rotation vector in
    degrees and its angle), predicted standard deviations (sqrt of the covariance's diagonal;
    NaN where not solved for), status, size, the visibility of the least visible rotation axis
    solved for (NaN for translation-only grains) and the number of axes held.  ``q`` / ``covariance`` replace the result's (e.g.
    incremental motions)."""
    q = result.q if q is None else np.asarray(q)
    cov = result.covariance if covariance is None else np.asarray(covariance)
    nt = grains.ndim
    std = np.sqrt(np.clip(np.einsum("nii->ni", cov), 0.0, None))
    std[~np.isfinite(np.einsum("nii->ni", cov))] = np.nan
    axes = ("x", "y", "z") if nt == 3 else ("x", "z")
    cols = {"label": grains.labels.astype(np.int64)}
    for k, a in enumerate(axes):
        cols[f"{a}"] = grains.centres[:, k]
    for k, a in enumerate(axes):
        cols[f"u_{a}"] = q[:, k]
    if nt == 3:
        for k, a in enumerate(axes):
            cols[f"w_{a}_deg"] = np.rad2deg(q[:, 3 + k])
        cols["angle_deg"] = np.rad2deg(np.linalg.norm(q[:, 3:], axis=1))
    else:
        cols["w_deg"] = np.rad2deg(q[:, 2])
    for k, a in enumerate(axes):
        cols[f"std_u_{a}"] = std[:, k]
    if nt == 3:
        for k, a in enumerate(axes):
            cols[f"std_w_{a}_deg"] = np.rad2deg(std[:, 3 + k])
    else:
        cols["std_w_deg"] = np.rad2deg(std[:, 2])
    cols["status"] = list(result.status)
    cols["size"] = grains.size
    # how visible the least visible rotation solved for is (GrainSet.rotation_axes): a rotation
    # about an axis of visibility v is off by about delta / (v d) for a model error delta, so
    # grains below ~0.05 have rotations to treat with care; unseen axes: those held
    vis, _ = grains.rotation_axes()
    held = [len(a) for a in result.unseen_axes] if result.unseen_axes else [0] * grains.n_grains
    cols["rotation_visibility"] = np.array([np.nan if k == vis.shape[1] else float(v[k])
                                            for v, k in zip(np.sort(vis, axis=1), held)])
    cols["unseen_axes"] = np.array(held, dtype=np.int64)
    return cols


def result_paths(outdir, stem: str = "") -> dict:
    """The output files of one state in ``outdir`` (``stem`` prefixes them, e.g. a step name)."""
    pre = f"{stem}_" if stem else ""
    return {k: os.path.join(outdir, pre + v) for k, v in RESULT_FILES.items()}


def write_results(outdir, result: CorrelationResult, grains: GrainSet, geometry: Geometry, projections,
                  overwrite: bool = False, stem: str = "", title: str = "D-DPC", q=None, covariance=None) -> dict:
    """Write one state's results (see :data:`RESULT_FILES`); every target is checked before the
    first is written, and each is written atomically.  Returns the paths."""
    paths = result_paths(outdir, stem)
    for p in paths.values():
        check_target(p, overwrite)
    with atomic_output(paths["h5"], overwrite) as tmp:
        result.save(tmp, overwrite=True, grains=grains, geometry=geometry, projections=projections)
    table = grain_table(result, grains, q, covariance)
    write_table_csv(paths["csv"], table, overwrite)
    qq = result.q if q is None else np.asarray(q)
    nt = grains.ndim
    code = np.array([STATUS.index(s) for s in result.status], dtype=np.float64)
    fields = {"displacement": qq[:, :nt] if nt == 3 else np.c_[qq[:, 0], np.zeros(len(qq)), qq[:, 1]],
              "status": code, "label": grains.labels.astype(np.float64)}
    if nt == 3:
        fields["rotation_deg"] = np.rad2deg(qq[:, 3:])
        fields["angle_deg"] = np.rad2deg(np.linalg.norm(qq[:, 3:], axis=1))
    centres = grains.centres if nt == 3 else np.c_[grains.centres[:, 0], np.zeros(len(qq)), grains.centres[:, 1]]
    write_points_vtu(paths["vtu"], centres, 0.5 * grains.size, overwrite, **fields)
    from ..plotting.ddpc import plot_summary

    with atomic_output(paths["png"], overwrite) as tmp:
        fig = plot_summary(table, title=title)
        fig.savefig(tmp, dpi=110, format="png")
        import matplotlib.pyplot as plt

        plt.close(fig)
    return paths


# -- series -------------------------------------------------------------------------------------
def incremental_motion(q_before, q_after) -> np.ndarray:
    """Motion from one state to the next of grains whose cumulative motions about their
    reference centres x0 are ``q_before`` and ``q_after`` (n, 6): with x = R (X - x0) + x0 + u,
    the increment turns by R_after R_before^T about the grain's current centre x0 + u_before and
    moves it by u_after - u_before.  2D (n, 3): angles subtract."""
    a = np.asarray(q_before, dtype=np.float64)
    b = np.asarray(q_after, dtype=np.float64)
    out = b - a
    if a.shape[1] == 6:
        r = Rotation.from_rotvec(b[:, 3:]) * Rotation.from_rotvec(a[:, 3:]).inv()
        out[:, 3:] = r.as_rotvec()
    return out


def _settings_of(settings: dict, command: str) -> dict:
    from .settings import validate

    return validate(settings, command)


def _correlate_options(s: dict) -> dict:
    c = s["correlate"]
    return {"method": c["method"], "subrays": c["subrays"], "jacobian": c["jacobian"], "gray_affine": c["gray_affine"],
            "symmetry_tolerance": c["symmetry_tolerance"] or None, "covariance": c["covariance"]}


def _reference_inputs(s: dict):
    """Read (and check) the reference's files: ("volume", Volume, labels) or ("scan", p, g)."""
    ref, det = s["reference"], s["detector"]
    if ref["volume"] is not None:
        volume = read_volume(ref["volume"], ref["voxel_size"], ref["origin"])
        labels = read_labels(ref["labels"], shape=volume.shape)
        return "volume", volume, labels
    flat, dark = (ref["flat"], ref["dark"]) if ref["flat"] is not None else (det["flat"], det["dark"])
    p, g = load_state(ref["projections"], ref["geometry"], det["pixel_size"], det["origin"], flat, dark, det["clip"])
    return "scan", p, g


def _reference(s: dict, inputs, workdir, progress, log) -> Reference:
    ref = s["reference"]
    if inputs[0] == "volume":
        return reference_from_volume(inputs[1], inputs[2], halo=ref["halo"], container=ref["container"],
                                     info={"source": "volume", "volume": ref["volume"], "labels": ref["labels"]})
    c = s["correlate"]
    return reference_from_scan(inputs[1], inputs[2], ref["grid"], ref["voxel_size"], ref["origin"], workdir=workdir,
                               n_grains=ref["n_grains"], container=ref["container"], halo=ref["halo"],
                               method=c["method"], subrays=c["subrays"], iterations=ref["sart_iterations"],
                               subsets=ref["sart_subsets"], target=ref["sart_target"], air_columns=ref["air_columns"],
                               progress=progress, log=log)


def _counts(status) -> dict:
    return {k: status.count(k) for k in STATUS if status.count(k)}


def _set_threads(s: dict) -> None:
    if s["threads"] is not None:
        import grainlab

        grainlab.set_num_threads(s["threads"])


def run_correlate(settings: dict, progress: bool = True, log=print) -> dict:
    """``grainlab ddpc correlate``: the reference (volume + labels, or its scan: SART and
    segmentation, cached in the output folder), the deformed state's projections and geometry,
    D-DPC, and the result files.  Every setting and input file is checked, and the output files
    refused if they exist without ``overwrite``, before any long work; returns a summary."""
    t0 = time.perf_counter()
    say = log or (lambda *_: None)
    s = _settings_of(settings, "correlate")
    out = s["output"]
    paths = result_paths(out)
    if os.path.exists(out) and not os.path.isdir(out):
        raise NotADirectoryError(f"--output {out} is a file, not a folder")
    for p in paths.values():
        if os.path.exists(p) and not s["overwrite"]:
            raise FileExistsError(f"{p} exists; use --overwrite or another --output")
    _set_threads(s)
    det = s["detector"]
    ref_inputs = _reference_inputs(s)
    p, g = load_state(s["projections"], s["geometry"], det["pixel_size"], det["origin"], det["flat"], det["dark"],
                      det["clip"])
    os.makedirs(out, exist_ok=True)
    reference = _reference(s, ref_inputs, out, progress, say)
    say(f"correlate: {reference.grains.n_grains} bodies, {p.shape[0]} projections of {p.shape[1]}x{p.shape[2]}")
    res = measure(reference.grains, g, p, sigma=s["correlate"]["sigma"], two_pass=s["correlate"]["two_pass"],
                  container=reference.container_index, max_iterations=s["correlate"]["max_iterations"],
                  progress=progress, **_correlate_options(s))
    say(f"correlate: {res.message} after {res.iterations} iterations ({res.seconds:.1f} s): {_counts(res.status)}")
    files = write_results(out, res, reference.grains, g, p, overwrite=s["overwrite"], title="D-DPC: " +
                          os.path.basename(os.path.normpath(out)))
    return {"output": files, "grains": reference.grains.n_grains, "status": _counts(res.status),
            "message": res.message, "iterations": res.iterations, "a": res.a, "b": res.b, "sigma": res.sigma,
            "reference": {k: v for k, v in reference.info.items() if k != "fingerprint"},
            "seconds": round(time.perf_counter() - t0, 2)}


TRACK_FORMAT = "grainlab.ddpc.track/1"


def _step_stem(k: int, name: str) -> str:
    return f"{k + 1:03d}_{name}"


def track(settings: dict, progress: bool = True, log=print) -> dict:
    """``grainlab ddpc track``: a series of deformed states (``[[steps]]``), each solved
    warm-started from the previous one's motion.

    Writes per step ``steps/NNN_name_*`` (the result files of :func:`write_results`: cumulative
    motions since the reference, their covariances and status), and for the series
    ``track.csv`` (one row per step and grain: cumulative and incremental motions, their
    standard deviations -- the increment's as if the two steps' errors were independent -- and
    status) and ``track.json`` (the manifest).  A step is recorded in ``track.json`` once its
    files are complete: a killed run resumes after the last finished step; steps computed from
    other inputs or settings are refused unless ``overwrite``, which recomputes them all."""
    from .settings import validate

    t0 = time.perf_counter()
    say = log or (lambda *_: None)
    s = validate(settings, "track")
    out = s["output"]
    if os.path.exists(out) and not os.path.isdir(out):
        raise NotADirectoryError(f"output {out} is a file, not a folder")
    _set_threads(s)
    det = s["detector"]
    ref_inputs = _reference_inputs(s)
    states = []
    for k, step in enumerate(s["steps"]):
        flat = step.get("flat", det["flat"])
        dark = step.get("dark", det["dark"] if "flat" not in step else None)
        try:
            states.append(load_state(step["projections"], step["geometry"], det["pixel_size"], det["origin"], flat,
                                     dark, det["clip"]))
        except (ValueError, OSError) as err:
            raise type(err)(f"steps[{k}] ({step['name']}): {err}") from err
    manifest_path = os.path.join(out, "track.json")
    done = []
    if os.path.exists(manifest_path) and not s["overwrite"]:
        with open(manifest_path) as f:
            manifest = json.load(f)
        if manifest.get("format") != TRACK_FORMAT:
            raise ValueError(f"{manifest_path} is not a grainlab track manifest")
        done = manifest.get("steps", [])
    elif os.path.isdir(out) and not s["overwrite"]:
        clash = [p for k, st in enumerate(s["steps"]) for p in result_paths(os.path.join(out, "steps"),
                                                                             _step_stem(k, st["name"])).values()
                 if os.path.exists(p)] + [p for p in (os.path.join(out, "track.csv"),) if os.path.exists(p)]
        if clash:
            raise FileExistsError(f"{clash[0]} exists but {manifest_path} does not; use --overwrite or another --output")
    os.makedirs(os.path.join(out, "steps"), exist_ok=True)
    reference = _reference(s, ref_inputs, out, progress, say)
    grains = reference.grains
    options = _correlate_options(s)
    c = s["correlate"]
    key = _fingerprint(reference.info.get("fingerprint") or _fingerprint(reference.volume.data, reference.labels),
                       options, {k: c[k] for k in ("sigma", "max_iterations", "two_pass")}, s["reference"]["halo"],
                       s["reference"]["container"])
    results = []
    q_prev = None
    for k, (step, (p, g)) in enumerate(zip(s["steps"], states)):
        key = _fingerprint(key, p, *_geometry_arrays(g))
        stem = _step_stem(k, step["name"])
        files = result_paths(os.path.join(out, "steps"), stem)
        if k < len(done):
            if done[k].get("fingerprint") != key or done[k].get("name") != step["name"]:
                raise ValueError(f"step {k + 1} ({step['name']}) in {out} was computed from other inputs or settings; "
                                 "use --overwrite to recompute the series, or another --output")
            res = CorrelationResult.load(files["h5"])
            say(f"step {k + 1}/{len(states)} {step['name']}: done before ({_counts(res.status)})")
        else:
            say(f"step {k + 1}/{len(states)} {step['name']}: {p.shape[0]} projections, from "
                f"{'rest' if q_prev is None else 'the previous step'}")
            res = measure(grains, g, p, q0=q_prev, sigma=c["sigma"], two_pass=c["two_pass"],
                          container=reference.container_index, max_iterations=c["max_iterations"],
                          progress=progress, **options)
            write_results(os.path.join(out, "steps"), res, grains, g, p, overwrite=True, stem=stem,
                          title=f"D-DPC step {k + 1}: {step['name']}")
            done = done[:k] + [{"name": step["name"], "fingerprint": key, "files": files,
                                "status": _counts(res.status), "message": res.message,
                                "iterations": res.iterations, "seconds": res.seconds}]
            with atomic_output(manifest_path, overwrite=True) as tmp:
                with open(tmp, "w") as f:
                    json.dump({"format": TRACK_FORMAT, "reference": {k_: v for k_, v in reference.info.items()},
                               "steps": done}, f, indent=1, default=float)
            say(f"step {k + 1}/{len(states)} {step['name']}: {res.message} after {res.iterations} iterations "
                f"({res.seconds:.1f} s): {_counts(res.status)}")
        results.append(res)
        q_prev = res.q
    table = _track_table(results, [st["name"] for st in s["steps"]], grains)
    write_table_csv(os.path.join(out, "track.csv"), table, overwrite=True)
    return {"output": out, "steps": len(results), "grains": grains.n_grains,
            "status": [_counts(r.status) for r in results], "seconds": round(time.perf_counter() - t0, 2)}


def _track_table(results, names, grains: GrainSet) -> dict:
    rows: dict = {}
    q_prev = np.zeros_like(results[0].q)
    cov_prev = np.zeros_like(results[0].covariance)
    for k, (res, name) in enumerate(zip(results, names)):
        inc = incremental_motion(q_prev, res.q)
        cum = grain_table(res, grains)
        step = grain_table(res, grains, q=inc, covariance=res.covariance + cov_prev)
        block = {"step": np.full(grains.n_grains, k + 1), "name": [name] * grains.n_grains}
        for col, v in cum.items():
            block[col] = v
        for col, v in step.items():
            if col.startswith(("u_", "w_", "angle", "std_")):
                block["inc_" + col] = v
        for col, v in block.items():
            rows.setdefault(col, []).extend(list(v))
        q_prev, cov_prev = res.q, res.covariance
    return rows
