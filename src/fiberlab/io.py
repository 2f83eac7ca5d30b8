"""Reading and writing fiberlab Datasets: Zarr directory stores by default, netCDF (.nc) optional."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import xarray as xr

from .errors import FiberlabError


def _format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in (".nc", ".nc4", ".netcdf"):
        return "netcdf"
    if suffix == ".zarr" or path.is_dir() or suffix == "":
        return "zarr"
    raise FiberlabError(f"{path}: unknown file type {suffix!r} (use .zarr or .nc)")


def save(ds: xr.Dataset, path, overwrite: bool = True) -> Path:
    """Write ``ds`` to ``path``. The write goes to a temporary sibling first and is moved into
    place at the end, so an interrupted save never leaves a half-written result under ``path``."""
    path = Path(path)
    fmt = _format(path)
    if path.exists() and not overwrite:
        raise FiberlabError(f"{path} exists (pass overwrite=True to replace it)")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp) if tmp.is_dir() else tmp.unlink()
    try:
        if fmt == "netcdf":
            ds.to_netcdf(tmp, engine="h5netcdf")
        else:
            ds.to_zarr(tmp, mode="w", consolidated=True, zarr_format=2)
        if path.exists():
            shutil.rmtree(path) if path.is_dir() else path.unlink()
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True) if tmp.is_dir() else tmp.unlink()
    return path


def load(path) -> xr.Dataset:
    """Read a Dataset written by :func:`save` (fully into memory)."""
    path = Path(path)
    if not path.exists():
        raise FiberlabError(f"{path}: no such file or directory")
    fmt = _format(path)
    try:
        if fmt == "netcdf":
            with xr.open_dataset(path, engine="h5netcdf") as ds:
                return ds.load()
        with xr.open_zarr(path, consolidated=None) as ds:
            return ds.load()
    except FiberlabError:
        raise
    except Exception as e:  # corrupt or foreign files: say which file and why
        raise FiberlabError(f"{path}: cannot read as a fiberlab {fmt} dataset ({type(e).__name__}: {e})") from None
