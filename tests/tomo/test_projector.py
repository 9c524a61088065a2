"""Forward projector and adjoint against independent truths.

Reference values come from closed forms (box chords, point positions), from the other
traversal algorithms (Jacobs / Siddon / naive are independent implementations of (2.17)),
and from the dot-product identity of an exact adjoint.
"""
import numpy as np
import pytest

import grainlab
from grainlab.tomo import (ConeBeam3D, Fan2D, GeometryWarning, Parallel2D, Parallel3D, VectorGeometry, Volume,
                           backproject, naive_chord, project, stage_rotation)
from grainlab.tomo.phantoms import box_projection
from tests.conftest import eps

F64 = np.finfo(np.float64).eps


def random_vector_geometry(rng, ndim, n_angles=5, det=(7, 9), cone=False, radius=40.0):
    """Rays in random directions through a region of radius ~10 around O."""
    dirs = rng.normal(size=(n_angles, ndim))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    # Two detector axes orthogonal to the beam, with a random pitch near 1.5.
    if ndim == 3:
        u = np.cross(dirs, rng.normal(size=(n_angles, 3)))
        u /= np.linalg.norm(u, axis=1)[:, None]
        v = np.cross(dirs, u)
        u, v = 1.5 * u, 1.3 * v
        shape = det
    else:
        u = 1.5 * np.stack([-dirs[:, 1], dirs[:, 0]], axis=1)
        v = None
        shape = (det[1],)
    shift = rng.uniform(-2, 2, size=(n_angles, ndim))
    if cone:
        return VectorGeometry(det_center=radius * dirs + shift, det_u=u, det_v=v, detector_shape=shape,
                              source=-radius * dirs)
    return VectorGeometry(det_center=shift, det_u=u, det_v=v, detector_shape=shape, ray_direction=dirs)


def random_volume(rng, ndim, dtype=np.float64, shape=None, voxel=None):
    shape = shape or ((9, 11, 8) if ndim == 3 else (13, 10))
    voxel = voxel if voxel is not None else (rng.uniform(0.8, 1.6, size=ndim))
    data = rng.uniform(0.0, 1.0, size=shape).astype(dtype)
    return Volume(data, voxel, origin=rng.uniform(-8, -4, size=ndim))


# ---- closed forms -----------------------------------------------------------------------

# The naive chord (2.19) exists in 2D only.
NDIM_METHODS = [(2, "jacobs"), (2, "siddon"), (2, "naive"), (3, "jacobs"), (3, "siddon")]


@pytest.mark.parametrize("ndim,method", NDIM_METHODS)
@pytest.mark.parametrize("cone", [False, True])
def test_homogeneous_box_equals_exact_chord(rng, ndim, cone, method, dtype):
    voxel = 0.7 if method == "naive" else rng.uniform(0.6, 1.2, size=ndim)
    vol = random_volume(rng, ndim, dtype, voxel=voxel)
    vol.data[...] = 1.0
    geo = random_vector_geometry(rng, ndim, cone=cone)
    p = project(vol, geo, method=method)
    exact = box_projection(geo, vol.lower, vol.upper)
    # Exact up to round-off: the chord is a difference of two crossing parameters t computed
    # in double, each off by a few ulps of |t| <= ~60 (source distance + box), and the result is
    # rounded to dtype.
    tol = 4 * eps(dtype) * exact.max() + 16 * F64 * 60.0
    np.testing.assert_allclose(p, exact, rtol=0, atol=tol)
    assert p.dtype == dtype


