"""Oedometric loading programs (grainlab.dem.oedometer) on the stored 200-grain DHi-type pack.

Checked: program construction and its errors, the control of each stop (sigma1 at the stop to
the sec. 4.3 stress criterion, lateral lengths untouched, equilibrium), the run file (records
reload as exact Simulations, measures recomputed from them agree), resume bit for bit, and
nothing overwritten.
"""
from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from grainlab.dem import EQUILIBRIUM_TOLERANCES, Simulation, oedometer
from grainlab.dem.measures import internal_state
from grainlab.dem.oedometer import LoadingProgram, ProgramError, program, read_run, run_program

DATA = Path(__file__).resolve().parent.parent / "data" / "frictionless_then_frictional_200.h5"
STRESS_TOL = EQUILIBRIUM_TOLERANCES["stress"]
SMALL = LoadingProgram((2e4,), (1.5e4,), unloading_inertial_number=1e-5, name="small")   # I = 1e-5 both ways: a short test


def test_thesis_programs():
    assert oedometer.THESIS_STOPS[0] == pytest.approx(31622.7766, rel=1e-9)
    assert oedometer.THESIS_STOPS[-1] == pytest.approx(31.6227766e6, rel=1e-9)
    p = program("cycle:316.2kPa")
    assert p.loading == oedometer.THESIS_STOPS[:3]
    np.testing.assert_allclose(p.unloading, [1e5, 10**4.5, 1e4])
    assert program("loading").unloading == ()
    r = program("repeat:316.2kPa:3")
    assert r.cycles == 3 and len(r.segments()) == 3 * (3 + 3)
    assert [s["branch"] for s in program("cycle:31.62kPa").segments()] == ["loading", "unloading"]
    assert LoadingProgram.from_json(p.to_json()) == p


def test_bad_programs_are_refused():
    with pytest.raises(ProgramError, match="strictly increasing"):
        LoadingProgram((1e5, 5e4))
    with pytest.raises(ProgramError, match="strictly decreasing"):
        LoadingProgram((1e5,), (2e4, 5e4))
    with pytest.raises(ProgramError, match="below the peak"):
        LoadingProgram((1e5,), (2e5,))
    with pytest.raises(ProgramError, match="positive"):
        LoadingProgram((float("nan"),))
    with pytest.raises(ProgramError, match="unknown loading program"):
        program("compress")
    with pytest.raises(ProgramError, match="not one of the thesis's stops"):
        program("cycle:50kPa")


def test_a_program_starting_below_the_current_stress_is_refused_before_any_output(tmp_path):
    out = tmp_path / "run.h5"
    with pytest.raises(ProgramError, match="not above the current axial stress"):
        run_program(DATA, LoadingProgram((5e3, 2e4)), out)
    assert not out.exists() and not (tmp_path / "run.h5.work" / "record_000.h5").exists()


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("oed") / "run.h5"
    return out, run_program(DATA, SMALL, out, metadata={"state": "test"})


def test_each_stop_is_an_oedometric_equilibrium_at_its_stress(small_run):
    out, result = small_run
    initial = Simulation.load(DATA)
    assert [r["branch"] for r in result.records] == ["initial", "loading", "unloading"]
    assert not Path(str(out) + ".work").exists()
    lengths = []
    for k, rec in enumerate(result.records):
        sim = Simulation.load(out, group=f"records/{k:03d}")
        assert sim.friction == 0.3
        lengths.append(sim.cell[0])
        np.testing.assert_array_equal(sim.cell[1:], initial.cell[1:])      # lateral lengths fixed
        if k > 0:
            assert sim.equilibrium().converged
            assert sim.stress()[0, 0] == pytest.approx(rec["target"], rel=STRESS_TOL)
            assert rec["path_steps"] > 0
            # the equilibration strain is the axial strain of the stress-controlled phase
            assert abs(rec["creep_strain"]) < 1e-3
        # the stored measures are those of the stored state
        st = internal_state(sim)
        assert rec["measures"]["coordination"] == st.coordination
        assert rec["measures"]["K0"] == pytest.approx(st.K0, rel=1e-12)
    assert lengths[1] < lengths[0] and lengths[2] > lengths[1]          # compressed, then extended
    run = read_run(out)
    np.testing.assert_array_equal(run["summary"]["branch"], ["initial", "loading", "unloading"])
    # the summary holds the records' measures (sigma1 there is the contact network's, re-evaluated
    # at dt = 0; the engine's sigma1 was checked against the targets above)
    np.testing.assert_array_equal(run["summary"]["sigma1"], [r["measures"]["sigma1"] for r in result.records])
    np.testing.assert_array_equal(run["summary"]["target"], [r["target"] for r in result.records])
    assert run["metadata"] == {"state": "test"} and run["program"]["name"] == "small"
    assert set(run["records"][1]) >= {"force_pdf", "fabric_density", "z_of_gap", "mobilisation_mean"}


