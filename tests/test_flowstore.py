"""Flow store: layout readable by plain zarr, exact pairs/pose_rel, chunking, resume, bad input, schedulers."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import zarr

from pipeline.datasets.sequence import RawSequence
from pipeline.errors import InputError
from pipeline.flowstore import (
    compute_store,
    info_table,
    list_groups,
    open_dask,
    open_flow_group,
    open_xarray,
    show_png,
)
from pipeline.frames import FrameStore, write_frame_store
from pipeline.geometry import pair_targets, target_to_pose, to_homogeneous

H, W = 16, 24
ROOT = Path(__file__).resolve().parents[1]


def toy_flow(first: np.ndarray, second: np.ndarray, method: str, gain: float = 1.0, nan_at: int = -1) -> np.ndarray:
    """A deterministic stand-in for a flow method: multiples of 1/4 px, exact in float16 and int16."""
    first, second = first.astype(np.float32), second.astype(np.float32)
    flow = np.stack([(second - first) / 4, np.round(first / 8) / 4], axis=1) * np.float32(gain)
    flow[first[:, 0, 0] == nan_at, 0, 0, 0] = np.nan  # pixel (0, 0) holds the source frame index
    return flow


def slow_toy_flow(first, second, method, **params):
    time.sleep(0.25)
    return toy_flow(first, second, method, **params)


def make_frame_store(folder: Path, name: str = "00", n: int = 12, size: tuple[int, int] = (H, W),
                     seed: int = 0, first_frame: int = 0) -> Path:
    """A tiny grey sequence of a moving random texture, through the project's frame-store writer."""
    rng = np.random.default_rng(seed)
    texture = (rng.random((size[0], size[1] + 2 * n)) * 255).astype(np.uint8)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in range(n):
        path = folder / f"{name}_{k:03d}.png"
        image = texture[:, 2 * k:2 * k + size[1]].copy()
        image[0, 0] = k  # lets the NaN test pick a frame
        cv2.imwrite(str(path), image)
        paths.append(path)
    poses = target_to_pose(np.array([[0.1 * k, 0.01 * k, 0.5 * k, 0.02 * k, 0.01 * k ** 2, -0.03 * k]
                                     for k in range(n)]))
    seq = RawSequence("toy", name, paths, np.arange(n) * 0.1, np.eye(3, 4), 10.0, poses, source=str(folder))
    out = folder / f"{name}.h5"
    write_frame_store(out, seq, size[1], size[0], color=False, frames=range(first_frame, n))
    return out


def variants_for(frame_store: Path, seq: str = "00", steps=(1, 2)) -> dict:
    n = len(FrameStore(frame_store))
    return {f"{seq}_d{s}": {"sequence": seq, "variant": f"d{s}", "step": s, "frames": list(range(0, n, s)),
                            "frame_store": str(frame_store), "blurred": False} for s in steps}


def expected_flow(frame_store: Path, frames: list[int], gain: float = 1.0) -> np.ndarray:
    with FrameStore(frame_store) as fs:
        images = fs.read(frames)[..., 0]
    return toy_flow(images[:-1], images[1:], "toy", gain)


@pytest.fixture()
def frames(tmp_path) -> Path:
    return make_frame_store(tmp_path / "frames", first_frame=1)  # source frames 1..11: rows != frame indices


