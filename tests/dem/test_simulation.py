"""Simulation-level properties: energy conservation, periodic images, determinism, restart."""
import json
import math
import os
import signal
import subprocess
import sys
import threading

import numpy as np
import pytest

import grainlab
import grainlab.dem as dem

from .helpers import BOX, R, agitated_crystal, pair


def total_energy(sim):
    return sim.energies()["total"]


def test_energy_is_conserved_without_damping_or_friction(rng):
    """Velocity Verlet on a conservative Hertz packing: the energy error is O((w dt)^2) and
    bounded.  At dt = 5e-4 of the contact period it stays below 1e-6 over 1e5 steps."""
    packing, material, skin = agitated_crystal(rng, mu=0.0, zeta=0.0, skin_fraction=0.1)
    sim = dem.Simulation(packing, material, skin=skin, time_step_fraction=5e-4)
    e0 = total_energy(sim)
    errors = []
    sim.run(steps=100_000, callback=lambda s: errors.append(abs(total_energy(s) - e0) / e0), every=2000)
    assert max(errors) <= 1e-6
    assert sim.n_contacts > 0


def test_energy_error_is_second_order_in_the_time_step(rng):
    packing, material, skin = agitated_crystal(rng, mu=0.0, zeta=0.0, skin_fraction=0.1)
    err = []
    for fraction in (0.02, 0.01):
        sim = dem.Simulation(packing.copy(), material, skin=skin, time_step_fraction=fraction)
        e0 = total_energy(sim)
        sim.run(time=200 * 0.02 * sim.dt / fraction)   # same physical time (dt fixed by stiffness)
        e = []
        sim.run(time=200 * sim.dt, callback=lambda s: e.append(abs(total_energy(s) - e0) / e0), every=10)
        err.append(max(e))
    assert err[0] / err[1] == pytest.approx(4.0, rel=0.35)


def test_pair_across_the_boundary_behaves_as_inside():
    mat = dem.Material(mu=0.3, damping_ratio=0.5)
    vel = [[0.05, 0.02, 0.0], [-0.05, -0.02, 0.0]]
    inside = pair(mat, overlap=-1e-9, velocities=vel, time_step=2e-8)
    across = pair(mat, overlap=-1e-9, velocities=vel, time_step=2e-8, centre=(0.0, 5e-3, 5e-3))
    assert across.positions[0, 0] > 0.5 * BOX       # grain 0 sits at the far side of the cell
    for sim in (inside, across):
        sim.run(steps=150)              # 3 us: mid-collision (Hertz duration 4.7 us)
    a, b = inside.contacts(), across.contacts()
    assert len(a["i"]) == 1 and len(b["i"]) == 1
    # same dynamics; positions differ only by the round-off of where the periodic wrap falls
    np.testing.assert_allclose(b["force"], a["force"], rtol=1e-9)
    np.testing.assert_allclose(across.velocities, inside.velocities, rtol=1e-9)
    np.testing.assert_allclose(across.spins, inside.spins, rtol=1e-9, atol=1e-12)


def test_moving_the_cell_origin_changes_nothing(rng):
    packing, material, skin = agitated_crystal(rng)
    shifted = packing.copy()
    shifted.positions = np.mod(packing.positions + np.array([0.37, -0.61, 0.12]) * packing.cell, packing.cell)
    runs = []
    for p in (packing, shifted):
        sim = dem.Simulation(p, material, skin=skin)
        sim.run(steps=300)
        runs.append(sim)
    a, b = runs
    np.testing.assert_allclose(b.forces, a.forces, rtol=1e-7, atol=1e-9 * np.abs(a.forces).max())
    np.testing.assert_allclose(b.stress(), a.stress(), rtol=1e-7)
    assert a.n_contacts == b.n_contacts


def run_state(sim):
    contacts = sim.contacts()
    return [sim.positions, sim.velocities, sim.spins, sim.forces, sim.torques, sim.cell, sim.stress(),
            contacts["tangential_force"], contacts["force"], contacts["normal_force"]]