def test_point_lands_on_predicted_pixel_parallel_and_cone():
    """Axis and frame conventions: a single voxel appears where (2.8) and the pixel rule say."""
    shape = (21, 17, 19)  # [z, y, x]
    h = 1.0
    idx = (14, 4, 12)     # [z, y, x] index of the bright voxel
    data = np.zeros(shape)
    data[idx] = 1.0
    vol = Volume(data, h)
    x = vol.origin + np.array(idx[::-1]) * h  # its centre (x, y, z)
    angles = np.array([0.0, 30.0, 90.0, 200.0])
    lab = np.einsum("aij,j->ai", stage_rotation(angles), x)   # R_theta X
    pix = 0.1  # fine sampling of the voxel's shadow, so that its sampled centroid is its centre's image
    geoms = {
        "parallel": (Parallel3D(pix, (310, 410), angles), lab[:, 0] / pix, lab[:, 1] / pix),
    }
    sod, sdd = 60.0, 90.0
    mag = sdd / (sod + lab[:, 2])
    geoms["cone"] = (ConeBeam3D(sod, sdd, pix, (610, 810), angles), lab[:, 0] * mag / pix, lab[:, 1] * mag / pix)
    for name, (geo, px, py) in geoms.items():
        p = project(vol, geo)
        rows, cols = geo.detector_shape
        for a in range(len(angles)):
            img = p[a]
            w = img.sum()
            assert w > 0, name
            col = (img.sum(axis=0) * np.arange(cols)).sum() / w - (cols - 1) / 2
            row = (img.sum(axis=1) * np.arange(rows)).sum() / w - (rows - 1) / 2
            # The shadow of a voxel is centred on the image of its centre up to sampling at
            # 0.1 voxel and (cone) a perspective skew of order h / sod: both below 0.5 pixel.
            assert abs(col - px[a]) < 0.5, (name, a, col, px[a])
            assert abs(row - py[a]) < 0.5, (name, a, row, py[a])


def test_2d_equals_one_slice_3d(rng):
    """The 2D projector is the 3D one restricted to the Oxz plane: data [z, x] <-> [z, 1, x]."""
    img = rng.uniform(size=(12, 15))
    angles = rng.uniform(0, 360, size=6)
    p2 = project(Volume(img, 0.9), Parallel2D(0.8, 25, angles))
    p3 = project(Volume(img[:, None, :], 0.9), Parallel3D(0.8, (1, 25), angles))
    np.testing.assert_allclose(p2, p3[:, 0, :], rtol=0, atol=64 * F64 * p2.max())
    f2 = project(Volume(img, 0.9), Fan2D(50, 80, 1.1, 25, angles))
    f3 = project(Volume(img[:, None, :], 0.9), ConeBeam3D(50, 80, 1.1, (1, 25), angles))
    np.testing.assert_allclose(f2, f3[:, 0, :], rtol=0, atol=64 * F64 * f2.max())


# ---- algorithms against each other -------------------------------------------------------

@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("cone", [False, True])
def test_jacobs_siddon_naive_agree_on_random_rays(rng, ndim, cone):
    vol = random_volume(rng, ndim, voxel=1.3 if ndim == 2 else None)
    geo = random_vector_geometry(rng, ndim, n_angles=12, cone=cone)
    pj = project(vol, geo, "jacobs")
    ps = project(vol, geo, "siddon")
    # Each path sums ~20 segments whose crossing parameters differ by a few ulps.
    tol = 100 * F64 * max(1.0, pj.max())
    np.testing.assert_allclose(ps, pj, rtol=0, atol=tol)
    if ndim == 2:
        np.testing.assert_allclose(project(vol, geo, "naive"), pj, rtol=0, atol=tol)
    assert np.count_nonzero(pj) > pj.size // 4  # the rays do cross the volume


def test_float32_matches_float64(rng):
    vol64 = random_volume(rng, 3, np.float64)
    vol32 = Volume(vol64.data.astype(np.float32), vol64.voxel_size, vol64.origin)
    geo = random_vector_geometry(rng, 3, cone=True)
    p64 = project(vol64, geo)
    p32 = project(vol32, geo)
    assert p32.dtype == np.float32
    # float32 data rounding (eps32/2 per voxel, all mu >= 0) plus output rounding (eps32/2).
    ref = project(Volume(np.abs(vol64.data), vol64.voxel_size, vol64.origin), geo)
    assert np.all(np.abs(p32 - p64) <= eps(np.float32) * ref + 1e-30)


# ---- adjoint ----------------------------------------------------------------------------