def test_layout_pairs_pose_rel_and_chunks(tmp_path, frames):
    store = str(tmp_path / "toy.zarr")
    variants = variants_for(frames)
    summary = compute_store(store, variants, "toy", {"gain": 1.0}, chunk_size=4, progress=False, flow_fn=toy_flow)
    assert summary["chunks_computed"] == 3 + 2  # d1: 10 pairs, d2: 5 pairs
    assert summary["groups"]["00_d1"] == {"pairs": 10, "chunks": 3, "computed": 3, "status": "created",
                                          "complete": True}
    g = open_flow_group(store, "00_d1")
    assert len(g) == 10 and g.shape == (10, 2, H, W)
    assert g.chunk_bounds() == [(0, 4), (4, 8), (8, 10)]
    truth = expected_flow(frames, list(range(11)))
    flow, pose_rel = g.read(3, 9)  # across two chunk boundaries
    assert flow.dtype == np.float32 and pose_rel.dtype == np.float64
    np.testing.assert_array_equal(flow, truth[3:9])
    with FrameStore(frames) as fs:
        rows = np.stack([np.arange(10), np.arange(1, 11)], axis=1)
        np.testing.assert_array_equal(g.pairs, fs.frames[rows])
        np.testing.assert_array_equal(g.pose_rel, pair_targets(fs.poses, rows))
        poses = to_homogeneous(fs.poses)
    np.testing.assert_array_equal(g.pairs[:2], [[1, 2], [2, 3]])
    np.testing.assert_allclose(target_to_pose(pose_rel[0]), np.linalg.inv(poses[3]) @ poses[4], atol=1e-12)
    d2 = open_flow_group(store, "00_d2")
    np.testing.assert_array_equal(d2.pairs, [[1, 3], [3, 5], [5, 7], [7, 9], [9, 11]])
    np.testing.assert_array_equal(d2.read(0, 5)[0], expected_flow(frames, list(range(0, 11, 2))))
    assert g.attrs["method"] == "toy" and g.attrs["params"] == {"gain": 1.0} and g.attrs["complete"] is True
    assert g.attrs["encoding"] == "int16" and g.attrs["scale"] == 0.01 and g.attrs["size"] == [H, W]
    assert g.attrs["frame_store"] == str(frames) and len(g.attrs["frame_store_sha256"]) == 64

    plain = zarr.open_group(store, mode="r")["00_d1"]  # no project code
    assert plain.attrs["complete"] and plain["flow"].dtype == np.int16 and plain["flow"].chunks == (4, 2, H, W)
    np.testing.assert_array_equal(plain["flow"][:].astype(np.float32) * plain.attrs["scale"], truth)
    np.testing.assert_array_equal(plain["pose_rel"][:], g.pose_rel)
    root_meta = json.loads((Path(store) / "zarr.json").read_text())
    assert "00_d1/flow" in root_meta["consolidated_metadata"]["metadata"]


def test_fixed_point_rounding_float16_file_url_and_readers(tmp_path, frames):
    variants = variants_for(frames, steps=(1,))
    truth = expected_flow(frames, list(range(11)), gain=0.37)
    fixed = str(tmp_path / "fixed.zarr")
    compute_store(fixed, variants, "toy", {"gain": 0.37}, chunk_size=3, progress=False, flow_fn=toy_flow)
    np.testing.assert_allclose(open_flow_group(fixed, "00_d1").read(0, 10)[0], truth, rtol=0, atol=0.005 + 1e-5)
    store = f"file://{tmp_path / 'half.zarr'}"
    compute_store(store, variants, "toy", {"gain": 0.37}, chunk_size=3, dtype="float16", progress=False,
                  flow_fn=toy_flow)
    g = open_flow_group(store, "00_d1")
    assert g.attrs["encoding"] == "float16" and g.attrs["scale"] == 1.0
    assert zarr.open_group(str(tmp_path / "half.zarr"), mode="r")["00_d1/flow"].dtype == np.float16
    flow, _ = g.read(0, 10)
    np.testing.assert_array_equal(flow, truth.astype(np.float16).astype(np.float32))
    np.testing.assert_array_equal(open_dask(store, "00_d1").compute(), flow)
    ds = open_xarray(store, "00_d1")
    assert ds["flow"].dims == ("pair", "component", "y", "x")
    assert list(ds["target"].values) == ["tx", "ty", "tz", "a", "b", "c"]
    np.testing.assert_array_equal(ds["first"].values, np.arange(1, 11))
    np.testing.assert_array_equal(ds["flow"].isel(pair=slice(2, 5)).values, flow[2:5])
    [row] = list_groups(store)
    assert row["name"] == "00_d1" and row["shape"] == (10, 2, H, W) and row["complete"] and row["nbytes"] > 0
    assert row["method"] == "toy" and row["encoding"] == "float16" and row["missing_chunks"] == 0
    table = info_table(store).splitlines()
    assert table[0].endswith("1 groups")
    assert table[2].split()[:6] == ["00_d1", "10", f"{W}x{H}", "toy", "float16", "yes"]


