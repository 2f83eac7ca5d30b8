"""The suite store: one Zarr directory (zarr_format=2) holding every task of a suite run.

Layout (docs/suite.md; the format, the contract with the metrics and report code:
docs/store_format.md). TASK = (eta, beta, alpha, theta_i); every per-task variable has one
chunk per task, so concurrent writers of different tasks never touch the same file:

=================  ==================================================  =======
``S``              (TASK, mu_a, lobe, theta_o, phi)                     float32
``energy``         (TASK, mu_a, lobe)                                   float64
``energy_stderr``  (TASK, mu_a, lobe)                                   float64
``loss``           (TASK, mu_a)                                         float64
``total_stderr``   (TASK, mu_a)                                         float64
``noise``          (TASK, measure, mu_a, lobe_total)                    float64
``metrics``        (TASK, model, measure, mu_a, lobe_total)             float64
``rays, seed``     (TASK)                                               int64
``seconds``        (TASK)                                               float64
=================  ==================================================  =======

Floats read NaN and ints 0 until their task is written. A task counts as done only through its
completion marker ``STORE/tasks/<ie>-<ib>-<ia>-<it>.json``, written with an atomic rename after all
of the task's chunks (Zarr's own chunk writes are atomic renames too), so a run killed at any
moment leaves every task either done with complete data or not done. The marker lists the chunk
files the task wrote with their sizes and SHA-256 (``chunks``): a chunk deleted, truncated or
altered afterwards makes the task *damaged* (:func:`damaged_chunks`), which status, run and report
see by size and ``suite verify`` by hash.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import shutil
import socket
import uuid
from pathlib import Path
from typing import Mapping

import numpy as np
import xarray as xr

from .. import integrity
from ..errors import FiberlabError
from ..analysis.measures import LOBES_TOTAL, MEASURES
from ..analysis.metrics import MODELS, scored_models  # the store's `model` coordinate, fixed at creation
from ..grid import DEFAULT_RESOLUTION, LOBES, LatLong
from ..simulator.tracer import RANDOM_STREAMS
from .grid import DEFAULT_MICROFACETS, SHAPE_AXES, SuiteGrid, Task, orientation, task_axes_of

KIND = "fiberlab-suite"
MARKERS = "tasks"
#: the store attribute that says every done marker carries its chunk inventory
INVENTORY_ATTR = "chunk_inventory"

#: (name, dims after TASK, dtype): the per-task variables in the order they are written
VARIABLES = (
    ("S", ("mu_a", "lobe", "theta_o", "phi"), np.float32),
    ("energy", ("mu_a", "lobe"), np.float64),
    ("energy_stderr", ("mu_a", "lobe"), np.float64),
    ("loss", ("mu_a",), np.float64),
    ("total_stderr", ("mu_a",), np.float64),
    ("noise", ("measure", "mu_a", "lobe_total"), np.float64),
    ("metrics", ("model", "measure", "mu_a", "lobe_total"), np.float64),
    ("rays", (), np.int64),
    ("seed", (), np.int64),
    ("seconds", (), np.float64),
)
_DTYPES = {name: dtype for name, _, dtype in VARIABLES}


def _compressor():
    import numcodecs

    # zstd over bit-shuffled floats: deterministic bytes for equal input (a task written twice
    # gives identical files) and ~2x on the sparse float32 histograms
    return numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.BITSHUFFLE)


def _coords(grid: SuiteGrid) -> dict:
    from ..simulator import LOSS_CAUSES

    shape = {a: list(getattr(grid, a)) for a in SHAPE_AXES} if grid.is_elliptical else {}
    return {
        **shape, "eta": list(grid.eta), "beta": list(grid.beta), "alpha": list(grid.alpha),
        "theta_i": list(grid.theta_i), "mu_a": list(grid.mu_a),
        "lobe": list(LOBES), "lobe_total": list(LOBES_TOTAL), "measure": list(MEASURES),
        "model": list(scored_models()), "cause": list(LOSS_CAUSES),
        **LatLong(*DEFAULT_RESOLUTION).coords(),
    }


def _skeleton(grid: SuiteGrid, rays: int) -> tuple[xr.Dataset, dict]:
    """The empty store as a lazy Dataset (nothing is computed) and its encoding."""
    import dask.array as da

    from ..version import __version__

    coords = _coords(grid)
    sizes = {k: len(v) for k, v in coords.items()}
    data, encoding = {}, {}
    for name, dims, dtype in VARIABLES:
        full_dims = grid.task_axes + dims
        shape = tuple(sizes[d] for d in full_dims)
        chunks = (1,) * len(grid.task_axes) + tuple(sizes[d] for d in dims)
        fill = 0 if np.issubdtype(dtype, np.integer) else np.nan
        data[name] = (full_dims, da.full(shape, fill, dtype=dtype, chunks=chunks))
        encoding[name] = {"chunks": chunks, "compressors": [_compressor()],
                          "_FillValue": None if fill == 0 else np.nan}
    ds = xr.Dataset(data, coords=coords)
    ds["alpha"].attrs.update(units="rad", long_name="scale tilt")
    if grid.is_elliptical:
        ds["aspect"].attrs.update(long_name="minor / major axis of the cross-section")
        ds["phi_i"].attrs.update(units="rad", long_name="azimuth of the light from the major axis; "
                                                        "inf: uniform orientation (a twisting fiber)")
    ds["S"].attrs.update(units="1/sr", long_name="scattering function, both halves combined")
    ds["noise"].attrs.update(long_name="Monte Carlo noise floor of each measure (two independent halves)")
    ds["metrics"].attrs.update(long_name="model vs simulation, per measure (NaN until computed)")
    ds["seed"].attrs.update(long_name="seed of the first half (0 = task not written)")
    ds["rays"].attrs.update(long_name="rays of the whole task, both halves (0 = task not written)")
    ds.attrs.update(kind=KIND, version=__version__, random_streams=RANDOM_STREAMS, created=timestamp(),
                    **{INVENTORY_ATTR: "each done task's marker lists its chunk files, sizes and sha256"},
                    grid=grid.to_json(), rays=int(rays), model_paths=json.dumps(_user_model_paths()),
                    resolution=list(DEFAULT_RESOLUTION), seeds="sha256 of the task's float64 coordinates, "
                    "see fiberlab.suite.grid.task_seed")
    return ds, encoding


def _user_model_paths() -> dict:
    """{name: "module:Class"} of the scored models registered from outside the package."""
    from .. import models

    return {n: models.locate(n) for n in scored_models() if n not in MODELS}


def register_store_models(path) -> None:
    """Register the models a store scores that this process lacks (a worker process of the suite
    imports them by the paths recorded at creation)."""
    from .. import models

    paths = json.loads(_attrs(Path(path)).get("model_paths", "{}") or "{}")
    for name, where in paths.items():
        if name not in models.names():
            models.register(where)


def timestamp() -> str:
    """Now in UTC, ISO 8601 to the second (the store's attributes and the task markers)."""
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _attrs(path: Path) -> dict:
    if not path.exists():
        raise FiberlabError(f"{path}: no such suite store")
    zattrs = path / ".zattrs"
    try:
        return json.loads(zattrs.read_text())
    except (OSError, ValueError):
        raise FiberlabError(f"{path}: not a fiberlab suite store (no readable .zattrs)") from None


def _suite_attrs(path: Path) -> dict:
    """The attributes of a fiberlab suite store; FiberlabError for anything else (a simulation
    from ``fiberlab simulate``, a foreign Zarr store, a folder)."""
    attrs = _attrs(path)
    if attrs.get("kind") != KIND:
        what = f"a {attrs['kind']} store" if isinstance(attrs.get("kind"), str) else "some other Zarr store"
        raise FiberlabError(f"{path}: not a fiberlab suite store ({what}; `fiberlab suite` needs one written "
                            "by `fiberlab suite run`)")
    if not isinstance(attrs.get("grid"), str) or "rays" not in attrs:
        raise FiberlabError(f"{path}: a damaged suite store (its .zattrs lack the grid or the ray count)")
    return attrs


def create_store(path, grid: SuiteGrid, rays: int) -> Path:
    """Create the empty store for ``grid`` at ``rays`` per task, or check that an existing one was
    created for exactly this grid and ray count (then it is resumed; anything else is an error,
    never a silent mix). Creation goes to a temporary sibling that is renamed into place."""
    path = Path(path)
    if path.exists():
        attrs = _suite_attrs(path)
        if attrs.get("grid") != grid.to_json() or int(attrs.get("rays", -1)) != int(rays):
            raise FiberlabError(
                f"{path}: this store was created for another grid or ray count "
                f"(store: {_describe_grid(attrs.get('grid'))}, {attrs.get('rays')} rays; asked: "
                f"{_describe_grid(grid.to_json())}, {rays} rays); use a new --store or delete it")
        if attrs.get("random_streams") != RANDOM_STREAMS:
            raise FiberlabError(
                f"{path}: this store was written with the simulator's earlier random streams (correlated "
                "neighbouring paths, docs/simulator.md \"Random streams\"); it stays readable by suite "
                "status and report but cannot be resumed with new traces: use a new --store")
        stored = [str(x) for x in open_store(path)["model"].values]
        if stored != list(scored_models()):
            raise FiberlabError(
                f"{path}: this store holds metrics of the models {', '.join(stored)}; this process scores "
                f"{', '.join(scored_models())} (register the same models, or use a new --store)")
        return path
    if not path.parent.is_dir():       # never created: a typo in the path fails here, not after a run
        raise FiberlabError(f"{path}: directory {path.parent} does not exist (fiberlab does not create directories)")
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        ds, encoding = _skeleton(grid, rays)
        ds.to_zarr(tmp, mode="w-", compute=False, zarr_format=2, consolidated=True, encoding=encoding)
        (tmp / MARKERS).mkdir()
        os.replace(tmp, path)
    except OSError as e:
        if path.exists():               # another process created it first: check that one
            return create_store(path, grid, rays)
        raise FiberlabError(f"{path}: cannot create the store ({e})") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return path


def _describe_grid(grid_json) -> str:
    try:
        d = json.loads(grid_json)
        axes = " x ".join(f"{len(d[a])} {a}" for a in task_axes_of(d) + ("mu_a",))
        return f"{axes}, {d.get('microfacets', DEFAULT_MICROFACETS)} microfacets"
    except (TypeError, ValueError, KeyError):
        return "unknown grid"


def open_store(path) -> xr.Dataset:
    """The store as a lazy Dataset (xarray.open_zarr); unwritten tasks read NaN (ints: 0)."""
    path = Path(path)
    if not path.exists():
        raise FiberlabError(f"{path}: no such suite store")
    _suite_attrs(path)
    try:
        return xr.open_zarr(path, consolidated=True)
    except Exception as e:  # damaged metadata: zarr raises several types; say which store and why
        raise FiberlabError(f"{path}: cannot open the suite store ({type(e).__name__}: {e})") from None


def store_grid(path) -> dict:
    """The store's axes as stored (lists of floats), without re-validating them."""
    try:
        return json.loads(_suite_attrs(Path(path))["grid"])
    except json.JSONDecodeError:
        raise FiberlabError(f"{path}: a damaged suite store (its grid attribute is not JSON)") from None


def store_rays(path) -> int:
    return int(_suite_attrs(Path(path))["rays"])


def marker_path(path, key: str) -> Path:
    return Path(path) / MARKERS / f"{key}.json"


def write_marker(path, key: str, marker: Mapping) -> None:
    """Write a task's completion marker atomically (temporary file, fsync, rename)."""
    final = marker_path(path, key)
    tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    with open(tmp, "w") as f:
        json.dump(dict(marker), f, indent=1, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, final)


def read_marker(path, key: str) -> dict | None:
    try:
        return json.loads(marker_path(path, key).read_text())
    except FileNotFoundError:
        return None
    except ValueError:                  # cannot happen with atomic writes; treat as not done
        return None


def new_marker(task: Task, status: str, **fields) -> dict:
    """A marker for ``task`` with the common provenance fields."""
    from ..version import __version__

    m = {"status": status, "coords": task.coords, "version": __version__, "host": socket.gethostname(),
         "pid": os.getpid(), "finished": timestamp(), "metrics": False}
    m.update(fields)
    return m


def task_status(path, check: bool = True) -> dict[str, dict]:
    """Every task of the store by key ``<ie>-<ib>-<ia>-<it>``: its marker, or
    ``{"status": "pending", "coords": ...}`` where there is none. With ``check`` a done task whose
    chunk files differ in size from its marker's inventory (deleted, truncated, or a marker left
    over from data that is gone) has status ``"damaged"`` and ``"damaged"``: the variables."""
    grid = store_grid(path)
    inventoried = bool(_suite_attrs(Path(path)).get(INVENTORY_ATTR))
    out = {}
    axes = task_axes_of(grid)
    shape = [len(grid[a]) for a in axes]
    for idx in np.ndindex(*shape):
        key = "-".join(str(i) for i in idx)
        m = read_marker(path, key)
        if m is None:
            m = {"status": "pending", "metrics": False,
                 "coords": {a: grid[a][i] for a, i in zip(axes, idx)}}
        elif check and m.get("status") == "done" and (inventoried or "chunks" in m):
            bad = damaged_chunks(path, m)
            if bad:
                m = {**m, "status": "damaged", "damaged": bad}
        out[key] = m
    return out


def damaged_chunks(path, marker: Mapping, full: bool = False) -> list[str]:
    """The variables of a done task whose chunk files are not what its marker recorded: by size
    (a stat per chunk), with ``full`` also by SHA-256 (a read). In a store created with chunk
    inventories (:data:`INVENTORY_ATTR`) a done marker without one is stale or foreign: every
    variable counts as damaged. (Stores of fiberlab < 0.3 have none and are not checked.)"""
    chunks = marker.get("chunks")
    if not isinstance(chunks, dict):
        return [name for name, _, _ in VARIABLES if name != "metrics" or marker.get("metrics")]
    bad = []
    for name, rec in chunks.items():
        if not isinstance(rec, dict) or not isinstance(rec.get("file"), str) or \
                not integrity.file_matches(Path(path) / rec["file"], rec, full):
            bad.append(name)
    return bad


def damaged_metadata(path) -> list[str]:
    """The store's Zarr metadata files (``.zgroup``, ``.zmetadata``, each per-task variable's
    ``.zarray``) that are missing or not JSON."""
    path = Path(path)
    bad = []
    for rel in [".zgroup", ".zmetadata"] + [f"{name}/.zarray" for name, _, _ in VARIABLES]:
        try:
            json.loads((path / rel).read_text())
        except (OSError, ValueError):
            bad.append(rel)
    return bad


def check_intact(path, status: Mapping[str, Mapping], what: str, repair: bool = False) -> None:
    """FiberlabError naming the damage if any task of ``status`` (from :func:`task_status`) is
    damaged (unless ``repair``: the caller recomputes those), or any of the store's metadata files
    (never repairable in place): ``what`` (a command) refuses to use such a store."""
    meta = damaged_metadata(path)
    if meta:
        raise FiberlabError(f"{path}: damaged metadata ({', '.join(meta)}: missing or not JSON); {what} refuses "
                            "it, and it cannot be repaired in place: run the grid into a new --store")
    damaged = {k: m["damaged"] for k, m in status.items() if m.get("status") == "damaged"}
    if damaged and not repair:
        first = next(iter(damaged))
        raise FiberlabError(
            f"{path}: {len(damaged)} done task(s) have damaged chunks (first: {first}, {', '.join(damaged[first])}); "
            f"{what} refuses a damaged store: `fiberlab suite verify {path}` lists them, "
            f"`fiberlab suite run --repair` recomputes them")


def verify_store(path) -> tuple[list[str], dict[str, list[str]]]:
    """(damaged metadata files, {task key: damaged variables}) of a suite store, every done
    task's chunks read and hashed against its marker (:func:`damaged_chunks` with ``full``)."""
    inventoried = bool(_suite_attrs(Path(path)).get(INVENTORY_ATTR))
    meta = damaged_metadata(path)
    bad = {}
    for key, m in task_status(path, check=False).items():
        if m.get("status") == "done" and (inventoried or "chunks" in m):
            d = damaged_chunks(path, m, full=True)
            if d:
                bad[key] = d
    return meta, bad


def _chunk_file(group, name: str, index) -> str:
    """The chunk file (relative to the store) that holds task ``index`` of variable ``name``:
    every per-task variable has one chunk per task, whole along its other dimensions."""
    arr = group[name]
    sep = getattr(arr.metadata, "dimension_separator", ".") or "."
    rest = (0,) * (len(arr.shape) - len(index))           # index: one entry per task axis
    return f"{name}/" + sep.join(str(int(i)) for i in (*index, *rest))


def write_task(path, index, arrays: Mapping[str, np.ndarray]) -> dict[str, dict]:
    """Write one task's arrays (store layout, without the TASK axes) into its chunks. Only the
    variables given are written; shapes and dtypes are checked against the store. Returns the
    chunk inventory of what was written, ``{name: {"file", "bytes", "sha256"}}``, for the marker."""
    import zarr

    unknown = set(arrays) - set(_DTYPES)
    if unknown:
        raise FiberlabError(f"unknown store variable {sorted(unknown)[0]!r}")
    group = zarr.open_group(str(path), mode="r+", zarr_format=2)
    sel = tuple(int(i) for i in index)
    inventory = {}
    for name, _, _ in VARIABLES:            # fixed order: the data always lands in the same sequence
        if name not in arrays:
            continue
        arr = group[name]
        value = np.asarray(arrays[name], dtype=_DTYPES[name])
        if value.shape != arr.shape[len(sel):]:
            raise FiberlabError(f"{name}: expected shape {arr.shape[len(sel):]}, got {value.shape}")
        arr[sel] = value
        rel = _chunk_file(group, name, sel)
        inventory[name] = {"file": rel, **integrity.file_digest(Path(path) / rel)}
    return inventory


def task_simulation(path, index) -> xr.Dataset:
    """One done task as a Dataset in the format fiberlab.simulate returns (S float64 with dims
    lobe, mu_a, theta_o, phi; energy (lobe, mu_a); attrs eta, beta, alpha, theta_i, rays, seed, ...),
    read from the store, i.e. at the store's float32 precision of S."""
    ds = open_store(path)
    axes = task_axes_of(store_grid(path))
    sel = dict(zip(axes, (int(i) for i in index)))
    t = ds[["S", "energy", "energy_stderr", "loss", "total_stderr", "rays", "seed", "seconds"]].isel(sel).load()
    return simulation_dataset(
        {k: t[k].values for k in ("S", "energy", "energy_stderr", "loss", "total_stderr")},
        coords={a: float(t[a]) for a in axes}, mu_a=ds["mu_a"].values,
        rays=int(t["rays"]), seed=int(t["seed"]), seconds=float(t["seconds"]),
        microfacets=store_microfacets(ds.attrs))


def store_microfacets(attrs: Mapping) -> str:
    """The microfacet distribution of a store's fibers from its attributes (the grid's identity;
    stores of the paper's Beckmann grid name none)."""
    try:
        return str(json.loads(attrs["grid"]).get("microfacets", DEFAULT_MICROFACETS))
    except (KeyError, TypeError, ValueError, AttributeError):
        raise FiberlabError("a damaged suite store (its grid attribute is not a JSON table)") from None


def simulation_dataset(arrays: Mapping[str, np.ndarray], coords: Mapping[str, float], mu_a, rays: int,
                       seed: int, seconds: float, microfacets: str = DEFAULT_MICROFACETS) -> xr.Dataset:
    """A task's arrays in store layout → the Dataset format of fiberlab.simulate. S is taken at the
    store's float32 precision, so a model metric computed from it is the same number whether it was
    computed right after the simulation or later from the store."""
    from ..version import __version__

    S = np.asarray(arrays["S"], dtype=np.float32).astype(np.float64)
    ds = xr.Dataset(
        {
            # contiguous, as fiberlab.simulate returns it: numpy's sums depend on memory layout,
            # and a metric must not depend on where its input came from
            "S": (("lobe", "mu_a", "theta_o", "phi"), np.ascontiguousarray(np.moveaxis(S, 1, 0))),
            "energy": (("lobe", "mu_a"), np.ascontiguousarray(np.asarray(arrays["energy"], dtype=np.float64).T)),
            "energy_stderr": (("lobe", "mu_a"),
                              np.ascontiguousarray(np.asarray(arrays["energy_stderr"], dtype=np.float64).T)),
            "loss": (("mu_a",), np.asarray(arrays["loss"], dtype=np.float64)),
            "total_stderr": (("mu_a",), np.asarray(arrays["total_stderr"], dtype=np.float64)),
        },
        coords={"lobe": list(LOBES), "mu_a": [float(m) for m in mu_a], **LatLong(*DEFAULT_RESOLUTION).coords()},
    )
    ds["S"].attrs.update(units="1/sr", long_name="scattering function S(theta_i, theta_o, phi)")
    ds.attrs.update(kind="simulation", eta=float(coords["eta"]), beta=float(coords["beta"]),
                    alpha=float(coords["alpha"]), microfacets=microfacets, aspect=float(coords.get("aspect", 1.0)),
                    phi_i=orientation(float(coords.get("phi_i", 0.0))), theta_i=float(coords["theta_i"]), rays=int(rays),
                    seed=int(seed), version=__version__, seconds=float(seconds), backend="llvm",
                    source="suite")
    return ds


__all__ = ["MODELS", "scored_models", "register_store_models", "VARIABLES", "create_store", "open_store", "task_status", "damaged_chunks", "damaged_metadata",
           "check_intact", "verify_store", "INVENTORY_ATTR", "store_grid", "store_microfacets", "store_rays",
           "write_task", "write_marker", "read_marker", "new_marker", "marker_path", "task_simulation",
           "simulation_dataset"]
