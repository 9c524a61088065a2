"""Settings of D-DPC on files: one table of keys, read from a TOML file and from the command
line alike (every command-line option is a config key and the other way round).

A config file (TOML; paths relative to the file's folder)::

    output = "creep-results"               # --output
    threads = 2                            # --threads

    [reference]                            # the reference state: a reconstruction ...
    volume = "reference/volume.tif"        # --reference
    labels = "reference/labels.tif"        # --labels
    voxel_size = 0.112                     # --voxel-size (length unit of the geometry)
    # ... or its full scan, reconstructed (SART) and segmented here, both cached in output/
    # projections = "reference/proj_*.tif" # --reference-projections
    # geometry = "reference/geometry.xml"  # --reference-geometry
    # grid = [160, 283, 160]               # --grid (voxels [z, y, x])
    # n_grains = 12                        # --n-grains (grains in the sample, if known)

    [detector]
    pixel_size = 0.127                     # --pixel-size (RTK keeps the pixel grid in the images)
    flat = "flat_*.tif"                    # --flat (raw radiographs -> -log((I - D) / (F - D)))
    dark = "dark_*.tif"                    # --dark

    [correlate]
    method = "joseph"                      # --method
    subrays = 2                            # --subrays

    [[steps]]                              # grainlab ddpc track: the deformed states, in order
    name = "day-1"
    projections = "day-1/proj_*.tif"
    geometry = "day-1/geometry.xml"

``grainlab ddpc correlate`` takes the deformed state as the top-level keys ``projections`` and
``geometry`` (``--projections``, ``--geometry``) instead of ``[[steps]]``.
"""
from __future__ import annotations

import copy
import os
from dataclasses import dataclass

__all__ = ["Key", "KEYS", "SettingsError", "defaults", "load_toml", "merge", "validate", "resolve_paths"]


class SettingsError(ValueError):
    """A setting that cannot be used (names the key, its value and what is allowed)."""


@dataclass(frozen=True)
class Key:
    section: str            # "" for top level
    name: str
    kind: str               # str, path, int, float, bool, floats (scalar or list), ints3, choice
    default: object
    flag: str
    help: str
    choices: tuple = ()

    @property
    def dotted(self) -> str:
        return f"{self.section}.{self.name}" if self.section else self.name


