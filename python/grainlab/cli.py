"""Command line: ``grainlab info``, ``grainlab demo`` (= ``grainlab ddpc demo``, the main job),
``grainlab tomo demo`` (projections of the built-in sample) and ``grainlab oedometer run|status|report``
(DEM campaigns of thesis ch. 4 on dask, and their tables and figures)."""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time

import numpy as np


def _refuse_to_overwrite(command: str, paths, overwrite: bool) -> bool:
    """True (after saying so) when outputs exist and --overwrite was not given: nothing a user
    saved is replaced silently, and the check comes before any work."""
    existing = [p for p in paths if os.path.exists(p)]
    if existing and not overwrite:
        print(f"{command}: {', '.join(existing)} exist; use --overwrite or another --output", file=sys.stderr)
        return True
    return False


def _info(args) -> int:
    import grainlab

    info = {"grainlab": grainlab.__version__, "python": platform.python_version(), "numpy": np.__version__,
            "openmp": grainlab.has_openmp(), "threads": grainlab.get_num_threads(),
            "core": grainlab._core.__file__}
    if args.json:
        print(json.dumps(info))
    else:
        for k, v in info.items():
            print(f"{k:>9}: {v}")
    return 0


def _demo(args) -> int:
    """Project the built-in syringe sample in the sec. 2.8 cone-beam geometry (scaled to the
    demo's voxel count) and write HDF5 + PNG."""
    import grainlab
    from grainlab.io import save_projections
    from grainlab.plotting import plot_projections
    from grainlab.tomo import ConeBeam3D, project
    from grainlab.tomo.samples import syringe_sample

    out = args.output
    h5_path = os.path.join(out, "projections.h5")
    png_path = os.path.join(out, "projections.png")
    if _refuse_to_overwrite("grainlab tomo demo", (h5_path, png_path), args.overwrite):
        return 2
    t0 = time.perf_counter()
    volume, labels = syringe_sample(n_grains=args.grains, size=args.size, seed=args.seed)
    # Sec. 2.8: source-object 1385.46 mm, source-detector 1567.04 mm, pixel 0.127 mm and
    # 0.112 mm voxels; in voxel units the pixel is 0.127/0.112 voxel at the detector.
    pixel = 0.127 / 0.112
    sod, sdd = 1385.46 / 0.112, 1567.04 / 0.112
    mag = sdd / sod
    n_det = int(np.ceil(args.size * 1.25 * mag / pixel))
    angles = np.linspace(0.0, 360.0, args.angles, endpoint=False)
    geometry = ConeBeam3D(sod, sdd, pixel, (n_det, n_det), angles)
    t1 = time.perf_counter()
    projections = project(volume, geometry)
    t2 = time.perf_counter()
    os.makedirs(out, exist_ok=True)
    save_projections(h5_path, projections, geometry, volume=volume, labels=labels, overwrite=args.overwrite,
                     description="grainlab tomo demo: syringe sample, cone beam of thesis sec. 2.8")
    plot_projections(projections, angles, path=png_path, title="grainlab tomo demo: cone-beam projections")
    summary = {"output": [h5_path, png_path], "grains": int(labels.max()), "volume": list(volume.shape),
               "projections": list(projections.shape), "sample_s": round(t1 - t0, 3),
               "project_s": round(t2 - t1, 4), "threads": grainlab.get_num_threads()}
    print(json.dumps(summary))
    return 0


def _ddpc_experiment(args) -> int:
    """The sec. 2.8 experiment on the synthetic scanner: Tables 2.3-2.5 (Markdown + JSON)."""
    from grainlab.ddpc.experiment import ExperimentConfig, run_experiment, tables_markdown

    out = args.output
    md_path = os.path.join(out, "tables.md")
    if _refuse_to_overwrite("grainlab ddpc experiment", (md_path, os.path.join(out, "results.json")),
                            args.overwrite):
        return 2
    if args.quick:
        config = ExperimentConfig.quick(seed=args.seed, n_grains=args.grains)
    else:
        config = ExperimentConfig(seed=args.seed, n_grains=args.grains, binning=args.binning, n_angles=args.angles,
                                  baselines=not args.no_baselines)
    if args.texture:
        config = dataclasses.replace(config, grain_texture=args.texture)
    if args.method is not None:
        config = dataclasses.replace(config, method=args.method)   # with that model's own Jacobian
    if args.subrays is not None:
        config = dataclasses.replace(config, subrays=args.subrays)
    results = run_experiment(config, workdir=out, progress=not args.quiet, log=None if args.quiet else print)
    text = tables_markdown(results)
    with open(md_path, "w") as f:
        f.write(text)
    print(text)
    print(json.dumps({"output": [md_path, os.path.join(out, "results.json"), os.path.join(out, "reference.h5")],
                      "seconds": results["timing"]["total"]}))
    return 0