def test_memory_url_threads_and_rerun_is_a_no_op(frames):
    store = "memory://flowstore-test.zarr"
    variants = variants_for(frames)
    compute_store(store, variants, "toy", {}, chunk_size=4, workers=2, progress=False, flow_fn=toy_flow)
    np.testing.assert_array_equal(open_flow_group(store, "00_d2").read(0, 5)[0],
                                  expected_flow(frames, list(range(0, 11, 2))))
    again = compute_store(store, variants, "toy", {}, chunk_size=4, progress=False, flow_fn=toy_flow)
    assert again["chunks_computed"] == 0 and {g["status"] for g in again["groups"].values()} == {"complete"}


def test_new_weights_at_the_same_path_recompute_the_group(tmp_path, frames, caplog):
    """A parameter naming a file (a FlowNet checkpoint) is identified by its content, not its path."""
    store, weights = str(tmp_path / "toy.zarr"), tmp_path / "weights.pt"
    variants = variants_for(frames, steps=(1,))
    flow_fn = lambda a, b, method, checkpoint: toy_flow(a, b, method)  # noqa: E731
    weights.write_bytes(b"old")
    compute_store(store, variants, "toy", {"checkpoint": str(weights)}, chunk_size=4, progress=False, flow_fn=flow_fn)
    again = compute_store(store, variants, "toy", {"checkpoint": str(weights)}, chunk_size=4, progress=False,
                          flow_fn=flow_fn)
    assert again["chunks_computed"] == 0
    weights.write_bytes(b"new")
    with caplog.at_level(logging.WARNING, logger="pipeline.flowstore"):
        summary = compute_store(store, variants, "toy", {"checkpoint": str(weights)}, chunk_size=4, progress=False,
                                flow_fn=flow_fn)
    assert summary["groups"]["00_d1"]["status"] == "recomputed" and "params_files_sha256 changed" in caplog.text


def test_changed_params_or_source_recompute_the_group(tmp_path, frames, caplog):
    store = str(tmp_path / "toy.zarr")
    variants = variants_for(frames, steps=(1,))
    compute_store(store, variants, "toy", {"gain": 1.0}, chunk_size=4, progress=False, flow_fn=toy_flow)
    with caplog.at_level(logging.WARNING, logger="pipeline.flowstore"):
        summary = compute_store(store, variants, "toy", {"gain": 2.0}, chunk_size=4, progress=False, flow_fn=toy_flow)
    assert summary["groups"]["00_d1"]["status"] == "recomputed" and summary["chunks_computed"] == 3
    assert "00_d1: recomputing the whole group, params changed" in caplog.text
    np.testing.assert_array_equal(open_flow_group(store, "00_d1").read(0, 10)[0],
                                  expected_flow(frames, list(range(11)), gain=2.0))
    other = make_frame_store(tmp_path / "frames", first_frame=1, seed=5)  # same path, new images
    assert other == frames
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="pipeline.flowstore"):
        summary = compute_store(store, variants, "toy", {"gain": 2.0}, chunk_size=4, progress=False, flow_fn=toy_flow)
    assert summary["groups"]["00_d1"]["status"] == "recomputed" and "frame_store_sha256 changed" in caplog.text
    np.testing.assert_array_equal(open_flow_group(store, "00_d1").read(0, 10)[0],
                                  expected_flow(frames, list(range(11)), gain=2.0))


def test_deleted_chunk_is_detected_and_recomputed(tmp_path, frames):
    store = str(tmp_path / "toy.zarr")
    variants = variants_for(frames, steps=(1,))
    compute_store(store, variants, "toy", {}, chunk_size=4, progress=False, flow_fn=toy_flow)
    opened = open_flow_group(store, "00_d1")
    (Path(store) / "00_d1" / "flow" / "c" / "1" / "0" / "0" / "0").unlink()
    with pytest.raises(InputError, match=r"00_d1/flow: chunks \[1\] are missing on disk"):
        open_flow_group(store, "00_d1")
    with pytest.raises(InputError, match="00_d1 pairs 4:8: a flow chunk is missing"):
        opened.read(4, 8)  # deleted after opening: the fill value gives it away
    assert list_groups(store)[0]["missing_chunks"] == 1 and not list_groups(store)[0]["complete"]
    summary = compute_store(store, variants, "toy", {}, chunk_size=4, progress=False, flow_fn=toy_flow)
    assert summary["groups"]["00_d1"]["status"] == "resumed" and summary["chunks_computed"] == 1
    np.testing.assert_array_equal(open_flow_group(store, "00_d1").read(0, 10)[0],
                                  expected_flow(frames, list(range(11))))


