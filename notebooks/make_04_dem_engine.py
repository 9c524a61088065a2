"""Generate (and execute) ``notebooks/04_dem_engine.ipynb``: the DEM engine against closed forms.

Usage, from anywhere::

    python notebooks/make_04_dem_engine.py               # write + execute at full size
    python notebooks/make_04_dem_engine.py --no-execute  # write the cells only

How it is executed (kernel, PYTHONPATH, full size): see ``notebooks/nbtools.py``.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from nbtools import code, main, md  # noqa: E402

NOTEBOOK = Path(__file__).resolve().parent / "04_dem_engine.ipynb"


CELLS = [
    md(r"""
# 04 · The DEM engine

`grainlab.dem` simulates Hertz–Mindlin spheres in a periodic cell (thesis sec. 4.2). This
notebook checks the engine against closed forms and shows a first preparation:

1. the contact law (4.2)–(4.4) and the restitution given by the damping ratio;
2. a binary head-on collision against Hertz's analytic solution, undamped and damped;
3. energy conservation of a dense frictionless packing without damping (velocity Verlet);
4. a small granular gas compressed isotropically to 10 kPa with $\mu = 0.3$: $\Phi$, $z$ and
   $\sigma$ over time, and the equilibrium criteria of sec. 4.3;
5. a rendered snapshot (a slice through the cell) and a VTU export for ParaView.

The notebook runs at full size by default (a few minutes on two cores).  With
`GRAINLAB_NOTEBOOK_SMALL=1` (set by `tests/test_notebooks.py`) it uses fewer grains and shorter
runs.  SI units throughout.
"""),
    code(r"""
import os, time
import numpy as np
import matplotlib.pyplot as plt
import grainlab
import grainlab.dem as dem

SMALL = os.environ.get("GRAINLAB_NOTEBOOK_SMALL") == "1"
print(f"grainlab {grainlab.__version__}, OpenMP: {grainlab.has_openmp()}, threads: {grainlab.get_num_threads()}")
"""),
    md(r"""
## 1. Contact law and restitution

$F_N = \tilde E\sqrt{d}/3\,h^{3/2}$, $K_N = \tilde E\sqrt{d}/2\,h^{1/2}$, $K_T = (2-2\nu)/(2-\nu)\,K_N$,
with the normal viscous force $2\zeta\sqrt{m_{ij}K_N}\,\dot h$.  Because $K_N \propto h^{1/2}$,
the scaled collision equation contains $\zeta$ only: the restitution $e(\zeta)$ does not depend on
the impact velocity.  The thesis's "very low restitution" is our default $\zeta = 0.98$.
"""),
    code(r"""
zetas = np.linspace(0, 3, 31)
e = [dem.restitution_from_damping(z) for z in zetas]
fig, ax = plt.subplots(figsize=(4.5, 3))
ax.plot(zetas, e)
ax.axvline(dem.GLASS.zeta, color="k", lw=0.8, ls=":")
ax.set(xlabel=r"damping ratio $\zeta$", ylabel="restitution $e$", title="Hertz + viscous damping")
plt.show()
print(f"glass: E~ = {dem.GLASS.E_tilde:.4g} Pa, K_T/K_N = {dem.GLASS.kt_over_kn:.4f}, "
      f"zeta = {dem.GLASS.zeta}, e = {dem.GLASS.coefficient_of_restitution:.4f}")
print(f"stiffness level kappa (4.7): 10 kPa -> {dem.GLASS.stiffness_level(1e4):.0f}, "
      f"31.6 MPa -> {dem.GLASS.stiffness_level(31.62e6):.0f}")
"""),
    md(r"""
## 2. Binary collision against Hertz

Two 1 mm glass beads meet head on at 0.1 m/s.  Hertz's solution gives the maximum overlap
$h_{max} = (5 m v^2 / 4k)^{2/5}$, the maximum force $k h_{max}^{3/2}$ and the duration
$2.9432\,h_{max}/v$.
"""),
    code(r"""
R, v = 0.5e-3, 0.1