def _ddpc_demo(args) -> int:
    """D-DPC on a synthetic 3D sample: reference grains, 4 cone-beam projections of a moved
    state (gain/offset drift included), correlation, HDF5 result and a PNG of recovered vs
    true motions."""
    import grainlab
    from grainlab.ddpc import GrainSet, correlate
    from grainlab.plotting import plot_motions
    from grainlab.tomo import ConeBeam3D
    from grainlab.tomo.samples import syringe_sample

    out = args.output
    h5_path = os.path.join(out, "ddpc_result.h5")
    png_path = os.path.join(out, "ddpc_motions.png")
    command = "grainlab demo" if args.command == "demo" else "grainlab ddpc demo"
    if _refuse_to_overwrite(command, (h5_path, png_path), args.overwrite):
        return 2
    volume, labels = syringe_sample(n_grains=args.grains, size=args.size, seed=args.seed)
    grains = GrainSet.from_labels(volume.data.astype(np.float64), labels, 1.0)
    rng = np.random.default_rng(args.seed)
    q_true = np.c_[rng.uniform(-1, 1, (grains.n_grains, 3)), np.deg2rad(rng.uniform(-6, 6, (grains.n_grains, 3)))]
    # A wide cone (source at 1.1 sample sizes): with voxel grains and the lumped beam, sub-voxel
    # motion along the axis is seen only by rays crossing horizontal voxel faces (sec. 3.3).
    n = args.size
    geometry = ConeBeam3D(1.1 * n, 2.2 * n, 1.0, (int(2.5 * n), int(2.5 * n)), [0.0, 45.0, 90.0, 135.0])
    # data made by correlate's own default model (Joseph, 2 x 2 sub-rays), so every rotation is
    # measurable to round-off: no axis is held (symmetry_tolerance=None)
    measured = 1.05 * grains.project(geometry, q_true, method="joseph", subrays=2) + 0.02   # gain/offset drift (2.42)
    result = correlate(grains, geometry, measured, gray_affine=True, symmetry_tolerance=None)
    os.makedirs(out, exist_ok=True)
    result.save(h5_path, overwrite=args.overwrite, grains=grains, geometry=geometry, projections=measured)
    plot_motions(q_true, result.q, path=png_path)
    err = np.abs(result.q - q_true)
    print(json.dumps({"output": [h5_path, png_path], "grains": grains.n_grains, "iterations": result.iterations,
                      "message": result.message, "converged": result.converged,
                      "max_translation_error_vox": float(err[:, :3].max()),
                      "max_rotation_error_deg": float(np.rad2deg(err[:, 3:]).max()),
                      "a": result.a, "b": result.b, "seconds": round(result.seconds, 2),
                      "threads": grainlab.get_num_threads()}))
    return 0


def _add_settings_options(parser_) -> None:
    """One option per key of grainlab.ddpc.settings.KEYS (the config file's keys), default None:
    only what is given on the command line overrides the config file."""
    from grainlab.ddpc.settings import KEYS

    for key in KEYS:
        name = key.dotted.replace(".", "__")
        label = f"[{key.section}] {key.name}" if key.section else key.name
        text = f"{key.help} (config key {label})"
        if key.kind == "bool":
            if key.default is False:
                parser_.add_argument(key.flag, dest=name, action="store_const", const=True, default=None, help=text)
            else:
                parser_.add_argument(key.flag, dest=name, action=argparse.BooleanOptionalAction, default=None,
                                     help=text)
        elif key.kind == "choice":
            parser_.add_argument(key.flag, dest=name, choices=key.choices, default=None, help=text)
        else:
            metavar = {"path": "PATH", "int": "N", "float": "X", "floats": "X[,Y,Z]", "ints3": "NZ,NY,NX"}[key.kind]
            if key.section == "detector" and key.kind == "floats":
                metavar = "U[,V]"
            parser_.add_argument(key.flag, dest=name, default=None, metavar=metavar, help=text)