@pytest.mark.slow  # a kill drill: a child process computing on every core, SIGKILLed, then a rerun
def test_resume_after_sigkill_matches_an_uninterrupted_run(tmp_path, frames):
    variants = variants_for(frames)
    (tmp_path / "variants.json").write_text(json.dumps(variants))
    killed = tmp_path / "killed.zarr"
    script = (
        "import json, sys; sys.path.insert(0, sys.argv[1]);"
        "from test_flowstore import slow_toy_flow; from pipeline.flowstore import compute_store;"
        "compute_store(sys.argv[2], json.load(open(sys.argv[3])), 'toy', {'gain': 1.0}, chunk_size=2, workers=1,"
        " progress=False, flow_fn=slow_toy_flow)"
    )
    proc = subprocess.Popen([sys.executable, "-c", script, str(ROOT / "tests"), str(killed),
                             str(tmp_path / "variants.json")], cwd=ROOT)
    chunk_dir = killed / "00_d1" / "flow" / "c"
    deadline = time.monotonic() + 60
    while len(list(chunk_dir.glob("*/0/0/0"))) < 2 and proc.poll() is None:
        assert time.monotonic() < deadline, "no chunks written"
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    written = sum(1 for name in variants for f in (killed / name / "flow" / "c").glob("*/0/0/0") if f.is_file())
    assert 2 <= written < 5 + 3
    with pytest.raises(InputError, match="not complete"):
        open_flow_group(str(killed), "00_d1")
    (chunk_dir / "0" / "0" / "0").mkdir(parents=True, exist_ok=True)
    (chunk_dir / "0" / "0" / "0" / "0.1f2e.partial").write_bytes(b"half a chunk")  # as a killed write leaves
    summary = compute_store(str(killed), variants, "toy", {"gain": 1.0}, chunk_size=2, progress=False,
                            flow_fn=toy_flow)
    assert summary["groups"]["00_d1"]["status"] == "resumed"
    assert summary["chunks_computed"] == 5 + 3 - written
    assert not list(killed.rglob("*.partial"))
    clean = str(tmp_path / "clean.zarr")
    compute_store(clean, variants, "toy", {"gain": 1.0}, chunk_size=2, progress=False, flow_fn=toy_flow)
    for name in variants:
        a, b = open_flow_group(str(killed), name), open_flow_group(clean, name)
        np.testing.assert_array_equal(a.read(0, len(a))[0], b.read(0, len(b))[0])
        np.testing.assert_array_equal(a.pose_rel, b.pose_rel)
        np.testing.assert_array_equal(a.pairs, b.pairs)


def test_bad_input(tmp_path, frames):
    store = str(tmp_path / "bad.zarr")
    run = dict(method="toy", method_params={}, chunk_size=4, progress=False, flow_fn=toy_flow)
    variants = variants_for(frames, steps=(1,))
    missing = {"00_d1": {**variants["00_d1"], "frame_store": str(tmp_path / "nope.h5")}}
    with pytest.raises(InputError, match="nope.h5: frame store not found"):
        compute_store(store, missing, **run)
    big = make_frame_store(tmp_path / "big", name="01", size=(H + 2, W))
    mixed = {**variants, **variants_for(big, seq="01", steps=(1,))}
    with pytest.raises(InputError, match=f"01.h5: frames are {W}x{H + 2}, expected {W}x{H}"):
        compute_store(store, mixed, **run)
    with pytest.raises(InputError, match=f"frames are {W}x{H}, expected 300x94"):
        compute_store(store, variants, size=(94, 300), **run)
    with pytest.raises(InputError, match="unknown Dask scheduler 'thread'"):
        compute_store(store, variants, scheduler="thread", **run)
    with pytest.raises(InputError, match="unknown variant 'x1'"):
        compute_store(store, {"00_x1": {**variants["00_d1"], "variant": "x1"}}, **run)
    with pytest.raises(InputError, match="00_d1: flow of pair 3->4 .* NaN"):
        compute_store(store, variants, **{**run, "method_params": {"nan_at": 3}})
    compute_store(store, variants, **run)
    with pytest.raises(InputError, match=f"group 00_d1 holds {W}x{H} flow, this run's frame stores are {W}x{H + 2}"):
        compute_store(store, variants_for(big, seq="01", steps=(1,)), **run)
    with pytest.raises(InputError, match="no flow group '07_d1'"):
        open_flow_group(store, "07_d1")
    with pytest.raises(InputError, match="not a flow store"):
        open_flow_group(str(tmp_path / "absent.zarr"), "00_d1")


