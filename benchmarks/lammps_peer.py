"""LAMMPS peer for the grainlab DEM engine (Hertz-Mindlin spheres).

This module drives LAMMPS through its Python module (PyPI wheel ``lammps``,
``pip install "lammps[mpi]"``; the ``mpi`` extra pulls the MPICH runtime the
wheel is linked against) so that the grainlab contact model can be run side by
side with an independent, widely used code.

Model mapping (checked against LAMMPS 22 Jul 2025, PyPI ``lammps 2025.7.22.4.0``)
================================================================================

The line produced by :func:`lammps_granular_coeff` is::

    pair_style granular
    pair_coeff * * hertz/material E e nu damping coeff_restitution &
               tangential mindlin_rescale/force NULL 0.0 mu limit_damping

with ``e = restitution_for_zeta(zeta)``.  Term by term (LAMMPS source files
are under ``src/GRANULAR/``):

Normal elastic force -- exact.
    ``GranSubModNormalHertzMaterial::coeffs_to_local`` (gran_sub_mod_normal.cpp)
    sets ``k = 4/3 * mix_stiffnessE(E, E, nu, nu)`` and
    ``GranSubMod::mix_stiffnessE`` (gran_sub_mod.cpp) is
    ``1 / ((1-nu1^2)/E1 + (1-nu2^2)/E2) = E / (2 (1-nu^2))`` for one material.
    ``GranSubModNormalHertz::calculate_forces`` returns ``k * a * delta`` with
    ``a = contact_radius = sqrt(delta * Reff)``
    (``GranSubModNormal::calculate_contact_radius``), ``delta = radsum - r``,
    ``Reff = Ri Rj / (Ri + Rj)`` (``GranularModel::check_contact`` /
    ``calculate_forces`` in granular_model.cpp).  Hence
    ``F_el = (2/3) E~ sqrt(Reff) h^{3/2} = (E~ sqrt(d_ij) / 3) h^{3/2}``,
    our formula, and ``F_el / h = (2/3) K_N`` with ``K_N = E~ a``.

Normal damping -- exact for zeta < sqrt(5/6) = 0.91287, impossible above.
    Every LAMMPS damping model returns ``-damp_prefactor * vnnr``
    (gran_sub_mod_damping.cpp, ``calculate_forces`` of each class):

    * ``velocity``:        eta = damp                        (constant)
    * ``mass_velocity``:   eta = damp * meff                 (constant)
    * ``viscoelastic``:    eta = damp * meff * a             (~ a, not sqrt(a))
    * ``tsuji``:           eta = damp * sqrt(meff * F_el / delta),
      ``damp = sqrt(2) * P(e)`` with the Marshall (2009) polynomial P set in
      ``GranSubModDampingTsuji::init``; P(0) = 1.2728 so eta <= 1.80 sqrt(meff
      F_el/delta), i.e. zeta <= 0.735, and e must be found by root finding.
    * ``coeff_restitution``: same prefactor as tsuji (the class derives from
      it) with ``damp = -sqrt(3/2) * 2 sqrt(5/6) * ln(e) / sqrt(pi^2 + ln(e)^2)``
      for non-Hooke normal models (``GranSubModDampingCoeffRestitution::init``).

    Only the last two scale as sqrt(meff K_N) like our
    ``eta = 2 zeta sqrt(m_ij K_N)``.  With ``F_el / delta = (2/3) K_N``,
    ``coeff_restitution`` gives ``eta = 2 sqrt(5/6) beta sqrt(meff K_N)`` with
    ``beta = -ln e / sqrt(pi^2 + ln^2 e)`` in [0, 1), so

        zeta = sqrt(5/6) * beta,   e = exp(-pi beta / sqrt(1 - beta^2)),
        beta = zeta * sqrt(6/5).

    The closed-form inverse makes the mapping exact to rounding (checked
    numerically: relative error of the damping force 1e-13).  Because
    ``beta < 1``, LAMMPS cannot represent ``zeta >= sqrt(5/6) ~ 0.91287``
    with any built-in damping model.  For such zeta :func:`lammps_granular_coeff`
    either raises or (default) clips to the smallest positive double for e,
    which gives ``zeta_eff = 0.912862`` (see :func:`effective_zeta`); the
    LAMMPS run is then *less* damped than ours.  No other option has the same
    h-dependence, so clipping the magnitude is the closest match.  (The
    restitution coefficient that LAMMPS' e stands for is only the
    linear-spring estimate; for Hertz the measured restitution differs, which
    is irrelevant here because we only use e as a parameter.)

    ``meff = mi mj / (mi + mj)`` (pair_granular.cpp, as ours).  The elastic
    force used inside the prefactor is the undamped Hertz force, as ours.

No attraction -- exact.
    ``limit_damping``: ``Fntot = max(F_el + F_damp, 0)``
    (``GranularModel::calculate_forces``).

Tangential -- exact (``mindlin_rescale/force NULL 0.0 mu``).
    ``GranSubModTangentialMindlin::coeffs_to_local`` (gran_sub_mod_tangential.cpp)
    with ``k = NULL`` sets ``k = 8 * mix_stiffnessG(E, E, nu, nu)``,
    ``mix_stiffnessG = 1 / (2 * 2(2-nu)(1+nu)/E)``; the force uses
    ``k_scaled = k * a``, so ``K_T = 2 E a / ((2-nu)(1+nu))``
    ``= (2-2nu)/(2-nu) * E~ a``, our K_T.  The ``/force`` variants store the
    tangential *force* and add ``-K_T(a_now) * dt * v_t,rel`` each step
    (incremental, our dF_T = -K_T du_T); the plain ``mindlin`` variants store
    the displacement and use F = -K_T(a_now) * xi (not incremental, creates
    energy on unloading).  The ``rescale`` variants (``mindlin_rescale``,
    ``mindlin_rescale/force``) keep the previous contact radius in
    ``history[3]`` and, when ``a < a_prev``, scale the stored history by
    ``a / a_prev = K_T(new) / K_T(old)``.  Only ``mindlin_rescale/force``
    therefore matches our rule (``mindlin_rescale`` would scale the force by
    ``(a/a_prev)^2``).  ``xt = 0`` disables tangential damping.  Each step the
    stored force is projected on the current tangent plane and rescaled to its
    old magnitude (when its normal part exceeds 1e-10 Fscrit), then the
    increment is added, then Coulomb: if ``|F_T| > mu * Fncrit`` it is scaled
    back to ``mu * Fncrit`` and stored.  Order of a step in LAMMPS: rescale on
    unloading, rotate, increment, Coulomb.

Remaining differences / conventions to match on the grainlab side
    1. zeta >= sqrt(5/6) cannot be represented (see above).
    2. Coulomb bound: ``Fncrit = |Fntot|``, the *total* (elastic + damping,
       clipped at 0) normal force (``GranSubModNormal::set_fncrit``), not the
       elastic force alone.
    3. Relative tangential velocity uses the full radii:
       ``v_t,rel = v_t - (Ri w_i + Rj w_j) x n``; the torque lever arm is the
       distance to the contact plane, ``Ri - delta/2`` and ``Rj - delta/2``.
    4. Moment of inertia of ``fix nve/sphere``: ``0.4 m R^2`` (solid spheres).
    5. Velocity Verlet (``fix nve/sphere``): v(n-1/2) = v(n-1) + dt/2 a(n-1),
       x(n) = x(n-1) + dt v(n-1/2), forces at n from x(n) and v(n-1/2)
       (half-step velocities, full-step normal ``n = (x_i - x_j)/r``),
       then v(n) = v(n-1/2) + dt/2 a(n); the same for omega with the torque.
       The optional ``synchronized_verlet`` pair_coeff keyword (Vyas et al.,
       Comput. Phys. Commun. 310, 109524 (2025)) would switch the normal
       velocity and the tangential increments to the half-step normal; it is
       off by default here because it is not the scheme described for grainlab.
    6. The contact exists while ``r < Ri + Rj`` (strict); when it opens the
       history (tangential force) is erased, so a new contact starts at 0.
    7. One material (one atom type).  For two materials LAMMPS mixes
       ``1/E* = (1-nu_i^2)/E_i + (1-nu_j^2)/E_j`` and
       ``1/G* = 2(2-nu_i)(1+nu_i)/E_i + ...`` and takes the geometric mean of
       e and mu (``mix_coeffs``); grainlab would have to do the same.

Keyword spelling: the tangential models are ``mindlin``, ``mindlin/force``,
``mindlin_rescale`` and ``mindlin_rescale/force`` (underscore; the wheel
rejects ``mindlin/rescale/force`` with "Illegal model type").

Verification: the self-check integrates the same impacts with
:func:`reference_two_grain_impact`, a NumPy transcription of our model that
does not use LAMMPS.  For zeta < sqrt(5/6) the two agree at every step to
~5e-16 relative (normal and tangential force, velocities, spins), also with
unequal radii, initial spin and sustained sliding; this tests everything
above at once.  The function names cited are those of the 2025 sources (the
GRANULAR sub-model classes, 2022 refactor); the agreement shows that the
22 Jul 2025 binary computes these formulas.

Other checks done for the report: the wheel has the GRANULAR and OPENMP
packages; ``pair_style granular`` has *no* ``/omp`` variant (only the classic
``gran/hooke``, ``gran/hooke/history`` and ``gran/hertz/history`` do, and those
use viscoelastic ``eta ~ meff a`` damping and a displacement-history Mindlin
model, so they do not match ours).  With ``package omp N`` + ``suffix omp`` the
integrator (``fix nve/sphere/omp``) and the neighbor build
(``half/size/bin/atomonly/newton/omp``) are threaded, the granular force loop
is not.

Usage: ``python benchmarks/lammps_peer.py`` runs the self-check.
"""

