"""DEM throughput: grainlab against LAMMPS (and YADE if installed) on the same dense packing.

For each size N: a dense frictional periodic packing of glass beads (benchmarks/dem_packings.py,
cached), run in a fixed cell with mu = 0.3, the same time step and skin in every code.  The
damping ratio is 0.5 (a value LAMMPS's coeff_restitution damping represents exactly; the thesis
default 0.98 is out of its range).  Timed: the stepping loop only (LAMMPS's "Loop time", YADE's
O.run inside the process, our C++ run()), median of --repeat interleaved runs, each from the
same saved state, the contacts' tangential history cleared in every code (LAMMPS's data file
cannot carry it).  Prints one JSON line per measurement and a summary line with the ratios:

    particle_steps_per_s, ns_per_contact_step, speedup_vs_lammps_1thread, speedup_2_threads
    (from the medians; *_best_of from the fastest run of each)

and the projected wall time of the thesis's oedometric loading of N = 4000 at I = 1e-5 from
10 kPa to 31.6 MPa (from the measured throughput and our time-step rule).

    PYTHONPATH=$PWD/python:$PWD python benchmarks/bench_dem.py --sizes 4000,13500

Why short runs: LAMMPS caps friction with the total normal force (elastic + viscous), we with
the elastic one (documented model difference).  Without damping or without friction the two
codes follow the same trajectory (checked on the 4000-grain pack: the contact count goes
8448 -> 473 (mu = 0), 1228 (zeta = 0) identically in both over 2000 steps), but with both the
history-free pack unjams faster in LAMMPS (2116 contacts left vs 6120 after 2000 steps), which
would make it do less work per step.  Over 400 steps both keep > 99 % of the contacts.
"""
from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # idle BLAS threads spin against our OpenMP ones

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import grainlab  # noqa: E402
import grainlab.dem as dem  # noqa: E402
from common import emit, host_steal_seconds  # noqa: E402
from dem_packings import CACHE, dense_packing  # noqa: E402

ZETA = 0.5
MU = 0.3


def grainlab_run(state_path, steps, threads):
    grainlab.set_num_threads(threads)
    sim = dem.Simulation.load(state_path)
    sim.material = sim.material.replace(mu=MU, damping_ratio=ZETA)
    sim._set_control(modes=["fixed"] * 3, strain_rate=[0.0] * 3)
    # LAMMPS and YADE start their contacts without tangential history (a data file cannot
    # carry it); so do we, or the frictional pack would stay jammed here and unjam there.
    h = sim._core.list_state()
    sim._core.restore_list(h["i"], h["j"], np.zeros_like(h["tangential_force"]), np.zeros_like(h["history_normal"]),
                           np.zeros_like(h["tangential_stiffness"]), h["reference"], h["reference_length"], h["builds"])
    sim._core.compute_forces(0.0)
    c0 = sim.n_contacts
    t = time.perf_counter()
    ok = sim._core.run(int(steps), float(sim.dt))
    elapsed = time.perf_counter() - t
    assert ok
    c1 = sim.n_contacts
    return {"loop_time_s": elapsed, "contacts_start": c0, "contacts_end": c1, "builds": int(sim._core.n_builds)}


def summarize(code, n, steps, threads, runs):
    loop = statistics.median(r["loop_time_s"] for r in runs)
    contacts = statistics.mean(0.5 * (r["contacts_start"] + r["contacts_end"]) for r in runs)
    rec = {"bench": "dem_throughput", "code": code, "n": n, "steps": steps, "threads": threads,
           "loop_time_s": loop, "loop_time_min_s": min(r["loop_time_s"] for r in runs),
           "loop_times_s": [r["loop_time_s"] for r in runs],
           "particle_steps_per_s": n * steps / loop, "ns_per_contact_step": loop / steps / contacts * 1e9,
           "mean_contacts": contacts}
    emit(rec)
    return rec


