"""Wall time of the oedometer study: preparations and loading curves (issue: <= 30 min per
N = 4000 loading curve on the 2-core machine), with a profile of where the time goes.

    python benchmarks/bench_oedometer.py --campaign DIR            # timings recorded by a campaign
    python benchmarks/bench_oedometer.py --n 4000 --state DLo      # prepare + load one sample here

``--campaign`` prints one JSON line per preparation and per run from the files a campaign wrote
(each task times itself: stages, stops, steps).  The second form runs one preparation and the
thesis's loading program (10 kPa -> 31.6 MPa, 7 stops) in this process under cProfile, and
prints the wall times, steps, particle-steps per second and the share of time spent in the C++
time stepping (``HertzMindlinSystem.run``) against the rest (measures, checkpoints, Python).
"""
from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import emit  # noqa: E402


def from_campaign(directory: Path) -> None:
    import h5py

    for f in sorted((directory / "preparations").glob("*.json")):
        info = json.loads(f.read_text())
        emit({"kind": "preparation", "state": info["state"], "n": info["n"], "seed": info["seed"],
              "wall_time_s": info["wall_time"], "steps": info["steps"],
              "particle_steps_per_s": info["n"] * info["steps"] / max(info["wall_time"], 1e-9),
              "stages": {s["name"]: {"steps": s["steps"], "wall_time_s": round(s["wall_time"], 1)} for s in info["stages"]}})
    for f in sorted((directory / "runs").glob("*.h5")):
        with h5py.File(f, "r") as h:
            meta = json.loads(h.attrs["metadata"])
            recs = [json.loads(h["records"][k].attrs["record"]) for k in sorted(h["records"])]
        wall = sum(r["wall_time"] for r in recs)
        steps = recs[-1]["steps"] - recs[0]["steps"]
        emit({"kind": "run", **meta, "wall_time_s": wall, "steps": steps,
              "particle_steps_per_s": meta["n"] * steps / max(wall, 1e-9),
              "stops": [{"target": r["target"], "branch": r["branch"], "path_steps": r["path_steps"],
                         "equilibration_steps": r["equilibration_steps"], "wall_time_s": round(r["wall_time"], 1)}
                        for r in recs[1:]]})


def profile_one(n: int, state: str, seed: int, threads: int | None, program: str) -> None:
    import grainlab
    from grainlab.dem.oedometer import run_program
    from grainlab.dem.protocols import prepare

    if threads:
        grainlab.set_num_threads(threads)
    work = Path(tempfile.mkdtemp(prefix="grainlab-bench-oed-"))
    for label, job in (("preparation", lambda: prepare(state, n, seed, workdir=work / "prep", progress=False)),
                       ("loading", lambda: run_program(work / "prep" / _last_stage(work / "prep"), program,
                                                       work / "run.h5", progress=False))):
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        result = job()
        prof.disable()
        wall = time.perf_counter() - t0
        stats = pstats.Stats(prof)
        # the C++ stepping is the bound method HertzMindlinSystem.run (pybind11 names it
        # "<built-in method grainlab._core.dem.run>" in the profile)
        engine = sum(v[3] for k, v in stats.stats.items() if k[0] == "~" and k[2].endswith("_core.dem.run>"))
        steps = result.steps
        emit({"kind": label, "state": state, "n": n, "seed": seed, "program": program if label == "loading" else None,
              "threads": grainlab.get_num_threads(), "wall_time_s": wall, "steps": steps,
              "particle_steps_per_s": n * steps / wall, "engine_time_s": engine,
              "engine_share": engine / wall})


def _last_stage(prep_dir: Path) -> str:
    return sorted(p.name for p in prep_dir.glob("0*_*.h5"))[-1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--campaign", type=Path, help="report the timings a campaign recorded")
    ap.add_argument("--n", type=int, default=4000)
    ap.add_argument("--state", default="DLo")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--program", default="loading")
    args = ap.parse_args(argv)
    if args.campaign is not None:
        from_campaign(args.campaign)
    else:
        profile_one(args.n, args.state, args.seed, args.threads, args.program)
    return 0


if __name__ == "__main__":
    sys.exit(main())