def collision(material, steps_per_contact=1000):
    col = dem.hertz_collision(material, R, R, v)
    p = dem.Packing([[4e-3, 5e-3, 5e-3], [4e-3 + 2 * R + 1e-12, 5e-3, 5e-3]], [R, R], [1e-2] * 3,
                    velocities=[[v / 2, 0, 0], [-v / 2, 0, 0]])
    sim = dem.Simulation(p, material, time_step=col.duration / steps_per_contact)
    rec = []
    def record(s):
        x = s.positions
        c = s.contacts()
        rec.append((s.time, 2 * R - np.linalg.norm(x[1] - x[0]), c["normal_force"][0] if len(c["i"]) else 0.0,
                    s.velocities[1, 0] - s.velocities[0, 0]))
    record(sim)
    sim.run(steps=int(2.0 * steps_per_contact), callback=record, every=1)
    return col, np.array(rec)

fig, axes = plt.subplots(1, 2, figsize=(10, 3.4))
for zeta, style in [(0.0, "-"), (0.98, "--")]:
    mat = dem.Material(damping_ratio=zeta)
    col, rec = collision(mat)
    t, h, f, dv = rec.T
    inside = h > 0
    axes[0].plot(h[inside] * 1e9, f[inside], style, label=f"grainlab, zeta = {zeta}")
    axes[1].plot(t * 1e6, f, style, label=f"zeta = {zeta}")
    if zeta == 0.0:
        hh = np.linspace(0, col.max_overlap, 100)
        axes[0].plot(hh * 1e9, col.stiffness_coefficient * hh ** 1.5, "k:", label="Hertz (4.2)")
        k = np.nonzero(np.diff(np.sign(h)))[0]
        times = t[k] - h[k] * (t[k + 1] - t[k]) / (h[k + 1] - h[k])
        print(f"undamped: F_max {f.max():.6g} N (Hertz {col.max_force:.6g}, rel. err {f.max() / col.max_force - 1:.1e}); "
              f"duration {times[1] - times[0]:.6g} s (Hertz {col.duration:.6g}, rel. err {(times[1] - times[0]) / col.duration - 1:.1e})")
    else:
        print(f"zeta = {zeta}: restitution {dv[-1] / v:.4f} (scaled equation: {mat.coefficient_of_restitution:.4f}, "
              "first order in dt because the viscous force sees the half-step velocity)")
axes[0].set(xlabel="overlap h (nm)", ylabel="normal force (N)")
axes[1].set(xlabel="time (us)", ylabel="normal force (N)")
for a in axes:
    a.legend()
plt.tight_layout()
plt.show()
"""),
    md(r"""
## 3. Energy conservation

A compressed FCC crystal (256 beads) with random velocities carrying as much energy as the
contacts store, no friction, no damping.  Velocity Verlet is symplectic: the energy error is
bounded and second order in $\Delta t$.
"""),
    code(r"""
rng = np.random.default_rng(0)
D = 1e-3
packing = dem.fcc_packing(4, D, lattice_constant=np.sqrt(2) * D * 0.999)
elastic = dem.Material(mu=0.0, damping_ratio=0.0)
e_el = dem.Simulation(packing, elastic).energies()["elastic"]
vel = rng.normal(size=(packing.n, 3)); vel -= vel.mean(0)
vel *= np.sqrt(e_el / np.sum(0.5 * elastic.mass(packing.radii)[:, None] * vel ** 2))
packing.velocities = vel

fig, ax = plt.subplots(figsize=(6, 3.4))
steps = 5_000 if SMALL else 40_000
sims = {f: dem.Simulation(packing.copy(), elastic, skin=0.1 * D, time_step_fraction=f) for f in (0.02, 0.01, 0.005)}
duration = steps * sims[0.005].dt           # the same physical time for every step size
for fraction, sim in sims.items():
    e0 = sim.energies()["total"]
    t, err = [], []
    sim.run(time=duration, callback=lambda s: (t.append(s.time), err.append(abs(s.energies()["total"] - e0) / e0)), every=10)
    ax.semilogy(np.array(t) * 1e6, err, label=f"dt = {fraction:g} x contact period: max {max(err):.1e}")
ax.set(xlabel="time (us)", ylabel="|E - E0| / E0", title="energy error, no damping, no friction")
ax.legend()
plt.show()
"""),
    md(r"""
## 4. A granular gas compressed to 10 kPa

A granular gas ($\Phi = 0.45$, no contact, at rest) compressed isotropically under stress control
with $\mu = 0.3$, the cell's strain rate capped by an inertial number.  The run stops when the
equilibrium criteria of sec. 4.3 hold (forces $10^{-4}F_1$, torques $10^{-4}F_1D_1$, kinetic
energy $10^{-8}F_1D_1$ per grain, stress within $10^{-4}$).
"""),
    code(r"""
