"""Oedometric loading programs (thesis sec. 4.4-4.6): strain-rate-controlled compression of
axis 1 with the lateral lengths fixed, stopped at prescribed axial stresses to equilibrate and
record the configuration.

Between stops the axial strain rate keeps the inertial number (4.5) at the current stress,
I = 1e-5 on loading and 1e-6 on unloading (:meth:`Simulation.strain_to_stress`).  At a stop the
axial length is put under stress control at the stop's sigma1 (lateral lengths fixed) until the
sec. 4.3 equilibrium criteria hold (:meth:`Simulation.compress`); the axial strain of that
equilibration (the small "creep" of the thesis) and the change of z it brings are recorded
with the configuration.

Output of :func:`run_program`: one HDF5 file per run::

    /attrs              format, program (JSON), state, seed, n, status
    /summary/<name>     one value per record: target, branch, cycle, Phi, e, z, z*, x0, K0, ...
    /records/NNN        the full Simulation state (Simulation.load(path, group="records/NNN")),
                        /internal_state (the sec. 4.3-4.4 measures), attr "record" (JSON: stop,
                        steps, creep strain, z before/after, timings, equilibrium report)

While it runs, ``workdir`` holds one file per finished record and a checkpoint of the running
segment: run again with the same arguments, a run resumes where it stopped and a finished run
is not redone.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import h5py
import numpy as np

from ..io.dem_state import write_json_atomic, write_state_group
from .measures import fabric_histogram, internal_state, mobilisation_profile, neighbour_anisotropy
from .network import contact_network, find_rattlers
from .simulation import Simulation

__all__ = ["THESIS_STOPS", "LoadingProgram", "program", "PROGRAMS", "run_program", "record_measures",
           "read_run", "RUN_FORMAT", "ProgramError"]

RUN_FORMAT = "grainlab.dem.oedometer_run/1"

#: sigma1 = 10 kPa x 10^(k/2), k = 1..7 (31.62 kPa ... 31.62 MPa), the stops of sec. 4.4.
THESIS_STOPS = tuple(float(1e4 * 10 ** (k / 2)) for k in range(1, 8))

#: Gaps h / D1 at which z(h) and c~2(h) are recorded (Figs. 4.1, 4.9).
NEIGHBOUR_GAPS = (0.0, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 0.1, 0.15, 0.2)


class ProgramError(ValueError):
    """A loading program that cannot be run from the given state."""


@dataclass(frozen=True)
class LoadingProgram:
    """Axial stress stops: ``loading`` strictly increasing, then ``unloading`` strictly
    decreasing (below the last loading stop), the pair repeated ``cycles`` times (Figs.
    4.24-4.25).  Stresses in Pa."""

    loading: tuple
    unloading: tuple = ()
    cycles: int = 1
    loading_inertial_number: float = 1e-5
    unloading_inertial_number: float = 1e-6
    name: str = "custom"

    def __post_init__(self):
        up = tuple(float(s) for s in self.loading)
        down = tuple(float(s) for s in self.unloading)
        object.__setattr__(self, "loading", up)
        object.__setattr__(self, "unloading", down)
        if not up:
            raise ProgramError("a loading program needs at least one loading stop")
        for label, stops in (("loading", up), ("unloading", down)):
            if not all(math.isfinite(s) and s > 0 for s in stops):
                raise ProgramError(f"{label} stops must be positive, finite stresses in Pa, got {stops}")
        if any(b <= a for a, b in zip(up, up[1:])):
            raise ProgramError(f"loading stops must be strictly increasing, got {up}")
        if any(b >= a for a, b in zip(down, down[1:])):
            raise ProgramError(f"unloading stops must be strictly decreasing, got {down}")
        if down and down[0] >= up[-1]:
            raise ProgramError(f"the first unloading stop {down[0]:.4g} Pa must lie below the peak {up[-1]:.4g} Pa")
        if int(self.cycles) != self.cycles or self.cycles < 1:
            raise ProgramError(f"cycles must be a positive integer, got {self.cycles!r}")
        if self.cycles > 1 and (not down or down[-1] >= up[0]):
            raise ProgramError("repeated cycles must unload below the first loading stop")
        for label in ("loading_inertial_number", "unloading_inertial_number"):
            v = getattr(self, label)
            if not (0 < v <= 1e-2):
                raise ProgramError(f"{label} must be in (0, 1e-2], got {v!r}")

    def segments(self) -> list[dict]:
        """The stops in order: dicts with branch ("loading"/"unloading"), cycle, target, I."""
        out = []
        for c in range(int(self.cycles)):
            out += [{"branch": "loading", "cycle": c, "target": s, "inertial_number": self.loading_inertial_number}
                    for s in self.loading]
            out += [{"branch": "unloading", "cycle": c, "target": s, "inertial_number": self.unloading_inertial_number}
                    for s in self.unloading]
        return out

    def check_start(self, sigma1: float) -> None:
        """The first stop must be above the current axial stress (a loading program)."""
        if not self.loading[0] > sigma1 * (1.0 + 1e-6):
            raise ProgramError(f"the first loading stop {self.loading[0]:.4g} Pa is not above the current axial stress "
                               f"{sigma1:.4g} Pa; a loading program starts by compressing")
        if self.unloading and self.unloading[-1] <= 0:
            raise ProgramError("unloading stops must stay positive")

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @classmethod
    def from_json(cls, text: str) -> "LoadingProgram":
        d = json.loads(text)
        return cls(tuple(d["loading"]), tuple(d["unloading"]), d["cycles"], d["loading_inertial_number"],
                   d["unloading_inertial_number"], d["name"])


def _stops_up_to(peak):
    stops = tuple(s for s in THESIS_STOPS if s <= peak * (1 + 1e-3))   # "316.2kPa" names 10^5.5 Pa
    if not stops or not math.isclose(stops[-1], peak, rel_tol=1e-3):
        raise ProgramError(f"peak {peak:.4g} Pa is not one of the thesis's stops {', '.join(f'{s:.4g}' for s in THESIS_STOPS)}")
    return stops


def _parse_stress(text: str) -> float:
    t = text.strip()
    for suffix, factor in (("MPa", 1e6), ("kPa", 1e3), ("Pa", 1.0)):
        if t.endswith(suffix):
            return float(t[: -len(suffix)]) * factor
    return float(t)


def program(name: str, sigma0: float = 1e4) -> LoadingProgram:
    """A named program of the thesis:

    ``"loading"``  10 kPa -> 31.62 MPa, the 7 stops of :data:`THESIS_STOPS` (Figs. 4.2-4.10);
    ``"cycle"``    the loading, then unloading through the same stops back to sigma0 (Figs. 4.19-4.23);
    ``"cycle:P"``  a partial cycle: loading up to the stop P (31.62kPa, 316.2kPa, 3.162MPa ...)
                   and unloading to sigma0 (sec. 4.6);
    ``"repeat:P:K"``  K cycles to P and back (Figs. 4.24-4.25).
    """
    parts = name.split(":")
    head = parts[0]
    if head == "loading" and len(parts) == 1:
        return LoadingProgram(THESIS_STOPS, name=name)
    if head in ("cycle", "repeat"):
        peak = THESIS_STOPS[-1] if len(parts) == 1 else _parse_stress(parts[1])
        up = _stops_up_to(peak)
        down = tuple(reversed(up[:-1])) + (float(sigma0),)
        cycles = 1
        if head == "repeat":
            if len(parts) != 3:
                raise ProgramError(f"repeated cycles are named 'repeat:PEAK:CYCLES', got {name!r}")
            cycles = int(parts[2])
        elif len(parts) > 2:
            raise ProgramError(f"a cycle is named 'cycle' or 'cycle:PEAK', got {name!r}")
        return LoadingProgram(up, down, cycles, name=name)
    raise ProgramError(f"unknown loading program {name!r}; known: {', '.join(PROGRAMS)}")


PROGRAMS = ("loading", "cycle", "cycle:31.62kPa", "cycle:316.2kPa", "cycle:3.162MPa", "repeat:316.2kPa:3")


# ---------------------------------------------------------------------------------- measures
def record_measures(sim: Simulation, axis: int = 0) -> tuple[dict, dict]:
    """(scalars, arrays) of one configuration: :func:`internal_state` plus the force pdf, the
    |n1| histogram with its Legendre fits (Fig. 4.7), z(h) and c~2(h) (Figs. 4.1, 4.9) and the
    friction mobilisation profile (Figs. 4.17-4.18)."""
    min_contacts = 4 if sim.friction == 0 else 2
    st = internal_state(sim, axis=axis, min_contacts=min_contacts)
    net = contact_network(sim)
    rattler = find_rattlers(net, min_contacts)
    kept = net.subset(~rattler[net.i] & ~rattler[net.j])
    scalars = {k: float(getattr(st, k)) for k in (
        "solid_fraction", "void_ratio", "coordination", "coordination_star", "rattler_fraction",
        "mean_normal_force", "mean_normal_force_estimate", "Z2", "Z13", "K0", "K0_normal", "c2", "A2", "A4", "f2",
        "f2_first_order", "K0_estimate", "K0_estimate_first_order", "sliding_fraction", "nearly_sliding_fraction")}
    scalars["sigma1"] = float(st.stress[axis, axis])
    scalars["stiffness_level"] = sim.material.stiffness_level(scalars["sigma1"])
    scalars["rattler_min_contacts"] = min_contacts
    edges, density = st.force_pdf
    hist = fabric_histogram(kept.normal, axis)
    neigh = neighbour_anisotropy(sim.packing(with_contacts=False), np.asarray(NEIGHBOUR_GAPS) * sim.d1, axis, rattler)
    arrays = {"stress": st.stress, "force_pdf_edges": edges, "force_pdf": density,
              "fabric_edges": hist["edges"], "fabric_density": hist["density"], "fabric_order2": hist["order2"],
              "fabric_order4": hist["order4"], "gap_over_d1": np.asarray(NEIGHBOUR_GAPS),
              "z_of_gap": neigh["z"], "c2_of_gap": neigh["c2"]}
    if sim.friction > 0:
        mob = mobilisation_profile(kept, sim.friction, axis)
        arrays.update({"mobilisation_edges": mob["edges"], "mobilisation_mean": mob["mean"],
                       "sliding": mob["sliding"], "nearly_sliding": mob["nearly_sliding"]})
    return scalars, arrays


def _write_record(path: Path, sim: Simulation, record: dict) -> None:
    """One record file: the full state at the root, the measures, the record's metadata."""
    scalars, arrays = record_measures(sim)
    record = {**record, **{"measures": scalars}}
    state = sim._state()
    tmp = path.with_name(path.name + f".tmp-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as f:
            write_state_group(f, state)
            g = f.create_group("internal_state")
            for k, v in arrays.items():
                g.create_dataset(k, data=np.asarray(v))
            for k, v in scalars.items():
                g.attrs[k] = v
            f.attrs["record"] = json.dumps(record)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


# ---------------------------------------------------------------------------------- running
@dataclass
class RunResult:
    path: Path
    records: list = field(default_factory=list)    # the record dicts (with their measures)
    wall_time: float = 0.0
    steps: int = 0


def run_program(initial, prog: LoadingProgram | str, output, *, workdir=None, friction: float = 0.3,
                max_steps_per_stop: int | None = 50_000_000, checkpoint_every: int = 50_000,
                metadata: dict | None = None, overwrite: bool = False, progress: bool | None = None,
                log=None, continue_from=None) -> RunResult:
    """Run ``prog`` on ``initial`` (a Simulation, or the path of a saved state) and write the
    run file ``output`` (see the module doc).

    ``friction`` is set before the first stop (mu = 0.3 for every state, sec. 4.4).  The initial
    configuration is record 0.  ``workdir`` (default ``output`` + ``.work``) holds the finished
    records and the checkpoint of the running stop; a second call resumes there.  An existing
    ``output`` is refused unless ``overwrite`` (nothing saved is replaced silently).
    ``log(message)`` is called after each stop.

    ``continue_from``: a finished run file whose program is the beginning of ``prog`` (the
    loading of a cycle, say), with the same friction; its records are taken over as they are
    and ``prog`` goes on from its last one, so a cycle need not redo a loading already run.
    ``initial`` may then be None (the run's record 0 is the initial state).
    """
    prog = program(prog) if isinstance(prog, str) else prog
    if not isinstance(prog, LoadingProgram):
        raise TypeError(f"prog must be a LoadingProgram or a program name, got {type(prog).__name__}")
    output = Path(output)
    if output.exists() and not overwrite:
        raise FileExistsError(f"{output} exists; pass overwrite=True or choose another output")
    if not (friction >= 0 and math.isfinite(friction)):
        raise ValueError(f"friction must be >= 0, got {friction!r}")
    segments = prog.segments()
    earlier = None if continue_from is None else _continuable_records(continue_from, segments, friction)
    if initial is None and earlier is None:
        raise TypeError("initial may be None only with continue_from")
    workdir = Path(workdir) if workdir is not None else output.with_name(output.name + ".work")
    workdir.mkdir(parents=True, exist_ok=True)
    spec = {"program": json.loads(prog.to_json()), "friction": friction, "metadata": metadata or {}}
    spec_file = workdir / "program.json"
    if spec_file.exists():
        if json.loads(spec_file.read_text()) != json.loads(json.dumps(spec)):
            raise ProgramError(f"{workdir} holds an interrupted run of another program; remove it or use another workdir")
    else:
        write_json_atomic(spec_file, spec)

    t0 = time.perf_counter()
    record_files = [workdir / f"record_{k:03d}.h5" for k in range(len(segments) + 1)]
    if earlier is not None:
        _take_over_records(continue_from, earlier, record_files)
    current, progress_file = workdir / "current.h5", workdir / "progress.json"

    # record 0: the initial configuration, friction switched to its production value
    if not record_files[0].exists():
        sim = initial if isinstance(initial, Simulation) else Simulation.load(initial, progress=progress)
        prog.check_start(float(sim.stress()[0, 0]))
        sim.friction = friction
        _write_record(record_files[0], sim, {"index": 0, "branch": "initial", "cycle": 0,
                                             "target": float(sim.stress()[0, 0]), "steps": sim.steps,
                                             "path_steps": 0, "equilibration_steps": 0, "creep_strain": 0.0,
                                             "z_before": sim.coordination_number(), "z_after": sim.coordination_number(),
                                             "wall_time": 0.0, "report": None})
    sim = None
    for k, seg in enumerate(segments, start=1):
        if record_files[k].exists():
            continue
        meta = json.loads(progress_file.read_text()) if progress_file.exists() else {}
        if meta.get("record") == k and current.exists():
            sim = Simulation.load(current, checkpoint=current, checkpoint_every=checkpoint_every, progress=progress)
        else:
            sim = Simulation.load(record_files[k - 1], checkpoint=current, checkpoint_every=checkpoint_every,
                                  progress=progress)
            meta = {"record": k, "phase": "path", "start_steps": sim.steps, "wall_time": 0.0}
            write_json_atomic(progress_file, meta)
        t_seg = time.perf_counter()
        if meta["phase"] == "path":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)     # judged just below, with the stop's number
                sim.strain_to_stress(seg["target"], inertial_number=seg["inertial_number"], max_steps=max_steps_per_stop)
            if (float(sim.stress()[0, 0]) - seg["target"]) * (1 if seg["branch"] == "loading" else -1) < 0:
                raise ProgramError(f"stop {k}: sigma1 did not reach {seg['target']:.4g} Pa within {max_steps_per_stop} "
                                   "steps (the checkpoint is kept; raise max_steps_per_stop and run again)")
            meta.update({"phase": "equilibrate", "path_steps": sim.steps - meta["start_steps"],
                         "length_before": float(sim.cell[0]), "z_before": sim.coordination_number(),
                         "equilibration_start": sim.steps,
                         "wall_time": meta["wall_time"] + time.perf_counter() - t_seg})
            sim.save(current, overwrite=True)
            write_json_atomic(progress_file, meta)
            t_seg = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            report = sim.compress(seg["target"], "oedometric", inertial_number=seg["inertial_number"],
                                  max_steps=max_steps_per_stop)
        if not report.converged:
            raise ProgramError(f"stop {k} ({seg['branch']} to {seg['target']:.4g} Pa) not in equilibrium: {report} "
                               "(the checkpoint is kept; raise max_steps_per_stop and run again)")
        sim.checkpoint = None
        record = {"index": k, **seg, "steps": sim.steps, "path_steps": int(meta["path_steps"]),
                  "equilibration_steps": int(sim.steps - meta["equilibration_start"]),
                  "creep_strain": float(math.log(meta["length_before"] / sim.cell[0])),
                  "z_before": float(meta["z_before"]), "z_after": sim.coordination_number(),
                  "wall_time": float(meta["wall_time"] + time.perf_counter() - t_seg), "report": str(report)}
        _write_record(record_files[k], sim, record)
        for p in (current, progress_file):
            if p.exists():
                p.unlink()
        if log is not None:
            log(f"stop {k}/{len(segments)}: {seg['branch']} {seg['target']:.4g} Pa, {record['path_steps']} + "
                f"{record['equilibration_steps']} steps, {record['wall_time']:.0f} s")

    result = _assemble(output, record_files, spec, overwrite)
    result.wall_time = time.perf_counter() - t0
    shutil.rmtree(workdir)
    return result


