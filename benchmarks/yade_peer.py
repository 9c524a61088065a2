"""YADE peer for the grainlab DEM engine: throughput of a dense periodic Hertz-Mindlin packing.

YADE (https://yade-dem.org) is driven as a subprocess: this module writes the packing as raw
float64 files plus a JSON configuration to a temporary directory, writes a small YADE script
next to them and runs ``yade -n -x -j<threads> script.py config.json``.  The script prints one
JSON line (tagged ``GRAINLAB_YADE_PEER_RESULT``) that is parsed here.  Nothing is imported
from YADE into this interpreter: the Debian package (checked with ``yade 2023.02a-1``) is built
for the system ``/usr/bin/python3``, not for the pyenv interpreter that runs grainlab.  The YADE
side needs only the standard library (``array``, ``json``), not NumPy.

The executable is ``$GRAINLAB_YADE`` if set, otherwise ``yade`` on ``PATH``.

Scene and engines
=================

::

    O.periodic = True; O.cell.setBox(L1, L2, L3)              # fixed cell, velGrad = 0
    mat = FrictMat(young=E, poisson=nu, frictionAngle=atan(mu), density=rho)
    sphere(center, radius, material=mat, fixed=False)          # mass and 2/5 m R^2 from rho
    O.engines = [
        ForceResetter(),
        InsertionSortCollider([Bo1_Sphere_Aabb()], verletDist=skin / 2, targetInterv=-1),
        InteractionLoop([Ig2_Sphere_Sphere_ScGeom()],
                        [Ip2_FrictMat_FrictMat_MindlinPhys()],
                        [Law2_ScGeom_MindlinPhys_Mindlin()]),
        NewtonIntegrator(damping=0.0, gravity=(0, 0, 0)),
    ]
    O.dt = dt                                                   # fixed, no time stepper

Model mapping (checked against YADE 2023.02a)
=============================================

Sources: the class documentation compiled into the installed binary (``Class.__doc__`` and
the per-attribute docs, i.e. https://yade-dem.org/doc/yade.wrapper.html for that release);
``pkg/dem/HertzMindlin.cpp`` of the YADE trunk (read in the GitHub mirror
``Togekey/yade_trunk``; its elastic part is the same as in 2023.02a, see below); the GitLab merge
request https://gitlab.com/yade-dev/trunk/-/merge_requests/919 ("Update Hertz-Mindlin model
and docs": effective shear modulus, damping from Thornton et al. 2013), which the 2023.02a
binary already contains (its ``MindlinPhys`` has no ``alpha`` attribute any more and the
``Ip2`` docstring quotes ``k_so = 8 G sqrt(R)`` and [Thornton2013]).  The coefficients were
also read back from a live interaction of the installed binary (see ``_self_check``).

Normal elastic force -- same as grainlab.
    ``Ip2_FrictMat_FrictMat_MindlinPhys::go`` sets ``E* = Ea Eb / ((1-nu_a^2) Eb + (1-nu_b^2) Ea)``
    (``= E / (2 (1-nu^2))`` for one material), ``R = Ra Rb / (Ra + Rb)`` and
    ``kno = 4/3 E* sqrt(R)``; ``Law2_ScGeom_MindlinPhys_Mindlin::go`` applies
    ``Fn = kno * uN^1.5`` with ``uN = ScGeom.penetrationDepth = Ri + Rj - |r_ij|``.  With
    ``E~ = E/(1-nu^2) = 2 E*`` and ``d = 4 Ri Rj/(Ri+Rj) = 4 R``:
    ``kno = (2/3) E~ sqrt(d/4) = E~ sqrt(d) / 3``, i.e. grainlab's (4.2)
    ``F_N = E~ sqrt(d)/3 h^{3/2}``.  Read back from 2023.02a for 1 mm glass beads:
    ``kno = 8.108404e8 N m^-1.5``, equal to ``E~ sqrt(d)/3`` to 1e-16.

Normal stiffness -- same.
    The law stores the tangent stiffness ``kn = 3/2 kno uN^0.5 = E~ sqrt(d)/2 h^{1/2}``, which
    is grainlab's K_N (4.3).  It is only used for damping and time-step estimates.

Tangential elastic force -- same stiffness, different unloading rule.
    ``kso`` is ``8 G* sqrt(R)`` per the 2023.02a docstring (older trunk code:
    ``kso = 2 sqrt(4R) G / (2 - V)`` with ``G = E/(2(1+nu))`` and ``V`` the mean Poisson
    ratio); for one material both are ``4 G sqrt(R) / (2 - nu)``, and the law uses
    ``ks = kso uN^0.5 = 2 G sqrt(d h) / (2 - nu) = (2-2nu)/(2-nu) K_N`` -- grainlab's K_T (4.4),
    read back equal to 1e-16.  (For two materials YADE averages G and nu arithmetically in the
    older code and uses an effective G* after MR 919; grainlab has one material.)  The shear
    force is incremental: rotated into the current tangent plane (``ScGeom::rotate``), then
    ``Fs -= ks(h_now) * v_s dt`` with ``v_s`` the tangential part of
    ``ScGeom::getIncidentVel`` (branch vectors ``R_i n``, ``R_j n`` because
    ``Ig2_Sphere_Sphere_ScGeom.avoidGranularRatcheting = True``; the Law2's old
    ``preventGranularRatcheting`` flag is deprecated and unused in 2023.02a).  Unlike
    LAMMPS' ``mindlin_rescale/force`` (see ``lammps_peer.py``) YADE does *not* rescale the
    stored shear force by ``a/a_prev`` when the contact unloads.

Coulomb friction -- same bound, on the total normal force.
    ``tangensOfFrictionAngle = tan(min(phi_a, phi_b)) = mu`` with ``frictionAngle = atan(mu)``;
    if ``|Fs| > mu |Fn|`` the elastic shear force is scaled back to ``mu |Fn|`` (``Fn`` is the
    normal force after damping, clipped at 0, as in LAMMPS).

Damping -- none by default (the benchmark's stated model), optional ``zeta``.
    ``NewtonIntegrator(damping=0)`` switches off Cundall's non-viscous damping.  Without
    ``en``/``betan`` the Ip2 leaves ``betan = betas = 0``: no viscous force.  With ``zeta > 0``
    this module sets ``betan = zeta, betas = 0``; the law then adds
    ``-c_n v_n`` with ``c_n = 2 betan sqrt(m_bar kn)``, ``m_bar = mi mj/(mi+mj)``, i.e.
    grainlab's ``F_v = 2 zeta sqrt(m_ij K_N) dh/dt`` exactly, and clips the total normal force
    at 0 (no attraction).  No tangential damping (``betas = 0``).

Contact lifetime.
    A contact is real while ``uN >= 0``; at ``uN < 0`` the law returns false and the
    interaction is erased, so a new contact starts with zero shear force (as LAMMPS/grainlab).

Integrator -- leapfrog.
    ``NewtonIntegrator`` keeps velocities at half steps: ``v(t+dt/2) = v(t-dt/2) + a(t) dt``,
    ``x(t+dt) = x(t) + v(t+dt/2) dt``; the same for the spin of spheres.  Given velocities are
    therefore ``v(-dt/2)``.  grainlab and LAMMPS use velocity Verlet; both are second order
    and cost the same per step.  The velocity seen by the contact law (damping, shear
    increment) is the half-step one.

Neighbour search: YADE ``verletDist`` versus a LAMMPS-style skin
================================================================

grainlab (``cpp/include/grainlab/dem/neighbours.hpp``) and LAMMPS list a pair when
``|r_ij| < Ri + Rj + skin`` and rebuild once some particle has moved ``skin/2`` (Euclidean)
since the last build.  YADE's ``InsertionSortCollider`` works on axis-aligned boxes:
``BoundDispatcher::processBody`` (trunk ``pkg/common/Dispatching.cpp``) enlarges every Aabb
by ``sweepLength`` on *each* side, the collider keeps a (potential) interaction for every pair
of overlapping boxes, and ``NewtonIntegrator::saveMaximaDisplacement``
(``pkg/dem/NewtonIntegrator.cpp``, read with ``InsertionSortCollider::isActivated``) triggers
the next collider run as soon as one body's largest per-axis displacement since its bound
update reaches its ``sweepLength``.  With ``targetInterv <= 0`` every ``sweepLength`` is
``verletDist`` (``verletDist`` doc: "length by which to enlarge particle bounds ... The actual
length added to one bound can be only a fraction of verletDist when targetInterv is > 0").
So

* ``verletDist = skin/2`` gives the same listing margin (boxes overlap when every per-axis gap
  is below ``Ri + Rj + 2 verletDist = Ri + Rj + skin``) and the same rebuild distance
  (``skin/2``, but measured in the max norm, so YADE may let a particle go up to ``sqrt(3)``
  times further along a diagonal before re-colliding -- still safe, since the boxes are
  tested per axis);
* the box test lists more pairs than the sphere test: in the self-check's simple cubic
  lattice (spacing ``a = 0.999 D``, skin ``0.1 D``) the 12 face-diagonal (``sqrt(2) a``) and
  8 body-diagonal (``sqrt(3) a``) neighbours are listed besides the 6 touching ones, i.e.
  13 N interactions for 3 N contacts, where the sphere test lists only the 3 N contacts.
  ``InteractionLoop`` visits every listed pair each step (a potential one costs one failed
  ``Ig2`` distance check); the result reports their number (``interactions_total``), while
  ``ns_per_contact_step`` divides by real contacts only;
* ``dense_packing_throughput`` uses ``verletDist = skin/2`` and ``targetInterv = -1``
  (override with ``verlet_dist=`` / ``target_interv=``).  YADE's own defaults are
  ``verletDist = -0.5`` (i.e. 0.5 R_min) and ``targetInterv = 100``, an adaptive sweep that
  shrinks the boxes of slow particles down to ``minSweepDistFactor * verletDist``.

Threads, servers and timing
===========================

* ``-j N`` sets ``OMP_NUM_THREADS`` before the YADE libraries load (the launcher forces 1
  without it).  ``InteractionLoop`` (geometry, physics and law for all interactions),
  ``NewtonIntegrator`` and ``BoundDispatcher`` run OpenMP loops; forces are accumulated in
  per-thread buffers that are summed every step (O(N * threads)).  The periodic insertion
  sort of the collider (``insertionSortPeri``) is serial -- only the aperiodic sort has a
  parallel version.  ``threads`` in the result is ``O.numThreads`` read inside YADE.
* ``-n`` disables the Qt GUI, ``-x`` exits when the script ends (also on an exception, with
  status 1), stdin is ``/dev/null`` so no prompt can wait.  The 2023.02a launcher has *no*
  option to disable ``yade.remote.runServers()`` (``/usr/bin/yade`` calls it unconditionally
  before the script; only importing YADE as a module skips it): every run starts a Python
  console server on TCP port 9000 or the next free one (cookie-protected, its handler drops
  connections not from 127.0.0.*) and an XMLRPC info server on port 21000 or the next free
  one, both bound to all interfaces (``yade/remote.py``).  They run in daemon threads, so they
  never block the run or the exit, but they do listen for the few seconds the process lives.
* ``loop_time_s`` is ``time.perf_counter()`` around ``O.run(steps, True)`` inside YADE, after
  the set-up and ``warmup_steps`` (default 10) untimed steps; the first step creates all
  interactions (initial sort), which the warm-up excludes.  ``wall_time_s`` is the whole
  subprocess as seen from here (interpreter and YADE start-up, about 1-3 s, the Python loop
  that creates the bodies, warm-up, contact counts).  ``loop_cpu_time_s`` (process CPU time
  over the same interval) tells whether the run got its cores: on a machine shared with other
  work, ``cpu / loop`` well below ``threads`` means the timing is not a clean measurement.

Usage: ``python benchmarks/yade_peer.py`` runs the self-check.
"""

