"""Writing a small Dataset as netCDF4 with every definition before any data.

xarray's `to_netcdf` (netcdf4 engine) defines a variable and writes its data, then the
next: netCDF-C leaves and re-enters define mode for each, which costs more than the data
for a file of many short variables (profiles.nc: 39 variables of ~100 values, 35 ms of
which 13 ms are saved). `write` runs xarray's own encoding and definitions
(`dump_to_store`: the same dimensions, variables, attributes and fill values as
`to_netcdf`) but holds the data writes until all are defined. Where xarray's writer
internals are not there (another xarray version), it is `to_netcdf` itself.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["write"]


class _Deferred:
    """xarray's ArrayWriter for in-memory data, with the writes held until `flush`."""

    def __init__(self):
        self.todo = []

    def add(self, source, target, region=None):
        self.todo.append((source, target, region))

    def flush(self):
        for source, target, region in self.todo:
            target[region if region is not None else ...] = source


def write(ds, path: str | Path, encoding: dict | None = None) -> None:
    """ds.to_netcdf(path, engine="netcdf4", encoding=encoding), the data written after the definitions."""
    try:
        from xarray.backends.writers import (
            _validate_attrs,
            _validate_dataset_names,
            dump_to_store,
            get_writable_netcdf_store,
        )
    except ImportError:
        ds.to_netcdf(path, engine="netcdf4", encoding=encoding)
        return
    _validate_dataset_names(ds)
    _validate_attrs(ds, "netcdf4")
    store = get_writable_netcdf_store(str(path), "netcdf4", mode="w", format="NETCDF4", autoclose=False,
                                      invalid_netcdf=False, auto_complex=None)
    try:
        writer = _Deferred()
        dump_to_store(ds, store, writer, encoding=dict(encoding or {}))
        writer.flush()
    finally:
        store.close()
