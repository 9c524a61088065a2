"""Generate (and execute) ``notebooks/06_elastic_moduli.ipynb``: elastic moduli of equilibrated packings.

Usage, from anywhere::

    python notebooks/make_06_elastic_moduli.py               # write + execute at full size
    python notebooks/make_06_elastic_moduli.py --no-execute  # write the cells only

How it is executed (kernel, PYTHONPATH, full size): see ``notebooks/nbtools.py``.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from nbtools import code, main, md  # noqa: E402

NOTEBOOK = Path(__file__).resolve().parent / "06_elastic_moduli.ipynb"


CELLS = [
    md(r"""
# 06 · Elastic moduli of granular packings

`grainlab.dem.elastic_moduli` computes the full $6\times6$ tensor of elastic moduli of an
equilibrated packing from its contact stiffness matrix $\underline{\underline{K}} =
{}^T\underline{\underline{G}}\,\underline{\underline{\mathcal K}}\,\underline{\underline{G}}$
(thesis appendix A), by the strain-imposed formula
$\underline{\underline C} = \underline{\underline k} - \underline{\underline L}\,\tilde{\underline{\underline K}}^{-1}\,{}^T\underline{\underline L}$
(5.7), checked by stress-imposed solves of (5.3).  This notebook

1. checks the moduli of a compressed FCC crystal against their closed form;
2. follows a small packing along an oedometric loading path (stops at
   $\sigma_1 = 10\,\mathrm{kPa}\times10^{k/2}$) and shows the moduli versus $\sigma_1$
   (Figs. 5.1, 5.3, 5.4, 5.7), the anisotropy ratios (5.5, 5.6), the Voigt and Reuss
   estimates against the measured moduli (5.12–5.14) and the wave speeds (5.10–5.11);
3. probes the full DEM with small axial strain increments against $\Delta\sigma_1 = C_{11}\Delta\varepsilon_1$,
   $\Delta\sigma_2 = C_{12}\Delta\varepsilon_1$ (4.19) and measures the quasi-elastic range (Fig. 4.13).

The recorded states of the oedometer campaigns (`grainlab.dem.oedometer`, 3 samples of 4 000
grains per state) are what the thesis's figures average; with `GRAINLAB_OEDOMETER_STATES`
pointing to a folder of saved states (`*.h5`, one per stop) the notebook uses those instead of
its own small series.  Under `GRAINLAB_NOTEBOOK_SMALL=1` (set by the test suite) the series is
shorter.
"""),
    code(r"""
import os, time, glob
import numpy as np
import matplotlib.pyplot as plt
import grainlab.dem as dem
from grainlab.dem import elasticity as el

SMALL = os.environ.get("GRAINLAB_NOTEBOOK_SMALL") == "1"
glass = dem.Material()        # E = 70 GPa, nu = 0.3, mu = 0.3, 2500 kg/m^3
print("sparse solvers here:", el.available_solvers())
"""),
    md(r"""
## 1. The FCC crystal

Under isotropic compression every site of the face-centred cubic lattice is a centre of
inversion symmetry, so the affine displacement field is exact and $C$ is the Voigt expression:
$C_{11} = 2(K_N + K_T)/a$, $C_{12} = (K_N - K_T)/a$, $C_{44} = (K_N + K_T)/a$ for lattice
constant $a$ and contact stiffnesses (4.3)–(4.4).
"""),
    code(r"""
D = 1e-3
a = np.sqrt(2) * D * (1 - 1e-4)
crystal = dem.fcc_packing(4, D, lattice_constant=a)
mod = dem.elastic_moduli(crystal, glass)
h = D - a / np.sqrt(2)
kn = glass.E_tilde * np.sqrt(D) / 2 * np.sqrt(h)
kt = glass.kt_over_kn * kn
exact = {"C11": 2 * (kn + kt) / a, "C12": (kn - kt) / a, "C44": (kn + kt) / a}
got = {"C11": mod.C[0, 0], "C12": mod.C[0, 1], "C44": mod.C[3, 3]}
for key in exact:
    print(f"{key}: {got[key]:.6e} Pa  closed form {exact[key]:.6e}  rel. error {got[key] / exact[key] - 1:.1e}")
print(f"strain- vs stress-imposed: {mod.agreement:.1e}; symmetry error {mod.symmetry_error:.1e}; "
      f"solver {mod.solver}; timings {', '.join(f'{k} {v * 1e3:.0f} ms' for k, v in mod.timings.items())}")
"""),
    md(r"""
## 2. Moduli along an oedometric loading path

