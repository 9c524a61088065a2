"""Does the loose isotropic state LLi survive the thesis's oedometric loading, and at which rate?

At N = 4 000 our LLi collapses on its first loading segment at I = 1e-5 (sigma1 rises to ~15 kPa,
then every stress falls below 1 % at constant z), whatever the time step or the damping, and it
did not collapse at I = 1e-6 (benchmarks/results/oedometer_n4000/README.md).  This script
brackets the inertial number at which the collapse sets in: from the prepared LLi (friction
mu = 0.3, as record 0 of an oedometer run), axis 1 is strained at constant inertial number
(4.5) towards sigma1 = ``--target``, axes 2 and 3 fixed, once per inertial number, exactly as
the first stop of ``oedometer.run_program`` does.  A path ends when sigma1 reaches the target or
when ``Simulation.strain_to_stress`` reports the collapse (sigma1 below 1 % of its start).

Printed, one JSON line per inertial number: the outcome, steps, axial strain at the end, the
peak sigma1 and the strain at the peak, z at the start, the peak and the end, and the stress
ratio sigma2/sigma1 at the peak; before them, one line with the preparation's friction
mobilisation.  ``--drained STRAIN``: the control experiment instead (axes 2 and 3 held at their
start stresses rather than fixed, to axial strain STRAIN; see ``drained_path``).

    PYTHONPATH=$PWD/python:$PWD python benchmarks/study_lli_collapse.py --workdir /tmp/lli \\
        --seed 0 --inertial-numbers 1e-5,5e-6,3e-6,2e-6
"""
from __future__ import annotations

import argparse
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


def prepared_lli(n: int, seed: int, workdir: Path) -> Path:
    """The LLi preparation of (n, seed), made in ``workdir`` (resumed if interrupted)."""
    final = workdir / f"LLi_n{n}_s{seed}.h5"
    if not final.exists():
        t0 = time.perf_counter()
        prep = dem.prepare("LLi", n, seed, workdir=workdir / f"LLi_n{n}_s{seed}.work", progress=False)
        prep.simulation.save(final)
        emit({"study": "lli_collapse", "prepared": str(final), "steps": prep.steps,
              "wall_s": round(time.perf_counter() - t0, 1)})
    return final


def mobilisation(sim, mu: float) -> dict:
    """Fraction of force-carrying contacts with |F_T| above 0.95 and 0.99 of mu F_N."""
    c = sim.contacts()
    fn = np.asarray(c["normal_force"])
    ft = np.linalg.norm(np.asarray(c["tangential_force"]), axis=1)
    carrying = fn > 0
    ratio = ft[carrying] / (mu * fn[carrying])
    return {"contacts": int(carrying.sum()), "above_0.95": float(np.mean(ratio > 0.95)),
            "above_0.99": float(np.mean(ratio > 0.99))}


def loading_path(start: Path, inertial_number: float, target: float, friction: float, sample_every: int) -> dict:
    sim = dem.Simulation.load(start)
    sim.friction = friction
    length0, steps0 = float(sim.cell[0]), sim.steps
    z0 = sim.coordination_number()
    peak = {"sigma1": float(sim.stress()[0, 0]), "strain": 0.0, "z": z0, "ratio": float("nan")}

    def sample(s):
        stress = s.stress()
        if stress[0, 0] > peak["sigma1"]:
            peak.update(sigma1=float(stress[0, 0]), strain=math.log(length0 / float(s.cell[0])),
                        z=s.coordination_number(), ratio=float(0.5 * (stress[1, 1] + stress[2, 2]) / stress[0, 0]))

    t0 = time.perf_counter()
    try:
        sim.strain_to_stress(target, inertial_number=inertial_number, callback=sample, every=sample_every)
        outcome = "reached"
    except dem.SimulationError as err:
        if "collapsed" not in str(err):
            raise
        outcome = "collapsed"
    return {"inertial_number": inertial_number, "outcome": outcome, "steps": sim.steps - steps0,
            "strain": math.log(length0 / float(sim.cell[0])), "sigma1_end": float(sim.stress()[0, 0]),
            "z_start": z0, "z_end": sim.coordination_number(), "peak_sigma1": peak["sigma1"],
            "peak_strain": peak["strain"], "peak_z": peak["z"], "peak_sigma_lateral_ratio": peak["ratio"],
            "wall_s": round(time.perf_counter() - t0, 1)}