KEYS = (
    Key("", "output", "path", "ddpc-results", "--output", "output folder (default: ddpc-results)"),
    Key("", "overwrite", "bool", False, "--overwrite", "replace results already in the output folder"),
    Key("", "threads", "int", None, "--threads", "OpenMP threads of the kernels (default: all cores)"),
    Key("", "projections", "path", None, "--projections",
        "projections of the deformed state: TIFF files, a glob such as 'moved_*.tif' (quoted), a multi-page "
        "TIFF or file.h5:/dataset"),
    Key("", "geometry", "path", None, "--geometry",
        "their geometry: an RTK ThreeDCircularProjectionGeometry XML file or a grainlab HDF5 file"),
    Key("reference", "volume", "path", None, "--reference",
        "reconstructed reference volume [z, y, x]: multi-page TIFF, glob of slices, file.h5:/dataset or .npy"),
    Key("reference", "labels", "path", None, "--labels", "grain labels of the reference volume (0 = background)"),
    Key("reference", "voxel_size", "floats", None, "--voxel-size",
        "voxel size in the geometry's length unit (one value or x,y,z)"),
    Key("reference", "origin", "floats", None, "--origin",
        "centre of voxel [0, 0, 0] as x,y,z (default: the grid centred on the rotation axis)"),
    Key("reference", "projections", "path", None, "--reference-projections",
        "instead of --reference/--labels: the full scan of the reference state, reconstructed by SART and "
        "segmented here (cached in the output folder)"),
    Key("reference", "geometry", "path", None, "--reference-geometry", "geometry of the reference scan"),
    Key("reference", "grid", "ints3", None, "--grid", "reconstruction grid in voxels as nz,ny,nx"),
    Key("reference", "flat", "path", None, "--reference-flat",
        "flat field of the reference scan (default: the detector's --flat)"),
    Key("reference", "dark", "path", None, "--reference-dark",
        "dark field of the reference scan (default: the detector's --dark, unless --reference-flat is given)"),
    Key("reference", "n_grains", "int", None, "--n-grains",
        "number of grains in the sample, if known (segmentation seeds; default: the most stable count)"),
    Key("reference", "container", "bool", False, "--container",
        "the sample sits in a container of intermediate attenuation (segmentation removes it; D-DPC "
        "measures it as one more body)"),
    Key("reference", "halo", "int", 1, "--halo", "voxels each label grows into the background (partial-volume rim)"),
    Key("reference", "sart_iterations", "int", 50, "--sart-iterations", "most SART passes (default 50)"),
    Key("reference", "sart_subsets", "int", 16, "--sart-subsets", "SART ordered subsets (default 16)"),
    Key("reference", "sart_target", "float", None, "--sart-target",
        "SART's discrepancy target, a relative residual (default: 1.05 x the noise level estimated from the "
        "scan itself)"),
    Key("reference", "air_columns", "int", 0, "--air-columns",
        "level each reference projection on this many detector columns of air on each side (0: off)"),
    Key("detector", "pixel_size", "floats", None, "--pixel-size",
        "detector pixel size (one value or u,v) for RTK geometry files, which keep it in the images"),
    Key("detector", "origin", "floats", None, "--detector-origin",
        "RTK detector coordinate u,v of pixel (row 0, col 0) (default: the detector centred)"),
    Key("detector", "flat", "path", None, "--flat", "flat (open-beam) field: one image or a stack (averaged)"),
    Key("detector", "dark", "path", None, "--dark", "dark field: one image or a stack (averaged)"),
    Key("detector", "clip", "float", None, "--clip",
        "floor transmission for pixels with no signal (default: such pixels are an error)"),
    Key("correlate", "method", "choice", "joseph", "--method",
        "projection model of D-DPC and SART (default joseph)", ("joseph", "jacobs", "siddon")),
    Key("correlate", "subrays", "int", 2, "--subrays", "sub-rays per pixel side of the model (default 2)"),
    Key("correlate", "jacobian", "choice", None, "--jacobian", "Jacobian (default: analytic for joseph, secant "
        "for the chord models)", ("analytic", "secant", "finite-difference")),
    Key("correlate", "sigma", "float", None, "--sigma",
        "noise standard deviation of the projections (default: estimated from them)"),
    Key("correlate", "max_iterations", "int", 60, "--max-iterations", "most Levenberg-Marquardt iterations"),
    Key("correlate", "gray_affine", "bool", True, "--gray-affine", "fit the gray-level gain and offset (2.42)"),
    Key("correlate", "two_pass", "bool", True, "--two-pass",
        "from rest, solve translations first, then all dofs"),
    Key("correlate", "symmetry_tolerance", "float", 0.03, "--symmetry-tolerance",
        "rotations about axes of visibility below this are held (a spheroid's symmetry axis; every axis of a "
        "bead: translation only); 0 solves every rotation"),
    Key("correlate", "covariance", "choice", "block-diagonal", "--covariance", "predicted covariance",
        ("block-diagonal", "exact")),
)

_BY_DOTTED = {k.dotted: k for k in KEYS}
_SECTIONS = {k.section for k in KEYS} - {""}
_STEP_KEYS = ("name", "projections", "geometry", "flat", "dark")


def defaults() -> dict:
    """Every key at its default, as a nested dict (sections as sub-dicts) with ``steps = []``."""
    out: dict = {s: {} for s in _SECTIONS}
    for k in KEYS:
        (out[k.section] if k.section else out)[k.name] = copy.copy(k.default)
    out["steps"] = []
    return out


def load_toml(path) -> dict:
    """A config file as a nested dict, with its relative paths made relative to its folder."""
    try:
        import tomllib
    except ModuleNotFoundError:             # Python 3.10
        import tomli as tomllib
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such config file")
    try:
        with open(path, "rb") as f:
            raw = tomllib.load(f)
    except tomllib.TOMLDecodeError as err:
        raise SettingsError(f"{path} is not valid TOML: {err}") from err
    return resolve_paths(raw, os.path.dirname(os.path.abspath(path)))


def resolve_paths(raw: dict, base: str) -> dict:
    """Relative paths of ``raw`` made relative to ``base`` (path keys and the steps' files)."""
    out = copy.deepcopy(raw)

    def fix(value):
        if isinstance(value, str) and value and not os.path.isabs(value):
            return os.path.join(base, value)
        return value

    for k in KEYS:
        if k.kind != "path":
            continue
        holder = out.get(k.section, {}) if k.section else out
        if isinstance(holder, dict) and k.name in holder:
            holder[k.name] = fix(holder[k.name])
    for step in out.get("steps", []) if isinstance(out.get("steps"), list) else []:
        if isinstance(step, dict):
            for name in ("projections", "geometry", "flat", "dark"):
                if name in step:
                    step[name] = fix(step[name])
    return out


