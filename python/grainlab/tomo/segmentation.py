"""Grain segmentation of a reconstructed volume (thesis sec. 2.8, Fig. 2.19).

The chain of the thesis, on scikit-image / SciPy where they do the step well:

1. :func:`perona_malik` -- anisotropic diffusion (Perona & Malik 1990), our explicit NumPy
   scheme (neither SciPy nor scikit-image has it): I <- I + dt sum_n g(|D_n I|) D_n I over the
   2d nearest neighbours, g(s) = exp(-(s / kappa)^2), dt <= 1 / (2 d) for stability;
2. :func:`threshold` -- Otsu's threshold (``skimage.filters.threshold_otsu``); with a
   container, three-class Otsu (``threshold_multiotsu``) keeps only the densest class (the
   grains), the middle one being the container wall;
3. Euclidean distance map of the binary image (``scipy.ndimage.distance_transform_edt``);
4. seeds: the maxima of the distance map whose dynamic is at least h, one seed per h-dome: the
   regional maxima of the geodesic reconstruction of (distance - h) under the distance
   (``skimage.morphology.reconstruction``, ``local_maxima``); :func:`choose_h` picks h so that
   every grain of a sub-region gets exactly one seed;
5. marker watershed of -distance inside the binary image (``skimage.segmentation.watershed``).

:func:`segment` runs the chain and returns a :class:`Segmentation`; :func:`quality` compares
labels with ground truth (over- / under-segmentation, per-grain Dice); :meth:`Segmentation.grains`
turns the labels into a :class:`~grainlab.ddpc.GrainSet` (gray levels kept inside each label).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from .._validation import float_array
from .volume import Volume

__all__ = ["perona_malik", "threshold", "distance_map", "seeds", "choose_h", "segment", "Segmentation",
           "SegmentationWarning", "quality", "SegmentationQuality"]


class SegmentationWarning(UserWarning):
    """The segmentation is usable but suspicious (labels on the border, one giant label...)."""


def _skimage():
    try:
        import skimage.filters
        import skimage.morphology
        import skimage.segmentation
    except ImportError as exc:  # pragma: no cover - a declared dependency
        raise ImportError("segmentation needs scikit-image (pip install scikit-image)") from exc
    return skimage


def perona_malik(image, kappa: float, iterations: int = 10, dt: float | None = None) -> np.ndarray:
    """Perona-Malik anisotropic diffusion with the exponential conductance.

    ``kappa`` is the edge threshold in gray-level units: differences much smaller than kappa
    diffuse (noise), much larger ones are kept (grain boundaries).  ``dt`` defaults to the
    stability limit 1 / (2 ndim) times 0.9; the boundary is reflecting (zero flux).
    With a very large kappa this is the explicit heat equation run for t = iterations dt.
    """
    u = float_array("image", image, ndim=(2, 3)).astype(np.float64)
    if not (np.isfinite(kappa) and kappa > 0):
        raise ValueError(f"kappa must be positive, got {kappa!r}")
    nd = u.ndim
    limit = 1.0 / (2 * nd)
    dt = 0.9 * limit if dt is None else float(dt)
    if not 0 < dt <= limit:
        raise ValueError(f"dt must lie in (0, {limit}] for a stable explicit scheme, got {dt}")
    u = u.copy()
    for _ in range(int(iterations)):
        update = np.zeros_like(u)
        for ax in range(nd):
            diff = np.diff(u, axis=ax)                       # flux across the faces along ax
            flux = np.exp(-(diff / kappa) ** 2) * diff
            lo = [slice(None)] * nd
            hi = [slice(None)] * nd
            lo[ax] = slice(0, -1)
            hi[ax] = slice(1, None)
            update[tuple(lo)] += flux
            update[tuple(hi)] -= flux
        u += dt * update
    return u


def threshold(image, container: bool = False) -> float:
    """Otsu's threshold between background and grains; with ``container`` the upper of the two
    three-class Otsu thresholds, which leaves the container wall (intermediate attenuation) out."""
    return _thresholds(image, container)[0]


def _thresholds(image, container: bool) -> tuple[float, float | None]:
    """(grain threshold, container threshold or None) from one Otsu / three-class Otsu."""
    sk = _skimage()
    img = float_array("image", image)
    if container:
        low, high = sk.filters.threshold_multiotsu(img, classes=3)
        return float(high), float(low)
    return float(sk.filters.threshold_otsu(img)), None


def distance_map(binary, voxel_size=1.0) -> np.ndarray:
    """Euclidean distance of each foreground voxel to the background, in voxels of ``voxel_size``
    units (anisotropic voxels allowed)."""
    b = np.asarray(binary, dtype=bool)
    h = np.atleast_1d(np.asarray(voxel_size, dtype=np.float64))
    sampling = np.repeat(h, b.ndim) if h.size == 1 else h[::-1]
    return ndimage.distance_transform_edt(b, sampling=sampling)


def seeds(distance, h: float) -> np.ndarray:
    """Seeds: one per maximum of the distance map whose dynamic is at least h, labelled 1..n
    (connectivity: full).

    The geodesic reconstruction by dilation of (distance - h) under the distance caps every
    dome of height >= h at its summit minus h; the regional maxima of that reconstruction are
    the plateaus on top of those caps, one per h-dome (Soille, *Morphological Image Analysis*,
    sec. 6.3.3).  Summits of one dome joined above (summit - h) share its plateau: a convex grain
    whose distance map has two equal peaks across a shallow saddle, common for a voxelised
    ellipsoid, gets one seed.  ``skimage.morphology.h_maxima`` marks every point within h of
    the dome's top instead, so each of those summits would keep a seed of its own for any h up
    to their height.  Only plateaus above 0 count: the background is not a dome.
    """
    sk = _skimage()
    d = np.asarray(distance, dtype=np.float64)
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"h must be a positive finite dynamic (voxels), got {h!r}")
    capped = sk.morphology.reconstruction(d - h, d, method="dilation")
    peaks = sk.morphology.local_maxima(capped, connectivity=d.ndim, allow_borders=True) & (capped > 0)
    lab, _ = ndimage.label(peaks, structure=np.ones((3,) * d.ndim))
    return lab


def choose_h(distance, region=None, n_grains: int | None = None, h_values=None):
    """Pick the dynamic h of :func:`seeds`.

    On the sub-region ``region`` (a tuple of slices; default the whole volume) the number of
    seeds is counted for every h in ``h_values`` (default 40 values spaced geometrically from
    0.25 to 10 voxels).  With ``n_grains`` (grains counted by eye in the region, as in the
    thesis) h is the middle of the range of h giving exactly that count; without it, the middle
    of the longest range of h over which the count does not change (the stable plateau).
    Ranges are measured on the grid of ``h_values``: the default geometric grid weighs them
    by log h, so a count that holds from 1 to 2 voxels is as stable as one from 4 to 8 (the
    dynamic of a grain's maximum scales with the grain).  Returns (h, h_values, counts).
    """
    d = np.asarray(distance, dtype=np.float64)
    sub = d if region is None else d[region]
    hs = np.asarray(h_values if h_values is not None else np.geomspace(0.25, 10.0, 40), dtype=np.float64)
    counts = np.array([seeds(sub, h).max() for h in hs])
    if n_grains is not None:
        ok = np.flatnonzero(counts == int(n_grains))
        if ok.size == 0:
            raise ValueError(f"no h in [{hs[0]}, {hs[-1]}] gives {n_grains} seeds on the region "
                             f"(counts: {dict(zip(hs.tolist(), counts.tolist()))})")
        runs = np.split(ok, np.flatnonzero(np.diff(ok) > 1) + 1)
    else:
        change = np.flatnonzero(np.diff(counts) != 0) + 1
        runs = [r for r in np.split(np.arange(hs.size), change) if counts[r[0]] > 0]
        if not runs:
            raise ValueError("no seed at any h: the distance map is empty")
    best = max(runs, key=len)
    return float(hs[best[len(best) // 2]]), hs, counts


@dataclass
class Segmentation:
    """Result of :func:`segment`: ``labels`` (0 background, 1..n grains), the ``filtered`` image,
    the ``binary`` grain mask, the ``distance`` map, the ``markers``, the ``container`` mask
    (or None), the threshold and h used, and the grid (voxel size, origin) of the volume."""

    labels: np.ndarray
    filtered: np.ndarray = field(repr=False)
    binary: np.ndarray = field(repr=False)
    distance: np.ndarray = field(repr=False)
    markers: np.ndarray = field(repr=False)
    container: np.ndarray | None = field(repr=False, default=None)
    threshold: float = 0.0
    h: float = 0.0
    voxel_size: np.ndarray | None = None
    origin: np.ndarray | None = None

    @property
    def n_grains(self) -> int:
        return int(self.labels.max())

    def grains(self, volume: Volume, with_container: bool = False, halo: int = 1):
        """The labelled grains of ``volume`` (its gray levels inside each label) as a GrainSet.

        ``halo`` grows every label by that many voxels into unlabelled, non-container voxels
        (``skimage.segmentation.expand_labels``): the partial-volume rim that the threshold cut
        off belongs to the grain and moves with it.  ``with_container`` adds one more body
        (label n + 1) holding every other voxel of the reconstruction -- container wall and
        residual background -- so that the model at q = 0 reprojects the whole reconstruction
        and D-DPC can measure the container's motion too.
        """
        from skimage.segmentation import expand_labels
        from ..ddpc import GrainSet
        if volume.shape != self.labels.shape:
            raise ValueError(f"volume {volume.shape} and labels {self.labels.shape} differ in shape")
        lab = self.labels.copy()
        if halo > 0:
            free = lab == 0
            if self.container is not None:
                free &= ~self.container
            lab = np.where(free, expand_labels(lab, distance=int(halo)), lab).astype(np.int32)
        if with_container:
            rest = (lab == 0) & (volume.data > 0)
            if not rest.any():
                raise ValueError("nothing of the reconstruction lies outside the grains: no container body")
            lab[rest] = self.n_grains + 1
        return GrainSet.from_labels(volume.data, lab, volume.voxel_size, volume.origin)


def segment(volume: Volume, kappa: float | None = None, diffusion_iterations: int = 10, container: bool = False,
            h: float | None = None, region=None, n_grains_in_region: int | None = None, min_grain_voxels: int = 27,
            thresh: float | None = None) -> Segmentation:
    """Segment the grains of a reconstructed ``volume`` (the chain of Fig. 2.19).

    kappa : Perona-Malik edge threshold (default: 3 x the median absolute deviation of the
        Laplacian-free noise estimate, i.e. a few noise sigmas); ``diffusion_iterations=0`` skips it.
    container : the sample sits in a container of intermediate attenuation to be removed.
    h : dynamic of the seeds in voxels (default: :func:`choose_h` on ``region`` with
        ``n_grains_in_region``, else on the whole volume's plateau).
    min_grain_voxels : binary components smaller than this are dropped (noise specks).
    thresh : override the Otsu threshold.
    """
    sk = _skimage()
    if not isinstance(volume, Volume):
        raise TypeError(f"volume must be a grainlab.tomo.Volume, got {type(volume).__name__}")
    img = float_array("volume", volume.data).astype(np.float64)
    if kappa is None:
        # noise from the finest-scale differences (robust: median absolute deviation)
        mad = np.median(np.abs(np.diff(img, axis=-1)))
        kappa = max(3.0 * 1.4826 * mad / np.sqrt(2.0), 1e-12 * max(1.0, float(np.abs(img).max())))
    filtered = perona_malik(img, kappa, diffusion_iterations) if diffusion_iterations > 0 else img
    t_otsu, t_low = _thresholds(filtered, container) if (thresh is None or container) else (None, None)
    t = t_otsu if thresh is None else float(thresh)
    binary = filtered > t
    binary = _drop_small(sk, binary, int(min_grain_voxels))
    if not binary.any():
        raise ValueError(f"no voxel above the threshold {t:.4g}: the segmentation yields no grain")
    cont = None
    if container:
        cont = (filtered > t_low) & ~ndimage.binary_dilation(binary, iterations=1)
        cont = _drop_small(sk, cont, int(min_grain_voxels))
    dist = distance_map(binary)                         # in voxels: h is in voxels
    if h is None:
        if region is None:
            # the seeds only live on the foreground: count them on its bounding box (h-maxima
            # are found by a reconstruction over the whole array, 40 times in choose_h)
            region = ndimage.find_objects(binary.astype(np.int8))[0]
        h, _, _ = choose_h(dist, region, n_grains_in_region)
    markers = seeds(dist, h)
    if markers.max() == 0:
        raise ValueError(f"no seed with dynamic h = {h}: the segmentation yields no grain; lower h")
    labels = sk.segmentation.watershed(-dist, markers, mask=binary).astype(np.int32)
    _check_labels(labels, binary)
    return Segmentation(labels, filtered, binary, dist, markers, cont, t, float(h),
                        np.asarray(volume.voxel_size), np.asarray(volume.origin))


def _drop_small(sk, mask: np.ndarray, min_voxels: int) -> np.ndarray:
    """Connected components of fewer than ``min_voxels`` voxels removed (scikit-image >= 0.26
    names the bound ``max_size``, the largest size removed; older versions ``min_size``)."""
    import inspect
    if "max_size" in inspect.signature(sk.morphology.remove_small_objects).parameters:
        return sk.morphology.remove_small_objects(mask, max_size=max(0, min_voxels - 1))
    return sk.morphology.remove_small_objects(mask, min_size=min_voxels)


def _check_labels(labels: np.ndarray, binary: np.ndarray) -> None:
    n = int(labels.max())
    if n == 0:
        raise ValueError("the segmentation yields no grain")
    sizes = np.bincount(labels.ravel())[1:]
    if n == 1 or sizes.max() > 0.5 * binary.sum() and n > 2:
        warnings.warn(f"one label holds {sizes.max() / binary.sum():.0%} of the grain voxels: probably several "
                      "grains merged (under-segmentation); lower h", SegmentationWarning, stacklevel=3)
    border = set()
    for ax in range(labels.ndim):
        for end in (0, -1):
            border.update(np.unique(np.take(labels, end, axis=ax)).tolist())
    border.discard(0)
    if border:
        warnings.warn(f"{len(border)} label(s) touch the volume border ({sorted(border)[:10]}...): those grains "
                      "may be cut; enlarge the reconstruction grid", SegmentationWarning, stacklevel=3)


@dataclass
class SegmentationQuality:
    """Segmentation against ground truth: ``dice`` per true grain (with its best-overlapping
    label), the labels ``matched`` to each true grain, true grains ``over`` -segmented (split over
    several labels) and labels ``under`` -segmenting (spanning several true grains), ``missed``
    true grains (no label), ``spurious`` labels (no true grain)."""

    n_true: int
    n_found: int
    dice: np.ndarray
    matched: np.ndarray
    over: list
    under: list
    missed: list
    spurious: list

    @property
    def ok(self) -> bool:
        return self.n_true == self.n_found and not (self.over or self.under or self.missed or self.spurious)


def quality(labels, truth, significant: float = 0.1) -> SegmentationQuality:
    """Compare ``labels`` with ground-truth labels ``truth`` (same shape, 0 = background).

    An overlap is *significant* when it covers more than ``significant`` of the smaller of the
    two regions; over-segmentation = a true grain with several significant labels,
    under-segmentation = a label with several significant true grains."""
    a = np.asarray(labels)
    b = np.asarray(truth)
    if a.shape != b.shape:
        raise ValueError(f"labels {a.shape} and truth {b.shape} differ in shape")
    na, nb = int(a.max()), int(b.max())
    both = (a > 0) | (b > 0)
    pair = np.bincount(a[both].astype(np.int64) * (nb + 1) + b[both], minlength=(na + 1) * (nb + 1))
    overlap = pair.reshape(na + 1, nb + 1)
    size_a = np.bincount(a.ravel(), minlength=na + 1)
    size_b = np.bincount(b.ravel(), minlength=nb + 1)
    dice = np.zeros(nb)
    matched = np.zeros(nb, dtype=np.int64)
    over, under, missed = [], [], []
    for j in range(1, nb + 1):
        col = overlap[1:, j]
        if col.max() == 0:
            missed.append(j)
            continue
        i = int(np.argmax(col)) + 1
        matched[j - 1] = i
        dice[j - 1] = 2.0 * overlap[i, j] / (size_a[i] + size_b[j])
        sig = np.flatnonzero(col > significant * np.minimum(size_a[1:], size_b[j]))
        if sig.size > 1:
            over.append(j)
    spurious = []
    for i in range(1, na + 1):
        row = overlap[i, 1:]
        if row.max() == 0:
            spurious.append(i)
            continue
        sig = np.flatnonzero(row > significant * np.minimum(size_b[1:], size_a[i]))
        if sig.size > 1:
            under.append(i)
    return SegmentationQuality(nb, na, dice, matched, over, under, missed, spurious)