@pytest.mark.slow
def test_process_cluster_gives_the_same_store(tmp_path, frames):
    from distributed import LocalCluster

    variants = variants_for(frames)
    threads = str(tmp_path / "threads.zarr")
    compute_store(threads, variants, "toy", {}, chunk_size=4, progress=False, flow_fn=toy_flow)
    with LocalCluster(processes=True, n_workers=2, threads_per_worker=1, dashboard_address=None) as cluster:
        procs = str(tmp_path / "procs.zarr")
        summary = compute_store(procs, variants, "toy", {}, chunk_size=4, scheduler=cluster.scheduler_address,
                                progress=False, flow_fn=toy_flow)
    assert summary["chunks_computed"] == 5
    for name in variants:
        np.testing.assert_array_equal(open_flow_group(procs, name).read(0, len(open_flow_group(procs, name)))[0],
                                      open_flow_group(threads, name).read(0, len(open_flow_group(threads, name)))[0])


def test_show_png(tmp_path, frames):
    pytest.importorskip("pipeline.flow.encode")
    store = str(tmp_path / "toy.zarr")
    compute_store(store, variants_for(frames, steps=(1,)), "toy", {}, chunk_size=4, progress=False, flow_fn=toy_flow)
    png = show_png(store, "00_d1", 2)
    image = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert image.shape == (3 * H, W, 3)
    with FrameStore(frames) as fs:
        np.testing.assert_array_equal(image[:H, :, 0], fs.read([2])[0, :, :, 0])  # first frame on top
        np.testing.assert_array_equal(image[H:2 * H, :, 0], fs.read([3])[0, :, :, 0])


def test_a_variant_without_groups_gives_an_empty_store(tmp_path, frames):
    """d3 of a test-only dataset (kitti-mini): no groups, so a valid empty store, not an error."""
    store = str(tmp_path / "d3.zarr")
    summary = compute_store(store, {}, "toy", {}, chunk_size=4, progress=False, flow_fn=toy_flow)
    assert summary["groups"] == {} and summary["chunks_computed"] == 0
    assert list_groups(store) == []


def test_thread_limits_hold_whichever_thread_imports_torch_first():
    """A Dask worker's limit holds for torch and numba even when nothing had imported them yet (before,
    such a worker kept their defaults, and one racing another thread's torch import read a
    half-initialised module: the flow stage died in CI). Run in a fresh interpreter, racing an import."""
    code = ("import threading\n"
            "from pipeline.flowstore.compute import limit_threads\n"
            "racer = threading.Thread(target=__import__, args=('torch',)); racer.start()\n"
            "limit_threads(1); racer.join()\n"
            "import numba, torch\n"
            "print(torch.get_num_threads(), numba.get_num_threads())\n")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert result.stdout.split() == ["1", "1"]


def test_a_phase_group_holds_its_phase_pairs(tmp_path, frames):
    """A training variant's other phases (`train.phases: all`): group 00_d3.p1 holds pairs (1, 4), (4, 7), ...
    of its own flow; an entry whose name does not match its phase is refused."""
    from pipeline.variants import index_entry

    n = len(FrameStore(frames))
    variants = {"00_d3": index_entry("00", "d3", range(0, n, 3), frames),
                "00_d3.p1": index_entry("00", "d3", range(1, n, 3), frames, phase=1)}
    store = str(tmp_path / "toy.zarr")
    compute_store(store, variants, "toy", {"gain": 1.0}, chunk_size=4, progress=False, flow_fn=toy_flow)
    group = open_flow_group(store, "00_d3.p1")
    flow, _ = group.read(0, len(group))
    assert len(group) == len(range(1, n, 3)) - 1
    assert np.allclose(flow, expected_flow(frames, list(range(1, n, 3))), atol=0.01)
    with pytest.raises(InputError, match=r"00_d3.p2: unknown variant"):
        compute_store(str(tmp_path / "bad.zarr"), {"00_d3.p2": variants["00_d3.p1"]}, "toy", {"gain": 1.0},
                      chunk_size=4, progress=False, flow_fn=toy_flow)