from __future__ import annotations

import ctypes
import glob
import math
import os
import re
import shutil
import sys
import tempfile
import time
import warnings

import numpy as np

# beta = -ln e / sqrt(pi^2 + ln^2 e) < 1, zeta = sqrt(5/6) beta.
ZETA_MAX = math.sqrt(5.0 / 6.0)

# e used when a requested zeta is out of LAMMPS' range: the smallest normal
# double keeps ln(e) finite (ln(0) would give NaN inside LAMMPS).
_E_MIN = sys.float_info.min

# The often quoted Hertz time 2.868 (m_eff^2 / (k^2 v))^(1/5) is written with
# k' = E_eff sqrt(R_eff) (F = (4/3) k' h^{3/2}); fed with k of F = k h^{3/2} it is 12 % short
# (the exact factor for k is 3.2181).
_HERTZ_TIME_FACTOR_EK = 2.868  # with k' = E_eff sqrt(R_eff)


# ---------------------------------------------------------------------------
# Loading LAMMPS
# ---------------------------------------------------------------------------

def _preload_mpi() -> None:
    """Make libmpi.so.12 visible before liblammps.so is dlopen'ed.

    The wheel links against MPICH's libmpi.so.12 but only has an RPATH to its
    own directory; pip's ``mpich`` wheel puts the library in ``<prefix>/lib``,
    which the dynamic loader does not search.  Loading it first with
    RTLD_GLOBAL lets the loader resolve the dependency by soname.
    """
    candidates = []
    for prefix in {sys.prefix, sys.base_prefix, sys.exec_prefix}:
        candidates += glob.glob(os.path.join(prefix, "lib", "libmpi.so.12*"))
    for path in sorted(candidates):
        try:
            ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
            return
        except OSError:
            continue


def _lammps_class():
    """Import and return ``lammps.lammps`` (raises ImportError if unusable)."""
    try:
        _preload_mpi()
        from lammps import lammps  # noqa: PLC0415 - optional dependency
    except Exception as exc:  # ImportError, or OSError from the loader
        raise ImportError(f"LAMMPS Python module unusable: {type(exc).__name__}: {exc}") from exc
    return lammps


def _new_lammps(log: str | None = None):
    """A quiet LAMMPS instance; ``log`` is a file path or None for no log."""
    lammps = _lammps_class()
    return lammps(cmdargs=["-log", log or "none", "-screen", "none", "-nocite"])


def available() -> bool:
    """True if LAMMPS can be loaded and has what this module needs."""
    try:
        lmp = _new_lammps()
    except Exception:
        return False
    try:
        return (lmp.has_package("GRANULAR") and lmp.has_style("pair", "granular")
                and lmp.has_style("fix", "nve/sphere") and lmp.has_style("atom", "sphere"))
    finally:
        lmp.close()


def version() -> str:
    """LAMMPS version date (YYYYMMDD) and, if installed from PyPI, the wheel version."""
    lmp = _new_lammps()
    try:
        text = str(lmp.version())
    finally:
        lmp.close()
    try:
        from importlib.metadata import version as dist_version  # noqa: PLC0415

        text += f" (PyPI lammps {dist_version('lammps')})"
    except Exception:
        pass
    return text


def build_info() -> dict:
    """What the loaded LAMMPS build offers for this comparison."""
    lmp = _new_lammps()
    try:
        pair_styles = lmp.available_styles("pair")
        return {
            "version": version(),
            "granular": lmp.has_package("GRANULAR") and "granular" in pair_styles,
            "openmp": lmp.has_package("OPENMP"),
            "openmp_api": lmp.accelerator_config.get("OPENMP", {}).get("api", []),
            "granular_omp_variant": "granular/omp" in pair_styles,
            "gran_omp_styles": [s for s in pair_styles if s.startswith("gran") and s.endswith("/omp")],
            "nve_sphere_omp": lmp.has_style("fix", "nve/sphere/omp"),
            "mpi_support": lmp.has_mpi_support,
        }
    finally:
        lmp.close()


