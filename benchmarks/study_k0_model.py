"""K0 along an oedometric strain path under changes of one model parameter at a time.

Question: which parameter of the model sets the fall of K0 on oedometric loading (our DLo goes
from 0.58 to 0.41, the thesis's stays near 0.5)?  From one recorded configuration of an oedometer
run, with the contacts' tangential history cleared (as in study_k0_lammps.py, whose path this
is), axis 1 is compressed at a constant true strain rate with axes 2 and 3 fixed, once per
variant.  A variant changes one `Material` field (``mu=0.2``, ``nu=0.0`` (K_T/K_N = 1),
``damping_ratio=0.3``) or the strain rate (``rate=0.1``: ten times slower, sampled ten times
less often in steps), or several joined by ``+``.

Printed, one JSON line per variant: K0, K0 of the normal forces alone (sum F_N n (x) l / V) and
the fraction of sliding contacts where sigma1 first reaches each report stress, and K0 at the
end of the path.

    PYTHONPATH=$PWD/python:$PWD python benchmarks/study_k0_model.py RUN.h5 \\
        --variants base,mu=0.1,mu=0.2,mu=0.5,nu=0.0,nu=0.49,damping_ratio=0.3,rate=4,rate=0.1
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
from study_k0_lammps import at_stresses, grainlab_path, start_state  # noqa: E402


def parse_variant(text: str, material: dem.Material, rate: float):
    """(material, rate, rate factor) of a variant such as ``mu=0.2`` or ``nu=0.0+rate=0.1``."""
    factor = 1.0
    for part in text.split("+"):
        if part == "base":
            continue
        key, sep, value = part.partition("=")
        if not sep:
            raise SystemExit(f"a variant is base or FIELD=VALUE[+FIELD=VALUE], got {part!r}")
        if key == "rate":
            factor *= float(value)
        else:
            material = material.replace(**{key: float(value)})
    return material, rate * factor, factor


def normal_part_and_sliding(sim, out):
    """Samples added to study_k0_lammps.grainlab_path's: the contact stress diagonal's normal-force
    part and the fraction of sliding contacts."""
    c = sim.contacts()
    branch = np.asarray(c["branch"])
    distance = np.linalg.norm(branch, axis=1)
    touching = sim.radii[c["i"]] + sim.radii[c["j"]] > distance
    normal = branch[touching] / distance[touching, None]
    fn = np.asarray(c["normal_force"])[touching]
    out.setdefault("stress_normal", []).append(np.einsum("k,ka,ka->a", fn, normal, branch[touching]) / np.prod(sim.cell))
    out.setdefault("sliding", []).append(float(np.mean(np.asarray(c["sliding"])[touching])) if touching.any() else 0.0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_file", help="an oedometer run file (grainlab.dem.oedometer.run_program)")
    ap.add_argument("--record", type=int, default=0)
    ap.add_argument("--variants", default="base,mu=0.1,mu=0.2,mu=0.5,nu=0.0,nu=0.49,damping_ratio=0.3,rate=4,rate=0.1")
    ap.add_argument("--rate", type=float, default=0.25, help="base axial true strain rate, 1/s (I = 9e-6 at 1 MPa)")
    ap.add_argument("--strain", type=float, default=0.0055, help="axial strain ln(L0/L) to apply")
    ap.add_argument("--every", type=int, default=5000, help="steps between samples at the base rate")
    ap.add_argument("--zeta", type=float, default=0.9, help="base normal damping ratio (as study_k0_lammps.py)")
    ap.add_argument("--dt", type=float, default=1.0e-7, help="time step, s")
    args = ap.parse_args(argv)
    grainlab.set_num_threads(1)
    sim0 = start_state(args.run_file, args.record)
    base = sim0.material.replace(damping_ratio=args.zeta)
    for variant in args.variants.split(","):
        material, rate, factor = parse_variant(variant, base, args.rate)
        every = max(1, int(round(args.every / factor)))
        steps = int(math.ceil(args.strain / (rate * args.dt) / every - 1e-9)) * every
        t = time.perf_counter()
        path = grainlab_path(sim0, material, args.dt, sim0.skin, rate, steps, every, extra=normal_part_and_sliding)
        s1 = path["stress"][:, 0]
        sn = path["stress_normal"]
        rows = at_stresses(path, sim0.n)
        for key, row in rows.items():
            k = int(np.nonzero(s1 >= float(key))[0][0])
            row["K0_normal"] = float(0.5 * (sn[k, 1] + sn[k, 2]) / sn[k, 0])
            row["sliding_fraction"] = float(path["sliding"][k])
        emit({"study": "k0_model", "run_file": str(args.run_file), "record": args.record, "n": sim0.n,
              "variant": variant, "mu": material.mu, "nu": material.nu, "kt_over_kn": material.kt_over_kn,
              "zeta": material.damping_ratio, "rate": rate, "dt": args.dt, "steps": steps,
              "inertial_number_at_1MPa": rate * math.sqrt(sim0.mass_d1() / (sim0.d1 * 1e6)),
              "wall_s": time.perf_counter() - t, "at": rows, "sigma1_end": float(s1[-1]),
              "K0_end": float(0.5 * (path["stress"][-1, 1] + path["stress"][-1, 2]) / s1[-1]),
              "strain_end": float(path["strain"][-1])})


if __name__ == "__main__":
    main()