def test_results_do_not_depend_on_the_thread_count(rng):
    # 500 grains: 8 blocks of the pair sums, so that 2, 3 and 4 threads cut the grains into
    # different ranges with cross pairs between them (and the periodic faces)
    packing, material, skin = agitated_crystal(rng, cells=5)
    states = []
    for threads in (1, 2, 3, 4):
        grainlab.set_num_threads(threads)
        try:
            sim = dem.Simulation(packing.copy(), material, skin=skin)
            with pytest.warns(RuntimeWarning, match="NOT in equilibrium"):
                sim.compress(2e5, "oedometric", max_steps=800)
            states.append(run_state(sim))
        finally:
            grainlab.set_num_threads(2)
    assert sim._core.n_builds > 1
    for other in states[1:]:
        for x, y in zip(states[0], other):
            np.testing.assert_array_equal(x, y)


def test_restart_from_hdf5_is_bit_for_bit(rng, tmp_path):
    packing, material, skin = agitated_crystal(rng)
    straight = dem.Simulation(packing.copy(), material, skin=skin)
    with pytest.warns(RuntimeWarning, match="NOT in equilibrium"):
        straight.compress(2e5, "oedometric", max_steps=450)   # stops off the 100-step schedule
    straight.run(steps=550)

    first = dem.Simulation(packing.copy(), material, skin=skin)
    with pytest.warns(RuntimeWarning):
        first.compress(2e5, "oedometric", max_steps=450)   # stops off the 100-step schedule
    first.save(tmp_path / "state.h5")
    resumed = dem.Simulation.load(tmp_path / "state.h5")
    resumed.run(steps=550)       # control and time step come from the file
    assert resumed.steps == straight.steps == 1000
    for x, y in zip(run_state(straight), run_state(resumed)):
        np.testing.assert_array_equal(x, y)


