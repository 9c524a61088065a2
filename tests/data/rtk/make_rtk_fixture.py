"""Generate the RTK fixture of tests/io/test_rtk.py (needs itk-rtk; run from anywhere).

    python tests/data/rtk/make_rtk_fixture.py

Writes, next to this script:

* ``cone_tilted.xml``, ``cone_aligned.xml``, ``parallel_tilted.xml``, ``parallel_aligned.xml``:
  geometries of 6 projections made with RTK's ``ThreeDCircularProjectionGeometry.AddProjection``
  and written by RTK's own ``ThreeDCircularProjectionGeometryXMLFileWriter``.  The tilted ones
  have distinct per-projection SID/SDD, source offsets, projection offsets, out-of-plane and
  in-plane angles of several degrees (the parallel one has SDD = 0, which RTK's writer leaves
  out); the aligned ones have the same gantry angles and nothing else.
* ``rtk_fixture.npz``: the phantom volume (32^3 float32, its voxel size and origin), the
  detector (rows, cols, spacing, a non-centred ITK origin), and for each geometry RTK's own
  vectors (``GetSourcePosition``, ``GetProjectionCoordinatesToFixedSystemMatrix``,
  ``GetRotationMatrices``, ``GetMatrices``) and RTK's ``JosephForwardProjectionImageFilter``
  projection of the phantom (float32, ITK order = numpy (n, rows, cols)).

Choices that keep the comparison with grainlab's Joseph projector a test of the geometry:

* the phantom stays > 2 voxels inside the volume: RTK's Joseph clips rays to the box of the
  first/last voxel *centres*, grainlab's to the voxel faces;
* isotropic voxels: RTK picks the ray's major axis in voxel-index units, grainlab in physical
  ones; the two agree when the voxels are cubes;
* every ray is > 5 degrees from a diagonal of the voxel axes (the second-largest component of
  its direction < 0.85 of the largest): within ~3 degrees grainlab blends the sweeps along the
  competing axes (continuity in the ray direction, see cpp/include/grainlab/tomo/ray_walk.hpp)
  where RTK's classic Joseph switches axes.  Parameters are redrawn until that holds.
"""
from __future__ import annotations

import importlib.metadata
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
N_PROJ = 6
ROWS, COLS = 36, 40
SPACING = (2.0, 1.8)                      # (su, sv)
ORIGIN = (-(COLS - 1) / 2 * SPACING[0] + 3.3, -(ROWS - 1) / 2 * SPACING[1] - 2.1)  # (u0, v0), not centred
N_VOX = 32
VOXEL = 0.9
VOL_ORIGIN = tuple(-(N_VOX - 1) / 2 * VOXEL + d for d in (1.1, -0.6, 0.4))
GANTRY = np.array([8.0, 77.0, 103.0, 196.0, 253.0, 347.0])  # mod 90 within +-17 deg: far from diagonals
MAX_RATIO = 0.85


def phantom() -> np.ndarray:
    """Ellipsoids and a Gaussian blob, [z, y, x] float32, zero within 2 voxels of the border."""
    i = np.arange(N_VOX) * VOXEL
    z, y, x = np.meshgrid(i + VOL_ORIGIN[2], i + VOL_ORIGIN[1], i + VOL_ORIGIN[0], indexing="ij")
    c = np.array(VOL_ORIGIN) + (N_VOX - 1) / 2 * VOXEL  # centre of the volume (x, y, z)
    x, y, z = x - c[0], y - c[1], z - c[2]
    vol = np.zeros(x.shape)
    for (cx, cy, cz), (a, b, cc), val in [((0.8, -0.9, 0.4), (9.5, 7.0, 8.0), 1.0),
                                          ((3.5, 2.5, -2.0), (2.8, 3.6, 2.2), 2.0),
                                          ((-4.5, -3.6, 2.7), (2.2, 2.3, 3.6), -0.5)]:
        vol += val * ((((x - cx) / a) ** 2 + ((y - cy) / b) ** 2 + ((z - cz) / cc) ** 2) <= 1.0)
    vol += 0.7 * np.exp(-((x + 1.0) ** 2 + (y - 4.0) ** 2 + (z + 3.0) ** 2) / (2 * 1.5 ** 2))
    vol[np.abs(vol) < 1e-6] = 0.0
    inner = np.zeros(vol.shape, bool)
    inner[3:-3, 3:-3, 3:-3] = True
    assert not np.any(vol[~inner]), "phantom touches the border"
    return vol.astype(np.float32)