def merge(base: dict, update: dict, where: str = "config") -> dict:
    """``base`` with the keys of ``update`` (same nesting) replacing its values; unknown keys and
    sections are an error naming them."""
    out = copy.deepcopy(base)
    for key, value in update.items():
        if key == "steps":
            out["steps"] = value
        elif key in _SECTIONS:
            if not isinstance(value, dict):
                raise SettingsError(f"{where}: [{key}] must be a table of keys")
            for name, v in value.items():
                if f"{key}.{name}" not in _BY_DOTTED:
                    known = ", ".join(k.name for k in KEYS if k.section == key)
                    raise SettingsError(f"{where}: unknown key {key}.{name} (the [{key}] keys are: {known})")
                out[key][name] = v
        elif key in _BY_DOTTED:
            out[key] = value
        else:
            known = ", ".join(sorted(k for k in _BY_DOTTED if "." not in k)) + ", steps, [" + "], [".join(
                sorted(_SECTIONS)) + "]"
            raise SettingsError(f"{where}: unknown key {key!r} (top-level keys: {known})")
    return out


def _check(key: Key, value):
    """``value`` converted to the key's kind, or SettingsError."""
    if value is None:
        return None
    name = key.dotted
    try:
        if key.kind in ("str", "path"):
            if not isinstance(value, str) or not value:
                raise TypeError
            return value
        if key.kind == "bool":
            if not isinstance(value, bool):
                raise TypeError
            return value
        if key.kind == "int":
            if isinstance(value, bool) or int(value) != value:
                raise TypeError
            return int(value)
        if key.kind == "float":
            v = float(value)
            if isinstance(value, bool) or v != v or v in (float("inf"), float("-inf")):
                raise TypeError
            return v
        if key.kind == "floats":
            seq = value if isinstance(value, (list, tuple)) else [value]
            vals = [float(v) for v in seq]
            if not vals or any(isinstance(v, bool) for v in seq) or any(v != v or abs(v) == float("inf") for v in vals):
                raise TypeError
            return vals[0] if len(vals) == 1 else vals
        if key.kind == "ints3":
            if not isinstance(value, (list, tuple)) or len(value) != 3 or any(int(v) != v for v in value):
                raise TypeError
            return [int(v) for v in value]
        if key.kind == "choice":
            if value not in key.choices:
                raise SettingsError(f"{name} must be one of {', '.join(key.choices)}, got {value!r}")
            return value
    except (TypeError, ValueError) as err:
        if isinstance(err, SettingsError):
            raise
        kinds = {"str": "a text", "path": "a path", "bool": "true or false", "int": "an integer",
                 "float": "a finite number", "floats": "a number or a list of numbers", "ints3": "three integers"}
        raise SettingsError(f"{name} ({key.flag}) must be {kinds[key.kind]}, got {value!r}") from None
    raise AssertionError(key.kind)  # pragma: no cover


