"""End-to-end test of the sec. 2.8 pipeline (grainlab.ddpc.experiment, `grainlab ddpc experiment`).

The radiographs come from the synthetic scanner (exact line integrals of analytic ellipsoids
and of the tube, Poisson noise, source drift): independent of the D-DPC voxel model.  The truth
is the applied motion.  Small version (``--quick``): 5 grains, 0.448 mm voxels (grains ~9
voxels across), 96-angle full scans.

Tolerances: the recovered translation must be sub-voxel to 0.15 voxel (the discretisation
error of 9-voxel grains; measured up to 0.11 in x and z).  With the default Joseph model this
holds along the rotation axis y as well; the thesis's chord model of a nearly parallel beam is
a staircase over one voxel along y (rays almost never cross horizontal voxel faces, sec. 3.3),
so with ``--method jacobs`` only half a voxel bounds the error there.  The baselines work on
full reconstructions of both states and must find the translation to 0.1 voxel.
"""
import json

import numpy as np

from grainlab.cli import main


def _check(table, truth, tol_xz, tol_y):
    for k, tol in zip(range(3), (tol_xz, tol_y, tol_xz)):
        mean, std = table["u_vox"][k]
        assert abs(mean - truth[k]) < tol and std < tol, (k, mean, std, truth[k])


def test_quick_experiment_end_to_end(tmp_path):
    out = tmp_path / "exp"
    assert main(["ddpc", "experiment", "--quick", "--quiet", "--output", str(out)]) == 0
    r = json.loads((out / "results.json").read_text())
    assert "Table 2.5" in (out / "tables.md").read_text()
    h = r["config"]["binning"] * 0.112
    seg = r["segmentation"]
    assert seg["n_found"] == seg["n_true"] == 5 and not seg["over"] and not seg["under"]
    assert seg["dice_min"] > 0.9
    assert r["sart_scan1"]["epsilon"] < 0.1
    shift = np.array(r["config"]["translation"]) / h
    assert r["config"]["method"] == "joseph"
    _check(r["ddpc"]["scan2"]["table"], np.zeros(3), 0.15, 0.15)
    _check(r["ddpc"]["scan3"]["table"], shift, 0.15, 0.15)
    per_grain = r["ddpc"]["scan3"]["per_grain"]              # the rows behind the table's means
    assert len(per_grain["status"]) == 5
    for key, unit in (("error_u_vox", "u_vox"), ("error_w_deg", "w_deg")):
        np.testing.assert_allclose(np.mean(per_grain[key], axis=0), [m for m, _ in r["ddpc"]["scan3"]["error"][unit]],
                                   rtol=1e-12, atol=1e-12)
    _check(r["baselines"]["idtrack"]["table"], shift, 0.1, 0.1)
    _check(r["baselines"]["dvdic_all"]["table"], shift, 0.1, 0.1)
    assert r["baselines"]["idtrack"]["paired"] == 5
    # a second run refuses to overwrite the results
    assert main(["ddpc", "experiment", "--quick", "--quiet", "--output", str(out)]) == 2