# ---------------------------------------------------------------------------
# Contact-model mapping
# ---------------------------------------------------------------------------

def restitution_for_zeta(zeta: float) -> float:
    """The ``coeff_restitution`` parameter e giving eta = 2 zeta sqrt(m_ij K_N).

    Raises ValueError for zeta outside [0, sqrt(5/6)).
    """
    if not 0.0 <= zeta < ZETA_MAX:
        raise ValueError(f"zeta={zeta} outside LAMMPS' range [0, {ZETA_MAX:.6f})")
    beta = zeta * math.sqrt(6.0 / 5.0)
    if beta == 0.0:
        return 1.0
    e = math.exp(-math.pi * beta / math.sqrt(1.0 - beta * beta))
    # Below the smallest normal double ln(e) loses accuracy; such zeta is
    # within 1e-5 of ZETA_MAX anyway.
    return max(e, _E_MIN)


def zeta_for_restitution(e: float) -> float:
    """Our zeta for a LAMMPS ``coeff_restitution`` parameter e (0 < e <= 1)."""
    if not 0.0 < e <= 1.0:
        raise ValueError(f"e={e} outside (0, 1]")
    log_e = abs(math.log(e))  # abs() also turns -0.0 (e = 1) into 0.0
    return math.sqrt(5.0 / 6.0) * log_e / math.sqrt(math.pi ** 2 + log_e ** 2)


def effective_zeta(zeta: float) -> float:
    """The zeta LAMMPS actually runs for a requested zeta (clipping policy)."""
    if zeta < ZETA_MAX:
        return zeta_for_restitution(restitution_for_zeta(zeta))
    return zeta_for_restitution(_E_MIN)


def damping_mapping() -> dict:
    """How our normal damping maps onto LAMMPS' damping models.

    Our law: ``eta = 2 zeta sqrt(m_ij K_N)``, ``K_N = E~ a``, ``a = sqrt(R_eff h)``.
    LAMMPS' ``coeff_restitution`` (and ``tsuji``) prefactor is
    ``damp * sqrt(meff * F_el / delta)`` with ``F_el / delta = (2/3) K_N`` for
    ``hertz/material``, and ``damp = sqrt(5) beta``,
    ``beta = -ln e / sqrt(pi^2 + ln^2 e)`` (gran_sub_mod_damping.cpp,
    ``GranSubModDampingCoeffRestitution::init`` and
    ``GranSubModDampingTsuji::calculate_forces``).  So
    ``eta = 2 sqrt(5/6) beta sqrt(meff K_N)``: exact with
    ``zeta = sqrt(5/6) beta`` for ``zeta < sqrt(5/6)``.  The other options do
    not have the sqrt(K_N) dependence (velocity: const, mass_velocity:
    damp*meff, viscoelastic: damp*meff*a) or cover a smaller range with an
    implicit polynomial (tsuji: zeta <= 0.735).  See the module docstring.
    """
    return {
        "damping_model": "coeff_restitution",
        "lammps_eta": "sqrt(5)*beta*sqrt(meff*F_el/delta), F_el/delta = (2/3)*E~*a",
        "our_eta": "2*zeta*sqrt(m_ij*E~*a)",
        "zeta_of_e": "zeta = sqrt(5/6)*(-ln e)/sqrt(pi^2 + ln^2 e)",
        "e_of_zeta": "e = exp(-pi*b/sqrt(1-b^2)), b = zeta*sqrt(6/5)",
        "exact_range": f"0 <= zeta < sqrt(5/6) = {ZETA_MAX:.6f}",
        "zeta_max_clipped": effective_zeta(ZETA_MAX),
        "attraction": "limit_damping: Fntot = max(F_el + F_damp, 0)",
        "tangential_model": "mindlin_rescale/force NULL 0.0 mu",
        "coulomb_bound": "mu*|Fntot| (total clipped normal force, damping included)",
        "rejected": {
            "velocity": "eta = damp (constant)",
            "mass_velocity": "eta = damp*meff (constant)",
            "viscoelastic": "eta = damp*meff*a (linear in a)",
            "tsuji": "same law as coeff_restitution but zeta <= 0.735 and e(zeta) needs root finding",
            "mindlin": "displacement history, F = -K_T(a)*xi: no incremental law, no rescale",
            "mindlin/force": "incremental force, but no rescale on unloading",
            "mindlin_rescale": "displacement history scaled by a/a_old => force by (a/a_old)^2",
        },
    }


def lammps_granular_coeff(E: float, nu: float, mu: float, zeta: float, *,
                          unreachable: str = "clip",
                          synchronized_verlet: bool = False) -> str:
    """``pair_coeff * * ...`` line for ``pair_style granular`` matching our model.

    ``unreachable`` says what to do for zeta >= sqrt(5/6): ``"clip"`` (warn and
    use the strongest damping LAMMPS allows, see :func:`effective_zeta`) or
    ``"raise"``.  ``synchronized_verlet`` appends LAMMPS' keyword of that name
    (half-step normal; not our scheme, off by default).
    """
    if unreachable not in ("clip", "raise"):
        raise ValueError(f"unreachable must be 'clip' or 'raise', not {unreachable!r}")
    if E <= 0 or not -1.0 < nu < 0.5 or mu < 0 or zeta < 0:
        raise ValueError(f"bad material parameters E={E} nu={nu} mu={mu} zeta={zeta}")
    if zeta < ZETA_MAX:
        e = restitution_for_zeta(zeta)
    elif unreachable == "clip":
        e = _E_MIN
        warnings.warn(f"zeta={zeta} >= sqrt(5/6): LAMMPS runs zeta_eff={effective_zeta(zeta):.6f}",
                      stacklevel=2)
    else:
        raise ValueError(f"zeta={zeta} cannot be represented by LAMMPS (needs zeta < {ZETA_MAX:.6f})")
    # repr() gives round-trip precision, so LAMMPS parses the same doubles.
    line = (f"pair_coeff * * hertz/material {float(E)!r} {e!r} {float(nu)!r} "
            f"damping coeff_restitution "
            f"tangential mindlin_rescale/force NULL 0.0 {float(mu)!r} limit_damping")
    if synchronized_verlet:
        line += " synchronized_verlet"
    return line


# ---------------------------------------------------------------------------
# Hertz theory helpers (for checks)
# ---------------------------------------------------------------------------

def sphere_mass(radius: float, density: float) -> float:
    return 4.0 / 3.0 * math.pi * radius ** 3 * density


