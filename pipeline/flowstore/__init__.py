"""Flow store: the chunked Zarr store of optical flow fields that every network reads.

The format (arrays, attributes, encodings, reading it with plain zarr) is described once, in
docs/flow-store.md. `compute` writes (Dask, one task per chunk, resumable), `read` reads (whole
chunks), `layout` holds what both agree on; store paths come from `pipeline.experiments.flow_store`.
"""

from importlib import import_module

# Where each name lives. They are imported on first use (PEP 562), so that readers (training,
# prediction) do not pay for the writer's Dask and numba imports, about a second per process.
_HOMES = {
    "compute_store": "compute", "plan_groups": "compute", "ENCODINGS": "layout", "FlowGroup": "read",
    "info_table": "read", "list_groups": "read", "open_dask": "read", "open_flow_group": "read",
    "open_xarray": "read", "show_png": "read",
}
__all__ = sorted(_HOMES)


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"pipeline.flowstore.{_HOMES[name]}"), name)