def test_contacts_of_a_loaded_state_are_those_of_the_saved_run(rng, tmp_path):
    # A load installs the pair list without evaluating it: contacts() must still report the
    # saved run's contact forces (they were all zero once).  Undamped, so that the forces do
    # not depend on which velocities (half-step or end-of-step) the dashpots would see; the
    # one difference left is F_T projected once more into its own tangent plane: round-off.
    packing, material, skin = agitated_crystal(rng, zeta=0.0)
    sim = dem.Simulation(packing, material, skin=skin)
    sim.run(steps=300)
    before = sim.contacts()
    sim.save(tmp_path / "state.h5")
    after = dem.Simulation.load(tmp_path / "state.h5").contacts()
    assert before["normal_force"].max() > 0 and len(before["i"]) > 100
    np.testing.assert_array_equal(after["i"], before["i"])
    np.testing.assert_array_equal(after["j"], before["j"])
    scale = np.abs(before["force"]).max()
    np.testing.assert_allclose(after["force"], before["force"], rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(after["normal_force"], before["normal_force"], rtol=1e-13, atol=0)
    np.testing.assert_array_equal(after["sliding"], before["sliding"])


def straight_and_checkpointed(rng, tmp_path):
    """An agitated crystal run 700 steps straight, and a fresh copy checkpointing to a file
    every 200 steps (the interruption tests stop it at step 300)."""
    packing, material, skin = agitated_crystal(rng)
    straight = dem.Simulation(packing.copy(), material, skin=skin)
    straight.run(steps=700)
    path = tmp_path / "run.h5"
    return straight, dem.Simulation(packing.copy(), material, skin=skin, checkpoint=path, checkpoint_every=200), path


def assert_checkpoint_continues(path, steps, straight):
    """The checkpoint at ``path`` holds step ``steps`` and, run on, ends as ``straight`` did."""
    resumed = dem.Simulation.load(path)
    assert resumed.steps == steps
    resumed.run(steps=straight.steps - steps)
    for x, y in zip(run_state(straight), run_state(resumed)):
        np.testing.assert_array_equal(x, y)


def test_ctrl_c_writes_a_checkpoint_that_resumes_exactly(rng, tmp_path):
    straight, sim, path = straight_and_checkpointed(rng, tmp_path)

    def interrupt(s):
        if s.steps == 300:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sim.run(steps=700, callback=interrupt, every=50)
    assert_checkpoint_continues(path, 300, straight)


def test_sigterm_writes_a_checkpoint_that_resumes_exactly(rng, tmp_path):
    # SIGTERM (a batch scheduler's notice) is turned into a stop at the end of the running
    # chunk, with the checkpoint written first, as for Ctrl-C; the default action comes back after
    straight, sim, path = straight_and_checkpointed(rng, tmp_path)

    def terminate(s):
        if s.steps == 300:
            os.kill(os.getpid(), signal.SIGTERM)

    with pytest.raises(dem.Terminated, match="step 300"):
        sim.run(steps=700, callback=terminate, every=50)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    assert not dem.stop_requested()          # consumed by the run it stopped
    assert_checkpoint_continues(path, 300, straight)


def test_a_stop_request_stops_a_run_in_another_thread(rng, tmp_path):
    # a dask worker runs simulations in task threads, where no signal handler can be installed:
    # request_stop() from any thread reaches them at their next chunk end
    straight, sim, path = straight_and_checkpointed(rng, tmp_path)
    reached, asked, outcome = threading.Event(), threading.Event(), {}

    def pause_at_300(s):
        if s.steps == 300:
            reached.set()
            asked.wait(60)

    def work():
        try:
            sim.run(steps=700, callback=pause_at_300, every=50)
        except BaseException as err:
            outcome["error"] = err

    worker = threading.Thread(target=work)
    worker.start()
    try:
        assert reached.wait(120)
        dem.request_stop()
        asked.set()
        worker.join(120)
        assert isinstance(outcome.get("error"), dem.Terminated)
        assert dem.stop_requested()          # off the main thread a request stays for the others
    finally:
        asked.set()
        dem.clear_stop_request()
    assert_checkpoint_continues(path, 300, straight)


SIGTERM_CHILD = """
import json, sys
import numpy as np
import grainlab.dem as dem
packing = dem.fcc_packing(3, 1e-3, lattice_constant=np.sqrt(2) * 1e-3 * (1 - 1e-3))
packing.velocities = np.random.default_rng(0).normal(size=(packing.n, 3)) * 1e-3
sim = dem.Simulation(packing, dem.Material(mu=0.3), checkpoint=sys.argv[1], checkpoint_every=10**9)
def started(s):
    if s.steps == 100:
        print("running", flush=True)
try:
    sim.run(steps=10**9, callback=started, every=100)
except dem.Terminated as err:
    print(json.dumps({"steps": sim.steps, "message": str(err)}), flush=True)
    sys.exit(143)
"""


def test_sigterm_from_another_process_stops_with_a_checkpoint(tmp_path):
    # the real case: the signal arrives while the C++ core runs a chunk; the handler acts when
    # the chunk returns.  No periodic checkpoint is due, so the file is the stop's own
    path = tmp_path / "run.h5"
    child = subprocess.Popen([sys.executable, "-c", SIGTERM_CHILD, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "running"
        child.send_signal(signal.SIGTERM)
        out, _ = child.communicate(timeout=300)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 143, out
    report = json.loads(out.strip().splitlines()[-1])
    # step 100 itself when the signal lands before the next chunk starts
    assert report["steps"] >= 100 and str(path) in report["message"]
    assert dem.Simulation.load(path).steps == report["steps"]


def test_blow_up_raises_and_leaves_the_checkpoint_intact(rng, tmp_path):
    packing, material, skin = agitated_crystal(rng)
    path = tmp_path / "good.h5"
    sim = dem.Simulation(packing, material, skin=skin, checkpoint=path, checkpoint_every=100)
    sim.run(steps=100)
    saved = path.read_bytes()
    sim.set_velocities(sim.velocities * 1e5)          # ~ km/s: overlaps explode within a step
    with pytest.raises(dem.SimulationError, match="exploded|non-finite"):
        sim.run(steps=100)
    assert path.read_bytes() == saved


def test_fixed_time_step_above_stability_limit_is_refused(rng):
    packing, material, skin = agitated_crystal(rng)
    auto = dem.Simulation(packing, material, skin=skin)
    with pytest.raises(ValueError, match="stability limit"):
        dem.Simulation(packing, material, skin=skin, time_step=auto.dt * 100)


def test_constructing_a_simulation_lets_no_time_elapse():
    # An overlapping pair sliding tangentially: building the Simulation evaluates the forces of
    # the given state, whatever the time step.  With a fixed step the tangential spring used to
    # take one increment K_T v_t dt before the first step; that increment belongs to the step.
    material = dem.Material(mu=0.3, damping_ratio=0.0)
    v = np.array([[0.0, -0.05, 0.0], [0.0, 0.05, 0.0]])
    automatic = pair(material, overlap=1e-6, velocities=v)
    fixed = pair(material, overlap=1e-6, velocities=v, time_step=automatic.dt)
    for sim in (automatic, fixed):
        assert np.all(sim.contacts()["tangential_force"] == 0.0)
    np.testing.assert_array_equal(fixed.forces, automatic.forces)
    # and the first step of both is the same step
    automatic.run(steps=1)
    fixed.run(steps=1)
    np.testing.assert_array_equal(fixed.forces, automatic.forces)
    assert np.abs(fixed.contacts()["tangential_force"]).max() > 0


def test_vtu_export_round_trip(rng, tmp_path):
    import meshio
    packing, material, skin = agitated_crystal(rng)
    sim = dem.Simulation(packing, material, skin=skin)
    sim.run(steps=10)
    sim.to_vtu(tmp_path / "grains.vtu")
    mesh = meshio.read(tmp_path / "grains.vtu")
    np.testing.assert_allclose(mesh.points, sim.positions)
    np.testing.assert_allclose(mesh.point_data["radius"], sim.radii)
    np.testing.assert_allclose(mesh.point_data["force"], sim.forces)


def test_equilibrium_report_uses_thesis_scales(rng):
    packing, material, skin = agitated_crystal(rng, energy_ratio=0.0)
    sim = dem.Simulation(packing, material, skin=skin)
    rep = sim.equilibrium()
    f1 = rep.stress_scale * (2 * R) ** 2
    assert rep.force == pytest.approx(np.max(np.linalg.norm(sim.forces, axis=1)) / f1)
    assert rep.stress_scale == pytest.approx(sim.stress()[0, 0])
    assert rep.kinetic_energy == 0.0
    assert math.isfinite(rep.torque)


def test_contact_history_survives_verlet_list_rebuilds():
    """A loaded pair sheared slowly: a tiny skin forces a rebuild every few steps while the pair
    stays in contact; the tangential force must be the same as with a skin that never rebuilds."""
    from .helpers import heavy
    mat = heavy(dem.Material(mu=10.0, damping_ratio=0.0))
    runs = []
    for skin in (1e-4, 2e-9):
        sim = pair(mat, overlap=1e-6, time_step=1e-6, skin=skin)
        sim.set_velocities([[0, 0, 0], [0, 1e-3, 0]])       # 1e-9 m per step
        builds0 = sim._core.n_builds
        sim.run(steps=200)
        runs.append((sim.contacts()["tangential_force"][0], sim._core.n_builds - builds0))
    (ft_ref, builds_ref), (ft, builds) = runs
    assert builds_ref == 0 and builds >= 50
    np.testing.assert_array_equal(ft, ft_ref)


def test_saved_states_compressed_beyond_the_input_overlap_limit_reload(tmp_path):
    """User input is refused above 2 % overlap, but a state the engine itself reached (deflections
    of ~2.4 % D occur in the force tail at 31.6 MPa) must reload, up to the 10 % blow-up limit."""
    sim = pair(dem.GLASS, overlap=0.01 * 2 * R)
    path = tmp_path / "s.h5"
    sim.save(path)
    import h5py
    with h5py.File(path, "r+") as f:                       # push the pair to a 3 % overlap
        s = f["grains/reduced_positions"][()]
        mid = 0.5 * (s[0] + s[1])
        s[:] = mid + (s - mid) * (2 * R - 0.03 * 2 * R) / ((2 * R - 0.01 * 2 * R))
        f["grains/reduced_positions"][...] = s
    loaded = dem.Simulation.load(path)
    assert loaded.packing().overlaps()[2][0] == pytest.approx(0.03 * 2 * R, rel=1e-9)
    dem.Simulation(loaded.packing(), dem.GLASS)              # with its contact history: a continuation
    with pytest.raises(ValueError, match="overlap by 0.03"):
        dem.Simulation(loaded.packing(with_contacts=False), dem.GLASS)   # bare input: refused


def test_a_collapsing_pack_stops_the_strain_path_with_the_reason():
    """A frictional loose pack (Phi ~ 0.58) with its friction removed cannot stay jammed (the
    frictionless jamming density is ~0.64): strained, it collapses; the path must raise, not
    run on at zero stress."""
    from pathlib import Path
    sim = dem.Simulation.load(Path(__file__).resolve().parent.parent / "data" / "frictional_200.h5")
    sim.friction = 0.0
    with pytest.raises(dem.SimulationError, match="collapsed"):
        sim.strain_to_stress(2e4, inertial_number=1e-5, max_steps=2_000_000)


def test_drag_decays_free_grains_exponentially(rng):
    """With no contact, dv/dt = -gamma v: after n steps v = v0 exp(-gamma n dt) for velocities
    and spins, to the round-off of 2n multiplications."""
    gas = dem.granular_gas(60, 0.05, 2 * R, seed=1)
    gas.velocities = rng.normal(size=(gas.n, 3)) * 1e-3
    gas.spins = rng.normal(size=(gas.n, 3))
    sim = dem.Simulation(gas, dem.Material(mu=0.3), time_step=1e-6)
    v0, w0 = sim.velocities, sim.spins
    gamma, n = 2e3, 300
    sim._set_control(drag_rate=gamma)
    sim.run(steps=n)
    assert sim.n_contacts == 0
    decay = math.exp(-gamma * n * sim.dt)
    tol = 4 * n * np.finfo(float).eps
    np.testing.assert_allclose(sim.velocities, v0 * decay, rtol=tol)
    np.testing.assert_allclose(sim.spins, w0 * decay, rtol=tol)


def test_drag_rate_is_saved_and_restarts_bit_for_bit(rng, tmp_path):
    packing, material, skin = agitated_crystal(rng)
    straight = dem.Simulation(packing.copy(), material, skin=skin)
    straight._set_control(drag_rate=1e4)
    straight.run(steps=600)

    first = dem.Simulation(packing.copy(), material, skin=skin)
    first._set_control(drag_rate=1e4)
    first.run(steps=300)
    first.save(tmp_path / "state.h5")
    resumed = dem.Simulation.load(tmp_path / "state.h5")
    assert resumed._core.drag_rate == 1e4
    resumed.run(steps=300)
    for x, y in zip(run_state(straight), run_state(resumed)):
        np.testing.assert_array_equal(x, y)


def test_final_drag_acts_only_near_equilibrium_and_is_off_afterwards(rng):
    """A crystal at rest whose target is 5e-4 off its stress is near equilibrium (DRAG_ENGAGE):
    the drag acts while the cell corrects the stress, and equilibrate returns with it off."""
    from grainlab.dem.simulation import DRAG_ENGAGE

    packing, material, skin = agitated_crystal(rng, energy_ratio=0.0)
    sim = dem.Simulation(packing, material, skin=skin)
    target = float(np.mean(np.diag(sim.stress()))) * (1 + 5e-4)
    assert 5e-4 < DRAG_ENGAGE["stress"]
    seen = []
    report = sim.compress(target, "isotropic", final_drag=1e-3, max_steps=200_000,
                          callback=lambda s: seen.append(float(s._core.drag_rate)), every=100)
    assert report.converged, report
    assert max(seen) == pytest.approx(1e-3 / sim.dt)
    assert sim._core.drag_rate == 0.0 and sim._control["drag_rate"] == 0.0
    with pytest.raises(ValueError, match="final_drag"):
        sim.equilibrate(final_drag=-1.0)


@pytest.mark.parametrize("kinetic, stress_offset, quenched", [
    (1e2, 5e-4, True),     # near equilibrium, the kinetic criterion fails: the rattlers' case
    (1e-2, 5e-4, False),   # near, only the stress fails: a grain may be turning to its place
    (1e2, 5e-2, False),    # far (a compression): a quench would be a rolling resistance
])
def test_spins_are_quenched_only_near_equilibrium_when_the_kinetic_criterion_fails(rng, kinetic, stress_offset,
                                                                                  quenched):
    """equilibrate's spin quench removes the rattlers' endless rolling, which fails the kinetic
    criterion at the end; anywhere else it must leave the spins alone.  ``kinetic`` is in units
    of the kinetic criterion; the stress target is ``stress_offset`` off (DRAG_ENGAGE: 1e-3)."""
    from grainlab.dem.simulation import DRAG_ENGAGE, EQUILIBRIUM_TOLERANCES

    assert (stress_offset < DRAG_ENGAGE["stress"]) == (stress_offset == 5e-4)
    packing, material, skin = agitated_crystal(rng, energy_ratio=0.0)
    spins = rng.normal(size=(packing.n, 3))
    sim = dem.Simulation(packing.copy(), material, skin=skin)
    target = float(np.mean(np.diag(sim.stress()))) * (1 + stress_offset)   # the stress test fails
    sim._set_control(modes=["stress"] * 3, target_stress=[target] * 3)
    unit = sim.equilibrium().stress_scale * sim.d1**3 * sim.n
    rotational = 0.5 * np.sum(material.moment_of_inertia(sim.radii)[:, None] * spins**2)
    w0 = spins * np.sqrt(kinetic * EQUILIBRIUM_TOLERANCES["kinetic_energy"] * unit / rotational)
    sim.set_velocities(spins=w0)
    assert sim.equilibrium().kinetic_energy == pytest.approx(kinetic * EQUILIBRIUM_TOLERANCES["kinetic_energy"])
    with pytest.warns(RuntimeWarning, match="NOT in equilibrium"):
        sim.equilibrate(max_steps=1)              # the first test, then one step
    turned = np.linalg.norm(sim.spins) / np.linalg.norm(w0)
    if quenched:
        assert turned < 1e-3, turned              # what one step of torques gives
    else:
        assert turned > 0.5, turned               # kept: one step barely changes them


def test_equilibrate_without_final_drag_drops_a_drag_the_state_carries(rng):
    """A checkpoint taken while the final drag acted carries its rate: equilibrate without
    final_drag must run undragged from its first step, as on a state that never had one."""
    packing, material, skin = agitated_crystal(rng, energy_ratio=0.0)
    runs = []
    for carried in (0.0, 1e4):
        sim = dem.Simulation(packing.copy(), material, skin=skin)
        target = float(np.mean(np.diag(sim.stress()))) * (1 + 5e-4)
        sim._set_control(modes=["stress"] * 3, target_stress=[target] * 3, drag_rate=carried)
        seen = []
        sim.equilibrate(max_steps=300, callback=lambda s: seen.append(float(s._core.drag_rate)), every=100)
        assert seen and set(seen) == {0.0}
        runs.append(sim)
    assert runs[0].steps == runs[1].steps
    np.testing.assert_array_equal(runs[1].velocities, runs[0].velocities)
    np.testing.assert_array_equal(runs[1].positions, runs[0].positions)