def parameters(kind: str, rng) -> list:
    """(sid, sdd, gantry, px, py, outofplane, inplane, sx, sy) per projection."""
    out = []
    signs = np.array([1, -1, 1, -1, -1, 1])
    for k in range(N_PROJ):
        gantry = GANTRY[k] + rng.uniform(-2, 2)
        if kind == "cone_aligned":
            out.append((100.0, 200.0, gantry, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        elif kind == "parallel_aligned":
            out.append((200.0, 0.0, gantry, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        else:
            sid = rng.uniform(90, 110) if kind == "cone_tilted" else rng.uniform(150, 250)
            sdd = rng.uniform(180, 220) if kind == "cone_tilted" else 0.0
            out.append((sid, sdd, gantry, rng.uniform(-5, 5), rng.uniform(-5, 5),
                        signs[k] * rng.uniform(3, 8), -signs[k] * rng.uniform(3, 10),
                        rng.uniform(-3, 3), rng.uniform(-3, 3)))
    return out


def main() -> None:
    import itk
    from itk import RTK as rtk

    rng = np.random.default_rng(20260613)
    vol = phantom()
    image_type = itk.Image[itk.F, 3]
    vol_img = itk.image_from_array(vol)
    vol_img.SetSpacing([VOXEL] * 3)
    vol_img.SetOrigin([float(o) for o in VOL_ORIGIN])
    jj, ii = np.meshgrid(np.arange(COLS), np.arange(ROWS))
    uv1 = np.stack([ORIGIN[0] + jj * SPACING[0], ORIGIN[1] + ii * SPACING[1], 0 * jj, 1 + 0 * jj], -1).astype(float)
    out = dict(volume=vol, voxel_size=np.float64(VOXEL), volume_origin=np.array(VOL_ORIGIN),
               detector_shape=np.array([ROWS, COLS]), pixel_size=np.array(SPACING), detector_origin=np.array(ORIGIN),
               rtk_version=np.array(importlib.metadata.version("itk-rtk")))
    for kind in ("cone_tilted", "cone_aligned", "parallel_tilted", "parallel_aligned"):
        for attempt in range(100):
            geo = rtk.ThreeDCircularProjectionGeometry.New()
            for par in parameters(kind, rng):
                geo.AddProjection(*[float(v) for v in par])
            n = len(geo.GetGantryAngles())
            pcfs = np.array([itk.array_from_matrix(geo.GetProjectionCoordinatesToFixedSystemMatrix(k))
                             for k in range(n)])
            rot = np.array([itk.array_from_matrix(geo.GetRotationMatrix(k))[:3, :3] for k in range(n)])
            source = np.array([[geo.GetSourcePosition(k)[i] for i in range(3)] for k in range(n)])
            pix = np.einsum("aij,rcj->arci", pcfs, uv1)[..., :3]
            if kind.startswith("cone"):
                d = pix - source[:, None, None, :]
            else:
                d = np.broadcast_to(-rot[:, None, None, 2, :], pix.shape)
            a = np.sort(np.abs(d), axis=-1)
            if np.max(a[..., 1] / a[..., 2]) < MAX_RATIO:
                break
        else:
            raise RuntimeError(f"{kind}: no parameters keep the rays away from the diagonals")
        path = os.path.join(HERE, f"{kind}.xml")
        w = rtk.ThreeDCircularProjectionGeometryXMLFileWriter.New()
        w.SetFilename(path)
        w.SetObject(geo)
        w.WriteFile()
        matrices = np.array([itk.array_from_matrix(geo.GetMatrix(k)) for k in range(n)])
        proj = itk.image_from_array(np.zeros((n, ROWS, COLS), np.float32))
        proj.SetSpacing([SPACING[0], SPACING[1], 1.0])
        proj.SetOrigin([ORIGIN[0], ORIGIN[1], 0.0])
        f = rtk.JosephForwardProjectionImageFilter[image_type, image_type].New()
        f.SetInput(0, proj)
        f.SetInput(1, vol_img)
        f.SetGeometry(geo)
        f.Update()
        projections = np.array(itk.array_from_image(f.GetOutput()), dtype=np.float32)
        assert projections.shape == (n, ROWS, COLS)
        out.update({f"{kind}/source": source, f"{kind}/pcfs": pcfs, f"{kind}/rotation": rot,
                    f"{kind}/matrices": matrices, f"{kind}/projections": projections,
                    f"{kind}/max_ratio": np.float64(np.max(a[..., 1] / a[..., 2]))})
        print(f"{kind}: attempt {attempt}, max ratio {np.max(a[..., 1] / a[..., 2]):.3f}, "
              f"projection max {projections.max():.3f}, nonzero {np.mean(projections != 0):.2f}")
    np.savez_compressed(os.path.join(HERE, "rtk_fixture.npz"), **out)


if __name__ == "__main__":
    main()