def test_an_existing_run_file_is_not_overwritten(small_run):
    out, _ = small_run
    before = out.read_bytes()
    with pytest.raises(FileExistsError):
        run_program(DATA, SMALL, out)
    assert out.read_bytes() == before


def test_an_interrupted_program_resumes_bit_for_bit(small_run, tmp_path):
    out = tmp_path / "run.h5"
    with pytest.raises(ProgramError, match="did not reach"):
        run_program(DATA, SMALL, out, max_steps_per_stop=1_000, checkpoint_every=500)
    work = tmp_path / "run.h5.work"
    assert (work / "record_000.h5").exists() and (work / "current.h5").exists()
    assert json.loads((work / "progress.json").read_text())["phase"] == "path"
    with pytest.raises(ProgramError, match="another program"):
        run_program(DATA, LoadingProgram((3e4,)), out)                  # the workdir is not mixed up
    run_program(DATA, SMALL, out, checkpoint_every=500)
    reference = small_run[0]
    with h5py.File(out) as a, h5py.File(reference) as b:
        for k in ("000", "001", "002"):
            for name in ("grains/reduced_positions", "grains/velocities", "contacts/tangential_force", "cell/length"):
                np.testing.assert_array_equal(a[f"records/{k}/{name}"][()], b[f"records/{k}/{name}"][()])


def test_a_cycle_continues_a_finished_loading_bit_for_bit(small_run, tmp_path):
    # SMALL's loading branch run alone, then SMALL continued from it: the same records as the
    # straight SMALL run, and the loading's records taken over as they are (no stop redone).
    loading = tmp_path / "loading.h5"
    run_program(DATA, LoadingProgram((2e4,), name="small loading"), loading)
    with h5py.File(loading, "r+") as f:            # as written before K0_normal was measured
        for k in ("000", "001"):
            record = json.loads(f[f"records/{k}"].attrs["record"])
            del record["measures"]["K0_normal"]
            f[f"records/{k}"].attrs["record"] = json.dumps(record)
    out = tmp_path / "cycle.h5"
    result = run_program(None, SMALL, out, continue_from=loading)
    k0_normal = read_run(out)["summary"]["K0_normal"]
    assert np.isnan(k0_normal[:2]).all() and 0 < k0_normal[2] < 2      # old records: nan, the new one measured
    reference = small_run[0]
    with h5py.File(out) as a, h5py.File(reference) as b, h5py.File(loading) as c:
        for k in ("000", "001", "002"):
            for name in ("grains/reduced_positions", "grains/velocities", "contacts/tangential_force", "cell/length"):
                np.testing.assert_array_equal(a[f"records/{k}/{name}"][()], b[f"records/{k}/{name}"][()])
        assert a["records/001"].attrs["record"] == c["records/001"].attrs["record"]   # taken over, timings included
    assert [r["branch"] for r in result.records] == ["initial", "loading", "unloading"]


def test_continuing_from_a_run_of_another_program_is_refused_before_any_output(small_run, tmp_path):
    out = tmp_path / "run.h5"
    with pytest.raises(ProgramError, match="not the beginning of this one"):
        run_program(None, LoadingProgram((3e4,)), out, continue_from=small_run[0])
    with pytest.raises(ProgramError, match="friction"):
        run_program(None, SMALL, out, continue_from=small_run[0], friction=0.5)
    with pytest.raises(TypeError, match="continue_from"):
        run_program(None, SMALL, out)
    assert not out.exists() and not (tmp_path / "run.h5.work").exists()