_SUMMARY_KEYS = ("index", "cycle", "target", "steps", "path_steps", "equilibration_steps", "creep_strain",
                 "z_before", "z_after", "wall_time")


def _continuable_records(run_file, segments: list[dict], friction: float) -> int:
    """How many records of the finished run ``run_file`` a program of ``segments`` can take over
    (its record 0 and its stops), checked before anything is written."""
    with h5py.File(run_file, "r") as f:
        if f.attrs.get("format") != RUN_FORMAT:
            raise ProgramError(f"{run_file} is not a grainlab oedometer run (format {f.attrs.get('format')!r})")
        done = LoadingProgram.from_json(f.attrs["program"]).segments()
        done_friction = float(f.attrs["friction"])
        n_records = len(f["records"])
    if done_friction != friction:
        raise ProgramError(f"{run_file} ran with friction {done_friction}, this program with {friction}")
    if n_records != len(done) + 1:
        raise ProgramError(f"{run_file} holds {n_records} records for {len(done)} stops; it is not a finished run")
    if len(done) > len(segments) or done != segments[:len(done)]:
        raise ProgramError(f"the program of {run_file} is not the beginning of this one: its stops cannot be taken over")
    return n_records


def _take_over_records(run_file, n_records: int, record_files) -> None:
    """Write records 0 .. n_records - 1 of a finished run as this run's record files."""
    with h5py.File(run_file, "r") as f:
        for k in range(n_records):
            if record_files[k].exists():
                continue
            tmp = record_files[k].with_name(record_files[k].name + f".tmp-{os.getpid()}")
            try:
                with h5py.File(tmp, "w") as dst:
                    _copy_group(f[f"records/{k:03d}"], dst)
                os.replace(tmp, record_files[k])
            finally:
                if tmp.exists():
                    tmp.unlink()


