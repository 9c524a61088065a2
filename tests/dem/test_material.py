"""Material parameters and the closed forms they rest on."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

import grainlab.dem as dem


def test_hertz_duration_factor_matches_quadrature():
    # t_c = 2 h_max / v int_0^1 dx / sqrt(1 - x^{5/2}); the gamma-function form must equal it.
    integral, _ = quad(lambda x: 1.0 / math.sqrt(1.0 - x**2.5), 0.0, 1.0, limit=200)
    col = dem.hertz_collision(dem.GLASS, 0.5e-3, 0.5e-3, 1.0)
    assert col.duration * 1.0 / col.max_overlap == pytest.approx(2.0 * integral, rel=1e-9)


def test_restitution_limits_and_inverse():
    assert dem.restitution_from_damping(0.0) == pytest.approx(1.0, abs=1e-8)   # ODE tolerance 1e-11
    es = [dem.restitution_from_damping(z) for z in (0.05, 0.2, 0.98, 3.0)]
    assert all(a > b for a, b in zip(es, es[1:]))
    for e in (0.9, 0.5, 0.1):
        assert dem.restitution_from_damping(dem.damping_from_restitution(e)) == pytest.approx(e, abs=1e-9)
    assert dem.Material(restitution=0.5).coefficient_of_restitution == pytest.approx(0.5, abs=1e-9)
    assert dem.GLASS.zeta == 0.98


def test_material_constants():
    m = dem.Material(E=70e9, nu=0.3)
    assert m.E_tilde == pytest.approx(70e9 / 0.91)
    # K_T / K_N of (4.4) equals Mindlin's 8 G* a / (2 E* a) with G* = G / (2 (2 - nu)), E* = E~ / 2
    g_star = 70e9 / (2 * 1.3) / (2 * (2 - 0.3))
    assert m.kt_over_kn == pytest.approx(8 * g_star / (2 * m.E_tilde / 2))
    # kappa (4.7): 10 kPa <-> 39000 and 31.6 MPa <-> 181 for glass (sec. 4.3 / SPEC B1)
    assert m.stiffness_level(1e4) == pytest.approx(39000, rel=0.02)
    assert m.stiffness_level(31.62e6) == pytest.approx(181, rel=0.02)


@pytest.mark.parametrize("kwargs, match", [
    (dict(E=-1.0), "E"), (dict(nu=0.6), "nu"), (dict(mu=float("nan")), "mu"), (dict(density=0.0), "density"),
    (dict(restitution=0.5, damping_ratio=0.1), "not both"), (dict(restitution=1.5), "restitution"),
])
def test_material_rejects_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        dem.Material(**kwargs)


def test_sample_diameters_follow_pdf_4_1(rng):
    from scipy.stats import kstest
    d1, d2 = 1e-3, 1.2e-3
    d = dem.sample_diameters(20000, d1, 1.2, rng)
    assert d.min() >= d1 and d.max() <= d2
    cdf = lambda x: np.clip((1 / d1**2 - 1 / np.asarray(x) ** 2) / (1 / d1**2 - 1 / d2**2), 0, 1)  # noqa: E731
    assert kstest(d, cdf).pvalue > 1e-3
    # uniform by volume: the volume fraction below the middle diameter is its share of [d1, d2]
    vol = d**3
    assert np.sum(vol[d < 1.1e-3]) / np.sum(vol) == pytest.approx(0.5, abs=0.02)