@pytest.mark.parametrize("ndim,method", NDIM_METHODS + [(2, "joseph"), (3, "joseph")])
@pytest.mark.parametrize("cone", [False, True])
def test_adjoint_dot_product(rng, ndim, cone, method):
    vol = random_volume(rng, ndim, voxel=1.1 if method == "naive" else None)
    geo = random_vector_geometry(rng, ndim, n_angles=8, cone=cone)
    y = rng.normal(size=geo.projection_shape)
    ax = project(vol, geo, method)
    aty = backproject(y, geo, vol, method)
    lhs = np.vdot(ax, y)
    rhs = np.vdot(vol.data, aty.data)
    # Both sides are sums of the same products in different orders.
    scale = np.vdot(np.abs(ax), np.abs(y))
    assert abs(lhs - rhs) <= 1e3 * F64 * scale


def test_volume_is_taken_by_numpy_as_its_voxels(rng):
    """backproject returns a Volume (it lives on a grid), project an array; NumPy takes both
    the same way: np.asarray(volume) is its data (no copy), np.vdot works on it directly."""
    vol = random_volume(rng, 3)
    geo = random_vector_geometry(rng, 3, n_angles=3, cone=True)
    y = rng.normal(size=geo.projection_shape)
    aty = backproject(y, geo, vol)
    assert np.asarray(aty) is aty.data
    assert np.vdot(vol, aty) == np.vdot(vol.data, aty.data)
    assert np.asarray(aty, dtype=np.float32).dtype == np.float32
    assert np.array(aty, copy=True) is not aty.data


def test_backprojection_of_one_ray_is_its_chords(rng):
    """A^T e_k puts each crossed voxel's chord length in that voxel: sums to the chord."""
    vol = Volume(np.zeros((10, 12)), 1.0)
    geo = Parallel2D(1.0, 15, [23.0])
    y = np.zeros(geo.projection_shape)
    y[0, 7] = 1.0
    bp = backproject(y, geo, vol)
    ones = Volume(np.ones((10, 12)), 1.0)
    assert bp.data.sum() == pytest.approx(project(ones, geo)[0, 7], rel=1e-14)
    assert np.all(bp.data >= 0) and np.all(bp.data <= np.sqrt(2) + 1e-14)


# ---- threads ----------------------------------------------------------------------------

@pytest.mark.skipif(not grainlab.has_openmp(), reason="built without OpenMP")
@pytest.mark.parametrize("method", ["jacobs", "siddon", "joseph"])
def test_thread_count_independence(rng, threads, method):
    vol = random_volume(rng, 3, np.float32, shape=(20, 24, 22))
    geo = random_vector_geometry(rng, 3, n_angles=10, det=(17, 19), cone=True)
    y = rng.normal(size=geo.projection_shape).astype(np.float32)
    results = []
    for n in (1, 2, 3):
        grainlab.set_num_threads(n)
        results.append((project(vol, geo, method), project(vol, geo, method, subrays=2),
                        backproject(y, geo, vol, method).data))
    for fwd, fwd_ib, adj in results[1:]:
        assert np.array_equal(fwd, results[0][0])      # each pixel owned by one thread
        assert np.array_equal(fwd_ib, results[0][1])
        # per-thread buffers summed in fixed order: equal up to float32 output rounding
        np.testing.assert_allclose(adj, results[0][2], rtol=4 * eps(np.float32), atol=1e-6)


# ---- integrated beam --------------------------------------------------------------------

def test_subrays_one_is_lumped_and_slab_is_exact(rng):
    vol = random_volume(rng, 3)
    geo = random_vector_geometry(rng, 3, cone=True)
    np.testing.assert_array_equal(project(vol, geo, subrays=1), project(vol, geo))
    # A slab much wider than the detector, normal to the beam: every sub-ray sees the same
    # thickness, so the mean intensity returns the slab's line integral.
    slab = Volume(np.full((4, 200, 200), 0.3), 1.0)
    geo = Parallel3D(1.0, (5, 5), [0.0])
    np.testing.assert_allclose(project(slab, geo, subrays=4), 0.3 * 4, rtol=1e-13)


def test_integrated_beam_is_mean_intensity(rng):
    """subrays=n equals -log of the mean of exp(-P) over the n sub-pixel projections (3.27)."""
    img = rng.uniform(0, 0.3, size=(16, 16))
    vol = Volume(img, 1.0)
    n = 3
    angles = [10.0, 75.0]
    geo = Parallel2D(1.0, 20, angles)
    got = project(vol, geo, subrays=n)
    subs = np.stack([project(vol, Parallel2D(1.0, 20, angles, offset=((k + 0.5) / n - 0.5))) for k in range(n)])
    np.testing.assert_allclose(got, -np.log(np.exp(-subs).mean(axis=0)), rtol=1e-12, atol=1e-13)