def hertz_impact(radius1, radius2, density, E, nu, velocity_normal) -> dict:
    """Undamped Hertz impact: contact time, maximum overlap and force (grainlab.dem.hertz_collision).

    ``contact_time`` is exact for F = k h^{3/2}; ``contact_time_2868`` is
    2.868 (m_eff^2/(k^2 v))^{1/5}, i.e. the 2.868 formula fed with k instead
    of E_eff sqrt(R_eff) (12 % shorter, kept only to show the difference).
    """
    from grainlab.dem import Material, hertz_collision

    h = hertz_collision(Material(E=E, nu=nu, density=density), radius1, radius2, velocity_normal)
    k, m_eff = h.stiffness_coefficient, h.reduced_mass
    return {
        "contact_time": h.duration,
        "contact_time_2868": _HERTZ_TIME_FACTOR_EK * (m_eff ** 2 / (k ** 2 * velocity_normal)) ** 0.2,
        "max_overlap": h.max_overlap,
        "max_force": h.max_force,
        "k": k,
        "m_eff": m_eff,
    }


# ---------------------------------------------------------------------------
# Shared LAMMPS set-up
# ---------------------------------------------------------------------------

def _num(value) -> str:
    """A number as LAMMPS input: repr() of a Python float round-trips exactly."""
    return repr(float(value))


def _vec(values) -> str:
    return " ".join(_num(c) for c in values)


def _common_header(lmp, boundary: str) -> None:
    # comm_modify vel yes: pair granular needs the velocities of ghost atoms.
    lmp.commands_string(f"""
        units si
        dimension 3
        atom_style sphere
        boundary {boundary}
        comm_modify vel yes
    """)


def _pair_and_integrator(lmp, E, nu, mu, zeta, dt, **coeff_options) -> None:
    lmp.command("pair_style granular")
    lmp.command(lammps_granular_coeff(E, nu, mu, zeta, **coeff_options))
    lmp.command("fix integrate all nve/sphere")
    lmp.command(f"timestep {_num(dt)}")


def _by_id(lmp, name: str) -> np.ndarray:
    """Per-atom array ordered by atom ID (LAMMPS may reorder local atoms)."""
    nlocal = lmp.extract_global("nlocal")
    ids = np.asarray(lmp.numpy.extract_atom("id")[:nlocal])
    data = np.array(lmp.numpy.extract_atom(name)[:nlocal], dtype=float)
    return data[np.argsort(ids)]


# ---------------------------------------------------------------------------
# Two-grain impact
# ---------------------------------------------------------------------------

def _impact_initial_state(radius1, radius2, density, velocity_normal, velocity_tangential, spin):
    """Positions, velocities and spins in the centre-of-mass frame.

    Grain 1 at the origin, grain 2 at x = R1 + R2 (touching, zero overlap).
    Relative velocity v2 - v1 = (-v_n, v_t, 0), split so that the total
    momentum is zero: v1 = (m2/M) (v_n, -v_t, 0), v2 = (m1/M) (-v_n, v_t, 0)
    (v_n/2 and v_t/2 each for equal grains).  ``spin``: a 3-vector is the
    initial angular velocity of grain 1 (grain 2 starts without spin); a
    (2, 3) array gives both.
    """
    m1, m2 = sphere_mass(radius1, density), sphere_mass(radius2, density)
    total = m1 + m2
    rel = np.array([-velocity_normal, velocity_tangential, 0.0])
    x = np.array([[0.0, 0.0, 0.0], [radius1 + radius2, 0.0, 0.0]])
    v = np.array([-(m2 / total) * rel, (m1 / total) * rel])
    spin = np.asarray(spin, dtype=float)
    w = np.zeros((2, 3))
    if spin.shape == (3,):
        w[0] = spin
    elif spin.shape == (2, 3):
        w[:] = spin
    else:
        raise ValueError("spin must be a 3-vector (grain 1) or a (2, 3) array")
    return x, v, w, np.array([m1, m2])


def _impact_record(x, f, radius1, radius2):
    """Overlap, normal force (on grain 2 along the centre line) and tangential force."""
    d = x[1] - x[0]
    r = np.linalg.norm(d)
    n = d / r
    f2 = f[1]
    fn = float(f2 @ n)
    return radius1 + radius2 - r, fn, f2 - fn * n


def _empty_series(count):
    return {
        "time": np.zeros(count), "step": np.zeros(count, dtype=np.int64),
        "overlap": np.zeros(count), "normal_force": np.zeros(count),
        "tangential_force": np.zeros((count, 3)),
        "position1": np.zeros((count, 3)), "position2": np.zeros((count, 3)),
        "velocity1": np.zeros((count, 3)), "velocity2": np.zeros((count, 3)),
        "omega1": np.zeros((count, 3)), "omega2": np.zeros((count, 3)),
    }


def _store(out, k, step, dt, x, v, w, f, radius1, radius2):
    h, fn, ft = _impact_record(x, f, radius1, radius2)
    out["step"][k] = step
    out["time"][k] = step * dt
    out["overlap"][k] = h
    out["normal_force"][k] = fn
    out["tangential_force"][k] = ft
    out["position1"][k], out["position2"][k] = x
    out["velocity1"][k], out["velocity2"][k] = v
    out["omega1"][k], out["omega2"][k] = w


