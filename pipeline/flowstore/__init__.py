"""Flow store: the chunked Zarr store of optical flow fields that every network reads.

## Flow store layout (Zarr v3)

One store per dataset and flow method, e.g. `data/flow/kitti/bf.zarr` (any fsspec URL works:
`file:///abs/bf.zarr`, `memory://bf.zarr`, `s3://...`). Metadata is consolidated in the root
`zarr.json`. One group per sequence and variant, named `<seq>_<variant>` (e.g. `08_d2`):

| array | shape | dtype | content |
| --- | --- | --- | --- |
| `flow` | (N, 2, H, W) | int16 (default) or float16 | flow of pair k in pixels at the stored H x W, u (x, right) then v (y, down), from the first frame to the second; **pixels = stored value * `scale`** |
| `pairs` | (N, 2) | int64 | source frame indices (first, second) of each pair |
| `pose_rel` | (N, 6) | float64 | `[tx, ty, tz, a, b, c]` of inv(P_first) @ P_second: metres, then Euler ZYX radians (R = Rz(a) Ry(b) Rx(c)), in the first frame's camera; NaN without ground truth |

`flow` is chunked by `chunk_size` pairs (default 64) with Blosc (lz4, byte shuffle); the default
encoding `int16` is fixed point with `scale` 0.01 (0.005 px maximum error, +-327.67 px range),
`float16` has `scale` 1.0. Group attributes: `method`, `params` (the flow method's parameters),
`encoding`, `scale`, `units`, `size` [H, W], `chunk_size`, `sequence`, `variant`, `step`,
`blurred`, `frame_store` (path of the source frame store), `frame_store_sha256` (sha256 of its
images (N, H, W, C) uint8 bytes, then its float64 poses), `version` (of the `lsvo` library),
`pose_fields`, and `complete` (true only once every chunk is written). A missing chunk would read
as the fill value (-32768 for int16, NaN for float16): check `complete` and that every chunk file
exists. With plain zarr and no project code:

```python
import zarr
g = zarr.open_group("data/flow/kitti/bf.zarr", mode="r")["08_d2"]
assert g.attrs["complete"]
flow = g["flow"][0:64].astype("float32") * g.attrs["scale"]  # (64, 2, H, W) pixels
pose_rel, pairs = g["pose_rel"][0:64], g["pairs"][0:64]
```

Writers: `compute_store` (Dask, one task per chunk, resumable: rerunning computes only the chunks
missing on disk, and recomputes a group whose source checksum, method or parameters changed).
Readers: `open_flow_group` (read whole chunks: `g.read(*g.chunk_bounds()[k])`), `open_dask`,
`open_xarray`, `list_groups`, `info_table`, `show_png`.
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