def test_mean_beam_is_mean_of_subpixel_projections(rng):
    """beam="mean" equals the plain mean of the n sub-pixel line integrals (SART's linear form)."""
    vol = Volume(rng.uniform(0, 0.3, size=(16, 16)), 1.0)
    n, angles = 3, [10.0, 75.0]
    got = project(vol, Parallel2D(1.0, 20, angles), subrays=n, beam="mean")
    subs = np.stack([project(vol, Parallel2D(1.0, 20, angles, offset=((k + 0.5) / n - 0.5))) for k in range(n)])
    # the same terms summed in the same order, then one division: float64 round-off
    np.testing.assert_allclose(got, subs.mean(axis=0), rtol=1e-14, atol=1e-15)
    with pytest.raises(ValueError, match="beam"):
        project(vol, Parallel2D(1.0, 20, angles), subrays=n, beam="log")


@pytest.mark.parametrize("ndim,method", [(2, "jacobs"), (3, "jacobs"), (3, "joseph")])
@pytest.mark.parametrize("cone", [False, True])
def test_mean_beam_adjoint_dot_product(rng, ndim, cone, method):
    """backproject(..., subrays=n) is the exact adjoint of project(..., subrays=n, beam="mean")."""
    vol = random_volume(rng, ndim)
    geo = random_vector_geometry(rng, ndim, n_angles=6, cone=cone)
    y = rng.normal(size=geo.projection_shape)
    ax = project(vol, geo, method, subrays=2, beam="mean")
    aty = backproject(y, geo, vol, method, subrays=2)
    scale = np.vdot(np.abs(ax), np.abs(y))
    # the same products summed in different orders: float64 round-off
    assert abs(np.vdot(ax, y) - np.vdot(vol.data, aty.data)) <= 1e3 * F64 * scale


# ---- bad input --------------------------------------------------------------------------