n = 200 if SMALL else 500
t0 = time.perf_counter()
gas = dem.granular_gas(n, 0.45, 1e-3, seed=3)
print(f"gas of {n} grains: Phi = {gas.solid_fraction():.3f}, {len(gas.overlaps()[0])} contacts ({time.perf_counter() - t0:.1f} s)")
sim = dem.Simulation(gas, dem.Material(mu=0.3))
history = []
record = lambda s: history.append((s.time, s.solid_fraction(), s.coordination_number(), *np.diag(s.stress())))
t0 = time.perf_counter()
report = sim.compress(1e4, "isotropic", inertial_number=1e-2 if SMALL else 5e-3, max_steps=2_000_000,
                      callback=record, every=2000)
print(report, f"({time.perf_counter() - t0:.0f} s, {sim.steps} steps)")
h = np.array(history)
fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
axes[0].plot(h[:, 0] * 1e3, h[:, 1]); axes[0].set(xlabel="time (ms)", ylabel=r"$\Phi$")
axes[1].plot(h[:, 0] * 1e3, h[:, 2]); axes[1].set(xlabel="time (ms)", ylabel="z (all grains)")
for k, lab in zip(range(3, 6), ("$\\sigma_1$", "$\\sigma_2$", "$\\sigma_3$")):
    axes[2].semilogy(h[:, 0] * 1e3, np.maximum(h[:, k], 1e-3), label=lab)
axes[2].axhline(1e4, color="k", lw=0.8, ls=":")
axes[2].set(xlabel="time (ms)", ylabel="stress (Pa)"); axes[2].legend()
plt.tight_layout(); plt.show()
print(f"final: Phi = {sim.solid_fraction():.4f}, z = {sim.coordination_number():.3f}, "
      f"sigma = {np.diag(sim.stress())} Pa, kappa = {sim.stiffness_level():.0f}")
"""),
    md(r"""
## 5. Snapshot

A slice through the cell at mid-height: each sphere cut by the plane $x_3 = L_3/2$ is drawn as its
circle of intersection, coloured by the magnitude of the force it carries (sum of its contact
force magnitudes).  The full state goes to ParaView as VTU (points with radius, velocity, force).
"""),
    code(r"""
from matplotlib.collections import PatchCollection
from matplotlib.patches import Circle

x, r, cell = sim.positions, sim.radii, sim.cell
c = sim.contacts()
load = np.zeros(sim.n)
np.add.at(load, c["i"], np.linalg.norm(c["force"], axis=1))
np.add.at(load, c["j"], np.linalg.norm(c["force"], axis=1))
z0 = 0.5 * cell[2]
circles, colours = [], []
for shift_x in (-1, 0, 1):
    for shift_y in (-1, 0, 1):
        dz = x[:, 2] - z0
        cut = np.abs(dz) < r
        for i in np.nonzero(cut)[0]:
            cx, cy = x[i, 0] + shift_x * cell[0], x[i, 1] + shift_y * cell[1]
            circles.append(Circle((cx * 1e3, cy * 1e3), np.sqrt(r[i] ** 2 - dz[i] ** 2) * 1e3))
            colours.append(load[i])
fig, ax = plt.subplots(figsize=(5.5, 5))
pc = PatchCollection(circles, cmap="viridis", edgecolor="k", linewidth=0.3)
pc.set_array(np.array(colours))
ax.add_collection(pc)
ax.add_patch(plt.Rectangle((0, 0), cell[0] * 1e3, cell[1] * 1e3, fill=False, color="r"))
ax.set(xlim=(-0.5, cell[0] * 1e3 + 0.5), ylim=(-0.5, cell[1] * 1e3 + 0.5), aspect="equal",
       xlabel="x1 (mm)", ylabel="x2 (mm)", title="slice x3 = L3/2 (red: the periodic cell)")
fig.colorbar(pc, ax=ax, label="sum of contact force magnitudes (N)")
plt.show()
sim.to_vtu("04_packing.vtu")
print("wrote 04_packing.vtu")
"""),
]


if __name__ == "__main__":
    raise SystemExit(main(CELLS, NOTEBOOK, __doc__))