A DHi-type sample: a granular gas compressed isotropically to 10 kPa without friction, then
$\mu = 0.3$ switched on and equilibrated (sec. 4.3 criteria).  It is then loaded
oedometrically (stress control on $\sigma_1$, $L_2$ and $L_3$ fixed) to the thesis's stops
$\sigma_1 = 10\,\mathrm{kPa}\times10^{k/2}$, equilibrated and recorded at each.  The loading
here runs at $I \le 10^{-2}$, up to 31.6 MPa, to keep the notebook short (the thesis's program, $I = 10^{-5}$,
is the oedometer campaigns' job).  At small size the first state is the stored 200-grain
packing of the test suite (`tests/data/make_packings.py` made it the same way).
"""),
    code(r"""
import warnings
states = sorted(glob.glob(os.path.join(os.environ.get("GRAINLAB_OEDOMETER_STATES", "/nonexistent"), "*.h5")))
t0 = time.perf_counter()
if states:
    series = [dem.Simulation.load(p) for p in states]
else:
    if SMALL:
        sim = dem.Simulation.load("../tests/data/frictionless_then_frictional_200.h5")
    else:
        gas = dem.granular_gas(500, 0.45, 1e-3, seed=3)
        sim = dem.Simulation(gas, glass.replace(mu=0.0), progress=False)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)   # the mu = 0 stage need not converge fully
            print("mu = 0 stage:", sim.compress(1e4, "isotropic", inertial_number=1e-2, max_steps=1_000_000))
        sim.friction = 0.3
        print("mu = 0.3:", sim.equilibrate(max_steps=3_000_000))
    series = [dem.Simulation(sim.packing(), glass, progress=False)]
    for k in range(1, 8):
        s1 = 10e3 * 10 ** (k / 2)
        report = sim.compress(s1, "oedometric", inertial_number=1e-2, max_steps=3_000_000)
        print(f"sigma1 = {s1:9.4g} Pa: {report}")
        series.append(dem.Simulation(sim.packing(), glass, progress=False))
print(f"{len(series)} states, {series[0].n} grains ({time.perf_counter() - t0:.0f} s)")
"""),
    code(r"""
rows = []
for s in series:
    m = dem.elastic_moduli(s)
    ti = m.ti
    v = el.voigt_estimates(m.stiffness)
    r = el.reuss_estimate(m.stiffness)
    comp = ti.compliances()
    rows.append(dict(sigma1=m.stress[0, 0], sigma2=0.5 * (m.stress[1, 1] + m.stress[2, 2]), P=m.pressure, K0=m.K0,
                     z=m.coordination, zstar=m.coordination_nonrattler, x0=m.rattler_fraction, phi=m.solid_fraction,
                     C11=ti.C11, C22=ti.C22, C12=ti.C12, C23=ti.C23, C44=ti.C44, C55=ti.C55, B=ti.bulk_modulus,
                     C11V=v.C11, C22V=0.5 * (v.C22 + v.C33), C44V=v.C44, C55V=v.C55, BV=v.bulk,
                     SP=m.proportional_compliance(), SPR=r.S_P_formula, SPR_sum=r.S_P_contacts,
                     kn_ratio=v.mean_kn_estimate / v.mean_kn, agreement=m.agreement, ti_dev=ti.departures["relation_5_5"],
                     **comp, **m.wave_speeds()))
t = {k: np.array([row[k] for row in rows]) for k in rows[0]}
print(" sigma1(Pa)    z*    K0    C11(MPa) C22     C12     C23     C44     C55     B      agree   (5.5) dev")
for row in rows:
    print(f"{row['sigma1']:10.4g} {row['zstar']:5.2f} {row['K0']:5.2f}  " +
          "  ".join(f"{row[k] / 1e6:6.1f}" for k in ("C11", "C22", "C12", "C23", "C44", "C55", "B")) +
          f"  {row['agreement']:.0e}  {row['ti_dev']:.3f}")
print(f"(5.10) <K_N> estimate / contact-list mean: {t['kn_ratio'].min():.4f} .. {t['kn_ratio'].max():.4f}")
"""),
    md(r"""
### Moduli versus stress (Figs. 5.1, 5.3, 5.4, 5.7)

The thesis finds $C_{11}\propto\sigma_1^{0.4\text{–}0.46}$ (slope above the naive Hertz 1/3, as
$z$ grows under compression), and $B$ a function of $P$ and $z$.  A 200–500-grain sample is
noisier than the thesis's 3 × 4 000.
"""),
    code(r"""
fig, ax = plt.subplots(1, 4, figsize=(15, 3.4))
for key, style in (("C11", "o-"), ("C22", "s-")):
    ax[0].loglog(t["sigma1"], t[key], style, label=key)
