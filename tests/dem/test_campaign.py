"""Campaigns on dask.distributed (grainlab.dem.campaign) and their report, on 150-grain packs:
two states (DHi, DLo), one sample, one short cycle, on a 2-worker LocalCluster.

Checked: runs finish and are indexed; DLo starts from the DHi of the same seed (same bits); a
second call redoes nothing; an interrupted run is resumed by the next call, SIGTERM to the
campaign or to a worker stops the running task at a checkpoint; the report's
Table 4.1 rows are the preparations' measures; bad parameters are refused.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import threading
import time
from dataclasses import asdict

import numpy as np
import pytest

from grainlab.cli import main
from grainlab.dem import Simulation
from grainlab.dem.campaign import Campaign, CampaignError
from grainlab.dem.oedometer import ProgramError, read_run, run_program
from grainlab.dem.report import table_4_1, three_contact_rattlers, write_report

from .conftest import SMALL_N

PROGRAM = "cycle:31.62kPa"


def test_bad_campaigns_are_refused(tmp_path):
    with pytest.raises(ValueError, match="unknown initial state"):
        Campaign(tmp_path, "DHi,XX", 1, SMALL_N)
    with pytest.raises(ProgramError, match="unknown loading program"):
        Campaign(tmp_path, "DHi", 1, SMALL_N, programs="squash")
    with pytest.raises(CampaignError, match="samples"):
        Campaign(tmp_path, "DHi", 0, SMALL_N)
    (tmp_path / "campaign.json").write_text(json.dumps({"format": "grainlab.dem.campaign/1", "n": 999,
                                                        "preparation": {}, "states": ["DHi"], "seeds": [0],
                                                        "programs": [PROGRAM]}))
    with pytest.raises(CampaignError, match="n = 999"):
        Campaign(tmp_path, "DHi", 1, SMALL_N)
    with pytest.raises(CampaignError, match="no campaign"):
        Campaign.open(tmp_path / "nothing")


@pytest.fixture(scope="module")
def campaign(dhi_workdir, tmp_path_factory):
    from distributed import Client, LocalCluster

    root = tmp_path_factory.mktemp("campaign")
    # the DHi stages are those of the session fixture (saves its 0.5 M steps)
    shutil.copytree(dhi_workdir[0], root / "preparations" / f"DHi_n{SMALL_N}_s0.work")
    c = Campaign(root, "DHi,DLo", 1, SMALL_N, programs=PROGRAM)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        index = c.run(client=client, progress=False, log=None)
        again = []
        c.run(client=client, progress=False, log=again.append)
    return c, index, again


def test_a_campaign_runs_indexes_and_is_not_redone(campaign):
    c, index, again = campaign
    assert sorted(e["name"] for e in index) == sorted(r.name for r in c.runs())
    assert set(c.status().values()) == {"finished"}
    assert "0 to run" in again[0] and len(again) == 1
    for e in index:
        run = read_run(c.directory / e["file"])
        assert run["metadata"]["state"] == e["state"]
        np.testing.assert_array_equal(run["summary"]["branch"], ["initial", "loading", "unloading"])
    # sec. 4.3: DLo of seed s starts from DHi of seed s
    dhi = Simulation.load(c.preparation_file("DHi", 0))
    dlo_base = Simulation.load(c.directory / "preparations" / f"DLo_n{SMALL_N}_s0.work" / "02_isotropic_mu0.h5")
    np.testing.assert_array_equal(dlo_base.positions, dhi.positions)


def test_the_report_tables_the_preparations(campaign, tmp_path):
    c, _, _ = campaign
    rows = table_4_1(c.directory)
    assert [r["state"] for r in rows] == ["DHi", "DLo"]
    for r in rows:
        info = json.loads((c.directory / "preparations" / f"{r['state']}_n{SMALL_N}_s0.json").read_text())
        assert r["Phi"] == info["measures"]["Phi"] and r["samples"] == 1 and np.isnan(r["Phi_std"])
        assert r["Phi_thesis"] == {"DHi": 0.638, "DLo": 0.634}[r["state"]]
    out = write_report(c.directory, tmp_path / "report", moduli=True)
    names = {p.rsplit("/", 1)[-1] for p in out["files"]}
    moduli = json.loads((c.directory / "moduli.json").read_text())
    for name, run in moduli.items():
        # strain- and stress-imposed moduli of every record agree to round-off (5.7 vs 5.3)
        assert np.nanmax(run["agreement"]) < 1e-9 and np.all(np.array(run["C11"]) > 0)
    assert "fig_4_14_K0_vs_C12_C11_cycle-31p62kPa.png" in names
    assert {"table_4_1.md", "fig_4_2_solid_fraction_cycle-31p62kPa.png", "fig_4_6_K0_cycle-31p62kPa.png",
            "fig_4_21_cycle_K0_cycle-31p62kPa.png", "fig_4_1_z_of_gap.png",
            "fig_4_6_K0_normal_forces_cycle-31p62kPa.png"} <= names
    assert all((tmp_path / "report" / n).stat().st_size > 0 for n in names)


def test_the_table_pools_json_summaries_of_other_folders(campaign, tmp_path):
    """A results folder of JSON summaries alone (no state files: what a session commits)
    adds samples; the stored 3-contact columns equal those recomputed from the state file."""
    c, _, _ = campaign
    source = c.directory / "preparations" / f"DHi_n{SMALL_N}_s0.json"
    info = json.loads(source.read_text())
    recomputed = three_contact_rattlers(source.with_suffix(".h5"))
    assert all(info["measures"][k] == v for k, v in recomputed.items())
    other = tmp_path / "elsewhere" / "preparations"
    other.mkdir(parents=True)
    info["seed"], info["measures"]["Phi"] = 1, info["measures"]["Phi"] + 0.002
    (other / f"DHi_n{SMALL_N}_s1.json").write_text(json.dumps(info))
    rows = {r["state"]: r for r in table_4_1(c.directory, other.parent)}
    base = json.loads(source.read_text())["measures"]["Phi"]
    assert rows["DHi"]["samples"] == 2 and rows["DLo"]["samples"] == 1
    assert rows["DHi"]["Phi"] == pytest.approx(base + 0.001, abs=1e-15)
    assert rows["DHi"]["Phi_std"] == pytest.approx(0.002 / np.sqrt(2), rel=1e-12)
    info["seed"] = 0
    (other / f"DHi_n{SMALL_N}_s1.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match="same sample"):
        table_4_1(c.directory, other.parent)


def test_a_campaign_without_programs_prepares_the_states(dhi_workdir, tmp_path):
    """programs=[] (CLI --programs none): the preparations and their Table 4.1 summaries only."""
    from distributed import Client, LocalCluster

    shutil.copytree(dhi_workdir[0], tmp_path / "preparations" / f"DHi_n{SMALL_N}_s0.work")
    c = Campaign(tmp_path, "DHi", 1, SMALL_N, programs=[])
    log = []
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        assert c.run(client=client, progress=False, log=log.append) == []
        again = []
        c.run(client=client, progress=False, log=again.append)
    assert "1 preparations to run" in log[0] and log[-1] == f"prepared DHi_n{SMALL_N}_s0 (preparation)"
    assert "0 preparations to run" in again[0] and len(again) == 1
    expected = dhi_workdir[1].simulation
    np.testing.assert_array_equal(Simulation.load(c.preparation_file("DHi", 0)).positions, expected.positions)
    assert [r["state"] for r in table_4_1(tmp_path)] == ["DHi"]
    assert not any((tmp_path / "runs").iterdir())


def test_an_interrupted_run_is_resumed_by_the_next_call(campaign):
    c, _, _ = campaign
    run = next(r for r in c.runs() if r.state == "DHi")
    path = c.run_file(run)
    finished = read_run(path)
    path.rename(path.with_suffix(".done"))
    with pytest.raises(ProgramError):
        run_program(c.preparation_file("DHi", 0), run.program, path, max_steps_per_stop=500, metadata=asdict(run))
    assert c.status()[run.name] == "interrupted"
    c2 = Campaign(c.directory, "DHi", 1, SMALL_N, programs=PROGRAM)
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        c2.run(client=client, progress=False, log=None)
    assert c2.status()[run.name] == "finished"
    resumed = read_run(path)
    for key in ("solid_fraction", "coordination", "K0", "steps"):
        np.testing.assert_array_equal(resumed["summary"][key], finished["summary"][key])


@pytest.mark.parametrize("signalled", ["client", "worker"])
def test_sigterm_stops_a_task_at_a_checkpoint_and_the_next_call_resumes(campaign, signalled, capsys):
    """SIGTERM to the campaign's process (``kill``): the running task writes its checkpoint at
    the end of its current chunk, and the call raises Terminated.  SIGTERM to a worker process
    (a batch scheduler signals every process of a job): that task does the same and fails with
    RunInterrupted, the call ends with CampaignError.  Either way the next call finishes the run
    with the bits of an uninterrupted one."""
    from distributed import Client, LocalCluster

    from grainlab.dem import Terminated

    c, _, _ = campaign
    run = next(r for r in c.runs() if r.state == "DLo")
    path = c.run_file(run)
    finished = read_run(path)
    path.rename(path.with_suffix(".finished"))
    work = path.with_name(path.name + ".work")
    c2 = Campaign(c.directory, "DLo", 1, SMALL_N, programs=PROGRAM)

    log = []
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=":0") as cluster, \
            Client(cluster) as client:
        pid = os.getpid() if signalled == "client" else next(iter(client.run(os.getpid).values()))

        def terminate_once_the_first_stop_runs():
            # progress.json is written as the first stop begins; the cycle has two stops of
            # thousands of steps ahead of it, the stop request needs one chunk
            while not (work / "progress.json").exists():
                time.sleep(0.01)
            os.kill(pid, signal.SIGTERM)

        trigger = threading.Thread(target=terminate_once_the_first_stop_runs, daemon=True)
        trigger.start()
        with pytest.raises(Terminated if signalled == "client" else CampaignError, match="stop|SIGTERM"):
            c2.run(client=client, progress=False, log=log.append)
        trigger.join()
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
        assert c2.status()[run.name] == "interrupted"
        # the checkpoint is the stop's own: the task reported the step it holds
        stopped_at = Simulation.load(work / "current.h5").steps
        assert any(f"stopped at step {stopped_at};" in line for line in log), log
        # `grainlab oedometer status` reads the same from the files
        assert main(["oedometer", "status", "--dir", str(c.directory), "--json"]) == 0
        runs = {r["name"]: r for r in json.loads(capsys.readouterr().out)["runs"]}
        assert runs[run.name]["status"] == "interrupted" and runs[run.name]["checkpoint"] == stopped_at
        assert runs[run.name]["phase"] in ("path", "equilibrate") and runs[run.name]["done"] in (0, 1)
        assert runs[run.name]["stops"] == 2 and runs[run.name]["prepared"]
        other = next(name for name in runs if name != run.name)
        assert runs[other]["status"] == "finished" and runs[other]["done"] == 2
        assert main(["oedometer", "status", "--dir", str(c.directory)]) == 0
        table = capsys.readouterr().out
        assert "1 finished, 1 interrupted, 0 pending" in table
        assert f"| {run.name} | interrupted | {runs[run.name]['done']}/2 |" in table and f"| {stopped_at} |" in table
        c2.run(client=client, progress=False, log=None)
    assert c2.status()[run.name] == "finished"
    resumed = read_run(path)
    for key in ("solid_fraction", "coordination", "K0", "steps"):
        np.testing.assert_array_equal(resumed["summary"][key], finished["summary"][key])
