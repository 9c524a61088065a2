"""Packings: validation of user input, FCC crystals, granular gases."""
import numpy as np
import pytest

import grainlab.dem as dem


def two(x1, r=(0.5e-3, 0.5e-3), cell=(1e-2, 1e-2, 1e-2), **kw):
    return dem.Packing([[2e-3, 2e-3, 2e-3], x1], list(r), cell, **kw)


@pytest.mark.parametrize("kwargs, match", [
    (dict(r=(0.5e-3, -1e-3)), "radii must be positive"),
    (dict(r=(0.5e-3, float("nan"))), "NaN"),
    (dict(cell=(1e-2, 0.0, 1e-2)), "positive"),
    (dict(cell=(1e-2, 1.5e-3, 1e-2)), "twice the largest diameter"),
    (dict(velocities=np.full((2, 3), np.inf)), "NaN or inf"),
    (dict(spins=np.zeros((3, 3))), "shape"),
])
def test_bad_packings_are_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        two([3e-3, 2e-3, 2e-3], **kwargs)


def test_integer_positions_are_a_type_error():
    with pytest.raises(TypeError, match="float32 or float64"):
        dem.Packing(np.zeros((1, 3), dtype=int), [1e-3], [1e-2] * 3)


def test_overlapping_input_is_refused_with_the_pair_named():
    p = two([2e-3 + 0.97e-3, 2e-3, 2e-3])         # overlap 3 % of the diameter
    with pytest.raises(ValueError, match="grains 0 and 1 overlap by 0.03"):
        dem.Simulation(p)
    dem.Simulation(two([2e-3 + 0.99e-3, 2e-3, 2e-3]))  # 1 % is a Hertzian contact: accepted


def test_overlap_across_the_periodic_boundary_is_found():
    p = dem.Packing([[0.1e-3, 5e-3, 5e-3], [9.2e-3, 5e-3, 5e-3]], [0.5e-3, 0.5e-3], [1e-2] * 3)
    i, j, h = p.overlaps()
    assert list(zip(i, j)) == [(0, 1)] and h[0] == pytest.approx(0.1e-3)


def test_fcc_crystal_is_touching_and_dense():
    p = dem.fcc_packing(4, 1e-3)
    assert p.n == 256
    assert p.solid_fraction() == pytest.approx(np.pi / (3 * np.sqrt(2)), rel=1e-12)
    i, j, h = p.overlaps(margin=1e-9)
    assert len(i) == 6 * p.n and np.allclose(h, 0, atol=1e-15)


def test_granular_gas_is_open_still_disordered_and_reproducible():
    a = dem.granular_gas(300, 0.45, 1e-3, seed=4, mixing_time=10)
    b = dem.granular_gas(300, 0.45, 1e-3, seed=4, mixing_time=10)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.solid_fraction() == pytest.approx(0.45, rel=1e-12)
    assert len(a.overlaps()[0]) == 0 and np.all(a.velocities == 0) and np.all(a.spins == 0)
    assert a.radii.min() >= 0.5e-3 and a.radii.max() <= 0.6e-3
    # no lattice memory: the bond-orientational order Q6 of near neighbours stays at the
    # random level (~0.2-0.3 for dense liquids; FCC gives 0.575)
    assert q6(a) < 0.4
    c = dem.granular_gas(300, 0.45, 1e-3, seed=5, mixing_time=10)
    assert not np.array_equal(a.positions, c.positions)


def q6(p, cutoff=1.4):
    """Global Steinhardt Q6 over neighbour bonds shorter than cutoff x mean diameter."""
    from scipy.special import sph_harm_y
    i, j, h = p.overlaps(margin=(cutoff - 1.0) * 2 * p.radii.mean())
    d = p.positions[j] - p.positions[i]
    d -= p.cell * np.round(d / p.cell)
    d /= np.linalg.norm(d, axis=1)[:, None]
    theta = np.arccos(np.clip(d[:, 2], -1, 1))
    phi = np.arctan2(d[:, 1], d[:, 0])
    q = np.array([np.mean(sph_harm_y(6, m, theta, phi)) for m in range(-6, 7)])
    return float(np.sqrt(4 * np.pi / 13 * np.sum(np.abs(q) ** 2)))


def test_q6_of_a_crystal_is_the_fcc_value():
    assert q6(dem.fcc_packing(3, 1e-3), cutoff=1.1) == pytest.approx(0.575, abs=0.002)


def test_gas_rejects_impossible_requests():
    with pytest.raises(ValueError, match="freezing"):
        dem.granular_gas(100, 0.6)
    with pytest.raises(ValueError, match="too small"):
        dem.granular_gas(5, 0.45)
