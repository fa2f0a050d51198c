"""Filling a flow store: one Dask task per chunk over all groups of a run, resumable after a kill.

A run (1) validates the variants and their frame stores, (2) creates, resumes or recreates each
group (recreating when the source checksum, method, parameters, encoding, chunking or pairs
changed), marks touched groups incomplete and consolidates, (3) computes the missing chunks,
each task writing its own chunk region (no lock, no `to_zarr`), and (4) marks a group complete
once every chunk of it is in the store, then consolidates again.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

import pipeline
from pipeline.errors import InputError
from pipeline.flow import METHODS
from pipeline.flowstore.layout import (
    CODEC,
    DEFAULT_ENCODING,
    ENCODINGS,
    LAYOUT,
    POSE_FIELDS,
    clean_partials,
    consolidate,
    encode,
    frame_store_checksum,
    open_root,
    present_chunks,
    value_limit,
    zarr_store,
)
from pipeline.frames import FrameStore
from pipeline.geometry import pair_targets
from pipeline.io import interactive, sha256_file
from pipeline.variants import group_name

log = logging.getLogger(__name__)

FlowFn = Callable[..., np.ndarray]
# group attrs that must match for a resume to keep the chunks already written
SPEC_KEYS = ("method", "params", "params_files_sha256", "encoding", "scale", "chunk_size", "size",
             "frame_store_sha256")
ARRAYS = ("flow", "pairs", "pose_rel")
VARIANT_NAME = re.compile(r"^d(\d+)(blur)?$")


@dataclass(frozen=True)
class GroupPlan:
    """Everything needed to create one group and its chunk tasks."""

    name: str
    entry: dict
    frame_store: str
    rows: np.ndarray  # (N, 2) frame-store rows of each pair
    pairs: np.ndarray  # (N, 2) source frame indices
    pose_rel: np.ndarray  # (N, 6)
    size: tuple[int, int]
    checksum: str


@dataclass(frozen=True)
class ChunkJob:
    """One task: compute pairs [start, stop) of a group and write them as chunk `index`."""

    store: str
    group: str
    index: int
    start: int
    stop: int
    frame_store: str
    rows: np.ndarray  # (stop - start, 2)
    pairs: np.ndarray  # (stop - start, 2), for error messages
    method: str
    params: dict
    encoding: str


def compute_store(
    store: str,
    variants: dict,
    method: str,
    method_params: dict,
    chunk_size: int = 64,
    dtype: str = DEFAULT_ENCODING,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool = True,
    flow_fn: FlowFn | None = None,
    size: tuple[int, int] | None = None,
) -> dict:
    """Compute the flow of every pair of `variants` into the Zarr store `store` (path or fsspec URL).

    variants: the variants index ``{"<seq>_<variant>": {"sequence", "variant", "step", "frames",
    "frame_store", "blurred"}}``, possibly filtered; pairs are consecutive entries of ``frames``.
    method, method_params: passed to ``flow_fn(first, second, method, **method_params)``, which maps
    uint8 (B, H, W[, 3]) batches to float32 (B, 2, H, W) pixels (default `pipeline.flow.compute_flow`).
    dtype: the encoding, "int16" (fixed point, 0.01 px steps, +-327.67 px) or "float16".
    scheduler: None (local threads), "processes" (a LocalCluster of spawned processes) or the
    address of any Dask cluster ("tcp://host:port"; its workers must reach the store and frame stores).
    workers: threads or processes of a local scheduler (default: one per core; one for a method whose
    record is `serial`, as FlowNet's: its batched inference is parallel already, and its results changed
    in a few int16 roundings between runs when two threads ran it at once).
    size: the expected (H, W) of all frame stores. Returns a summary of what was computed.
    """
    if dtype not in ENCODINGS:
        raise InputError(f"{store}: unknown flow encoding {dtype!r} (choose from {', '.join(ENCODINGS)})")
    if chunk_size < 1:
        raise InputError(f"{store}: chunk size must be positive, got {chunk_size}")
    if scheduler not in (None, "processes") and "://" not in str(scheduler):
        raise InputError(f"unknown Dask scheduler {scheduler!r} (None, 'processes' or an address 'tcp://host:port')")
    if scheduler is not None and str(store).startswith("memory://"):
        raise InputError(f"{store}: an in-memory store needs the local threaded scheduler, not {scheduler!r}")
    started = time.perf_counter()
    params = _jsonable(method_params)
    plans = plan_groups(variants, size)
    if not plans:  # e.g. d3 of a dataset without training sequences: a valid store with no groups
        log.warning("%s: no groups of this variant in the dataset; writing an empty store", store)
    clean_partials(store)
    root = open_root(store, mode="a")
    root.attrs.update({"layout": LAYOUT})
    _check_sizes_against_store(root, store, plans)

    spec = {"method": method, "params": params, "params_files_sha256": params_files_sha256(params),
            "encoding": dtype, "scale": ENCODINGS[dtype][1], "chunk_size": chunk_size}
    jobs: list[ChunkJob] = []
    summary: dict = {"store": str(store), "method": method, "groups": {}}
    for plan in plans:
        status, missing = _prepare_group(root, store, plan, spec)
        summary["groups"][plan.name] = {"pairs": len(plan.pairs), "chunks": -(-len(plan.pairs) // chunk_size),
                                        "computed": len(missing), "status": status}
        jobs += [_job(store, plan, spec, index) for index in missing]
    consolidate(store)

    log.info("%s: computing %d chunks of %d groups with %s", store, len(jobs), len(plans), method)
    if workers is None and method in METHODS and METHODS[method].serial:
        workers = 1
    try:
        timings = _run(jobs, flow_fn, scheduler, workers, progress)
    finally:
        complete = _mark_complete(root, plans)
        consolidate(store)
    for name, row in summary["groups"].items():
        row["complete"] = name in complete
    summary.update({
        "chunks_computed": len(jobs),
        "seconds": time.perf_counter() - started,
        **{key: float(sum(t[key] for t in timings)) for key in ("read_seconds", "flow_seconds", "write_seconds")},
    })
    return summary


def plan_groups(variants: dict, size: tuple[int, int] | None = None) -> list[GroupPlan]:
    """Validate a variants index and its frame stores; pairs, pose targets and checksums per group.

    Raises InputError for a malformed or unknown variant, a missing frame store, rows out of range,
    or frame stores whose (H, W) differ from each other or from `size`.
    """
    plans, checksums = [], {}
    expected = tuple(size) if size is not None else None
    for name, entry in variants.items():
        _check_entry(name, entry)
        path = str(entry["frame_store"])
        with FrameStore(path) as frames:
            if expected is None:
                expected = frames.size
            elif frames.size != expected:
                raise InputError(f"{path}: frames are {frames.size[1]}x{frames.size[0]}, expected "
                                 f"{expected[1]}x{expected[0]} like the other groups of this flow store")
            order = np.asarray(entry["frames"], dtype=np.int64)
            if order.min() < 0 or order.max() >= len(frames):
                raise InputError(f"{path}: variant {name} uses rows outside 0..{len(frames) - 1}")
            rows = np.stack([order[:-1], order[1:]], axis=1)
            if path not in checksums:
                checksums[path] = frame_store_checksum(frames.images, frames.poses)
            plans.append(GroupPlan(name, entry, path, rows, frames.frames[rows].astype(np.int64),
                                   pair_targets(frames.poses, rows), frames.size, checksums[path]))
    return plans


def _check_entry(name: str, entry: dict) -> None:
    keys = ("sequence", "variant", "step", "frames", "frame_store")
    missing = [k for k in keys if k not in entry]
    if missing:
        raise InputError(f"variants index entry {name}: lacks {', '.join(missing)}")
    match = VARIANT_NAME.match(str(entry["variant"]))
    if (match is None or int(match[1]) != int(entry["step"]) or bool(match[2]) != bool(entry.get("blurred", False))
            or name != group_name(str(entry["sequence"]), str(entry["variant"]), int(entry.get("phase", 0)))):
        raise InputError(f"variants index entry {name}: unknown variant {entry['variant']!r} "
                         f"(expected d<step>[blur] named <sequence>_<variant>[.p<phase>], step {entry['step']})")
    if len(entry["frames"]) < 2:
        raise InputError(f"variants index entry {name}: needs at least 2 frames for a flow pair")


def _check_sizes_against_store(root: zarr.Group, store: str, plans: list[GroupPlan]) -> None:
    """All groups of one store share (H, W): groups already there must match this run's frames."""
    names = {p.name for p in plans}
    for name, group in root.groups():
        if name not in names and "flow" in group and tuple(group["flow"].shape[2:]) != plans[0].size:
            h, w = plans[0].size
            raise InputError(f"{store}: group {name} holds {group['flow'].shape[3]}x{group['flow'].shape[2]} "
                             f"flow, this run's frame stores are {w}x{h}")


