import numpy as np
import pytest

from grainlab.io import load_projections, save_projections
from grainlab.tomo import ConeBeam3D, Fan2D, Parallel2D, Parallel3D, VectorGeometry, Volume, project

GEOMETRIES = [
    Parallel2D(0.5, 11, [0.0, 33.0]),
    Fan2D(100.0, 150.0, 0.7, 13, [10.0, 200.0], offset=0.2),
    Parallel3D((0.5, 0.6), (5, 7), [0.0, 45.0], offset=(0.1, -0.2)),
    ConeBeam3D(1385.46, 1567.04, 0.127, (6, 8), [0.0, 45.0, 90.0]),
    VectorGeometry(det_center=[[0, 0, 5.0]], det_u=[[1, 0, 0.1]], det_v=[[0, 1, 0]], detector_shape=(3, 4),
                   source=[[0.2, 0, -50.0]]),
]


@pytest.mark.parametrize("geometry", GEOMETRIES, ids=lambda g: type(g).__name__)
def test_geometry_round_trip(tmp_path, geometry, rng):
    p = rng.uniform(size=geometry.projection_shape)
    save_projections(tmp_path / "p.h5", p, geometry)
    back = load_projections(tmp_path / "p.h5")
    np.testing.assert_array_equal(back["projections"], p)
    assert type(back["geometry"]) is type(geometry)
    a, b = back["geometry"].vectors(), geometry.vectors()
    for name in ("det_center", "det_u", "det_v", "source", "ray_direction"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None)
        if x is not None:
            np.testing.assert_array_equal(x, y)


def test_volume_round_trip_and_no_overwrite(tmp_path, rng):
    vol = Volume(rng.uniform(size=(4, 5, 6)).astype(np.float32), (0.5, 0.6, 0.7), origin=(1, 2, 3))
    geo = Parallel3D(1.0, (6, 8), [0.0, 90.0])
    p = project(vol, geo)
    path = tmp_path / "p.h5"
    save_projections(path, p, geo, volume=vol, labels=np.ones(vol.shape, np.int32), note="x")
    before = path.read_bytes()
    with pytest.raises(FileExistsError):
        save_projections(path, p * 2, geo)
    with pytest.raises(ValueError, match="does not match"):
        save_projections(tmp_path / "q.h5", p[:1], geo)
    assert path.read_bytes() == before
    back = load_projections(path)
    np.testing.assert_array_equal(back["volume"].data, vol.data)
    np.testing.assert_array_equal(back["volume"].origin, vol.origin)
    assert back["attrs"]["note"] == "x"
    np.testing.assert_array_equal(project(back["volume"], back["geometry"]), p)
