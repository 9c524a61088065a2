"""K0 along an oedometric strain path: grainlab and LAMMPS side by side from the same state.

Question: is the fall of K0 = (sigma2 + sigma3) / (2 sigma1) on oedometric loading (to 0.44 at
1 MPa from every preparation, where the thesis has DLo's K0 ~ 0.5 flat) a property of the model
and protocol, or of our engine?  Both codes start from one recorded configuration of an
oedometer run (positions, radii, cell, fluctuating velocities, spins), with the contacts'
tangential history cleared in both (a LAMMPS data file cannot carry it), and compress axis 1 at
the same constant true strain rate with axes 2 and 3 fixed, with the same time step, skin and
material: Hertz-Mindlin (4.2)-(4.4), mu = 0.3, normal damping ratio ``--zeta`` (0.9 by default:
LAMMPS's coeff_restitution damping represents zeta < sqrt(5/6) exactly, not the thesis's 0.98).
LAMMPS: ``pair_style granular hertz/material ... mindlin_rescale/force``, ``fix nve/sphere``,
``fix deform ... trate ... remap v`` with the grains started on the affine velocity field
(benchmarks/lammps_peer.py: oedometric_strain_path).

The remaining model differences (lever arms R vs R - h/2, Coulomb cap on the total vs the
elastic normal force) are O(h/R) and O(damping force / elastic force) ~ 1e-3 on a slow path;
the trajectories of the two codes still diverge (a many-body packing is chaotic), so the
comparison is of the K0(sigma1) and z(sigma1) curves, whose sample-to-sample noise at N = 4000
is about 0.01.

    PYTHONPATH=$PWD/python:$PWD python benchmarks/study_k0_lammps.py \\
        RUN.h5 --record 0 --rate 0.25 --strain 0.004 --out results.json

Prints one JSON line per code (with K0 and z at sigma1 = 31.6 kPa ... 1 MPa, interpolated in
log sigma1 along the path) and writes the full curves to ``--out``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import grainlab  # noqa: E402
import grainlab.dem as dem  # noqa: E402
from common import emit  # noqa: E402

REPORT_STRESSES = (3.162e4, 1e5, 3.162e5, 1e6, 3.162e6)


def start_state(run_file, record: int):
    return dem.Simulation.load(run_file, group=f"records/{record:03d}")


def grainlab_path(sim0, material, dt, skin, rate, steps, every, extra=None):
    """The oedometric path in grainlab; ``extra(sim, out)`` may add its own samples to ``out``."""
    sim = dem.Simulation(sim0.packing(with_contacts=False), material, skin=skin, time_step=dt)
    # The first half-kick uses the forces of step 0: recompute them with the cell already moving,
    # as LAMMPS's grains start on the affine field (the dashpots see the affine approach speed).
    rates = [0.0] * 3
    rates[0] = float(rate)
    sim._set_control(modes=["strain_rate", "fixed", "fixed"], strain_rate=rates, max_strain_rate=math.inf)
    sim._core.compute_forces(0.0)    # dt = 0: no tangential increment for this re-evaluation
    l0 = sim.cell[0]
    out = {"step": [], "strain": [], "stress": [], "contacts": [], "max_overlap": []}
    radii = sim.radii

    def sample():
        out["step"].append(sim.steps)
        out["strain"].append(math.log(l0 / sim.cell[0]))
        out["stress"].append(np.diag(sim.contact_stress()).copy())
        out["contacts"].append(sim.n_contacts)
        c = sim.contacts()
        overlap = radii[c["i"]] + radii[c["j"]] - np.linalg.norm(c["branch"], axis=1)
        out["max_overlap"].append(float(overlap.max()) if len(overlap) else 0.0)
        if extra is not None:
            extra(sim, out)

    sample()
    for _ in range(steps // every):
        sim.strain(rate=rate, axis=0, steps=every)
        sample()
    return {k: np.array(v) for k, v in out.items()}


def at_stresses(path, n):
    """K0 and z where sigma1 first reaches each report stress (log-linear interpolation)."""
    s = np.asarray(path["stress"])
    s1 = s[:, 0]
    k0 = 0.5 * (s[:, 1] + s[:, 2]) / np.where(s1 > 0, s1, np.nan)
    z = 2.0 * np.asarray(path["contacts"]) / n
    rows = {}
    for target in REPORT_STRESSES:
        above = np.nonzero(s1 >= target)[0]
        if len(above) == 0 or above[0] == 0:
            continue
        k = above[0]
        w = (math.log(target) - math.log(s1[k - 1])) / (math.log(s1[k]) - math.log(s1[k - 1])) if s1[k - 1] > 0 else 1.0
        rows[f"{target:.4g}"] = {"K0": float((1 - w) * k0[k - 1] + w * k0[k]),
                                 "z": float((1 - w) * z[k - 1] + w * z[k]),
                                 "strain": float((1 - w) * path["strain"][k - 1] + w * path["strain"][k])}
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_file", help="an oedometer run file (grainlab.dem.oedometer.run_program)")
    ap.add_argument("--record", type=int, default=0, help="the record to start from (0: the initial state)")
    ap.add_argument("--rate", type=float, default=0.25, help="axial true strain rate eps_dot, 1/s")
    ap.add_argument("--strain", type=float, default=0.004, help="axial strain ln(L0/L) to apply")
    ap.add_argument("--every", type=int, default=1000, help="steps between samples")
    ap.add_argument("--zeta", type=float, default=0.9, help="normal damping ratio in both codes")
    ap.add_argument("--dt", type=float, default=1.0e-7, help="time step, s (both codes)")
    ap.add_argument("--codes", default="grainlab,lammps",
                    help="grainlab, lammps, and lammps_remap_x: LAMMPS with fix deform ... remap x, whose "
                         "tangential springs miss the affine part of the relative motion (a hypothesis test, "
                         "not the thesis's model)")
    ap.add_argument("--out", type=Path, help="JSON file for the full curves")
    args = ap.parse_args(argv)
    grainlab.set_num_threads(1)

    sim0 = start_state(args.run_file, args.record)
    m = sim0.material.replace(damping_ratio=args.zeta)
    steps = int(math.ceil(args.strain / (args.rate * args.dt) / args.every - 1e-9)) * args.every
    common = {"study": "k0_lammps", "run_file": str(args.run_file), "record": args.record, "n": sim0.n,
              "rate": args.rate, "dt": args.dt, "steps": steps, "zeta": args.zeta, "mu": m.mu,
              "skin": sim0.skin, "sigma1_start": float(sim0.stress()[0, 0]),
              "K0_start": float(0.5 * (sim0.stress()[1, 1] + sim0.stress()[2, 2]) / sim0.stress()[0, 0]),
              "inertial_number_at_1MPa": args.rate * math.sqrt(sim0.mass_d1() / (sim0.d1 * 1e6))}
    curves = {}
    for code in args.codes.split(","):
        t = time.perf_counter()
        if code == "grainlab":
            path = grainlab_path(sim0, m, args.dt, sim0.skin, args.rate, steps, args.every)
        elif code in ("lammps", "lammps_remap_x"):
            import lammps_peer
            if not lammps_peer.available():
                print("# LAMMPS not available: pip install 'lammps[mpi]'", file=sys.stderr)
                continue
            path = lammps_peer.oedometric_strain_path(
                sim0.positions, sim0.radii, sim0.cell, m.density, m.E, m.nu, m.mu, args.zeta, args.dt,
                sim0.skin, args.rate, steps, args.every, velocities=sim0.velocities, spins=sim0.spins,
                remap="x" if code == "lammps_remap_x" else "v")
        else:
            raise SystemExit(f"unknown code {code!r}")
        wall = time.perf_counter() - t
        curves[code] = path
        emit({**common, "code": code, "wall_s": wall, "at": at_stresses(path, sim0.n),
              "sigma1_end": float(path["stress"][-1, 0]), "strain_end": float(path["strain"][-1])})
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({**common, "curves": {
            code: {k: np.asarray(v).tolist() for k, v in p.items() if k != "lammps_version"}
            for code, p in curves.items()}}))


if __name__ == "__main__":
    main()