def _numbers(key, text: str):
    """A command-line value of a numeric key: one number, or numbers separated by commas."""
    from grainlab.ddpc.settings import SettingsError

    try:
        parts = [float(v) for v in text.split(",")]
    except ValueError:
        raise SettingsError(f"{key.flag} takes numbers separated by commas, got {text!r}") from None
    if key.kind in ("int", "float") and len(parts) != 1:
        raise SettingsError(f"{key.flag} takes one number, got {text!r}")
    if key.kind in ("int", "ints3"):
        if any(not np.isfinite(v) or v != int(v) for v in parts):
            raise SettingsError(f"{key.flag} takes integers, got {text!r}")
        parts = [int(v) for v in parts]
    if key.kind in ("int", "float"):
        return parts[0]
    return parts if key.kind == "ints3" or len(parts) > 1 else parts[0]


def _cli_settings(args, command: str) -> dict:
    """defaults < config file < command line, validated (SettingsError before any work)."""
    from grainlab.ddpc.settings import KEYS, defaults, load_toml, merge, validate

    settings = defaults()
    if getattr(args, "config", None):
        settings = merge(settings, load_toml(args.config), where=args.config)
    given: dict = {}
    for key in KEYS:
        value = getattr(args, key.dotted.replace(".", "__"))
        if value is None:
            continue
        if key.kind in ("floats", "ints3", "int", "float"):
            value = _numbers(key, value)
        (given.setdefault(key.section, {}) if key.section else given)[key.name] = value
    settings = merge(settings, given, where="command line")
    return validate(settings, command)


def _run_ddpc_files(args, command: str) -> int:
    from grainlab.ddpc import pipeline
    from grainlab.ddpc.settings import SettingsError
    from grainlab.io import DataFileError, RTKGeometryError

    prog = f"grainlab ddpc {command}"
    quiet = args.quiet
    log = None if quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    try:
        settings = _cli_settings(args, command)
        run = pipeline.run_correlate if command == "correlate" else pipeline.track
        summary = run(settings, progress=not quiet, log=log)
    except (SettingsError, DataFileError, RTKGeometryError, FileNotFoundError, FileExistsError, NotADirectoryError,
            IsADirectoryError, PermissionError, ValueError, TypeError) as err:
        print(f"{prog}: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: stopped (Ctrl-C); finished results are kept -- run the same command again to resume",
              file=sys.stderr)
        return 130
    print(json.dumps(summary, default=float))
    return 0


def _ddpc_correlate(args) -> int:
    return _run_ddpc_files(args, "correlate")


def _ddpc_track(args) -> int:
    return _run_ddpc_files(args, "track")


def _counts(statuses) -> str:
    values = list(statuses)
    return ", ".join(f"{values.count(k)} {k}" for k in ("finished", "interrupted", "pending"))