ax[0].loglog(t["sigma1"], t["C11"][0] * (t["sigma1"] / t["sigma1"][0]) ** (1 / 3), "k:", label="slope 1/3")
ax[0].set(xlabel=r"$\sigma_1$ (Pa)", ylabel="Pa", title="longitudinal (5.1)"); ax[0].legend()
ax[1].loglog(t["sigma1"], t["C55"], "o-", label="C55 vs $\\sigma_1$")
ax[1].loglog(t["sigma2"], t["C44"], "s-", label="C44 vs $\\sigma_2$")
ax[1].set(xlabel="stress (Pa)", title="shear (5.3)"); ax[1].legend()
ax[2].loglog(t["sigma1"], t["C12"], "o-", label="C12"); ax[2].loglog(t["sigma1"], t["C23"], "s-", label="C23")
ax[2].set(xlabel=r"$\sigma_1$ (Pa)", title="off-diagonal (5.4)"); ax[2].legend()
ax[3].loglog(t["P"], t["B"], "o-", label="B"); ax[3].set(xlabel="P (Pa)", title="bulk modulus (5.7)")
plt.tight_layout(); plt.show()
if len(t["sigma1"]) >= 3:
    slope = np.polyfit(np.log(t["sigma1"][1:]), np.log(t["C11"][1:]), 1)[0]
    print(f"C11 ~ sigma1^{slope:.3f} over the oedometric stops (thesis: 0.40-0.46)")
"""),
    md(r"""
### Anisotropy (Figs. 5.5, 5.6) and the Voigt / Reuss estimates (Figs. 5.12–5.14)

Dashed: the Voigt estimates (5.22)–(5.25).  The Voigt scheme overestimates the moduli, worst
for shear and at low $z^*$; its bulk modulus $B^V$ (5.27) is within 1–1.15 of $B$; the Reuss
estimate $S_P^R$ (5.30) of the proportional-load compliance (5.29) is within 16 %.
"""),
    code(r"""
fig, ax = plt.subplots(1, 4, figsize=(15, 3.4))
ax[0].semilogx(t["sigma1"], t["C11"] / t["C22"], "o-", label="C11/C22")
ax[0].semilogx(t["sigma1"], t["C11V"] / t["C22V"], "o--", label="Voigt")
ax[0].semilogx(t["sigma1"], t["C55"] / t["C44"], "s-", label="C55/C44")
ax[0].semilogx(t["sigma1"], t["C55V"] / t["C44V"], "s--", label="Voigt")
ax[0].set(xlabel=r"$\sigma_1$ (Pa)", title="anisotropy (5.5, 5.6)"); ax[0].legend()
ax[1].plot(t["zstar"], t["C11V"] / t["C11"], "o", label="C11"); ax[1].plot(t["zstar"], t["C44V"] / t["C44"], "s", label="C44")
ax[1].set(xlabel="$z^*$", ylabel="Voigt / measured", title="(5.12)"); ax[1].legend()
ax[2].semilogx(t["sigma1"], t["BV"] / t["B"], "o-"); ax[2].axhspan(1, 1.15, color="0.9")
ax[2].set(xlabel=r"$\sigma_1$ (Pa)", ylabel="$B^V/B$", title="(5.13)")
ax[3].semilogx(t["sigma1"], t["SPR"] / t["SP"], "o-", label="(5.30)")
ax[3].semilogx(t["sigma1"], t["SPR_sum"] / t["SP"], "s--", label="exact trial-force sum")
ax[3].axhspan(0.84, 1.16, color="0.9"); ax[3].set(xlabel=r"$\sigma_1$ (Pa)", ylabel="$S_P^R/S_P$", title="(5.14)"); ax[3].legend()
plt.tight_layout(); plt.show()
print("B^V/B:", np.round(t["BV"] / t["B"], 3), " S_P^R/S_P:", np.round(t["SPR"] / t["SP"], 3))
"""),
    md(r"""
### Wave speeds (Figs. 5.10, 5.11) and compliances

$V_P^{(1)} = \sqrt{C_{11}/\rho^*}$, $V_P^{(2)} = \sqrt{C_{22}/\rho^*}$, $V_S^{(1)} = \sqrt{C_{55}/\rho^*}$,
$V_S^{(2)} = \sqrt{C_{44}/\rho^*}$ (5.17) with $\rho^* = \rho\Phi(1-x_0)$, normalised by
$\sigma^{1/6}$ as in the thesis.
"""),
    code(r"""