def two_grain_impact(radius1, radius2, density, E, nu, mu, zeta, velocity_normal,
                     velocity_tangential, dt, steps, record_every=1, spin=(0, 0, 0), *,
                     unreachable: str = "clip", synchronized_verlet: bool = False) -> dict:
    """Oblique impact of two spheres in LAMMPS; a time series of the contact.

    Frame (see ``_impact_initial_state``): grain 1 at the origin, grain 2 at
    x = R1 + R2, relative velocity v2 - v1 = (-velocity_normal,
    velocity_tangential, 0), zero total momentum.  No gravity, a fixed
    non-periodic box large enough that neither grain can leave it.

    Records at steps n = 0, record_every, 2 record_every, ... <= steps, each
    taken after the force computation and the second velocity half-step of
    step n (t = n dt): positions x(n), velocities v(n), omega(n) and the pair
    force f(n).  Since the two grains have a single contact and nothing else
    acts, the force on grain 2 is the contact force; ``normal_force`` is its
    component along n = (x2 - x1)/|x2 - x1| (>= 0, repulsive),
    ``tangential_force`` the rest (a vector, on grain 2).  ``overlap`` is
    R1 + R2 - |x2 - x1| (negative once the grains are apart).

    Also returned (0-d arrays): ``mass1``, ``mass2``, ``dt``, ``zeta_effective``.
    """
    steps, record_every = int(steps), int(record_every)
    if steps < 0 or record_every < 1:
        raise ValueError("need steps >= 0 and record_every >= 1")
    x0, v0, w0, masses = _impact_initial_state(radius1, radius2, density, velocity_normal,
                                               velocity_tangential, spin)

    # Box: energy cannot grow, so |v_i| <= sqrt(2 E_kin / m_i) bounds how far
    # grain i can travel; add a few diameters so the box never loses an atom.
    inertia = 0.4 * masses * np.array([radius1, radius2]) ** 2
    e_kin = 0.5 * float(masses @ (v0 ** 2).sum(1) + inertia @ (w0 ** 2).sum(1))
    travel = float(np.max(np.sqrt(2.0 * e_kin / masses))) * dt * steps * 1.01
    margin = 4.0 * (radius1 + radius2) + travel
    lo = -margin
    hi = radius1 + radius2 + margin
    skin = 0.1 * min(radius1, radius2)

    lmp = _new_lammps()
    try:
        _common_header(lmp, "f f f")
        # Spatial sorting is pointless for two atoms (and its bins must fit
        # the box); nsq neighbor lists avoid binning a large, empty box.
        lmp.command("atom_modify map array sort 0 0.0")
        lmp.command(f"region box block {_num(lo)} {_num(hi)} {_num(lo)} {_num(margin)} "
                    f"{_num(lo)} {_num(margin)}")
        lmp.command("create_box 1 box")
        for i, (r_i, x_i) in enumerate(zip((radius1, radius2), x0), start=1):
            lmp.command(f"create_atoms 1 single {_vec(x_i)} units box")
            lmp.command(f"set atom {i} diameter {_num(2.0 * r_i)} density {_num(density)}")
            vx, vy, vz = (_num(c) for c in v0[i - 1])
            lmp.command(f"set atom {i} vx {vx} vy {vy} vz {vz}")
            lmp.command(f"set atom {i} omega {_vec(w0[i - 1])}")
        lmp.command(f"neighbor {_num(skin)} nsq")
        lmp.command("neigh_modify delay 0 every 1 check yes")
        _pair_and_integrator(lmp, E, nu, mu, zeta, dt, unreachable=unreachable,
                             synchronized_verlet=synchronized_verlet)
        lmp.command("thermo 0")

        count = steps // record_every + 1
        out = _empty_series(count)
        lmp.command("run 0 post no")  # set-up and forces at step 0
        masses_lmp = _by_id(lmp, "rmass")
        for k in range(count):
            if k:
                lmp.command(f"run {record_every} pre no post no")
            _store(out, k, k * record_every, dt, _by_id(lmp, "x"), _by_id(lmp, "v"),
                   _by_id(lmp, "omega"), _by_id(lmp, "f"), radius1, radius2)
    finally:
        lmp.close()
    out["mass1"], out["mass2"] = np.array(masses_lmp[0]), np.array(masses_lmp[1])
    out["dt"] = np.array(float(dt))
    out["zeta_effective"] = np.array(effective_zeta(zeta))
    return out