def drained_path(start: Path, inertial_number: float, max_strain: float, friction: float, sample_every: int,
                 lateral_rate_cap: float = 1.0, cell_mass_fraction: float = 1e-3) -> dict:
    """The control experiment: axis 1 strained at the rate of ``inertial_number`` at the start
    stress, axes 2 and 3 held at their start stresses (a drained triaxial compression) instead
    of fixed, to ``max_strain``.  A collapse that comes from shearing a contractant pack at
    nearly constant volume (static liquefaction) cannot happen here: the pack may contract, at
    up to ``lateral_rate_cap`` times the axial rate on each lateral axis."""
    sim = dem.Simulation.load(start)
    sim.friction = friction
    s0 = sim.stress()
    rate = sim.rate_for_inertial_number(inertial_number, float(s0[0, 0]))
    # mixed control (no public method: the library's paths are oedometric or isotropic); the
    # lateral lengths follow their stresses with the preparations' cell mass
    sim._set_control(modes=["strain_rate", "stress", "stress"], strain_rate=[rate, 0.0, 0.0],
                     target_stress=[0.0, float(s0[1, 1]), float(s0[2, 2])],
                     max_strain_rate=lateral_rate_cap * rate,
                     cell_mass=cell_mass_fraction * float(sim.masses.sum()))
    cell0, steps0, z0 = sim.cell.copy(), sim.steps, sim.coordination_number()
    peak, outcome = float(s0[0, 0]), "reached"
    t0 = time.perf_counter()
    while math.log(cell0[0] / sim.cell[0]) < max_strain:
        sim.run(steps=sample_every)
        sigma1 = float(sim.stress()[0, 0])
        peak = max(peak, sigma1)
        if sigma1 < 1e-2 * float(s0[0, 0]):
            outcome = "collapsed"
            break
    s = sim.stress()
    return {"path": "drained", "lateral_rate_cap": lateral_rate_cap, "inertial_number": inertial_number,
            "outcome": outcome, "steps": sim.steps - steps0,
            "strain": math.log(cell0[0] / sim.cell[0]), "volumetric_strain": float(np.log(np.prod(cell0 / sim.cell))),
            "sigma1_end": float(s[0, 0]), "sigma_lateral_end": [float(s[1, 1]), float(s[2, 2])],
            "sigma_lateral_start": [float(s0[1, 1]), float(s0[2, 2])], "peak_sigma1": peak,
            "z_start": z0, "z_end": sim.coordination_number(), "wall_s": round(time.perf_counter() - t0, 1)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--workdir", type=Path, required=True, help="where the preparation is made and kept")
    p.add_argument("--n", type=int, default=4000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--inertial-numbers", default="1e-5,5e-6,3e-6,2e-6")
    p.add_argument("--target", type=float, default=3.162e4, help="sigma1 of the first stop (Pa)")
    p.add_argument("--friction", type=float, default=0.3)
    p.add_argument("--sample-every", type=int, default=1000, help="steps between samples of the peak")
    p.add_argument("--drained", type=float, default=None, metavar="STRAIN",
                   help="instead: the drained control path (lateral stresses held) to this axial strain")
    p.add_argument("--lateral-rate-cap", type=float, default=1.0,
                   help="--drained: the lateral strain rates' cap, in axial rates (default 1)")
    p.add_argument("--threads", type=int, default=None)
    args = p.parse_args(argv)
    if args.threads:
        grainlab.set_num_threads(args.threads)
    args.workdir.mkdir(parents=True, exist_ok=True)
    start = prepared_lli(args.n, args.seed, args.workdir)
    emit({"study": "lli_collapse", "n": args.n, "seed": args.seed,
          "mobilisation": mobilisation(dem.Simulation.load(start), args.friction)})
    for value in args.inertial_numbers.split(","):
        if args.drained is not None:
            result = drained_path(start, float(value), args.drained, args.friction, args.sample_every,
                                  args.lateral_rate_cap)
        else:
            result = loading_path(start, float(value), args.target, args.friction, args.sample_every)
        emit({"study": "lli_collapse", "n": args.n, "seed": args.seed, "threads": grainlab.get_num_threads(), **result})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