def _copy_group(src: h5py.Group, dst: h5py.Group) -> None:
    """Every member and attribute of ``src`` into ``dst`` (a record file <-> a run file's record)."""
    for key in src:
        src.copy(src[key], dst, name=key)
    for key, value in src.attrs.items():
        dst.attrs[key] = value


def _assemble(output: Path, record_files, spec, overwrite) -> RunResult:
    """Copy the record files into one run file (atomic rename)."""
    tmp = output.with_name(output.name + f".tmp-{os.getpid()}")
    records = []
    try:
        with h5py.File(tmp, "w") as out:
            out.attrs["format"] = RUN_FORMAT
            out.attrs["program"] = json.dumps(spec["program"])
            out.attrs["friction"] = spec["friction"]
            out.attrs["metadata"] = json.dumps(spec["metadata"])
            grp = out.create_group("records")
            for k, path in enumerate(record_files):
                with h5py.File(path, "r") as src:
                    _copy_group(src, grp.create_group(f"{k:03d}"))
                    records.append(json.loads(src.attrs["record"]))
            summary = out.create_group("summary")
            for key in _SUMMARY_KEYS:
                summary.create_dataset(key, data=np.array([r[key] for r in records], dtype=float))
            summary.create_dataset("branch", data=np.array([r["branch"] for r in records], dtype="S9"))
            # records taken over or resumed from an older version may lack a newer measure: nan
            keys = list(dict.fromkeys(k for r in records for k in r["measures"]))
            for key in keys:
                summary.create_dataset(key, data=np.array([r["measures"].get(key, np.nan) for r in records], dtype=float))
        if output.exists() and not overwrite:
            raise FileExistsError(f"{output} appeared while the run was finishing; the records stay in the workdir")
        os.replace(tmp, output)
    finally:
        if tmp.exists():
            tmp.unlink()
    return RunResult(output, records, 0.0, int(records[-1]["steps"] - records[0]["steps"]))


def read_run(path) -> dict:
    """A run file's summary (arrays over the records), program and metadata."""
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != RUN_FORMAT:
            raise ValueError(f"{path} is not a grainlab oedometer run (format {f.attrs.get('format')!r})")
        s = {k: d[()] for k, d in f["summary"].items()}
        s["branch"] = np.array([b.decode() for b in s["branch"]])
        arrays = {}
        for name, rec in f["records"].items():
            arrays[int(name)] = {k: d[()] for k, d in rec["internal_state"].items()}
        return {"summary": s, "program": json.loads(f.attrs["program"]), "friction": float(f.attrs["friction"]),
                "metadata": json.loads(f.attrs["metadata"]), "records": arrays}