def _prepare_group(root: zarr.Group, store: str, plan: GroupPlan, spec: dict) -> tuple[str, list[int]]:
    """Create, resume or recreate a group; returns its status and the indices of missing chunks."""
    want = {**spec, "size": list(plan.size), "frame_store_sha256": plan.checksum}
    status = "created"
    if plan.name in root:
        group = root[plan.name]
        have = dict(group.attrs)
        changed = [k for k in SPEC_KEYS if have.get(k) != want[k]]
        small_ok = all(name in group and present_chunks(group[name]).all() for name in ARRAYS[1:])
        if "flow" not in group or not small_ok:
            changed.append("arrays (incomplete)")
        elif not changed and not np.array_equal(group["pairs"][:], plan.pairs):
            changed = ["pairs"]
        if not changed:
            flow = group["flow"]
            missing = np.flatnonzero(~present_chunks(flow)).tolist()
            if missing or not have.get("complete"):
                group.attrs["complete"] = False
                log.info("%s/%s: resuming, %d of %d chunks missing", store, plan.name, len(missing),
                         flow.cdata_shape[0])
                return "resumed", missing
            log.info("%s/%s: complete, nothing to compute", store, plan.name)
            return "complete", []
        log.warning("%s/%s: recomputing the whole group, %s changed", store, plan.name, ", ".join(changed))
        del root[plan.name]
        status = "recomputed"
    n = len(plan.pairs)
    h, w = plan.size
    dtype, scale, fill = ENCODINGS[spec["encoding"]]
    attrs = {
        **want, "units": f"pixels at the stored resolution {w}x{h}; u (x, right) then v (y, down), first -> second",
        "sequence": str(plan.entry["sequence"]), "variant": str(plan.entry["variant"]),
        "step": int(plan.entry["step"]), "blurred": bool(plan.entry.get("blurred", False)),
        "frame_store": plan.frame_store, "pose_fields": list(POSE_FIELDS), "version": pipeline.__version__,
        "complete": False,
    }
    group = root.create_group(plan.name, attributes=attrs)
    group.create_array("flow", shape=(n, 2, h, w), chunks=(spec["chunk_size"], 2, h, w), dtype=dtype,
                       compressors=CODEC, fill_value=fill, dimension_names=("pair", "component", "y", "x"))
    group.create_array("pairs", data=plan.pairs, fill_value=-1, dimension_names=("pair", "frame"))
    group.create_array("pose_rel", data=plan.pose_rel, fill_value=float("nan"), dimension_names=("pair", "target"))
    return status, list(range(-(-n // spec["chunk_size"])))


def _job(store: str, plan: GroupPlan, spec: dict, index: int) -> ChunkJob:
    start = index * spec["chunk_size"]
    stop = min(start + spec["chunk_size"], len(plan.pairs))
    return ChunkJob(str(store), plan.name, index, start, stop, plan.frame_store, plan.rows[start:stop],
                    plan.pairs[start:stop], spec["method"], spec["params"], spec["encoding"])


def _mark_complete(root: zarr.Group, plans: list[GroupPlan]) -> list[str]:
    """Set ``complete`` on every planned group whose chunks are all in the store."""
    done = []
    for plan in plans:
        group = root[plan.name]
        if present_chunks(group["flow"]).all():
            if not group.attrs.get("complete"):
                group.attrs["complete"] = True
            done.append(plan.name)
    return done


def compute_chunk(job: ChunkJob, flow_fn: FlowFn | None = None, threads: int | None = None) -> dict:
    """Task body: read the frames of a chunk, compute and check its flow, write its region directly."""
    if threads is not None:
        limit_threads(threads)
    if flow_fn is None:
        from pipeline.flow import compute_flow as flow_fn
    t0 = time.perf_counter()
    with FrameStore(job.frame_store) as frames:
        needed, inverse = np.unique(job.rows, return_inverse=True)
        images = frames.read(needed)
    if images.shape[-1] == 1:
        images = images[..., 0]
    inverse = inverse.reshape(job.rows.shape)
    first, second = images[inverse[:, 0]], images[inverse[:, 1]]
    t1 = time.perf_counter()
    flow = np.asarray(flow_fn(first, second, job.method, **job.params))
    t2 = time.perf_counter()
    expected = (len(job.rows), 2) + first.shape[1:3]
    where = f"{job.store}/{job.group}"
    if flow.shape != expected:
        raise InputError(f"{where}: flow method {job.method} returned shape {flow.shape}, expected {expected}")
    peak = np.abs(flow).reshape(len(flow), -1).max(axis=1)  # NaN or inf where a field has them
    if not np.isfinite(peak).all():
        a, b = job.pairs[np.argmax(~np.isfinite(peak))]
        raise InputError(f"{where}: flow of pair {a}->{b} (method {job.method}) has NaN or inf values")
    limit = value_limit(job.encoding) * ENCODINGS[job.encoding][1]
    if peak.max() > limit:
        log.warning("%s: %d pairs of chunk %d exceed +-%g px and were clipped", where, (peak > limit).sum(), job.index,
                    limit)
    array = zarr.open_array(zarr_store(job.store), path=f"{job.group}/flow", mode="r+")
    array[job.start:job.stop] = encode(flow, job.encoding)
    return {"read_seconds": t1 - t0, "flow_seconds": t2 - t1, "write_seconds": time.perf_counter() - t2}


_THREADS_LOCK = threading.Lock()


def limit_threads(n: int) -> None:
    """Give OpenCV, torch and numba `n` threads each, so that Dask's workers do not oversubscribe cores.

    OpenCV's and torch's settings are per process (set once, under a lock); numba's is per thread.
    torch and numba are imported here, not looked up in sys.modules: a worker whose task ran before
    another thread had imported them kept their default thread counts (results that depend on which
    thread got there first), and one that looked while another thread was importing torch read a
    half-initialised module ('has no attribute get_num_threads', seen in CI). An import under way in
    another thread is waited for.
    """
    import cv2
    import numba
    import torch

    # numba first: launching its thread pool resets the calling thread's OpenMP thread count, which is
    # torch's (torch 2.13 read 2 after set_num_threads(1) then numba.set_num_threads(1)).
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    with _THREADS_LOCK:
        if cv2.getNumThreads() != n:
            cv2.setNumThreads(n)
        if torch.get_num_threads() != n:
            torch.set_num_threads(n)


@contextlib.contextmanager
def _restored_threads() -> Iterator[None]:
    """Put the calling process's OpenCV and torch thread counts back after a threaded run."""
    import cv2
    import torch

    saved_cv2 = cv2.getNumThreads()
    saved_torch = torch.get_num_threads()
    try:
        yield
    finally:
        cv2.setNumThreads(saved_cv2)
        torch.set_num_threads(saved_torch)


def _run(jobs: list[ChunkJob], flow_fn: FlowFn | None, scheduler: str | None, workers: int | None,
         progress: bool) -> list[dict]:
    """Run the chunk tasks as one Dask graph: local threads, a process LocalCluster or a remote cluster."""
    import dask

    if not jobs:
        return []
    cores = os.cpu_count() or 1
    show = progress and interactive()
    if scheduler is None:
        workers = workers or cores
        tasks = [dask.delayed(compute_chunk, pure=False)(job, flow_fn, max(1, cores // workers)) for job in jobs]
        with _restored_threads(), _progress_bar(show):
            return list(dask.compute(*tasks, scheduler="threads", num_workers=workers))
    from distributed import Client, LocalCluster
    from distributed import progress as distributed_progress

    with contextlib.ExitStack() as stack:
        if scheduler == "processes":
            workers = workers or cores
            with dask.config.set({"distributed.worker.multiprocessing-method": "spawn"}):
                cluster = stack.enter_context(LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                                           dashboard_address=None))
            client = stack.enter_context(Client(cluster))
            threads = max(1, cores // workers)
        else:
            client = stack.enter_context(Client(scheduler))
            threads = 1
        tasks = [dask.delayed(compute_chunk, pure=False)(job, flow_fn, threads) for job in jobs]
        futures = client.compute(tasks)
        if show:
            distributed_progress(futures)
        return client.gather(futures)


@contextlib.contextmanager
def _progress_bar(show: bool) -> Iterator[None]:
    if not show:
        yield
        return
    from dask.diagnostics import ProgressBar

    with ProgressBar(out=sys.stderr):
        yield


def params_files_sha256(params: dict) -> dict:
    """sha256 of every method parameter that names an existing file (e.g. a FlowNet checkpoint), so
    that new weights at the same path recompute the groups instead of resuming on stale flow."""
    return {key: sha256_file(Path(value)) for key, value in sorted(params.items())
            if isinstance(value, str) and Path(value).is_file()}


def _jsonable(params: dict) -> dict:
    """Method parameters as they read back from JSON attributes (tuples -> lists), for comparisons."""
    try:
        return json.loads(json.dumps(params or {}, sort_keys=True))
    except TypeError as exc:
        raise InputError(f"flow method parameters must be JSON values: {exc}") from None