def _oedometer_run(args) -> int:
    from grainlab.dem.campaign import Campaign

    try:
        prep = {key: value for key, value in (("inertial_number", args.inertial_number), ("dilation", args.dilation),
                                              ("mixing_free_times", args.mixing_free_times)) if value is not None}
        programs = [] if args.programs.strip().lower() in ("", "none") else args.programs
        campaign = Campaign(args.dir, args.states, args.samples, args.n, programs, preparation=prep)
    except ValueError as err:
        print(f"grainlab oedometer run: {err}", file=sys.stderr)
        return 2
    from grainlab.dem.simulation import Terminated

    try:
        index = campaign.run(args.scheduler, workers=args.workers, threads_per_worker=args.threads,
                             progress=not args.quiet, log=print)
    except ValueError as err:           # CampaignError: runs failed; the others finished
        print(f"grainlab oedometer run: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as err:    # Ctrl-C, or SIGTERM (Terminated): the running tasks checkpointed
        print(f"grainlab oedometer run: stopped ({'SIGTERM' if isinstance(err, Terminated) else 'Ctrl-C'}); "
              f"runs {_counts(campaign.status().values())}; run the same command again to resume", file=sys.stderr)
        return 143 if isinstance(err, Terminated) else 130
    print(json.dumps({"campaign": str(campaign.directory), "finished_runs": len(index),
                      "status": campaign.status()}))
    return 0


def _oedometer_status(args) -> int:
    from grainlab.dem.campaign import Campaign, CampaignError

    try:
        campaign = Campaign.open(args.dir)
    except CampaignError as err:
        print(f"grainlab oedometer status: {err}", file=sys.stderr)
        return 2
    runs = campaign.progress()
    if args.json:
        print(json.dumps({"campaign": str(campaign.directory), "runs": runs}))
        return 0
    print(f"campaign {campaign.directory}: {_counts(r['status'] for r in runs)}")
    print("| run | status | stops done | running stop | checkpoint step | initial state |")
    print("|---|---|---|---|---|---|")
    for r in runs:
        running = f"{r['done'] + 1} ({r['phase']})" if r["status"] == "interrupted" and r["phase"] else ""
        step = "" if r["checkpoint"] is None else str(r["checkpoint"])
        print(f"| {r['name']} | {r['status']} | {r['done']}/{r['stops']} | {running} | {step} | "
              f"{'prepared' if r['prepared'] else 'not yet'} |")
    return 0


def _oedometer_report(args) -> int:
    from grainlab.dem.report import table_markdown, write_report

    if not os.path.exists(os.path.join(args.dir, "campaign.json")):
        print(f"grainlab oedometer report: {args.dir} holds no campaign (no campaign.json)", file=sys.stderr)
        return 2
    missing = [d for d in args.more if not os.path.isdir(os.path.join(d, "preparations"))]
    if missing:
        print(f"grainlab oedometer report: no preparations/ folder in {', '.join(missing)}", file=sys.stderr)
        return 2
    try:
        out = write_report(args.dir, args.output, moduli=args.moduli, more_preparations=args.more)
    except ValueError as err:          # a sample present in two folders
        print(f"grainlab oedometer report: {err}", file=sys.stderr)
        return 2
    if out["table"]:
        print(table_markdown(out["table"]))
    print(json.dumps({"files": out["files"]}))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="grainlab", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("info", help="version, OpenMP and threads")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_info)
    def add_ddpc_demo(parser_, output):
        parser_.add_argument("--output", default=output, help=f"output folder (default: {output})")
        parser_.add_argument("--size", type=int, default=40, help="voxels per side of the sample (default 40)")
        parser_.add_argument("--grains", type=int, default=6, help="number of grains (default 6)")
        parser_.add_argument("--seed", type=int, default=0)
        parser_.add_argument("--overwrite", action="store_true", help="replace existing result files")
        parser_.set_defaults(func=_ddpc_demo)

    add_ddpc_demo(sub.add_parser("demo", help="the main job: D-DPC on the built-in synthetic 3D sample "
                                              "(same as 'grainlab ddpc demo')"), "grainlab-demo")
    p = sub.add_parser("ddpc", help="D-DPC commands")
    ddpc_sub = p.add_subparsers(dest="ddpc_command", required=True)
    add_ddpc_demo(ddpc_sub.add_parser("demo", help="correlate grain motions on a synthetic 3D sample; write HDF5 + PNG"),
                  "grainlab-ddpc-demo")
    c = ddpc_sub.add_parser(
        "correlate", help="D-DPC on your files: reference volume + labels (or its scan) and the deformed state's "
                          "projections + geometry -> ddpc_result.h5, grains.csv, grains.vtu, a PNG",
        description="Measure every grain's rigid motion from a few projections of the deformed state. Every option "
                    "is also a key of a TOML config file (--config); the command line wins. Outputs in --output: "
                    "ddpc_result.h5 (motions, covariances, status, inputs), grains.csv (one row per grain), "
                    "grains.vtu (ParaView), ddpc_summary.png.")
    c.add_argument("--config", metavar="FILE.toml", default=None, help="read settings from a TOML file first")
    c.add_argument("--quiet", action="store_true", help="no progress lines or bars (the JSON summary still prints)")
    _add_settings_options(c)
    c.set_defaults(func=_ddpc_correlate)
    tr = ddpc_sub.add_parser(
        "track", help="a creep series from a TOML config: each deformed state warm-started from the previous one; "
                      "cumulative and incremental motions; resumable",
        description="Run D-DPC on the [[steps]] of CONFIG in order, each from the previous step's motions. Writes "
                    "steps/NNN_name_* per step, track.csv (cumulative and incremental motions per step and grain) and "
                    "track.json; a killed run resumes after its last finished step. Command-line options override "
                    "the config's keys.")
    tr.add_argument("config", metavar="CONFIG.toml", help="the series' config (see 'grainlab ddpc track --help')")
    tr.add_argument("--quiet", action="store_true", help="no progress lines or bars")
    _add_settings_options(tr)
    tr.set_defaults(func=_ddpc_track)
    e = ddpc_sub.add_parser("experiment", help="the sec. 2.8 experiment on the synthetic scanner: SART, segmentation, "
                                               "D-DPC with 4 projections, ID-Track / DV-DIC baselines (Tables 2.3-2.5)")
    e.add_argument("--output", default="grainlab-experiment", help="output folder (default grainlab-experiment)")
    e.add_argument("--binning", type=int, default=2, help="detector binning = voxel size / 0.112 mm (default 2; 1 = thesis)")
    e.add_argument("--grains", type=int, default=15, help="grains in the syringe (default 15)")
    e.add_argument("--angles", type=int, default=352, help="angles of the full scans over 360 degrees (default 352)")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--no-baselines", action="store_true", help="skip the scan-3 reconstruction and the baselines")
    e.add_argument("--quick", action="store_true", help="a small version (5 grains, binning 4, 96 angles) for a smoke run")
    e.add_argument("--texture", type=float, default=0.0,
                   help="internal attenuation variation of the grains, relative (default 0: homogeneous)")
    e.add_argument("--method", choices=("jacobs", "joseph"), default=None,
                   help="D-DPC projection model: 'joseph' (interpolated voxels, the default) or 'jacobs' "
                        "(the thesis's chord model)")
    e.add_argument("--subrays", type=int, default=None,
                   help="sub-rays per pixel side in SART and D-DPC (integrated beam (3.27); default: the config's)")
    e.add_argument("--quiet", action="store_true")
    e.add_argument("--overwrite", action="store_true", help="replace tables.md / results.json")
    e.set_defaults(func=_ddpc_experiment)
    p = sub.add_parser("tomo", help="tomography commands")
    tomo_sub = p.add_subparsers(dest="tomo_command", required=True)
    t = tomo_sub.add_parser("demo", help="project the built-in grain sample; write HDF5 + PNG")
    t.add_argument("--output", default="grainlab-tomo-demo", help="output folder (default: grainlab-tomo-demo)")
    t.add_argument("--size", type=int, default=64, help="voxels per side of the sample (default 64)")
    t.add_argument("--grains", type=int, default=15, help="number of grains (default 15, as in sec. 2.8)")
    t.add_argument("--angles", type=int, default=4, help="number of projections over 360 degrees (default 4)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--overwrite", action="store_true", help="replace existing demo files")
    t.set_defaults(func=_demo)
    p = sub.add_parser("oedometer", help="DEM oedometer campaigns (thesis ch. 4)")
    oed_sub = p.add_subparsers(dest="oedometer_command", required=True)
    r = oed_sub.add_parser("run", help="prepare initial states and run loading programs on dask (resumable)")
    r.add_argument("--states", default="DHi,DHo,DLi,DLo,LLi,LLo", help="comma-separated initial states")
    r.add_argument("--samples", type=int, default=3, help="samples (seeds 0..K-1) per state (default 3)")
    r.add_argument("--n", type=int, default=4000, help="grains per sample (default 4000)")
    r.add_argument("--programs", default="cycle",
                   help="comma-separated loading programs: loading, cycle, cycle:316.2kPa, repeat:316.2kPa:3 ...; "
                        "none: only prepare the initial states (Table 4.1)")
    r.add_argument("--dir", default="oedometer-campaign", help="campaign directory (default oedometer-campaign)")
    r.add_argument("--scheduler", default=None, help="dask scheduler address (default: a LocalCluster)")
    r.add_argument("--workers", type=int, default=None, help="LocalCluster worker processes (default: cores)")
    r.add_argument("--threads", type=int, default=1, help="OpenMP threads per worker (default 1)")
    r.add_argument("--inertial-number", type=float, default=None, help="preparation I_max (default 1e-3)")
    r.add_argument("--dilation", type=float, default=None,
                   help="the DL states' dilation of DHi (default 1.001, the thesis's text; 1.005 with "
                        "--mixing-free-times 2 reproduces the thesis's DL rows of Table 4.1)")
    r.add_argument("--mixing-free-times", type=float, default=None,
                   help="length of the DLi mixing in mean free times (default 20)")
    r.add_argument("--quiet", action="store_true")
    r.set_defaults(func=_oedometer_run)
    r = oed_sub.add_parser("report", help="Table 4.1 and the chapter-4 figures (PNG) of a campaign")
    r.add_argument("--dir", default="oedometer-campaign", help="campaign directory")
    r.add_argument("--output", default=None, help="report folder (default DIR/report)")
    r.add_argument("--moduli", action="store_true",
                   help="also the elastic moduli (5.7) of every recorded state (Figs. 4.14, 4.23, 5.1, 5.5, 5.6)")
    r.add_argument("--with", dest="more", action="append", default=[], metavar="DIR",
                   help="pool the preparation summaries (DIR/preparations/*.json) of another campaign or "
                        "results folder into Table 4.1 (repeatable)")
    r.set_defaults(func=_oedometer_report)
    r = oed_sub.add_parser("status", help="where each run of a campaign stands (safe while it runs)")
    r.add_argument("--dir", default="oedometer-campaign", help="campaign directory")
    r.add_argument("--json", action="store_true", help="one JSON object instead of the table")
    r.set_defaults(func=_oedometer_status)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