from __future__ import annotations

import functools
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

__all__ = [
    "YadeNotFoundError", "YadeRunError", "available", "dense_packing_throughput", "hertz_impact",
    "two_sphere_impact", "version",
]

_RESULT_TAG = "GRAINLAB_YADE_PEER_RESULT"
_DEFAULT_TIMEOUT_S = 3600.0


class YadeNotFoundError(RuntimeError):
    """No usable ``yade`` executable."""


class YadeRunError(RuntimeError):
    """YADE ran but failed, timed out or printed no result line."""


# ---------------------------------------------------------------------------
# Finding and running YADE
# ---------------------------------------------------------------------------

def _executable() -> str | None:
    path = os.environ.get("GRAINLAB_YADE") or shutil.which("yade")
    if path and os.path.isfile(path) and os.access(path, os.X_OK):
        return path
    return None


def _require_executable() -> str:
    path = _executable()
    if path is None:
        raise YadeNotFoundError(
            "YADE not found: install it (Debian/Ubuntu: apt-get install yade) or point "
            "GRAINLAB_YADE at the launcher, e.g. GRAINLAB_YADE=/usr/bin/yade")
    return path


def _child_env(threads: int | None = None, extra: dict | None = None) -> dict:
    """Environment for the YADE launcher.

    The launcher runs under the system Python: variables that point the pyenv interpreter at
    its own packages (PYTHONPATH, PYTHONHOME, a virtualenv) would shadow the system NumPy and
    YADE modules, so they are dropped.  DISPLAY is dropped as a second guard against the GUI
    (``-n`` already disables it).
    """
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV", "DISPLAY")}
    env["PYTHONNOUSERSITE"] = "1"
    env["PYTHONUNBUFFERED"] = "1"
    if threads is not None:
        # -j sets the same variable; keeping them equal avoids surprises with libgomp.
        env["OMP_NUM_THREADS"] = str(threads)
    env.update({k: str(v) for k, v in (extra or {}).items()})
    return env