fig, ax = plt.subplots(1, 3, figsize=(12, 3.4))
ax[0].semilogx(t["sigma1"], t["VP1"] / t["sigma1"] ** (1 / 6), "o-", label="$V_P^1/\\sigma_1^{1/6}$")
ax[0].semilogx(t["sigma2"], t["VP2"] / t["sigma2"] ** (1 / 6), "s-", label="$V_P^2/\\sigma_2^{1/6}$")
ax[0].set(xlabel="stress (Pa)", ylabel="m s$^{-1}$ Pa$^{-1/6}$", title="P waves (5.10)"); ax[0].legend()
ax[1].semilogx(t["sigma1"], t["VS1"] / t["sigma1"] ** (1 / 6), "o-", label="$V_S^1/\\sigma_1^{1/6}$")
ax[1].semilogx(t["sigma2"], t["VS2"] / t["sigma2"] ** (1 / 6), "s-", label="$V_S^2/\\sigma_2^{1/6}$")
ax[1].set(xlabel="stress (Pa)", title="S waves (5.11)"); ax[1].legend()
ax[2].semilogx(t["sigma1"], t["nu12"], "o-", label=r"$\nu_{12}$"); ax[2].semilogx(t["sigma1"], t["nu23"], "s-", label=r"$\nu_{23}$")
ax[2].set(xlabel=r"$\sigma_1$ (Pa)", title="Poisson ratios (5.8)"); ax[2].legend()
plt.tight_layout(); plt.show()
"""),
    md(r"""
## 3. The full DEM against the moduli: quasi-elastic range (Figs. 4.11–4.13)

From an equilibrated state, the axial length is shortened at once by $\Delta\varepsilon_1$
(affinely) and the full DEM relaxes at fixed cell; the stress change is compared with
$C_{11}\Delta\varepsilon_1$ and $C_{12}\Delta\varepsilon_1$ (4.19).  The quasi-elastic range is
the largest increment for which both agree within 5 %.  The probe is run on the first state,
whose tangential forces grew from zero; states compressed with friction carry many contacts at
the Coulomb limit and creep under any perturbation (anelastic, sec. 4.5) until a long
stabilisation removes the full mobilisation.
"""),
    code(r"""
state = series[0]
strains = np.array([1e-7, 1e-6]) if SMALL else np.logspace(-7, -4, 7)
t0 = time.perf_counter()
qe = dem.quasi_elastic_range(state, strains=strains)
print(f"({time.perf_counter() - t0:.0f} s)")
for e, a_err, l_err in zip(qe.strains, qe.axial_error, qe.lateral_error):
    print(f"d eps = {e:.1e}: d sigma_1 / (C11 d eps) - 1 = {a_err:+.4f}, d sigma_2 / (C12 d eps) - 1 = {l_err:+.4f}")
print(f"quasi-elastic range (5 %): axial {qe.axial_range:.1e}, lateral {qe.lateral_range:.1e}")
s1 = state.stress()[0, 0]
fig, ax = plt.subplots(figsize=(5, 3.4))
ax.loglog(qe.strains, qe.axial / s1, "o", label=r"DEM $\Delta\sigma_1/\sigma_1$")
ax.loglog(qe.strains, qe.axial_elastic / s1, "k:", label=r"$C_{11}\Delta\varepsilon_1/\sigma_1$")
ax.loglog(qe.strains, qe.lateral / s1, "s", label=r"DEM $\Delta\sigma_2/\sigma_1$")
ax.loglog(qe.strains, qe.lateral_elastic / s1, "k--", label=r"$C_{12}\Delta\varepsilon_1/\sigma_1$")
ax.set(xlabel=r"$\Delta\varepsilon_1$", title="Fig. 4.11-4.12"); ax.legend(); plt.tight_layout(); plt.show()
"""),
    md(r"""
## 4. Elastic strain along the path (4.24)

$\varepsilon_1^{el} = \int d\sigma_1 / C_{11}(\sigma_1)$ with $C_{11}$ interpolated as a power
law between the recorded stops, beside the strain the DEM actually took (Table 4.2: the
elastic strain is of the same order but smaller).
"""),
    code(r"""
if len(t["sigma1"]) >= 3:
    stops = slice(1, None)          # the oedometric stops (the first state is isotropically assembled)
    eps_el = dem.elastic_strain_integral(t["sigma1"][stops], t["C11"][stops])
    lengths = np.array([s.cell[0] for s in series])[stops]
    eps_dem = np.log(lengths[0] / lengths[-1])
    print(f"from {t['sigma1'][stops][0]:.3g} to {t['sigma1'][stops][-1]:.3g} Pa: elastic strain (4.24) "
          f"{eps_el * 100:.3f} %, DEM loading strain {eps_dem * 100:.3f} %")
"""),
]


if __name__ == "__main__":
    # the full-size loading path (500 grains, 7 stops) takes longer than the default 10 min cell limit
    raise SystemExit(main(CELLS, NOTEBOOK, __doc__, cell_timeout=7200))