def test_bad_volumes():
    with pytest.raises(ValueError, match="NaN or inf"):
        Volume(np.array([[1.0, np.nan], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="NaN or inf"):
        Volume(np.full((2, 2, 2), np.inf))
    with pytest.raises(TypeError, match="float32 or float64"):
        Volume(np.ones((3, 3), dtype=np.int32))
    with pytest.raises(ValueError, match="dimensions"):
        Volume(np.ones(5))
    with pytest.raises(ValueError, match="empty"):
        Volume(np.ones((0, 4)))
    with pytest.raises(ValueError, match="voxel_size"):
        Volume(np.ones((3, 3)), voxel_size=0.0)
    with pytest.raises(ValueError, match="voxel_size"):
        Volume(np.ones((3, 3)), voxel_size=(1.0, 1.0, 1.0))


def test_bad_geometries_and_arguments():
    vol = Volume(np.ones((8, 8, 8)), 1.0)
    with pytest.raises(ValueError, match="zero-size detector"):
        Parallel3D(1.0, (0, 10), [0.0])
    with pytest.raises(ValueError, match="zero-size detector"):
        Parallel2D(1.0, 0, [0.0])
    with pytest.raises(ValueError, match="angles"):
        Parallel2D(1.0, 4, [])
    with pytest.raises(ValueError, match="angles"):
        Parallel2D(1.0, 4, [np.nan])
    with pytest.raises(ValueError, match="source inside|source lies inside"):
        project(vol, VectorGeometry(det_center=[[0, 0, 50.0]], det_u=[[1, 0, 0]], det_v=[[0, 1, 0]],
                                    detector_shape=(4, 4), source=[[0, 0, 1.0]]))
    with pytest.raises(ValueError, match="detector cuts"):
        project(vol, VectorGeometry(det_center=[[0, 0, 1.0]], det_u=[[1, 0, 0]], det_v=[[0, 1, 0]],
                                    detector_shape=(4, 4), source=[[0, 0, -50.0]]))
    with pytest.raises(ValueError, match="singular geometry"):
        VectorGeometry(det_center=[[0, 0, 0.0]], det_u=[[1, 0, 0]], det_v=[[2, 0, 0]],
                       detector_shape=(4, 4), ray_direction=[[0, 0, 1.0]])
    with pytest.raises(ValueError, match="singular geometry"):
        VectorGeometry(det_center=[[0, 0, 0.0]], det_u=[[1, 0, 0]], det_v=[[0, 1, 0]],
                       detector_shape=(4, 4), ray_direction=[[1, 0, 0.0]])
    with pytest.raises(ValueError, match="source_detector must exceed"):
        ConeBeam3D(100, 50, 1.0, (4, 4), [0.0])
    with pytest.raises(ValueError, match="2D only"):
        project(vol, Parallel3D(1.0, (4, 4), [0.0]), method="naive")
    with pytest.raises(ValueError, match="method must be"):
        project(vol, Parallel3D(1.0, (4, 4), [0.0]), method="trilinear")
    with pytest.raises(ValueError, match="subrays"):
        project(vol, Parallel3D(1.0, (4, 4), [0.0]), subrays=0)
    with pytest.raises(ValueError, match="cannot project"):
        project(vol, Parallel2D(1.0, 4, [0.0]))
    with pytest.raises(TypeError, match="Volume"):
        project(np.ones((4, 4)), Parallel2D(1.0, 4, [0.0]))
    with pytest.raises(ValueError, match="does not match"):
        backproject(np.ones((2, 4, 4)), Parallel3D(1.0, (4, 4), [0.0]), vol)
    with pytest.raises(ValueError, match="NaN"):
        backproject(np.full((1, 4, 4), np.nan), Parallel3D(1.0, (4, 4), [0.0]), vol)
    with pytest.raises(ValueError, match="distance"):
        naive_chord(-1.0, 0.3)


def test_rays_missing_the_volume_warn():
    vol = Volume(np.ones((8, 8)), 1.0)
    with pytest.warns(GeometryWarning, match="no ray"):
        p = project(vol, Parallel2D(1.0, 4, [0.0], offset=100.0))
    assert np.all(p == 0)


# ---- the naive chord (2.19) and its gradient --------------------------------------------

@pytest.mark.filterwarnings("ignore::grainlab.tomo.GeometryWarning")  # lines beyond r_M miss the voxel
def test_chord_matches_exact_line_square_intersection(rng):
    """C(r, alpha) against the chord of the line through a single voxel traced by Jacobs."""
    l = 1.3
    alpha = rng.uniform(-np.pi, np.pi, size=200)
    r = rng.uniform(0, 0.75 * l, size=200)
    c, _, _ = naive_chord(r, alpha, l)
    one = Volume(np.ones((1, 1)), l, origin=(0.0, 0.0))
    for k in range(200):
        d = np.array([np.cos(alpha[k]), np.sin(alpha[k])])          # direction (x, z)
        n = np.array([-d[1], d[0]])
        geo = VectorGeometry(det_center=[r[k] * n], det_u=[[1e-3 * n[0], 1e-3 * n[1]]], detector_shape=(1,),
                             ray_direction=[d])
        exact = project(one, geo, "jacobs")[0, 0]
        assert c[k] == pytest.approx(exact, abs=64 * F64)


def test_chord_gradient_matches_finite_differences(rng):
    l = 1.0
    # stay away from the kinks r = r_m, r_M and alpha = k pi/4 where C is not differentiable
    alpha = rng.uniform(0.05, np.pi / 4 - 0.05, size=100) + rng.integers(0, 8, size=100) * np.pi / 4
    r = rng.uniform(0, 0.7, size=100)
    c, dr, da = naive_chord(r, alpha, l)
    h = 1e-6
    cp, _, _ = naive_chord(r + h, alpha, l)
    cm, _, _ = naive_chord(np.maximum(r - h, 0), alpha, l)
    ap, _, _ = naive_chord(r, alpha + h, l)
    am, _, _ = naive_chord(r, alpha - h, l)
    smooth = (np.abs(cp - 2 * c + cm) < 1e-9) & (np.abs(ap - 2 * c + am) < 1e-9) & (r > h)
    assert smooth.sum() > 60
    # central differences: O(h^2) truncation + O(eps/h) round-off ~ 1e-10
    np.testing.assert_allclose(dr[smooth], ((cp - cm) / (2 * h))[smooth], atol=1e-8)
    np.testing.assert_allclose(da[smooth], ((ap - am) / (2 * h))[smooth], atol=1e-8)
    assert np.any(dr[smooth] != 0) and np.any(da[smooth] != 0)


@pytest.mark.parametrize("method", ["jacobs", "siddon", "naive"])
def test_face_aligned_rays_follow_one_convention(method):
    """At 0/90/180/270 degrees the rays of an even grid seen by an odd detector run exactly along
    voxel faces.  Each such line belongs to the voxel above it (half-open voxels and box), so a
    uniform image is conserved: every line of the 60 x 60 grid counts once."""
    vol = Volume(np.ones((60, 60)), 1.0)
    geo = Parallel2D(1.0, 85, [0.0, 90.0, 180.0, 270.0])   # pixel centres on voxel faces
    p = project(vol, geo, method)
    np.testing.assert_allclose(p.sum(axis=1), 3600.0, rtol=1e-14)
    np.testing.assert_allclose(p, project(vol, geo, "jacobs"), rtol=0, atol=1e-12)
    assert set(np.unique(p)) == {0.0, 60.0}


# ---- Joseph's interpolating model ---------------------------------------------------------

def _parallel_rays_through(points, direction, ndim):
    """One parallel-beam angle whose pixel centres are ``points`` (a 1 x n detector row)."""
    n = len(points)
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    if ndim == 3:
        # pixel (0, j) at det_center + (j - (n - 1)/2) u: points must be evenly spaced
        u = points[1] - points[0]
        centre = points[0] + 0.5 * (n - 1) * u
        v = np.cross(d, u)
        v /= np.linalg.norm(v)
        return VectorGeometry(det_center=centre[None], det_u=u[None], det_v=v[None], detector_shape=(1, n),
                              ray_direction=d[None])
    u = points[1] - points[0]
    centre = points[0] + 0.5 * (n - 1) * u
    return VectorGeometry(det_center=centre[None], det_u=u[None], detector_shape=(n,), ray_direction=d[None])


@pytest.mark.parametrize("ndim", [2, 3])
def test_joseph_is_exact_for_linear_attenuation(rng, ndim):
    """mu = a + b . x sampled at the voxel centres.  In-plane (bi)linear interpolation reproduces
    a linear field exactly, and one sample per slab of length L = h_m / |d_m| is the midpoint
    rule, exact for the linear variation along the ray; so on rays whose in-plane coordinates
    stay between the first and last voxel centres, Joseph's sum is the exact integral of mu over
    the grid's slab along the major axis m, to round-off."""
    shape = (14, 12, 16) if ndim == 3 else (14, 16)
    voxel = rng.uniform(0.7, 1.3, size=ndim)
    vol = Volume(np.zeros(shape), voxel, origin=rng.uniform(-8, -6, size=ndim))
    a, b = 2.0, rng.uniform(-0.1, 0.1, size=ndim)
    n_xyz = shape[::-1]
    centres = np.stack(np.meshgrid(*[vol.origin[c] + np.arange(n_xyz[c]) * voxel[c] for c in range(ndim)],
                                   indexing="ij"), axis=-1)   # axes (x, [y,] z), points (x, [y,] z)
    vol.data[...] = (a + centres @ b).transpose()             # data is [z, [y,] x]
    m = ndim - 1                                           # the major axis: z
    d = np.zeros(ndim)
    d[m] = 1.0
    d[:m] = rng.uniform(-0.15, 0.15, size=m)
    d /= np.linalg.norm(d)
    # ray points on the mid-plane of z, far enough from the side faces to stay inside the centres
    mid = 0.5 * (vol.lower + vol.upper)
    n_rays = 5
    pts = np.repeat(mid[None], n_rays, axis=0)
    pts[:, 0] += np.linspace(-2.0, 2.0, n_rays) * voxel[0]
    geo = _parallel_rays_through(pts, d, ndim)
    p = project(vol, geo, "joseph").ravel()
    # exact: integral of a + b . (o + t d) over t in [t_lo, t_hi] where x_m spans [lower_m, upper_m]
    t_lo = (vol.lower[m] - pts[:, m]) / d[m]
    t_hi = (vol.upper[m] - pts[:, m]) / d[m]
    exact = (a + pts @ b) * (t_hi - t_lo) + (b @ d) * (t_hi ** 2 - t_lo ** 2) / 2
    # the in-plane coordinates stay > 1 voxel inside the first/last centres (slopes <= 0.15 over
    # <= 8 voxels of half-depth): every sample interpolates interior voxels
    np.testing.assert_allclose(p, exact, rtol=1e3 * F64)


def test_joseph_projection_of_a_grain_varies_linearly_with_a_shift_between_centres():
    """Rays perpendicular to e_y at the heights of voxel centres: a shift s in [0, 1] voxel along
    y moves every sample linearly between two centres, so Joseph's projection is (1 - s) P(0) +
    s P(1) exactly, P(1) being the grain re-indexed by one voxel (independent of the model's
    motion code).  The chord model's projection of the same shift is a staircase: unchanged
    until the voxel rows switch (the blind spot of sec. 3.3)."""
    from grainlab.ddpc import GrainSet
    rng = np.random.default_rng(5)
    att = rng.uniform(0.5, 1.0, size=(9, 8, 10))           # z, y, x
    lab = np.zeros_like(att, dtype=np.int32)
    lab[2:7, 2:6, 2:8] = 1
    att = np.where(lab > 0, att, 0.0)
    gs = GrainSet.from_labels(att, lab, voxel_size=1.0)
    shifted = GrainSet.from_labels(np.roll(att, 1, axis=1), np.roll(lab, 1, axis=1), voxel_size=1.0)
    geo = Parallel3D(1.0, (8, 14), [0.0, 37.0, 90.0])       # rows at y = -3.5 .. 3.5
    # put the rows on voxel-centre heights: the grain's centres are at y = j - 3.5 as well
    assert np.allclose(gs.centres[0][1] - shifted.centres[0][1], -1.0)
    q1 = np.zeros((1, 6))
    q_shift = shifted.centres[0] - gs.centres[0]
    q1[0, :3] = q_shift                                      # gs moved onto the shifted copy
    p0 = gs.project(geo, method="joseph")
    p1 = shifted.project(geo, q=np.zeros((1, 6)), method="joseph")
    np.testing.assert_allclose(gs.project(geo, q1, method="joseph"), p1, atol=1e-12)
    for s in (0.25, 0.5, 0.8):
        q = np.zeros((1, 6))
        q[0, 1] = s
        np.testing.assert_allclose(gs.project(geo, q, method="joseph"), (1 - s) * p0 + s * p1, atol=1e-12)
    # the chord model does not move at all for the first quarter of a voxel at 0 and 90 degrees
    q = np.zeros((1, 6))
    q[0, 1] = 0.25
    chord = gs.project(geo, q)
    np.testing.assert_array_equal(chord[[0, 2]], gs.project(geo)[[0, 2]])


def test_joseph_agrees_with_the_chord_model_on_a_smooth_phantom():
    """Both models converge to the line integrals of the underlying smooth function as the grid
    is refined: a Gaussian blob sampled on grids of 24 and 48 voxels, compared with its exact
    projection (a 2D Gaussian).  The chord model is O(h) off on a sampled field (it integrates a
    piecewise-constant image), Joseph's interpolant O(h^2); so Joseph is closer, and its error
    drops by about 4x per halving of h."""
    sigma_b = 2.0
    errs = {"jacobs": [], "joseph": []}
    geo = Parallel2D(0.25, 81, [0.0, 30.0, 71.0])
    t = (np.arange(81) - 40) * 0.25
    exact = np.sqrt(2 * np.pi) * sigma_b * np.exp(-t ** 2 / (2 * sigma_b ** 2))
    for n in (24, 48):
        h = 24.0 / n
        x = (np.arange(n) - (n - 1) / 2) * h
        xx, zz = np.meshgrid(x, x, indexing="xy")
        vol = Volume(np.exp(-(xx ** 2 + zz ** 2) / (2 * sigma_b ** 2)), h)
        for method in errs:
            errs[method].append(np.abs(project(vol, geo, method) - exact[None]).max())
    assert errs["joseph"][1] < errs["jacobs"][1]
    assert errs["joseph"][0] / errs["joseph"][1] > 3.0     # second order: ~4
