"""The sec. 2.8 experiment on the synthetic scanner: Tables 2.3-2.5 from radiographs.

Scans (all made by :class:`grainlab.tomo.scanner.Scanner`, i.e. exact line integrals of moved
analytic grains, not by the D-DPC model):

1. full scan (352 angles over 360 degrees) of the reference state;
2. the same state again, source 2 % weaker (gray-level drift);
3. the sample translated by 3.5 mm in Oxz, (2.78, 0, -2.12) mm as measured by VDIC in (2.47);
4. (beyond the thesis) scan 3's translation plus a random rotation of <= 3 degrees per grain.

Pipeline: SART of scan 1 stopped by the discrepancy principle on the noise of scans 1-2
(2.40)-(2.41); segmentation (Fig. 2.19) with the container removed; grains (+ the container and
residual background as one more body); D-DPC with 4 projections (0, 45, 90, 135 degrees) of scans
2, 3, 4 from q0 = 0: first translations only, then all six dofs (the container's rotation about
its own axis, invisible, held).  Baselines on scan 3: ID-Track-like and DV-DIC-like
(:mod:`grainlab.ddpc.baselines`) on a SART reconstruction of the full scan 3.  Studies: 2, 4, 8
projections; photon counts.

Everything is written to ``workdir`` (reconstructions and segmentation in ``reference.h5``,
results in ``results.json``); a re-run reuses the reconstructions when the configuration is the
same.
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass

import h5py
import numpy as np
from scipy.spatial.transform import Rotation

from ..io.dem_state import write_json_atomic
from ..tomo import scanner as sc
from ..tomo.reconstruction import air_offset, discrepancy_target, noise_sigma, relative_noise, sart, snr
from ..tomo.segmentation import Segmentation, quality, segment
from ..tomo.volume import Volume
from .baselines import global_shift, id_track, volume_registration
from . import pipeline

__all__ = ["ExperimentConfig", "run_experiment", "load_reference", "measure", "motion_table", "tables_markdown",
           "refer_to_centres", "syringe_sample", "reconstruction_grid", "THESIS_TABLES"]

#: Tables 2.3-2.5 of the thesis: mean (std) over the 15 grains.
THESIS_TABLES = {
    "scan2": {"u_vox": [(0.0, 0.3), (0.0, 0.2), (0.01, 0.3)], "w_deg": [(0.2, 0.7), (-0.2, 0.9), (0.1, 0.9)]},
    "scan3": {"u_vox": [(24.7, 0.3), (0.1, 0.4), (-18.9, 0.4)], "w_deg": [(-0.2, 1.5), (-0.8, 1.9), (0.3, 0.8)]},
    "dvdic_all": {"u_vox": [(24.6, 1.3), (0.3, 0.5), (-18.9, 1.0)]},
    "dvdic_good": {"u_vox": [(24.9, 0.4), (-0.1, 0.5), (-18.9, 0.3)]},
    "idtrack": {"u_vox": [(24.78, 0.04), (-0.01, 0.03), (-18.92, 0.05)]},
}


@dataclass(frozen=True)
class ExperimentConfig:
    """Parameters of :func:`run_experiment` (lengths in mm).  ``binning`` merges b x b
    detector pixels and uses b x 0.112 mm voxels: 1 is the thesis's resolution (grains ~36
    voxels across), 2 (default) a quarter of the pixels for a run of a few minutes.

    ``method`` is the projection model of both SART and D-DPC (one system matrix, (2.38)):
    ``"joseph"`` (default; interpolated voxels, continuous in the grain motion, analytic
    Jacobian) or ``"jacobs"`` (the thesis's chord model, with the adaptive secant), whose
    staircase in sub-voxel motions along the rotation axis of the near-parallel beam limits
    the accuracy along y (sec. 3.3).  ``jacobian`` None picks that pairing; a name from
    :data:`~grainlab.ddpc.correlate.JACOBIANS` overrides it.

    ``subrays`` (default 2): n x n sub-rays per pixel in the model of SART and D-DPC.  D-DPC
    uses the integrated beam (3.27), SART its linear form (the mean of the sub-ray line
    integrals, equal to second order in their spread), so the two keep one system matrix
    (2.38).  The lumped beam (1) samples each pixel at one point: moving a voxelised grain by
    a fraction of a voxel then changes how its edges are sampled, a model error that D-DPC
    puts into the rotations of the most symmetric grains (scan 3: 1.0 / 2.8 / 2.0 degrees std
    with 1, 0.67 / 0.81 / 0.71 with 2).  ``scan_subrays`` (default 4): the scanner's sub-rays
    per pixel side, finer than the model's so that the data do not share its quadrature.
    ``air_columns``: the full scans are levelled on that many detector columns of air on each
    side before SART (:func:`~grainlab.tomo.reconstruction.air_offset`): scan 3 ran at 1.01
    times the flat field's intensity, an offset that SART cannot fit (it stalled at epsilon
    7.2 % without this, against 1.7 % for scan 1)."""

    seed: int = 0
    n_grains: int = 15
    binning: int = 2
    n_angles: int = 352
    i0: float = 1e5
    frames: int = 40
    translation: tuple = (2.78, 0.0, -2.12)
    rotation_max_deg: float = 3.0
    ddpc_angles: tuple = (0.0, 45.0, 90.0, 135.0)
    projection_study: tuple = (2, 4, 8)
    photon_study: tuple = (1e4, 1e6)
    scan2_intensity: float = 0.98
    scan3_intensity: float = 1.01
    sart_subsets: int = 32
    sart_iterations: int = 60
    grid_width: float = 18.0
    grid_height: float = 31.6
    syringe_diameter: float = 10.0
    syringe_height: float = 30.0
    grain_size: float = 4.0
    grain_texture: float = 0.0
    max_iterations: int = 60
    subrays: int = 2
    scan_subrays: int = 4
    air_columns: int = 8
    method: str = "joseph"
    jacobian: str | None = None
    baselines: bool = True

    @property
    def voxel_size(self) -> float:
        return 0.112 * self.binning

    @property
    def ddpc_options(self) -> dict:
        """The projection-model options of every D-DPC solve (:func:`measure`): the beam, the
        model and its Jacobian -- analytic for Joseph's bounded derivative, the adaptive secant
        for the chord model's staircase, unless ``jacobian`` says otherwise."""
        jacobian = self.jacobian or ("analytic" if self.method == "joseph" else "secant")
        return {"subrays": self.subrays, "method": self.method, "jacobian": jacobian}

    @classmethod
    def quick(cls, seed: int = 0, n_grains: int = 5) -> "ExperimentConfig":
        """The small version (CLI ``--quick``, the notebook under the test suite): 5 grains in a
        16 mm syringe, binning 4 (0.448 mm voxels), 96-angle scans, 2 and 4 projections; the
        lumped beam, and 2 x 2 sub-rays in the scanner.  Sub-rays in the model do not pay at
        this resolution: a pixel is as wide as a voxel, the sub-ray paths across a grain edge
        differ so much that SART's linear form of the integrated beam no longer fits the data
        (it stalls at epsilon 3.7-4.0 % against 2.4 %) and the 9-voxel grains segment worse."""
        return cls(seed=seed, n_grains=min(n_grains, 5), binning=4, n_angles=96, projection_study=(2, 4),
                   photon_study=(), syringe_height=16.0, grid_height=17.6, max_iterations=40, subrays=1,
                   scan_subrays=2)

    @classmethod
    def from_dict(cls, d: dict) -> "ExperimentConfig":
        """Back from ``dataclasses.asdict`` / ``results.json`` (lists become tuples)."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    def key(self) -> str:
        d = dataclasses.asdict(self)
        for k in ("ddpc_angles", "projection_study", "photon_study", "max_iterations", "baselines", "jacobian",
                  "rotation_max_deg", "scan2_intensity"):
            d.pop(k)
        return json.dumps(d, sort_keys=True)


def motion_table(q, voxel_size: float) -> dict:
    """Mean and standard deviation over grains of u (mm and voxels) and w (degrees)."""
    q = np.asarray(q, dtype=np.float64)
    u, w = q[:, :3], np.degrees(q[:, 3:])
    pair = (lambda a: [(float(m), float(s)) for m, s in zip(a.mean(axis=0), a.std(axis=0))])
    return {"u_mm": pair(u), "u_vox": pair(u / voxel_size), "w_deg": pair(w) if q.shape[1] == 6 else None,
            "n": int(q.shape[0])}


def measure(grains, geometry, projections, sigma: float | None, container: int | None = None,
            max_iterations: int = 60, q0=None, subrays: int = 1, method: str = "jacobs",
            jacobian: str = "secant"):
    """D-DPC from q0 (default 0) in two passes, translations first, with the experiment's
    positional arguments: :func:`grainlab.ddpc.pipeline.measure`."""
    return pipeline.measure(grains, geometry, projections, q0=q0, sigma=sigma, container=container,
                            max_iterations=max_iterations, subrays=subrays, method=method, jacobian=jacobian)


def refer_to_centres(q, from_centres, to_centres) -> np.ndarray:
    """Rigid motions q (grains, 6) about ``from_centres`` re-expressed about ``to_centres``:
    x' = R (x - c) + c + u gives u' = u + (R - I)(c' - c), rotations unchanged."""
    q = np.array(q, dtype=np.float64)
    r = Rotation.from_rotvec(q[:, 3:]).as_matrix()
    d = np.asarray(to_centres, dtype=np.float64) - np.asarray(from_centres, dtype=np.float64)
    q[:, :3] += np.einsum("gij,gj->gi", r - np.eye(3), d)
    return q


def syringe_sample(config: ExperimentConfig):
    """The configuration's synthetic sample (:func:`grainlab.tomo.scanner.syringe`)."""
    return sc.syringe(config.n_grains, seed=config.seed, diameter=config.syringe_diameter,
                      height=config.syringe_height, grain_size=config.grain_size, texture=config.grain_texture)


def reconstruction_grid(config: ExperimentConfig) -> Volume:
    """An empty volume on the reconstruction grid (float32, ``config.voxel_size`` voxels)."""
    h = config.voxel_size
    n_x = int(np.ceil(config.grid_width / h))
    n_y = int(np.ceil(config.grid_height / h))
    return Volume(np.zeros((n_x, n_y, n_x), dtype=np.float32), h)


def _rng(config: ExperimentConfig, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(config.seed), 2008, int(stream)]))