def _run(args: list[str], *, cwd: str | None, env: dict, timeout_s: float) -> tuple[int, str, str]:
    """Run a command in its own process group; on timeout kill that group (the launcher's
    OpenMP worker threads live in the same process, but a killed launcher must not leave
    anything behind)."""
    proc = subprocess.Popen(args, cwd=cwd, env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        out, err = proc.communicate()
        raise YadeRunError(f"YADE did not finish within {timeout_s:.0f} s: {' '.join(args)}\n"
                           f"stderr tail:\n{_tail(err)}") from None
    return proc.returncode, out, err


def _tail(text: str, lines: int = 25) -> str:
    return "\n".join((text or "").rstrip().splitlines()[-lines:])


@functools.lru_cache(maxsize=4)
def _version_of(path: str) -> str:
    rc, out, err = _run([path, "--version"], cwd=None, env=_child_env(), timeout_s=120.0)
    for line in (out + "\n" + err).splitlines():
        # "Yade version: 2023.02a"
        if line.lower().startswith("yade version"):
            return line.split(":", 1)[1].strip()
    raise YadeRunError(f"cannot parse the version from '{path} --version' (rc {rc}):\n"
                       f"{_tail(out)}\n{_tail(err)}")


def available() -> bool:
    """True when a ``yade`` launcher is found and reports its version."""
    path = _executable()
    if path is None:
        return False
    try:
        _version_of(path)
    except (OSError, YadeRunError):
        return False
    return True


def version() -> str:
    """YADE's version string, e.g. ``'2023.02a'``."""
    return _version_of(_require_executable())


def _run_script(script_text: str, config: dict, arrays: dict[str, np.ndarray], threads: int,
                timeout_s: float, keep_files: bool,
                env: dict | None = None) -> tuple[dict, float, str | None]:
    """Write script, config and arrays to a fresh directory, run YADE, parse the result line.

    Arrays go to raw native-endian float64 files (read with ``array('d')`` inside YADE); their
    names and lengths travel in the config.  Returns (result, subprocess wall time, workdir if
    kept).
    """
    path = _require_executable()
    workdir = tempfile.mkdtemp(prefix="yade_peer_")
    try:
        config = dict(config)
        config["arrays"] = {}
        for name, values in arrays.items():
            flat = np.ascontiguousarray(values, dtype=np.float64).ravel()
            file_name = os.path.join(workdir, f"{name}.f64")
            flat.tofile(file_name)
            config["arrays"][name] = {"file": file_name, "count": int(flat.size)}
        config_path = os.path.join(workdir, "config.json")
        with open(config_path, "w") as fh:
            json.dump(config, fh)
        script_path = os.path.join(workdir, "script.py")
        with open(script_path, "w") as fh:
            fh.write(script_text)
        args = [path, "-n", "-x", f"-j{threads}", script_path, config_path]
        t0 = time.perf_counter()
        rc, out, err = _run(args, cwd=workdir, env=_child_env(threads, env), timeout_s=timeout_s)
        wall = time.perf_counter() - t0
        if keep_files:
            with open(os.path.join(workdir, "stdout.txt"), "w") as fh:
                fh.write(out)
            with open(os.path.join(workdir, "stderr.txt"), "w") as fh:
                fh.write(err)
    finally:
        if not keep_files:
            shutil.rmtree(workdir, ignore_errors=True)
    result = None
    for line in out.splitlines():
        if line.startswith(_RESULT_TAG + " "):
            result = json.loads(line[len(_RESULT_TAG) + 1:])
    if rc != 0 or result is None:
        kept_note = f"\nfiles kept in {workdir}" if keep_files else ""
        raise YadeRunError(f"YADE failed (exit status {rc}): {' '.join(args)}\n"
                           f"stdout tail:\n{_tail(out)}\nstderr tail:\n{_tail(err)}{kept_note}")
    return result, wall, (workdir if keep_files else None)


# ---------------------------------------------------------------------------
# YADE-side scripts (run by the system Python inside the YADE launcher)
# ---------------------------------------------------------------------------

# Shared head: configuration, arrays and the engine list.  The launcher has already done
# ``from yade import *`` etc. in the script's globals; the imports below only make the names
# used here explicit.
_SCRIPT_HEAD = r'''
import array, json, math, sys, time
import yade.config
from yade import O, Vector3
from yade.utils import sphere
from yade.wrapper import (FrictMat, ForceResetter, InsertionSortCollider, Bo1_Sphere_Aabb,
                          InteractionLoop, Ig2_Sphere_Sphere_ScGeom,
                          Ip2_FrictMat_FrictMat_MindlinPhys, Law2_ScGeom_MindlinPhys_Mindlin,
                          NewtonIntegrator)

T_SCRIPT = time.perf_counter()
with open(sys.argv[1]) as fh:
    CFG = json.load(fh)


def load(name):
    spec = CFG["arrays"][name]
    values = array.array("d")
    with open(spec["file"], "rb") as fh:
        values.frombytes(fh.read())
    if len(values) != spec["count"]:
        raise ValueError("%s: expected %d values, read %d" % (name, spec["count"], len(values)))
    return values


def make_material():
    return O.materials.append(FrictMat(young=CFG["E"], poisson=CFG["nu"],
                                       frictionAngle=math.atan(CFG["mu"]),
                                       density=CFG["density"], label="grains"))


def make_engines():
    zeta = CFG["zeta"]
    # betas must be given explicitly: left unset, the Ip2 copies betan into it.
    ip2 = (Ip2_FrictMat_FrictMat_MindlinPhys(betan=zeta, betas=0.0) if zeta > 0
           else Ip2_FrictMat_FrictMat_MindlinPhys())
    collider = InsertionSortCollider([Bo1_Sphere_Aabb()], verletDist=CFG["verlet_dist"],
                                     targetInterv=CFG["target_interv"], label="collider")
    O.engines = [
        ForceResetter(),
        collider,
        InteractionLoop([Ig2_Sphere_Sphere_ScGeom()], [ip2], [Law2_ScGeom_MindlinPhys_Mindlin()]),
        NewtonIntegrator(damping=0.0, gravity=(0, 0, 0)),
    ]
    O.dt = CFG["dt"]
    return collider


def phys_info():
    """Coefficients of one real interaction, for checking the model mapping."""
    for i in O.interactions:
        if i.isReal:
            p = i.phys
            return {"kno": p.kno, "kso": p.kso, "kn": p.kn, "ks": p.ks, "betan": p.betan,
                    "betas": p.betas, "tan_phi": p.tangensOfFrictionAngle,
                    "overlap": i.geom.penetrationDepth}
    return None


def emit(result):
    result["yade_version"] = yade.config.version
    result["threads"] = O.numThreads
    print("%s %s" % ("''' + _RESULT_TAG + r'''", json.dumps(result)))
    sys.stdout.flush()
'''

_PACKING_SCRIPT = _SCRIPT_HEAD + r'''

def real_contacts():
    # Real interactions with positive overlap; potential ones (collider only) have no geom.
    n = 0
    for i in O.interactions:
        if i.isReal and i.geom.penetrationDepth > 0:
            n += 1
    return n


n = CFG["n"]
pos, rad = load("positions"), load("radii")
O.periodic = True
O.cell.setBox(*CFG["box"])
mat = make_material()
O.bodies.append([sphere((pos[3 * k], pos[3 * k + 1], pos[3 * k + 2]), rad[k], material=mat,
                        fixed=False) for k in range(n)])
if "velocities" in CFG["arrays"]:
    vel, cols = load("velocities"), CFG["velocity_columns"]
    for k in range(n):
        st = O.bodies[k].state
        st.vel = Vector3(vel[cols * k], vel[cols * k + 1], vel[cols * k + 2])
        if cols == 6:
            st.angVel = Vector3(vel[cols * k + 3], vel[cols * k + 4], vel[cols * k + 5])
collider = make_engines()
t_setup = time.perf_counter() - T_SCRIPT

t0 = time.perf_counter()
O.run(CFG["warmup_steps"], True)
t_warmup = time.perf_counter() - t0
contacts_start = real_contacts()
interactions_start = len(O.interactions)
runs_before, iter_before = collider.numAction, O.iter

t0, c0 = time.perf_counter(), time.process_time()
O.run(CFG["steps"], True)
loop, loop_cpu = time.perf_counter() - t0, time.process_time() - c0

if O.iter - iter_before != CFG["steps"]:
    raise RuntimeError("ran %d steps instead of %d" % (O.iter - iter_before, CFG["steps"]))
result = {"loop_time_s": loop, "loop_cpu_time_s": loop_cpu, "setup_time_s": t_setup,
          "warmup_time_s": t_warmup, "contacts_start": contacts_start,
          "contacts_end": real_contacts(), "interactions_total_start": interactions_start,
          "interactions_total": len(O.interactions),
          "collider_runs": collider.numAction - runs_before, "iterations": O.iter,
          "phys": phys_info()}
if CFG["engine_breakdown"]:
    # A second, separate run with YADE's engine timers on (they add overhead, so the timed
    # run above is kept clean); execTime is in nanoseconds.
    import yade.timing
    O.timingEnabled = True
    yade.timing.reset()
    O.run(CFG["steps"], True)
    O.timingEnabled = False
    result["engine_seconds"] = {(e.label or e.__class__.__name__): e.execTime * 1e-9
                                for e in O.engines}
emit(result)
'''

_IMPACT_SCRIPT = _SCRIPT_HEAD + r'''

r1, r2 = CFG["radius1"], CFG["radius2"]
mat = make_material()
# Touching at t = 0 on the x axis, approaching with relative speed v (momentum zero).
O.bodies.append([sphere((0.0, 0.0, 0.0), r1, material=mat, fixed=False),
                 sphere((r1 + r2, 0.0, 0.0), r2, material=mat, fixed=False)])
b1, b2 = O.bodies[0], O.bodies[1]
m1, m2 = b1.state.mass, b2.state.mass
v = CFG["velocity"]
b1.state.vel = Vector3(v * m2 / (m1 + m2), 0, 0)
b2.state.vel = Vector3(-v * m1 / (m1 + m2), 0, 0)
make_engines()

overlap, force, first_phys, peak_phys = [], [], None, None
for _ in range(CFG["steps"]):
    O.step()
    d = b2.state.pos - b1.state.pos
    overlap.append(r1 + r2 - d.norm())
    i = O.interactions[0, 1] if O.interactions.has(0, 1) else None
    if i is not None and i.isReal:
        force.append(i.phys.normalForce.norm())
        info = phys_info()
        if first_phys is None:
            first_phys = info
        if peak_phys is None or info["overlap"] > peak_phys["overlap"]:
            peak_phys = info
    else:
        force.append(0.0)
vrel_end = (b2.state.vel - b1.state.vel).dot(d / d.norm())
emit({"overlap": overlap, "normal_force": force, "masses": [m1, m2],
      "relative_normal_velocity_end": vrel_end, "phys_first": first_phys, "phys_peak": peak_phys})
'''


# ---------------------------------------------------------------------------
# Dense packing throughput
# ---------------------------------------------------------------------------

def dense_packing_throughput(positions, radii, box_lengths, density, E, nu, mu, dt, skin, steps,
                             threads=1, velocities=None, *, zeta: float = 0.0,
                             warmup_steps: int = 10, verlet_dist: float | None = None,
                             target_interv: int = -1, engine_breakdown: bool = False,
                             env: dict | None = None, timeout_s: float = _DEFAULT_TIMEOUT_S,
                             keep_files: bool = False) -> dict:
    """Time ``steps`` steps of a periodic Hertz-Mindlin packing in YADE.

    ``positions`` (N, 3) in metres (wrapped into [0, L)), ``radii`` (N,), ``box_lengths`` (3,)
    of the fixed orthogonal periodic cell; one FrictMat (``E``, ``nu``, ``mu``, ``density``).
    ``skin`` is a LAMMPS/grainlab-style Verlet skin, mapped to ``verletDist = skin / 2`` with a
    fixed sweep (``targetInterv = -1``) unless ``verlet_dist`` / ``target_interv`` are given
    (see the module docstring).  ``velocities`` is (N, 3) or (N, 6) (v, then omega), default
    zero; YADE reads them as half-step velocities.  ``zeta`` > 0 adds grainlab's normal viscous
    damping (``betan = zeta``, ``betas = 0``); the default 0 is the undamped model.

    Returns a dict with ``loop_time_s`` (``O.run(steps, True)`` only, timed inside YADE after
    the set-up and ``warmup_steps`` untimed steps), ``particle_steps_per_s``,
    ``contacts_start`` / ``contacts_end`` (real interactions with positive overlap, before and
    after the timed run), ``ns_per_contact_step`` (loop time / steps / mean of the two contact
    counts, in ns), ``threads`` (``O.numThreads``), ``yade_version``, ``wall_time_s`` (the
    whole subprocess), and diagnostics: ``interactions_total`` (real + potential, what
    ``InteractionLoop`` visits), ``collider_runs`` during the timed run, ``loop_cpu_time_s``
    (CPU time of the whole YADE process during the timed run: ``cpu / loop`` is the number of
    cores it really got, spin-waiting OpenMP threads included), ``load_average`` (1-minute
    load of the machine just before the run), ``setup_time_s``, ``warmup_time_s``, ``phys``
    (coefficients of one contact) and the settings used.

    ``engine_breakdown=True`` runs another ``steps`` steps with ``O.timingEnabled`` and adds
    ``engine_seconds`` (per engine, from ``Engine.execTime``); that run is not part of
    ``loop_time_s``.  ``env`` adds variables to YADE's environment, e.g.
    ``{"OMP_WAIT_POLICY": "PASSIVE"}`` on a machine whose cores are busy with other work
    (libgomp's default spin-waiting then makes several threads far slower than one).
    ``timeout_s`` bounds the whole subprocess; ``keep_files`` keeps the scratch directory
    (``workdir`` in the result) with the script, the inputs and YADE's stdout/stderr.
    """
    positions = np.asarray(positions, dtype=float)
    radii = np.asarray(radii, dtype=float)
    box = np.asarray(box_lengths, dtype=float)
    n = len(positions)
    if positions.ndim != 2 or positions.shape[1] != 3 or radii.shape != (n,) or n == 0:
        raise ValueError("positions must be (N, 3) and radii (N,) with N > 0")
    if box.shape != (3,) or not np.all(box > 0):
        raise ValueError("box_lengths must be three positive lengths")
    if not (np.all(radii > 0) and np.all(np.isfinite(positions))):
        raise ValueError("radii must be positive and positions finite")
    steps, warmup_steps, threads = int(steps), int(warmup_steps), int(threads)
    if steps < 1 or warmup_steps < 1 or threads < 1:
        raise ValueError("steps, warmup_steps and threads must be >= 1 (warm-up creates the "
                         "interactions, which should not be timed)")
    if not (dt > 0 and skin >= 0 and zeta >= 0):
        raise ValueError("need dt > 0, skin >= 0, zeta >= 0")
    vd = 0.5 * float(skin) if verlet_dist is None else float(verlet_dist)
    # InsertionSortCollider refuses bodies whose box spans more than half the cell.
    if 2.0 * (radii.max() + max(vd, 0.0)) >= 0.5 * box.min():
        raise ValueError(f"cell {box} too small: YADE needs every enlarged Aabb "
                         f"(2 (R_max + verletDist) = {2 * (radii.max() + vd):.3g}) below half "
                         "the cell size")
    arrays = {"positions": np.mod(positions, box), "radii": radii}
    config = {"n": n, "box": box.tolist(), "density": float(density), "E": float(E),
              "nu": float(nu), "mu": float(mu), "dt": float(dt), "zeta": float(zeta),
              "verlet_dist": vd, "target_interv": int(target_interv), "steps": steps,
              "warmup_steps": warmup_steps, "engine_breakdown": bool(engine_breakdown)}
    if velocities is not None:
        velocities = np.asarray(velocities, dtype=float)
        if velocities.shape not in ((n, 3), (n, 6)):
            raise ValueError("velocities must be (N, 3) or (N, 6)")
        arrays["velocities"] = velocities
        config["velocity_columns"] = velocities.shape[1]

    load_average = os.getloadavg()[0]
    res, wall, kept = _run_script(_PACKING_SCRIPT, config, arrays, threads, timeout_s,
                                  keep_files, env)
    loop = res["loop_time_s"]
    mean_contacts = 0.5 * (res["contacts_start"] + res["contacts_end"])
    res.update({
        "n_particles": n, "steps": steps, "warmup_steps": warmup_steps, "dt": float(dt),
        "skin": float(skin), "verlet_dist": vd, "target_interv": int(target_interv),
        "zeta": float(zeta), "threads_requested": threads, "wall_time_s": wall,
        "load_average": load_average, "extra_env": dict(env or {}),
        "particle_steps_per_s": n * steps / loop if loop > 0 else float("nan"),
        "ns_per_contact_step": (loop / (steps * mean_contacts) * 1e9 if mean_contacts > 0
                                else float("nan")),
    })
    if kept:
        res["workdir"] = kept
    return res


# ---------------------------------------------------------------------------
# Two-sphere impact (normal law check)
# ---------------------------------------------------------------------------

def hertz_impact(radius1, radius2, density, E, nu, velocity) -> dict:
    """Undamped Hertz impact for F = k h^{3/2}, k = E/(1-nu^2) sqrt(d)/3 (grainlab.dem.hertz_collision)."""
    from grainlab.dem import Material, hertz_collision

    h = hertz_collision(Material(E=E, nu=nu, density=density), radius1, radius2, velocity)
    return {"k": h.stiffness_coefficient, "m_eff": h.reduced_mass, "max_overlap": h.max_overlap,
            "max_force": h.max_force, "contact_time": h.duration}


def two_sphere_impact(radius1, radius2, density, E, nu, mu, velocity, *, dt=None,
                      steps_per_contact: int = 100, zeta: float = 0.0,
                      timeout_s: float = 300.0) -> dict:
    """Head-on impact of two free spheres in YADE (same engines, aperiodic scene).

    The spheres touch at t = 0 and approach along x with relative speed ``velocity`` (zero
    total momentum).  ``dt`` defaults to the Hertz contact time / ``steps_per_contact``; the
    run lasts 1.5 contact times.  Returns per-step ``overlap`` (from the positions) and
    ``normal_force`` (0 without contact), their maxima, the rebound ``restitution``, the
    contact duration (linear interpolation of the overlap's zero crossing), the Hertz values
    of :func:`hertz_impact` and the coefficients of the YADE contact (first step and peak).
    """
    theory = hertz_impact(radius1, radius2, density, E, nu, velocity)
    dt = theory["contact_time"] / steps_per_contact if dt is None else float(dt)
    steps = math.ceil(1.5 * theory["contact_time"] / dt)
    config = {"radius1": float(radius1), "radius2": float(radius2), "density": float(density),
              "E": float(E), "nu": float(nu), "mu": float(mu), "dt": dt, "zeta": float(zeta),
              "velocity": float(velocity), "steps": steps,
              # A tenth of the smaller radius: the collider runs only a few times.
              "verlet_dist": 0.1 * min(radius1, radius2), "target_interv": -1}
    res, wall, _ = _run_script(_IMPACT_SCRIPT, config, {}, 1, timeout_s, False)
    h = np.asarray(res["overlap"])
    f = np.asarray(res["normal_force"])
    t = dt * np.arange(1, steps + 1)
    inside = np.nonzero(h > 0)[0]
    duration = float("nan")
    if len(inside) and inside[-1] + 1 < len(h):
        last = inside[-1]
        duration = float(t[last] + dt * h[last] / (h[last] - h[last + 1]))
    return {"time": t, "overlap": h, "normal_force": f, "dt": dt, "steps": steps,
            "max_force": float(f.max()), "max_overlap": float(h.max()),
            "contact_time": duration,
            # The separation velocity along the centre line is positive after the rebound.
            "restitution": res["relative_normal_velocity_end"] / velocity,
            "theory": theory, "phys_first": res["phys_first"], "phys_peak": res["phys_peak"],
            "masses": res["masses"], "yade_version": res["yade_version"], "wall_time_s": wall}


# ---------------------------------------------------------------------------
# Self-check
# ---------------------------------------------------------------------------

def _simple_cubic(per_side: int, diameter: float, overlap_fraction: float):
    """Simple cubic lattice whose neighbours overlap by ``overlap_fraction * diameter``."""
    spacing = diameter * (1.0 - overlap_fraction)
    idx = np.arange(per_side) * spacing
    grid = np.stack(np.meshgrid(idx, idx, idx, indexing="ij"), -1).reshape(-1, 3)
    return grid + 0.5 * spacing, np.full(3, per_side * spacing)


def _self_check() -> int:
    if not available():
        print("YADE is not available (no 'yade' on PATH and GRAINLAB_YADE unset)")
        return 1
    print("YADE:", version(), "at", _executable())
    failures = 0

    def check(label, value, target, tol):
        nonlocal failures
        rel = abs(value - target) / abs(target)
        ok = rel <= tol
        failures += not ok
        print(f"  {label:34s} {value:.6e} vs {target:.6e}  rel {rel:.2e}  {'ok' if ok else 'FAIL'}")

    # Glass beads, 1 mm.
    diameter, density, E, nu, mu = 1e-3, 2500.0, 70e9, 0.3, 0.3
    radius = 0.5 * diameter
    v = 0.1
    imp = two_sphere_impact(radius, radius, density, E, nu, mu, v)
    hz = imp["theory"]
    print(f"\nhead-on impact, v = {v} m/s, dt = t_c/100 = {imp['dt']:.4e} s, {imp['steps']} steps"
          f" (wall {imp['wall_time_s']:.2f} s):")
    check("max normal force [N]", imp["max_force"], hz["max_force"], 2e-3)
    check("max overlap [m]", imp["max_overlap"], hz["max_overlap"], 2e-3)
    check("contact duration [s]", imp["contact_time"], hz["contact_time"], 5e-3)
    check("restitution", imp["restitution"], 1.0, 1e-3)
    e_tilde, g_mod = E / (1 - nu ** 2), E / (2 * (1 + nu))
    d_eff = 2 * radius  # 4 R R / (R + R)
    first, peak = imp["phys_first"], imp["phys_peak"]
    check("kno vs E~ sqrt(d)/3", first["kno"], e_tilde * math.sqrt(d_eff) / 3, 1e-12)
    check("kso vs 2 G sqrt(d)/(2-nu)", first["kso"], 2 * g_mod * math.sqrt(d_eff) / (2 - nu), 1e-12)
    k_n = e_tilde * math.sqrt(d_eff) / 2 * math.sqrt(peak["overlap"])
    check("kn at peak vs K_N", peak["kn"], k_n, 1e-9)
    check("ks at peak vs (2-2nu)/(2-nu) K_N", peak["ks"], (2 - 2 * nu) / (2 - nu) * k_n, 1e-9)
    check("tan(frictionAngle) vs mu", first["tan_phi"], mu, 1e-12)

    # Optional zeta mapping (betan = zeta): the restitution must match grainlab's own
    # integration of the damped Hertz collision.  Skipped when grainlab is not importable.
    try:
        from grainlab.dem import restitution_from_damping
    except ImportError:
        print("  (grainlab not importable: damped-impact check skipped)")
    else:
        for zeta in (0.3, 0.98):
            damped = two_sphere_impact(radius, radius, density, E, nu, mu, v, zeta=zeta,
                                       steps_per_contact=200)
            check(f"restitution, zeta={zeta} (betan)", damped["restitution"],
                  restitution_from_damping(zeta), 1e-2)

    # Dense packing: 10^3 spheres on a simple cubic lattice with 0.1 % overlap (3 contacts per
    # sphere), small random velocities as in lammps_peer's self-check.
    per_side = 10
    positions, box = _simple_cubic(per_side, diameter, 1e-3)
    n = len(positions)
    radii = np.full(n, radius)
    velocities = np.random.default_rng(1).normal(scale=0.01, size=(n, 3))
    dt, skin, steps = 2e-8, 1e-4, 1000
    print(f"\ndense packing: {n} spheres, simple cubic, 0.1 % overlap, dt={dt:g} s, skin={skin:g} m"
          f" (verletDist {skin / 2:g} m), {steps} steps:")
    runs = [(1, None), (2, None), (2, {"OMP_WAIT_POLICY": "PASSIVE"})]
    for threads, env in runs:
        res = dense_packing_throughput(positions, radii, box, density, E, nu, mu, dt, skin, steps,
                                       threads=threads, velocities=velocities, env=env,
                                       engine_breakdown=(threads == 1 and env is None))
        label = f"threads {res['threads']}" + (f" {env}" if env else "")
        print(f"  {label}: loop {res['loop_time_s']:.4f} s,"
              f" {res['particle_steps_per_s']:.4e} particle-steps/s,"
              f" {res['ns_per_contact_step']:.1f} ns/contact/step,"
              f" cores used {res['loop_cpu_time_s'] / res['loop_time_s']:.2f},"
              f" load before {res['load_average']:.2f},"
              f" contacts {res['contacts_start']}->{res['contacts_end']},"
              f" interactions (real+potential) {res['interactions_total']},"
              f" collider runs {res['collider_runs']}, setup {res['setup_time_s']:.2f} s,"
              f" wall {res['wall_time_s']:.2f} s")
        if "engine_seconds" in res:
            print("    engine seconds (separate timed run):",
                  {k: round(v, 4) for k, v in res["engine_seconds"].items()})
        print("   ", {k: v for k, v in res.items() if k not in ("phys", "engine_seconds")})
        if res["contacts_start"] != 3 * n or res["contacts_end"] != 3 * n:
            failures += 1
            print(f"  FAIL: expected {3 * n} lattice contacts")

    print("\nself-check", "passed" if failures == 0 else f"FAILED ({failures})")
    return int(failures > 0)


if __name__ == "__main__":
    sys.exit(_self_check())