def projected_oedometric_loading(sim: dem.Simulation, throughput: float, n: int = 4000) -> dict:
    """Wall time of the thesis loading 10 kPa -> 31.6 MPa at I = 1e-5 for n grains.

    Strain per decade of stress from the thesis's Hertzian trend (DHo: 2.28 % loading strain
    over the range, eps ~ sigma^{2/3} apart from the initial part): d eps = (2/3) eps d ln(sigma),
    eps(31.6 MPa) = 2.28 %.  Strain rate from I = 1e-5 at the current sigma (4.5), time step
    from our rule at the current stiffness (dt ~ sigma^{-1/6}), measured by sampling dt at the
    benchmark packing's stress.
    """
    material = dem.GLASS
    d1 = 1e-3
    m1 = float(material.mass(0.5 * d1))
    sigmas = np.logspace(4, math.log10(31.62e6), 400)
    eps_total = 0.0228
    eps = eps_total * (sigmas / sigmas[-1]) ** (2.0 / 3.0)
    # dt(sigma): the automatic rule's force-scale stiffness 10 sigma D1^2 on the smallest pair
    m_pair = m1 / 2.0
    force = 10.0 * sigmas * d1**2
    kn = 3.0 ** (1.0 / 3.0) / 2.0 * material.E_tilde ** (2.0 / 3.0) * d1 ** (1.0 / 3.0) * force ** (1.0 / 3.0)
    dt = 0.02 * 2.0 * math.pi / np.sqrt(kn / m_pair)
    rate = 1e-5 * np.sqrt(d1 * sigmas / m1)
    deps = np.diff(eps)
    steps = float(np.sum(deps / (0.5 * (rate[1:] + rate[:-1]) * 0.5 * (dt[1:] + dt[:-1]))))
    seconds = steps * n / throughput
    return {"bench": "dem_projection", "what": "oedometric loading 10 kPa -> 31.6 MPa at I=1e-5, N=4000",
            "steps": steps, "particle_steps_per_s": throughput, "projected_hours": seconds / 3600.0}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="4000,13500")
    ap.add_argument("--steps", type=int, default=400,
                    help="steps per timed run; short enough that the pack stays dense in every code (see the docstring)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--no-lammps", action="store_true")
    ap.add_argument("--yade", action="store_true", help="also time YADE (Debian yade) through benchmarks/yade_peer.py")
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    thread_counts = [int(t) for t in args.threads.split(",")]

    lammps = yade = None
    if not args.no_lammps:
        import lammps_peer
        lammps = lammps_peer if lammps_peer.available() else None
        if lammps is None:
            print("# LAMMPS not available: pip install 'lammps[mpi]'", file=sys.stderr)
    if args.yade:
        import yade_peer
        yade = yade_peer if yade_peer.available() else None

    for n in sizes:
        prepared = dense_packing(n)
        # a fresh Simulation stores the grains in cell-list order (as LAMMPS sorts its atoms)
        sim = dem.Simulation(prepared.packing(), prepared.material, skin=prepared.skin)
        state = CACHE / f"bench_state_{n}.h5"
        sim.save(state, overwrite=True)
        material = sim.material
        common = dict(positions=sim.positions, radii=sim.radii, box_lengths=sim.cell, density=material.density,
                      E=material.E, nu=material.nu, mu=MU, dt=sim.dt, skin=sim.skin, steps=args.steps)
        velocities = np.hstack([sim.velocities, sim.spins])
        runs = {}
        steal0 = host_steal_seconds()
        for r in range(args.repeat):
            for th in (thread_counts if r % 2 == 0 else thread_counts[::-1]):
                runs.setdefault(("grainlab", th), []).append(grainlab_run(state, args.steps, th))
            if lammps is not None:
                runs.setdefault(("lammps", 1), []).append(
                    lammps.dense_packing_throughput(**common, zeta=ZETA, threads=1, velocities=velocities))
            if yade is not None:
                for th in thread_counts:
                    runs.setdefault(("yade", th), []).append(
                        yade.dense_packing_throughput(**common, threads=th, velocities=sim.velocities))
        steal1 = host_steal_seconds()
        recs = {key: summarize(key[0], n, args.steps, key[1], rs) for key, rs in runs.items()}
        g1 = recs[("grainlab", thread_counts[0])]["particle_steps_per_s"]
        summary = {"bench": "dem_summary", "n": n, "dt": sim.dt, "skin": sim.skin,
                   "phi": sim.solid_fraction(), "z": sim.coordination_number(),
                   "grainlab_particle_steps_per_s": {th: recs[("grainlab", th)]["particle_steps_per_s"] for th in thread_counts},
                   # CPU time lost to other guests of the host during the timed runs (None off Linux)
                   "host_steal_s": None if steal0 is None else steal1 - steal0}
        if len(thread_counts) > 1:
            summary["speedup_2_threads"] = recs[("grainlab", thread_counts[-1])]["particle_steps_per_s"] / g1
            # best of the runs too: on a shared host a run that lost a core to another guest
            # (steal time) drags the 2-thread median far more than the 1-thread one
            summary["speedup_2_threads_best_of"] = (recs[("grainlab", thread_counts[0])]["loop_time_min_s"]
                                                    / recs[("grainlab", thread_counts[-1])]["loop_time_min_s"])
        if ("lammps", 1) in recs:
            lm = recs[("lammps", 1)]["particle_steps_per_s"]
            summary["lammps_particle_steps_per_s"] = lm
            summary["speedup_vs_lammps_1thread"] = g1 / lm
            summary["speedup_vs_lammps_1thread_best_of"] = (recs[("lammps", 1)]["loop_time_min_s"]
                                                            / recs[("grainlab", thread_counts[0])]["loop_time_min_s"])
        if yade is not None:
            summary["yade_particle_steps_per_s"] = {th: recs[("yade", th)]["particle_steps_per_s"] for th in thread_counts}
            summary["speedup_vs_yade_1thread"] = g1 / recs[("yade", thread_counts[0])]["particle_steps_per_s"]
        emit(summary)
        if n == sizes[0]:
            best = max(recs[("grainlab", th)]["particle_steps_per_s"] for th in thread_counts)
            emit(projected_oedometric_loading(sim, best))


if __name__ == "__main__":
    main()
