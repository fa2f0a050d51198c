"""Reading a flow store: whole chunks for training, Dask/xarray views for analysts, info and pictures.

Every reader refuses a group not marked complete and checks that all chunks exist on disk (zarr
would silently return the fill value for a missing one); decoding also rejects fill values, so a
chunk deleted after opening is caught too.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from pipeline.errors import InputError
from pipeline.flowstore.layout import ENCODINGS, POSE_FIELDS, decode, open_root, present_chunks


class FlowGroup:
    """One complete group of a flow store: N pairs of (2, H, W) flow with their pose targets."""

    def __init__(self, store: str, group: str):
        root = open_root(store)
        if group not in root:
            names = ", ".join(sorted(name for name, _ in root.groups())) or "none"
            raise InputError(f"{store}: no flow group {group!r} (groups: {names})")
        node = root[group]
        self.where = f"{store}/{group}"
        self.attrs: dict = dict(node.attrs)
        if not self.attrs.get("complete"):
            raise InputError(f"{self.where}: group is not complete (an interrupted run? rerun the flow stage)")
        if self.attrs.get("encoding") not in ENCODINGS:
            raise InputError(f"{self.where}: unknown flow encoding {self.attrs.get('encoding')!r}")
        arrays = {name: node[name] for name in ("flow", "pairs", "pose_rel")}
        for name, array in arrays.items():
            missing = np.flatnonzero(~present_chunks(array))
            if missing.size:
                raise InputError(f"{self.where}/{name}: chunks {missing.tolist()} are missing on disk")
        self._flow = arrays["flow"]
        self.pairs: np.ndarray = arrays["pairs"][:]
        self.pose_rel: np.ndarray = arrays["pose_rel"][:]
        self._decode = partial(decode, encoding=self.attrs["encoding"], scale=float(self.attrs["scale"]))

    def __len__(self) -> int:
        return self._flow.shape[0]

    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(N, 2, H, W)."""
        return tuple(self._flow.shape)

    def chunk_bounds(self) -> list[tuple[int, int]]:
        """[(start, stop)] of each stored chunk: reading these whole is the fast access pattern."""
        step = self._flow.chunks[0]
        return [(start, min(start + step, len(self))) for start in range(0, len(self), step)]

    def read(self, start: int, stop: int) -> tuple[np.ndarray, np.ndarray]:
        """Pairs [start, stop): flow (n, 2, H, W) float32 pixels and pose_rel (n, 6) float64."""
        if not 0 <= start < stop <= len(self):
            raise IndexError(f"{self.where}: pairs {start}:{stop} outside 0:{len(self)}")
        flow = self._decode(self._flow[start:stop], where=f"{self.where} pairs {start}:{stop}")
        return flow, self.pose_rel[start:stop].copy()

    def dask(self):
        """The flow as a lazy dask array (N, 2, H, W) float32 pixels, one block per stored chunk."""
        import dask.array as da

        raw = da.from_zarr(self._flow)
        return raw.map_blocks(self._decode, where=self.where, dtype=np.float32)


def open_flow_group(store: str, group: str) -> FlowGroup:
    """Open group `group` (``<seq>_<variant>``) of the flow store at path or URL `store`."""
    return FlowGroup(store, group)


def list_groups(store: str) -> list[dict]:
    """One dict per group: name, shape, method, encoding, complete, missing_chunks, nbytes (stored flow)."""
    root = open_root(store)
    rows = []
    for name, group in sorted(root.groups()):
        if "flow" not in group:
            continue
        flow = group["flow"]
        missing = int((~present_chunks(flow)).sum())
        attrs = group.attrs
        rows.append({
            "name": name, "shape": tuple(flow.shape), "method": attrs.get("method"),
            "encoding": attrs.get("encoding"), "complete": bool(attrs.get("complete")) and missing == 0,
            "missing_chunks": missing, "nbytes": int(flow.nbytes_stored()),
            "ratio": flow.nbytes / max(1, flow.nbytes_stored()),
        })
    return rows


def open_dask(store: str, group: str):
    """Flow of one group as a dask array (N, 2, H, W) float32 pixels."""
    return open_flow_group(store, group).dask()


def open_xarray(store: str, group: str):
    """One group as an xarray Dataset: lazy ``flow`` (pair, component, y, x) and ``pose_rel`` (pair, target)."""
    import xarray as xr

    g = open_flow_group(store, group)
    coords = {"pair": np.arange(len(g)), "component": ["u", "v"], "target": list(POSE_FIELDS),
              "first": ("pair", g.pairs[:, 0]), "second": ("pair", g.pairs[:, 1])}
    return xr.Dataset({"flow": (("pair", "component", "y", "x"), g.dask()),
                       "pose_rel": (("pair", "target"), g.pose_rel)}, coords=coords, attrs=g.attrs)


def info_table(store: str) -> str:
    """A plain-text table of the store's groups (for ``lsvo flow info``)."""
    rows = list_groups(store)
    header = ("group", "pairs", "size", "method", "encoding", "complete", "MB", "ratio")
    lines = [header] + [(
        r["name"], str(r["shape"][0]), f"{r['shape'][3]}x{r['shape'][2]}", str(r["method"]), str(r["encoding"]),
        "yes" if r["complete"] else f"no ({r['missing_chunks']} chunks missing)" if r["missing_chunks"] else "no",
        f"{r['nbytes'] / 1e6:.1f}", f"{r['ratio']:.2f}",
    ) for r in rows]
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    text = [f"{store}: {len(rows)} groups"]
    text += ["  ".join(cell.ljust(width) for cell, width in zip(line, widths)).rstrip() for line in lines]
    return "\n".join(text)


def show_png(store: str, group: str, index: int, frame_store: str | None = None) -> bytes:
    """PNG of pair `index`: its first frame, second frame and Middlebury colour-wheel flow, top to bottom.

    frame_store: the frame store to take the images from (default: the one the group records).
    """
    import cv2

    from pipeline.flowcolor import flow_to_color
    from pipeline.frames import FrameStore

    g = open_flow_group(store, group)
    if not 0 <= index < len(g):
        raise InputError(f"{store}/{group}: pair {index} outside 0..{len(g) - 1}")
    flow, _ = g.read(index, index + 1)
    with FrameStore(frame_store or g.attrs["frame_store"]) as frames:
        rows = [np.flatnonzero(frames.frames == f) for f in g.pairs[index]]
        if any(r.size == 0 for r in rows):
            raise InputError(f"{frames.path}: lacks frames {g.pairs[index].tolist()} of {store}/{group}")
        images = frames.read([r[0] for r in rows])
    if images.shape[-1] == 1:
        images = np.repeat(images, 3, axis=-1)
    picture = np.concatenate([images[0], images[1], flow_to_color(flow[0])], axis=0)
    _, png = cv2.imencode(".png", cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    return png.tobytes()
