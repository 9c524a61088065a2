import json

import numpy as np
import pytest

import grainlab
from grainlab.cli import main
from grainlab.io import load_projections
from grainlab.tomo import project


def test_info(capsys):
    assert main(["info", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["openmp"] == grainlab.has_openmp()
    assert info["threads"] == grainlab.get_num_threads()


def test_demo_writes_and_never_overwrites(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["tomo", "demo", "--output", str(out), "--size", "32", "--grains", "4", "--angles", "3"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["grains"] == 4
    data = load_projections(out / "projections.h5")
    # the stored projections are the projector's output on the stored volume and geometry
    np.testing.assert_array_equal(project(data["volume"], data["geometry"]), data["projections"])
    assert set(np.unique(data["labels"])) == {0, 1, 2, 3, 4}
    png = (out / "projections.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    before = (out / "projections.h5").read_bytes()
    assert main(["tomo", "demo", "--output", str(out), "--size", "32", "--grains", "2"]) == 2
    assert (out / "projections.h5").read_bytes() == before


@pytest.mark.parametrize("command", [["demo"], ["ddpc", "demo"]])
def test_ddpc_demo_recovers_motions_and_never_overwrites(tmp_path, capsys, command):
    """`grainlab demo` (the README's main job) is the D-DPC demo."""
    from grainlab.ddpc import CorrelationResult

    out = tmp_path / "ddpc"
    assert main([*command, "--output", str(out), "--size", "32", "--grains", "3"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["converged"]
    # data come from the projection model, so a converged solve is exact to round-off
    assert summary["max_translation_error_vox"] < 1e-8 and summary["max_rotation_error_deg"] < 1e-6
    res = CorrelationResult.load(out / "ddpc_result.h5")
    assert res.q.shape == (3, 6)
    before = (out / "ddpc_result.h5").read_bytes()
    assert main([*command, "--output", str(out), "--size", "32", "--grains", "3"]) == 2
    assert (out / "ddpc_result.h5").read_bytes() == before


def test_oedometer_commands_refuse_bad_input(tmp_path, capsys):
    assert main(["oedometer", "run", "--states", "DLo,XYz", "--dir", str(tmp_path / "c")]) == 2
    assert "'XYz'" in capsys.readouterr().err
    assert main(["oedometer", "run", "--programs", "crush", "--dir", str(tmp_path / "c")]) == 2
    assert "unknown loading program" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()                      # refused before anything is written
    assert main(["oedometer", "report", "--dir", str(tmp_path / "none")]) == 2
    assert "no campaign" in capsys.readouterr().err
    assert main(["oedometer", "status", "--dir", str(tmp_path / "none")]) == 2
    assert "no campaign" in capsys.readouterr().err


def test_oedometer_run_passes_the_dl_recipe_to_the_preparations(tmp_path, monkeypatch, capsys):
    import grainlab.dem.campaign as campaign_module

    seen = {}

    class Recorder:
        def __init__(self, directory, states, samples, n, programs, preparation=None):
            seen.update(preparation)
            raise ValueError("recorded")       # stop before anything runs

    monkeypatch.setattr(campaign_module, "Campaign", Recorder)
    args = ["oedometer", "run", "--dir", str(tmp_path / "c"), "--dilation", "1.005", "--mixing-free-times", "2"]
    assert main(args) == 2 and "recorded" in capsys.readouterr().err
    assert seen == {"dilation": 1.005, "mixing_free_times": 2.0}
    seen.clear()
    assert main(["oedometer", "run", "--dir", str(tmp_path / "c")]) == 2
    assert seen == {}                           # the protocols' defaults (the thesis's x1.001)


@pytest.mark.parametrize("stop, code, said", [("Terminated", 143, "SIGTERM"), ("KeyboardInterrupt", 130, "Ctrl-C")])
def test_oedometer_run_exits_cleanly_when_stopped(tmp_path, monkeypatch, capsys, stop, code, said):
    """A stopped campaign (its tasks checkpointed: tests/dem/test_campaign.py) is no traceback
    but the shell's exit status of the signal, 128 + 15 or 128 + 2, and how to go on."""
    import grainlab.dem.campaign as campaign_module
    from grainlab.dem import Terminated

    exception = {"Terminated": Terminated, "KeyboardInterrupt": KeyboardInterrupt}[stop]

    class Stopped:
        directory = tmp_path / "c"

        def __init__(self, *args, **kwargs):
            pass

        def run(self, *args, **kwargs):
            raise exception("stop")

        def status(self):
            return {"a": "finished", "b": "interrupted", "c": "pending", "d": "pending"}

    monkeypatch.setattr(campaign_module, "Campaign", Stopped)
    assert main(["oedometer", "run", "--dir", str(tmp_path / "c")]) == code
    err = capsys.readouterr().err
    assert f"stopped ({said})" in err and "1 finished, 1 interrupted, 2 pending" in err and "again to resume" in err