def _angle_indices(config: ExperimentConfig, angles) -> np.ndarray:
    step = 360.0 / config.n_angles
    idx = np.rint(np.asarray(angles, dtype=np.float64) / step).astype(int) % config.n_angles
    if not np.allclose(idx * step, np.asarray(angles) % 360.0, atol=1e-9):
        raise ValueError(f"D-DPC angles {angles} are not on the scan's {config.n_angles}-angle grid")
    return idx


def _save_reference(path, config, rec, seg, extra):
    tmp = f"{path}.tmp"
    with h5py.File(tmp, "w") as f:
        f.attrs["config"] = config.key()
        for name, vol in rec.items():
            f.create_dataset(f"{name}/volume", data=vol.data, compression="gzip")
            f[name].attrs["voxel_size"] = vol.voxel_size
            f[name].attrs["origin"] = vol.origin
        for name, s in seg.items():
            g = f.create_group(f"segmentation_{name}")
            g.create_dataset("labels", data=s.labels, compression="gzip")
            if s.container is not None:
                g.create_dataset("container", data=s.container, compression="gzip")
            g.attrs["threshold"] = s.threshold
            g.attrs["h"] = s.h
        f.attrs["extra"] = json.dumps(extra)
    os.replace(tmp, path)


def load_reference(path, config):
    """(reconstructions, segmentations, run figures) saved in ``reference.h5`` by
    :func:`run_experiment`, or None if that file belongs to another configuration."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("config", "") != config.key():
            return None
        rec, seg = {}, {}
        for name in ("scan1", "scan3"):
            if name in f:
                rec[name] = Volume(f[f"{name}/volume"][...], f[name].attrs["voxel_size"], f[name].attrs["origin"])
            key = f"segmentation_{name}"
            if key in f:
                g = f[key]
                lab = g["labels"][...]
                cont = g["container"][...] if "container" in g else None
                seg[name] = Segmentation(lab, None, lab > 0, None, None, cont, float(g.attrs["threshold"]),
                                         float(g.attrs["h"]))
        return rec, seg, json.loads(f.attrs["extra"])


def run_experiment(config: ExperimentConfig = ExperimentConfig(), workdir=None, progress: bool = False,
                   log=print) -> dict:
    """Run the whole experiment; returns (and writes to ``workdir/results.json``) a dict with the
    tables, the truth, SNR, SART and segmentation figures, the studies and the wall times."""
    t_all = time.perf_counter()
    out: dict = {"config": dataclasses.asdict(config), "timing": {}}
    timing = out["timing"]
    h = config.voxel_size
    if workdir is not None:
        os.makedirs(workdir, exist_ok=True)

    def tick(name, t0):
        timing[name] = time.perf_counter() - t0
        if log:
            log(f"{name}: {timing[name]:.1f} s")

    # -- the sample and its states ------------------------------------------------------------
    t0 = time.perf_counter()
    sample = syringe_sample(config)
    state3 = sample.rigid_motion(config.translation)
    rot_rng = _rng(config, 99)
    axes = Rotation.random(config.n_grains, random_state=rot_rng.integers(2**31)).as_rotvec()
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles4 = np.radians(rot_rng.uniform(0, config.rotation_max_deg, config.n_grains))
    q4 = np.zeros((config.n_grains, 6))
    q4[:, 3:] = axes * angles4[:, None]
    state4 = state3.move_grains(q4)
    tick("sample", t0)

    geometry = sc.thesis_geometry(np.arange(config.n_angles) * 360.0 / config.n_angles, binning=config.binning)
    vg = geometry.vectors()
    scanner = sc.Scanner(geometry, i0=config.i0, frames=config.frames, voxel_size=h, subrays=config.scan_subrays)
    study_angles = sorted(set(config.ddpc_angles) | set(np.linspace(0, 180, 8, endpoint=False).tolist()))
    idx_study = _angle_indices(config, study_angles)
    sparse_geom = vg.select(idx_study)
    sparse_scanner = dataclasses.replace(scanner, geometry=sparse_geom)
    pos = {a: k for k, a in enumerate(study_angles)}

    like = reconstruction_grid(config)

    ref_path = None if workdir is None else os.path.join(workdir, "reference.h5")
    cached = load_reference(ref_path, config) if ref_path and os.path.exists(ref_path) else None

    t0 = time.perf_counter()
    p1 = scanner.projections(sample, _rng(config, 1))
    p2 = sparse_scanner.projections(sample, _rng(config, 2), intensity=config.scan2_intensity)
    tick("scans_1_2", t0)
    p1s = p1[idx_study]
    out["noise"] = {"snr": snr(p1s, p2, affine=True), "snr_raw": snr(p1s, p2),
                    "relative_noise": relative_noise(p1s, p2, affine=True),
                    "sigma": noise_sigma(p1s, p2, affine=True)}
    sigma = out["noise"]["sigma"]
    target = discrepancy_target(p1s, p2, affine=True)

    # -- reference reconstruction and segmentation ------------------------------------------
    _, truth_labels = sample.voxelise(like.shape, h, like.origin, supersample=1)
    truth_grains = np.where(truth_labels <= config.n_grains, truth_labels, 0)
    # h of the seeds: every grain gets one seed, the thesis's rule; the user knows how many
    # grains the sample holds (here: all of them, counted on the foreground's bounding box)
    seg_key = json.dumps({"n_grains_in_region": int(config.n_grains), "container": True})
    if cached is not None:
        rec, seg, extra = cached
        if log:
            log(f"reconstructions reused from {ref_path}")
    else:
        rec, seg, extra = {}, {}, {}
        t0 = time.perf_counter()
        # SART's system matrix is the D-DPC model at q = 0 (2.38): one method for both
        p1_level = p1 - air_offset(p1, config.air_columns)[:, None, None]
        r1 = sart(p1_level, geometry, like, iterations=config.sart_iterations, subsets=config.sart_subsets, target=target,
                  method=config.method, subrays=config.subrays, progress=progress)
        tick("sart_scan1", t0)
        rec["scan1"] = r1.volume
        extra["sart_scan1"] = {"iterations": r1.iterations, "epsilon": r1.epsilon[-1], "stopped": r1.stopped,
                               "target": target, "seconds": r1.seconds}
        if config.baselines:
            t0 = time.perf_counter()
            p3_full = scanner.projections(state3, _rng(config, 3), intensity=config.scan3_intensity)
            tick("scan_3_full", t0)
            t0 = time.perf_counter()
            p3_level = p3_full - air_offset(p3_full, config.air_columns)[:, None, None]
            r3 = sart(p3_level, geometry, like, iterations=config.sart_iterations, subsets=config.sart_subsets,
                      target=target, method=config.method, subrays=config.subrays, progress=progress)
            rec["scan3"] = r3.volume
            tick("sart_scan3", t0)
            extra["sart_scan3"] = {"iterations": r3.iterations, "epsilon": r3.epsilon[-1], "stopped": r3.stopped}
    if extra.get("segmentation_key") != seg_key:
        seg = {}
        for name in rec:
            t0 = time.perf_counter()
            try:
                seg[name] = segment(rec[name], container=True, n_grains_in_region=config.n_grains)
            except ValueError:          # no h gives that count: the stable plateau of choose_h
                seg[name] = segment(rec[name], container=True)
            tick(f"segment_{name}", t0)
        q = quality(seg["scan1"].labels, truth_grains)
        extra["segmentation"] = {"n_true": q.n_true, "n_found": q.n_found, "dice_min": float(q.dice.min()),
                                 "dice_mean": float(q.dice.mean()), "over": q.over, "under": q.under,
                                 "h": seg["scan1"].h, "threshold": seg["scan1"].threshold}
        extra["segmentation_key"] = seg_key
        if ref_path:
            _save_reference(ref_path, config, rec, seg, extra)
    out.update(extra)

    s1 = seg["scan1"]
    grains = s1.grains(rec["scan1"], with_container=True)
    container = grains.n_grains - 1
    match = quality(s1.labels, truth_grains).matched - 1          # label index of each true grain
    if np.any(match < 0):
        raise RuntimeError("a true grain has no label: the segmentation failed")

    # -- D-DPC ----------------------------------------------------------------------------------
    sel4 = [pos[a] for a in config.ddpc_angles]
    g4 = sparse_geom.select(sel4)
    truth = {"scan2": np.zeros((config.n_grains, 6)),
             "scan3": sample.grain_motions(state3),
             "scan4": sample.grain_motions(state4)}
    # the truth about the measured centres of mass: x' = R (x - c) + c + u  ->  u' = u + (R - I)(c_seg - c)
    c_seg = grains.centres[match]
    true_centres = np.array([g.center for g in sample.grains])
    for name in ("scan3", "scan4"):
        truth[name] = refer_to_centres(truth[name], true_centres, c_seg)
    t0 = time.perf_counter()
    p3 = sparse_scanner.projections(state3, _rng(config, 3), intensity=config.scan3_intensity)
    p4 = sparse_scanner.projections(state4, _rng(config, 4), intensity=config.scan3_intensity)
    tick("sparse_scans_3_4", t0)
    ddpc = {}
    for name, p in (("scan2", p2), ("scan3", p3), ("scan4", p4)):
        t0 = time.perf_counter()
        res = measure(grains, g4, p[sel4], sigma, container, config.max_iterations, **config.ddpc_options)
        tick(f"ddpc_{name}", t0)
        q = res.q[match]
        err = q - truth[name]
        variance = np.diagonal(res.covariance[match], axis1=1, axis2=2)      # (grains, 6) predicted
        ddpc[name] = {"table": motion_table(q, h), "error": motion_table(err, h),
                      "container_q": res.q[container].tolist(), "a": res.a, "b": res.b,
                      "iterations": res.iterations, "message": res.message, "seconds": res.seconds,
                      "predicted_std": np.sqrt(np.nanmean(variance, axis=0)).tolist(),
                      # per true grain (the mean and std over grains above hide which grains carry the error)
                      "per_grain": {"error_u_vox": (err[:, :3] / h).tolist(),
                                    "error_w_deg": np.rad2deg(err[:, 3:]).tolist(),
                                    "predicted_std_u_vox": (np.sqrt(variance[:, :3]) / h).tolist(),
                                    "predicted_std_w_deg": np.rad2deg(np.sqrt(variance[:, 3:])).tolist(),
                                    "size_vox": (grains.size[match] / h).tolist(),
                                    "status": [res.status[k] for k in match]}}
    out["ddpc"] = ddpc
    out["truth"] = {k: motion_table(v, h) for k, v in truth.items()}

    # -- studies: number of projections, photon counts (scan 3) --------------------------------
    study = {}
    for k in config.projection_study:
        angles_k = np.linspace(0, 180, k, endpoint=False).tolist()
        sel = [pos[a] for a in angles_k]
        t0 = time.perf_counter()
        res = measure(grains, sparse_geom.select(sel), p3[sel], sigma, container, config.max_iterations,
                      **config.ddpc_options)
        err = res.q[match] - truth["scan3"]
        study[f"projections_{k}"] = {"angles": angles_k, "error": motion_table(err, h),
                                     "seconds": time.perf_counter() - t0, "message": res.message}
    for i0 in config.photon_study:
        noisy = dataclasses.replace(sparse_scanner, i0=float(i0))
        p = noisy.projections(state3, _rng(config, 5), intensity=config.scan3_intensity)
        # the noise at this photon count, from two scans of the reference state (2.40)-(2.41)
        p_ref = noisy.projections(sample, _rng(config, 6))
        p_ref2 = noisy.projections(sample, _rng(config, 7))
        sig = noise_sigma(p_ref, p_ref2, affine=True)
        res = measure(grains, g4, p[sel4], sig, container, config.max_iterations, **config.ddpc_options)
        err = res.q[match] - truth["scan3"]
        study[f"photons_{i0:g}"] = {"snr": snr(p_ref, p_ref2, affine=True), "sigma": sig,
                                   "error": motion_table(err, h), "message": res.message}
    out["studies"] = study

    # -- baselines on scan 3 ------------------------------------------------------------------
    if config.baselines and "scan3" in rec:
        t0 = time.perf_counter()
        # ID-Track's search window follows the overall motion (phase correlation of the volumes);
        # DV-DIC finds the same shift itself: each method's wall time includes its own start
        it = id_track(s1.labels, rec["scan1"], seg["scan3"].labels, rec["scan3"], search_radius=0.5 * config.grain_size,
                      guess=global_shift(rec["scan1"], rec["scan3"]))
        u_it = it.u[match]
        paired = np.isfinite(u_it[:, 0])
        tick("id_track", t0)
        t0 = time.perf_counter()
        reg = volume_registration(rec["scan1"], s1.labels, rec["scan3"], search_voxels=3, guess="global")
        tick("dv_dic", t0)
        # the registration turns each grain about its own centre: refer its u to c_seg as the truth
        q_reg = refer_to_centres(reg.q[match], reg.centres[match], c_seg)
        good = reg.residual[match] < 0.05
        out["baselines"] = {
            "idtrack": {"table": motion_table(u_it[paired], h) if paired.any() else None, "paired": int(paired.sum()),
                        "seconds": timing["id_track"],
                        "error": motion_table(u_it[paired] - truth["scan3"][paired, :3], h) if paired.any() else None},
            "dvdic_all": {"table": motion_table(q_reg, h), "seconds": timing["dv_dic"],
                          "error": motion_table(q_reg - truth["scan3"], h),
                          "residual": reg.residual[match].tolist()},
            "dvdic_good": {"table": motion_table(q_reg[good], h) if good.any() else None, "n": int(good.sum())},
        }
    timing["total"] = time.perf_counter() - t_all
    if workdir is not None:
        write_json_atomic(os.path.join(workdir, "results.json"), out)
    return out


def _fmt(pair, digits=2):
    if pair is None:
        return "-"
    return f"{pair[0]:.{digits}f} ({pair[1]:.{digits}f})"


def tables_markdown(results: dict) -> str:
    """Tables 2.3-2.5 (ours beside the thesis's) as Markdown."""
    lines = []
    for name, title in (("scan2", "Table 2.3 - scan 2 (no motion)"), ("scan3", "Table 2.4 - scan 3 (3.5 mm in Oxz)"),
                        ("scan4", "Scan 4 - scan 3 + random rotations <= 3 deg (not in the thesis)")):
        t = results["ddpc"][name]["table"]
        e = results["ddpc"][name]["error"]
        th = THESIS_TABLES.get(name)
        lines += [f"**{title}**", "", "| | X | Y | Z |", "|---|---|---|---|"]
        lines.append("| u [mm] | " + " | ".join(_fmt(p, 3) for p in t["u_mm"]) + " |")
        lines.append("| u [vox] | " + " | ".join(_fmt(p, 2) for p in t["u_vox"]) + " |")
        lines.append("| w [deg] | " + " | ".join(_fmt(p, 2) for p in t["w_deg"]) + " |")
        lines.append("| error u [vox] | " + " | ".join(_fmt(p, 3) for p in e["u_vox"]) + " |")
        lines.append("| error w [deg] | " + " | ".join(_fmt(p, 2) for p in e["w_deg"]) + " |")
        if th:
            lines.append("| thesis u [vox] | " + " | ".join(_fmt(p, 2) for p in th["u_vox"]) + " |")
            lines.append("| thesis w [deg] | " + " | ".join(_fmt(p, 2) for p in th["w_deg"]) + " |")
        lines.append("")
    if "baselines" in results:
        b = results["baselines"]
        lines += ["**Table 2.5 - scan 3, u [vox], mean (std) over grains: ours, then the thesis**", "",
                  "| method | u_x | u_y | u_z | thesis u_x | thesis u_y | thesis u_z | wall [s] |",
                  "|---|---|---|---|---|---|---|---|"]
        rows = [("D-DPC (4 projections)", results["ddpc"]["scan3"]["table"], "scan3", results["ddpc"]["scan3"]["seconds"]),
                ("DV-DIC (all)", b["dvdic_all"]["table"], "dvdic_all", b["dvdic_all"]["seconds"]),
                (f"DV-DIC (residual < 5 %, {b['dvdic_good']['n']} grains)", b["dvdic_good"]["table"], "dvdic_good", None),
                (f"ID-Track ({b['idtrack']['paired']} paired)", b["idtrack"]["table"], "idtrack", b["idtrack"]["seconds"])]
        for label, t, key, secs in rows:
            ours = [_fmt(p) for p in t["u_vox"]] if t else ["-"] * 3
            theirs = [_fmt(p) for p in THESIS_TABLES[key]["u_vox"]]
            lines.append(f"| {label} | " + " | ".join(ours + theirs) + f" | {'' if secs is None else f'{secs:.1f}'} |")
        lines.append("")
    if "studies" in results:
        lines += ["**Accuracy of D-DPC on scan 3 (std over grains of the error)**", "",
                  "| case | u [vox] x, y, z | w [deg] x, y, z |", "|---|---|---|"]
        for k, v in results["studies"].items():
            e = v["error"]
            lines.append(f"| {k} | " + ", ".join(f"{p[1]:.3f}" for p in e["u_vox"]) + " | "
                         + ", ".join(f"{p[1]:.2f}" for p in e["w_deg"]) + " |")
        lines.append("")
    return "\n".join(lines)
