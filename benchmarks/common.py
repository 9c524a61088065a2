"""Shared helpers of the benchmark scripts: timing and exact voxel-segment counts."""
from __future__ import annotations

import json
import os
import statistics
import time

import numpy as np


def median_time(fn, repeat: int = 5, warmup: int = 1) -> tuple[float, list[float]]:
    """Median wall time of fn() over ``repeat`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), times


def interleaved_times(fns: dict, repeat: int = 5, warmup: int = 1) -> dict:
    """Time several callables *alternately* and return their medians.

    ``fns`` maps a label to ``fn`` or to ``(prepare, fn)``; ``prepare()`` (e.g. setting a
    thread count) runs untimed right before each call of ``fn``.  After ``warmup`` untimed
    calls of each, round ``r`` runs every entry once, in the given order for even ``r`` and in
    reverse for odd ``r``, so that slow drifts and bursts of load from other processes on a
    shared machine hit all entries alike.  Returns ``label -> {"seconds": median wall,
    "times": [wall per round], "cpu_seconds": median process CPU time, "cpu_times": [...]}``;
    the process CPU time includes every thread of the process, so ``cpu / wall`` is the number
    of cores the call actually got.
    """
    entries = {k: (v if isinstance(v, tuple) else (None, v)) for k, v in fns.items()}
    for _ in range(warmup):
        for prepare, fn in entries.values():
            if prepare is not None:
                prepare()
            fn()
    walls = {k: [] for k in entries}
    cpus = {k: [] for k in entries}
    keys = list(entries)
    for r in range(repeat):
        for k in (keys if r % 2 == 0 else keys[::-1]):
            prepare, fn = entries[k]
            if prepare is not None:
                prepare()
            c = time.process_time()
            t = time.perf_counter()
            fn()
            walls[k].append(time.perf_counter() - t)
            cpus[k].append(time.process_time() - c)
    return {k: {"seconds": statistics.median(walls[k]), "times": walls[k],
                "cpu_seconds": statistics.median(cpus[k]), "cpu_times": cpus[k]} for k in keys}


def voxel_segments(volume, geometry) -> int:
    """Number of (voxel, chord) segments the traversal visits: for each ray that meets the
    grid box, 1 + the number of voxel planes crossed between its entry and exit voxels.
    Computed independently of the kernels, from the rays and the box (NumPy)."""
    o, d, tmax = geometry.rays(1)
    dim = volume.ndim
    o = o.reshape(-1, dim)
    d = d.reshape(-1, dim)
    t_lo = np.where(np.isinf(tmax.reshape(-1)), -np.inf, 0.0)
    t_hi = tmax.reshape(-1).copy()
    lo, hi = volume.lower, volume.upper
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = (lo - o) / d
        tb = (hi - o) / d
    tmin = np.where(d != 0, np.minimum(ta, tb), np.where((o >= lo) & (o <= hi), -np.inf, np.inf))
    tmaxs = np.where(d != 0, np.maximum(ta, tb), np.where((o >= lo) & (o <= hi), np.inf, -np.inf))
    t0 = np.maximum(t_lo, tmin.max(axis=1))
    t1 = np.minimum(t_hi, tmaxs.min(axis=1))
    hit = t1 > t0
    n = np.array(volume.shape[::-1])
    h = volume.voxel_size

    def index(t):
        p = o[hit] + t[hit, None] * d[hit]
        return np.clip(np.floor((p - lo) / h), 0, n - 1)

    crossings = np.abs(index(t1) - index(t0)).sum(axis=1)
    return int(hit.sum() + crossings.sum())


def host_steal_seconds() -> float | None:
    """CPU time the hypervisor gave to other guests so far (all cores, /proc/stat), or None.

    On a shared virtual machine the difference over a benchmark says whether its cores were
    really ours: a 2-thread run that lost one core for a while is slow for that reason alone.
    """
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")   # cpu user nice system idle iowait irq softirq steal
    except (OSError, IndexError, ValueError):
        return None


def emit(record: dict) -> None:
    """One JSON line per measurement (the format the closing notes quote)."""
    print(json.dumps(record), flush=True)