def validate(settings: dict, command: str) -> dict:
    """Types and ranges of every key, and the combinations ``command`` ("correlate" or
    "track") needs; returns the settings with values converted.  Raises SettingsError naming
    the first problem, before any work is done."""
    s = copy.deepcopy(settings)
    for k in KEYS:
        holder = s[k.section] if k.section else s
        holder[k.name] = _check(k, holder.get(k.name))
    ref, det, cor = s["reference"], s["detector"], s["correlate"]

    def positive(name, value, integer=False):
        vals = value if isinstance(value, list) else [value]
        if any(v <= 0 for v in vals):
            raise SettingsError(f"{name} must be positive, got {value!r}")

    given_volume = ref["volume"] is not None or ref["labels"] is not None
    given_scan = ref["projections"] is not None or ref["geometry"] is not None
    if given_volume and given_scan:
        raise SettingsError("give the reference either as a volume with labels (--reference, --labels) or as a scan "
                            "(--reference-projections, --reference-geometry, --grid), not both")
    if not given_volume and not given_scan:
        raise SettingsError("no reference state: give --reference VOL --labels LAB (or --reference-projections, "
                            "--reference-geometry and --grid)")
    if given_volume and (ref["volume"] is None or ref["labels"] is None):
        raise SettingsError("a reference volume needs its labels and the other way round (--reference and --labels)")
    if given_scan:
        for name in ("projections", "geometry", "grid"):
            if ref[name] is None:
                raise SettingsError(f"a reference scan needs reference.{name} "
                                    f"(--{'reference-' if name != 'grid' else ''}{name})")
        positive("reference.grid", ref["grid"])
    if ref["voxel_size"] is None:
        raise SettingsError("reference.voxel_size (--voxel-size) is required: the reference grid's voxel size in "
                            "the geometry's length unit")
    positive("reference.voxel_size", ref["voxel_size"])
    if isinstance(ref["voxel_size"], list) and len(ref["voxel_size"]) != 3:
        raise SettingsError(f"reference.voxel_size takes one value or three (x, y, z), got {ref['voxel_size']!r}")
    if ref["origin"] is not None and (not isinstance(ref["origin"], list) or len(ref["origin"]) != 3):
        raise SettingsError(f"reference.origin takes three values (x, y, z), got {ref['origin']!r}")
    if det["pixel_size"] is not None:
        positive("detector.pixel_size", det["pixel_size"])
        if isinstance(det["pixel_size"], list) and len(det["pixel_size"]) != 2:
            raise SettingsError(f"detector.pixel_size takes one value or two (u, v), got {det['pixel_size']!r}")
    if det["origin"] is not None and (not isinstance(det["origin"], list) or len(det["origin"]) != 2):
        raise SettingsError(f"detector.origin takes two values (u, v), got {det['origin']!r}")
    if det["dark"] is not None and det["flat"] is None:
        raise SettingsError("a dark field without a flat field (--dark without --flat)")
    if ref["dark"] is not None and ref["flat"] is None:
        raise SettingsError("a reference dark field without its flat field (--reference-dark without --reference-flat)")
    if (ref["flat"] is not None or ref["dark"] is not None) and not given_scan:
        raise SettingsError("--reference-flat / --reference-dark belong to a reference scan (--reference-projections)")
    if det["clip"] is not None and not 0 < det["clip"] < 1:
        raise SettingsError(f"detector.clip is a transmission in (0, 1), got {det['clip']!r}")
    if s["threads"] is not None:
        positive("threads", s["threads"])
    for name in ("sart_iterations", "sart_subsets"):
        positive(f"reference.{name}", ref[name])
    if ref["halo"] < 0:
        raise SettingsError(f"reference.halo must be >= 0, got {ref['halo']!r}")
    if ref["air_columns"] < 0:
        raise SettingsError(f"reference.air_columns must be >= 0, got {ref['air_columns']!r}")
    if ref["n_grains"] is not None:
        positive("reference.n_grains", ref["n_grains"])
    if ref["sart_target"] is not None and not 0 < ref["sart_target"] < 1:
        raise SettingsError(f"reference.sart_target is a relative residual in (0, 1), got {ref['sart_target']!r}")
    if not 1 <= cor["subrays"] <= 16:
        raise SettingsError(f"correlate.subrays must be an integer in 1..16, got {cor['subrays']!r}")
    positive("correlate.max_iterations", cor["max_iterations"])
    if cor["sigma"] is not None:
        positive("correlate.sigma", cor["sigma"])
    if cor["symmetry_tolerance"] < 0:
        raise SettingsError(f"correlate.symmetry_tolerance must be >= 0, got {cor['symmetry_tolerance']!r}")

    steps = s.get("steps") or []
    if command == "correlate":
        if steps:
            raise SettingsError("[[steps]] are for 'grainlab ddpc track'; 'correlate' takes one deformed state "
                                "(projections, geometry)")
        for name in ("projections", "geometry"):
            if s[name] is None:
                raise SettingsError(f"the deformed state needs {name} (--{name})")
    elif command == "track":
        if s["projections"] is not None or s["geometry"] is not None:
            raise SettingsError("'track' takes the deformed states as [[steps]] (name, projections, geometry), not "
                                "top-level projections/geometry")
        if not isinstance(steps, list) or not steps:
            raise SettingsError("'track' needs at least one [[steps]] entry (name, projections, geometry)")
        names = []
        for k, step in enumerate(steps):
            if not isinstance(step, dict):
                raise SettingsError(f"steps[{k}] must be a table")
            unknown = set(step) - set(_STEP_KEYS)
            if unknown:
                raise SettingsError(f"steps[{k}]: unknown key(s) {sorted(unknown)} (allowed: {', '.join(_STEP_KEYS)})")
            for name in ("projections", "geometry"):
                if not isinstance(step.get(name), str) or not step[name]:
                    raise SettingsError(f"steps[{k}] needs {name}")
            name = str(step.get("name", f"step-{k + 1}"))
            if not name or any(c in name for c in '/\\:*?"<>|'):
                raise SettingsError(f"steps[{k}].name {name!r} must be a plain file-name part")
            if name in names:
                raise SettingsError(f"two steps are named {name!r}")
            names.append(name)
            step["name"] = name
            if step.get("dark") is not None and step.get("flat") is None and det["flat"] is None:
                raise SettingsError(f"steps[{k}] has a dark field without a flat field")
        s["steps"] = steps
    else:  # pragma: no cover
        raise ValueError(command)
    return s