def reference_two_grain_impact(radius1, radius2, density, E, nu, mu, zeta, velocity_normal,
                               velocity_tangential, dt, steps, record_every=1,
                               spin=(0, 0, 0)) -> dict:
    """The same impact with our model written out in NumPy (no LAMMPS).

    It follows the model of the brief literally (eta = 2 zeta sqrt(m_ij K_N)
    for any zeta) and, where the brief leaves a choice, the conventions listed
    in the module docstring (Coulomb on the total normal force, full radii in
    the slip velocity, R - h/2 lever arms, I = 0.4 m R^2, full-step normal).
    Same frame and outputs as :func:`two_grain_impact`; the self-check uses
    it to show where LAMMPS and our model agree step by step.
    """
    steps, record_every = int(steps), int(record_every)
    x, v, w, m = _impact_initial_state(radius1, radius2, density, velocity_normal,
                                       velocity_tangential, spin)
    rad = np.array([radius1, radius2])
    inertia = 0.4 * m * rad ** 2
    m_eff = m[0] * m[1] / (m[0] + m[1])
    r_eff = radius1 * radius2 / (radius1 + radius2)
    e_tilde = E / (1.0 - nu * nu)
    kt_over_kn = (2.0 - 2.0 * nu) / (2.0 - nu)
    hist = np.zeros(3)  # stored tangential force on grain 1 ("i")
    a_prev = 0.0

    def forces(update):
        nonlocal hist, a_prev
        f = np.zeros((2, 3))
        tq = np.zeros((2, 3))
        d = x[0] - x[1]  # LAMMPS convention: i = grain 1, n points from 2 to 1
        r = np.linalg.norm(d)
        h = radius1 + radius2 - r
        if h <= 0.0:  # contact open: LAMMPS erases the history
            hist[:] = 0.0
            a_prev = 0.0
            return f, tq
        n = d / r
        vr = v[0] - v[1]
        vn = vr @ n
        vt = vr - vn * n
        vtr = vt - np.cross(rad[0] * w[0] + rad[1] * w[1], n)
        a = math.sqrt(h * r_eff)
        k_n = e_tilde * a
        f_el = e_tilde * math.sqrt(4.0 * r_eff) / 3.0 * h ** 1.5
        f_n = max(f_el - 2.0 * zeta * math.sqrt(m_eff * k_n) * vn, 0.0)
        fs_crit = mu * f_n
        if a < a_prev:  # unloading: F_T scales with K_T(new)/K_T(old)
            hist *= a / a_prev
        if update:
            along = hist @ n
            if abs(along) > 1e-10 * fs_crit:  # keep F_T in the tangent plane, same size
                size = np.linalg.norm(hist)
                hist -= along * n
                proj = np.linalg.norm(hist)
                hist *= (size / proj) if proj > 0 else 0.0
            hist += -kt_over_kn * k_n * dt * vtr
            a_prev = a
        fs = hist.copy()
        size = np.linalg.norm(fs)
        if size > fs_crit:
            fs *= fs_crit / size
            hist = fs.copy()
        f[0] = f_n * n + fs
        f[1] = -f[0]
        arm = -np.cross(n, fs)
        tq[0] = (radius1 - 0.5 * h) * arm
        tq[1] = (radius2 - 0.5 * h) * arm
        return f, tq

    count = steps // record_every + 1
    out = _empty_series(count)
    f, tq = forces(update=False)
    _store(out, 0, 0, dt, x, v, w, f, radius1, radius2)
    for step in range(1, steps + 1):
        v += 0.5 * dt * f / m[:, None]
        w += 0.5 * dt * tq / inertia[:, None]
        x += dt * v
        f, tq = forces(update=True)
        v += 0.5 * dt * f / m[:, None]
        w += 0.5 * dt * tq / inertia[:, None]
        if step % record_every == 0:
            _store(out, step // record_every, step, dt, x, v, w, f, radius1, radius2)
    out["mass1"], out["mass2"] = np.array(m[0]), np.array(m[1])
    out["dt"] = np.array(float(dt))
    out["zeta_effective"] = np.array(float(zeta))
    return out


# ---------------------------------------------------------------------------
# Dense packing throughput
# ---------------------------------------------------------------------------

def _write_data_file(path, positions, radii, box, density, velocities):
    """LAMMPS data file, atom_style sphere: id type diameter density x y z."""
    n = len(positions)
    pos = np.mod(positions, box)
    pos[pos >= box] = 0.0  # np.mod can round up to exactly L
    with open(path, "w") as fh:
        fh.write("grainlab dense packing\n\n")
        fh.write(f"{n} atoms\n1 atom types\n\n")
        for lo_hi, length in zip(("xlo xhi", "ylo yhi", "zlo zhi"), box):
            fh.write(f"0.0 {float(length)!r} {lo_hi}\n")
        fh.write("\nAtoms # sphere\n\n")
        ids = np.arange(1, n + 1)
        table = np.column_stack([ids, np.ones(n), 2.0 * radii, np.full(n, float(density)), pos])
        np.savetxt(fh, table, fmt=["%d", "%d"] + ["%.17g"] * 5)
        if velocities is not None:
            vel = np.asarray(velocities, dtype=float)
            if vel.shape == (n, 3):
                vel = np.column_stack([vel, np.zeros((n, 3))])
            if vel.shape != (n, 6):
                raise ValueError("velocities must be (N, 3) or (N, 6) (v and omega)")
            fh.write("\nVelocities\n\n")
            np.savetxt(fh, np.column_stack([ids, vel]), fmt=["%d"] + ["%.17g"] * 6)


_TIMED_BEGIN, _TIMED_END = "@@lammps_peer timed run begin@@", "@@lammps_peer timed run end@@"


def _parse_run_log(text: str) -> dict:
    """Statistics of the timed run in a LAMMPS log (printed with ``post yes``).

    The run is bracketed by ``print`` markers so that later ``run 0`` calls
    cannot be mistaken for it.
    """
    begin = text.rfind(_TIMED_BEGIN)
    end = text.find(_TIMED_END, begin)
    last = text[begin:end] if begin >= 0 and end > begin else ""
    info = {}
    m = re.search(r"Loop time of (\S+) on (\d+) procs for (\d+) steps", last)
    if m:
        info["loop_time_s"] = float(m.group(1))
        info["procs_x_threads"] = int(m.group(2))
    m = re.search(r"(\d+) MPI tasks x (\d+) OpenMP threads", last)
    if m:
        info["openmp_threads"] = int(m.group(2))
    for key, pattern in (("neighbor_builds", r"Neighbor list builds = (\d+)"),
                         ("dangerous_builds", r"Dangerous builds = (\d+)")):
        m = re.search(pattern, last)
        if m:
            info[key] = int(m.group(1))
    # "Pair | min | avg | max | %varavg | %total": keep the average seconds.
    info["sections_s"] = {name: float(avg) for name, avg in
                          re.findall(r"^(\w+)\s*\|\s*\S+\s*\|\s*(\S+)\s*\|", last, re.M)}
    info["pair_builds"] = sorted(set(re.findall(r"pair build: (\S+)", text)))
    return info


def dense_packing_throughput(positions, radii, box_lengths, density, E, nu, mu, zeta, dt,
                             skin, steps, threads=1, velocities=None, *,
                             unreachable: str = "clip", keep_files: bool = False) -> dict:
    """Time ``steps`` steps of a periodic packing in LAMMPS.

    Orthogonal periodic box [0, L)^3 (positions are wrapped into it), one
    material, ``fix nve/sphere``, ``neighbor skin bin`` and
    ``neigh_modify delay 0 every 1 check yes``.  ``velocities`` is (N, 3) or
    (N, 6) (v then omega), default zero.

    Timing: ``run 0`` does the set-up (neighbor lists, forces at step 0) and
    counts the contacts; the timed command is ``run steps pre no post yes``.
    ``loop_time_s`` is LAMMPS' own "Loop time" of that run (the integration
    loop only, no set-up, no statistics); ``wall_time_s`` is Python's clock
    around the command (adds the final statistics, about a ms here).
    Rates use ``loop_time_s``.  ``contacts_*`` count pairs with
    r < Ri + Rj (``compute contact/atom``) before and after the run;
    ``ns_per_contact_step`` divides by the mean of the two.

    Threads: with threads > 1 and the OPENMP package, ``package omp threads``
    and ``suffix omp`` are used.  ``pair_style granular`` has no /omp
    variant, so the force loop stays serial; only the integrator and the
    neighbor build are threaded.  Without OPENMP only one thread is used
    (``threads_effective`` says which).

    The data file and log go to a temporary directory that is removed
    afterwards unless ``keep_files`` (then ``log_file`` gives the log).
    """
    positions = np.asarray(positions, dtype=float)
    radii = np.asarray(radii, dtype=float)
    box = np.asarray(box_lengths, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 3 or radii.shape != (len(positions),):
        raise ValueError("positions must be (N, 3) and radii (N,)")
    threads = max(1, int(threads))
    n = len(positions)

    result = {"n_particles": n, "steps": int(steps), "dt": float(dt), "skin": float(skin),
              "threads_requested": threads}
    workdir = tempfile.mkdtemp(prefix="lammps_peer_")
    try:
        data_path = os.path.join(workdir, "packing.data")
        log_path = os.path.join(workdir, "log.lammps")
        _write_data_file(data_path, positions, radii, box, density, velocities)
        lmp = _new_lammps(log=log_path)
        try:
            use_omp = threads > 1 and lmp.has_package("OPENMP")
            result["threads_effective"] = threads if use_omp else 1
            result["omp_used"] = use_omp
            if use_omp:
                # Must precede the style definitions so that suffixes apply.
                lmp.command(f"package omp {threads}")
                lmp.command("suffix omp")
            elif threads > 1:
                # Without OPENMP nothing in LAMMPS reads OMP_NUM_THREADS for
                # these styles; set it for completeness and report 1 thread.
                os.environ["OMP_NUM_THREADS"] = str(threads)
                warnings.warn("LAMMPS without OPENMP: running on one thread", stacklevel=2)
            _common_header(lmp, "p p p")
            lmp.command(f"read_data {data_path}")
            lmp.command(f"neighbor {_num(skin)} bin")
            lmp.command("neigh_modify delay 0 every 1 check yes")
            _pair_and_integrator(lmp, E, nu, mu, zeta, dt, unreachable=unreachable)
            lmp.command("compute contacts_atom all contact/atom")
            lmp.command("compute contacts all reduce sum c_contacts_atom")

            from lammps import LMP_STYLE_GLOBAL, LMP_TYPE_SCALAR  # noqa: PLC0415

            def count_contacts():
                # contact/atom counts each contact on both atoms.
                lmp.command("thermo_style custom step c_contacts")
                lmp.command("run 0 post no")
                total = lmp.extract_compute("contacts", LMP_STYLE_GLOBAL, LMP_TYPE_SCALAR)
                return int(round(total / 2))

            result["contacts_start"] = count_contacts()
            # Minimal thermo output so the timed run does no extra work.
            lmp.command("thermo_style custom step")
            lmp.command("thermo 0")
            lmp.command(f'print "{_TIMED_BEGIN}" screen no')
            t0 = time.perf_counter()
            lmp.command(f"run {int(steps)} pre no post yes")
            result["wall_time_s"] = time.perf_counter() - t0
            lmp.command(f'print "{_TIMED_END}" screen no')
            result["contacts_end"] = count_contacts()
            result["lammps_version"] = str(lmp.version())
        finally:
            lmp.close()
        with open(log_path) as fh:
            log_text = fh.read()
    finally:
        if keep_files:
            result["log_file"] = os.path.join(workdir, "log.lammps")
        else:
            shutil.rmtree(workdir, ignore_errors=True)
    result.update(_parse_run_log(log_text))
    result["fix_integrate"] = "nve/sphere/omp" if result["omp_used"] else "nve/sphere"
    loop = result.get("loop_time_s", result["wall_time_s"])
    result["particle_steps_per_s"] = n * steps / loop if loop > 0 else float("nan")
    mean_contacts = 0.5 * (result["contacts_start"] + result["contacts_end"])
    result["ns_per_contact_step"] = (loop / (mean_contacts * steps) * 1e9
                                     if mean_contacts > 0 and steps > 0 else float("nan"))
    return result


# ---------------------------------------------------------------------------
# Oedometric strain path
# ---------------------------------------------------------------------------

def oedometric_strain_path(positions, radii, box_lengths, density, E, nu, mu, zeta, dt, skin,
                           rate, steps, every, velocities=None, spins=None, *, remap: str = "v") -> dict:
    """Compress axis x of a periodic packing at the constant true strain rate ``rate``
    (eps_dot = -Ldot/L > 0 compresses), y and z fixed, for ``steps`` steps; sample every
    ``every`` steps.

    ``fix deform 1 x trate -rate remap v``: the box shrinks about its centre and the images'
    velocities carry the box's rate (``comm_modify vel yes``).  The grains' own velocities
    start on the affine field ``v_x = -rate (x - x_centre)`` plus the given fluctuations
    (``velocities``, (N, 3)), so the motion is the same as in our formulation (fluctuating
    velocity + affine part eps_dot o x carried by the cell) to O(rate^2 x), the affine
    field's own acceleration, which the contacts do not see.  The contacts start without
    tangential history (a data file cannot carry it).

    ``remap="x"`` is *not* our model, it is there to test a hypothesis: ``fix deform ... remap x``
    moves the grains affinely with the box and leaves their velocities (started without the
    affine field) and the images' velocities fluctuating only, so the contacts' tangential
    springs and dashpots see the fluctuating relative motion alone and miss the affine part
    eps_dot o r_ij of it.

    Returns arrays ``step``, ``strain`` (ln L0/L), ``stress`` (N_samples, 3: the contact part
    of sigma_xx, sigma_yy, sigma_zz from ``compute pressure NULL virial``, compression
    positive, as ours) and ``contacts`` (pairs with r < Ri + Rj), the initial sample included.
    """
    positions = np.asarray(positions, dtype=float)
    radii = np.asarray(radii, dtype=float)
    box = np.asarray(box_lengths, dtype=float)
    n = len(positions)
    if positions.shape != (n, 3) or radii.shape != (n,) or box.shape != (3,):
        raise ValueError("positions must be (N, 3), radii (N,), box_lengths (3,)")
    if steps % every:
        raise ValueError("steps must be a multiple of every")
    wrapped = np.mod(positions, box)
    wrapped[wrapped >= box] = 0.0
    vel = np.zeros((n, 3)) if velocities is None else np.array(velocities, dtype=float)
    if remap not in ("v", "x"):
        raise ValueError(f"remap must be 'v' or 'x', not {remap!r}")
    if remap == "v":
        vel[:, 0] += -float(rate) * (wrapped[:, 0] - 0.5 * box[0])
    omega = np.zeros((n, 3)) if spins is None else np.asarray(spins, dtype=float)
    workdir = tempfile.mkdtemp(prefix="lammps_oedometric_")
    try:
        data_path = os.path.join(workdir, "packing.data")
        _write_data_file(data_path, wrapped, radii, box, density, np.column_stack([vel, omega]))
        lmp = _new_lammps()
        try:
            _common_header(lmp, "p p p")
            lmp.command(f"read_data {data_path}")
            lmp.command(f"neighbor {_num(skin)} bin")
            lmp.command("neigh_modify delay 0 every 1 check yes")
            _pair_and_integrator(lmp, E, nu, mu, zeta, dt)
            lmp.command(f"fix oedometric all deform 1 x trate {_num(-float(rate))} remap {remap}")
            lmp.command("compute contact_virial all pressure NULL virial")
            lmp.command("compute contacts_atom all contact/atom")
            lmp.command("compute contacts all reduce sum c_contacts_atom")
            # One run: fix deform measures its strain from the run's first step, so a chain of
            # short runs would restart the box from L0 each time.
            samples = os.path.join(workdir, "samples.txt")
            lmp.command("variable box_x equal lx")
            lmp.command(f"fix samples all ave/time {int(every)} 1 {int(every)} c_contact_virial[1] "
                        f"c_contact_virial[2] c_contact_virial[3] c_contacts v_box_x file {samples} format ' %.17g'")
            lmp.command("thermo 0")
            lmp.command(f"run {int(steps)}")
            version_text = str(lmp.version())
        finally:
            lmp.close()     # closes (flushes) the samples file
        table = np.loadtxt(samples, comments="#", ndmin=2)
        out = {"step": table[:, 0].astype(int), "strain": np.log(box[0] / table[:, 5]),
               "stress": table[:, 1:4], "contacts": np.rint(table[:, 4] / 2).astype(int),
               "lammps_version": version_text}
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    return out


# ---------------------------------------------------------------------------
# Self-check
# ---------------------------------------------------------------------------

def _contact_end_time(series) -> float:
    """Time the overlap returns to zero, linearly interpolated (start is t = 0)."""
    h, t = series["overlap"], series["time"]
    inside = np.nonzero(h > 0)[0]
    if len(inside) == 0:
        return float("nan")
    last = inside[-1]
    if last + 1 >= len(h):
        return float("nan")  # still in contact at the end
    return float(t[last] + (t[last + 1] - t[last]) * h[last] / (h[last] - h[last + 1]))


def _normal_restitution(series) -> float:
    """-(v2 - v1).n after / (v2 - v1).n before, n the centre line at each end."""
    def vn(k):
        d = series["position2"][k] - series["position1"][k]
        return float((series["velocity2"][k] - series["velocity1"][k]) @ (d / np.linalg.norm(d)))
    return -vn(-1) / vn(0)


def _max_diff(a, b, key):
    scale = np.max(np.abs(b[key])) or 1.0
    return float(np.max(np.abs(a[key] - b[key])) / scale)


def _simple_cubic(per_side, diameter, overlap_fraction):
    spacing = diameter * (1.0 - overlap_fraction)
    idx = np.arange(per_side) * spacing
    grid = np.stack(np.meshgrid(idx, idx, idx, indexing="ij"), -1).reshape(-1, 3)
    return grid + 0.5 * spacing, np.full(3, per_side * spacing)


def _self_check() -> int:
    print("LAMMPS:", version())
    info = build_info()
    print("build:", {k: v for k, v in info.items() if k != "version"})

    radius, density, E, nu, mu = 0.5e-3, 2500.0, 70e9, 0.3, 0.3
    v_n, v_t = 0.1, 0.05
    hz = hertz_impact(radius, radius, density, E, nu, v_n)
    dt = hz["contact_time"] / 50.0
    steps = 120  # 2.4 t_c: the grains are well apart at the end
    print(f"\nimpact: 1 mm glass beads, v_n={v_n} v_t={v_t} m/s, t_c(Hertz)={hz['contact_time']:.6e} s"
          f" [2.868 (m^2/(k^2 v))^0.2 = {hz['contact_time_2868']:.6e} s: 2.868 belongs with"
          f" k' = E_eff sqrt(R_eff), not with k], dt=t_c/50={dt:.6e} s, {steps} steps")
    print("pair_coeff:", lammps_granular_coeff(E, nu, mu, 0.0))
    failures = 0

    def check(label, value, target, tol):
        nonlocal failures
        rel = abs(value - target) / abs(target)
        ok = rel <= tol
        failures += not ok
        print(f"  {label:30s} {value:.6e} vs {target:.6e}  rel {rel:.2e}  {'ok' if ok else 'FAIL'}")

    def check_same(label, lammps_run, model_run, tol=1e-8):
        # Largest difference over the whole series, relative to the largest value.
        nonlocal failures
        worst = {key: _max_diff(lammps_run, model_run, key)
                 for key in ("normal_force", "tangential_force", "velocity2", "omega1")}
        ok = max(worst.values()) <= tol
        failures += not ok
        text = ", ".join(f"{key} {value:.1e}" for key, value in worst.items())
        print(f"  {label:30s} max rel diff: {text}  {'ok' if ok else 'FAIL'}")

    args = (radius, radius, density, E, nu, mu)
    elastic = two_grain_impact(*args, 0.0, v_n, v_t, dt, steps)
    ref0 = reference_two_grain_impact(*args, 0.0, v_n, v_t, dt, steps)
    print("zeta = 0:")
    # dt = t_c/50 limits these to ~1e-3 (step discretisation of the crossing).
    check("contact duration [s]", _contact_end_time(elastic), hz["contact_time"], 5e-3)
    check("max normal force [N]", float(elastic["normal_force"].max()), hz["max_force"], 5e-3)
    check("max overlap [m]", float(elastic["overlap"].max()), hz["max_overlap"], 5e-3)
    check("restitution (elastic)", _normal_restitution(elastic), 1.0, 1e-3)
    check_same("LAMMPS vs NumPy model", elastic, ref0)

    for zeta in (0.5, 0.98):
        lmp_run = two_grain_impact(*args, zeta, v_n, v_t, dt, steps)
        ref = reference_two_grain_impact(*args, zeta, v_n, v_t, dt, steps)
        zeta_eff = float(lmp_run["zeta_effective"])
        print(f"zeta = {zeta} (LAMMPS runs zeta_eff = {zeta_eff:.6f}, e parameter"
              f" = {restitution_for_zeta(min(zeta, zeta_eff)):.6g}):")
        e_lmp, e_ref = _normal_restitution(lmp_run), _normal_restitution(ref)
        print(f"  restitution LAMMPS {e_lmp:.6f}   our model (NumPy) {e_ref:.6f}")
        print(f"  contact duration LAMMPS {_contact_end_time(lmp_run):.6e} s"
              f"   our model {_contact_end_time(ref):.6e} s")
        print(f"  max normal force LAMMPS {lmp_run['normal_force'].max():.6e} N"
              f"   our model {ref['normal_force'].max():.6e} N")
        if zeta < ZETA_MAX:
            check_same("LAMMPS vs NumPy model", lmp_run, ref)
        else:
            ref_eff = reference_two_grain_impact(*args, zeta_eff, v_n, v_t, dt, steps)
            check_same("LAMMPS vs NumPy at zeta_eff", lmp_run, ref_eff)
            print(f"  -> zeta={zeta} is out of LAMMPS' range; restitution differs by"
                  f" {e_lmp - e_ref:+.4f}")

    # Tiny dense packing: 10^3 spheres on a simple cubic lattice, 0.1 % overlap,
    # small random velocities so that contacts load and unload.
    per_side, diameter = 10, 1e-3
    positions, box = _simple_cubic(per_side, diameter, 1e-3)
    n = len(positions)
    radii = np.full(n, 0.5 * diameter)
    rng = np.random.default_rng(1)
    velocities = rng.normal(scale=0.01, size=(n, 3))
    # dt: 1/50 of the period of the linearised contact at the lattice overlap
    # (K_N = E~ a, a = sqrt(R_eff h), R_eff = d/4, h = 1e-3 d).
    m = sphere_mass(0.5 * diameter, density)
    k_n = E / (1 - nu ** 2) * math.sqrt(0.25 * diameter * 1e-3 * diameter)
    dt_pack = 2 * math.pi * math.sqrt(0.5 * m / k_n) / 50.0
    print(f"\ndense packing: {n} spheres, simple cubic, 1000 steps, dt={dt_pack:.3e} s")
    for threads in (1, 2):
        res = dense_packing_throughput(positions, radii, box, density, E, nu, mu, 0.5, dt_pack,
                                       skin=0.05 * diameter, steps=1000, threads=threads,
                                       velocities=velocities)
        print(f"  threads {threads} (effective {res['threads_effective']}, omp {res['omp_used']}):"
              f" loop {res['loop_time_s']:.3f} s, wall {res['wall_time_s']:.3f} s,"
              f" {res['particle_steps_per_s']:.3e} particle-steps/s,"
              f" contacts {res['contacts_start']}->{res['contacts_end']},"
              f" {res['ns_per_contact_step']:.1f} ns/contact/step,"
              f" neighbor builds {res.get('neighbor_builds')}, sections {res['sections_s']},"
              f" builds {res['pair_builds']}")
    if res["contacts_start"] != 3 * n:
        failures += 1
        print(f"  FAIL: expected {3 * n} lattice contacts, got {res['contacts_start']}")

    print("\nself-check", "passed" if failures == 0 else f"FAILED ({failures})")
    return int(failures > 0)


if __name__ == "__main__":
    sys.exit(_self_check())
