"""Training and prediction on tiny flow stores written with plain zarr in the flow store layout:
loader order, resume == uninterrupted (bit-exact on CPU), determinism, checkpoints, trajectories,
bad input."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr
from conftest import busy_cpus, train_config

from pipeline.datasets.kitti import read_poses
from pipeline.errors import InputError
from pipeline.flowstore import open_flow_group
from pipeline.geometry import pose_to_target, target_to_pose, trajectory_from_targets
from pipeline.schedule import learning_rate
from pipeline.vo.checkpoints import load_checkpoint, without_wall_time
from pipeline.vo.device import cpu_has_native_bf16
from pipeline.vo.loader import (
    ChunkLoader,
    batch_transform,
    data_identity,
    mirror_pairs,
    open_sources,
    prefetch,
    split_chunks,
)
from pipeline.vo.predict import Predictor, predict_targets, predict_to_file, predict_trajectory
from pipeline.vo.train import train

H, W = 40, 56  # the smallest round size both networks accept
CHUNK = 4


def write_store(path: Path, groups: dict[str, int], size: tuple[int, int] = (H, W), seed: int = 0) -> str:
    """Groups of n pairs: flow u = 2 tz + noise, v = 10 a; pose_rel[:, 0] holds each pair's global index."""
    rng = np.random.default_rng(seed)
    root = zarr.open_group(str(path), mode="a", zarr_format=3)
    offset = 0
    for name, n in groups.items():
        motion = rng.uniform(-1, 1, size=(n, 6)) * [0.1, 0.05, 1.0, 0.05, 0.02, 0.02]
        motion[:, 0] = offset + np.arange(n)
        flow = np.empty((n, 2, *size), np.float32)
        flow[:, 0] = 2 * motion[:, 2, None, None] + rng.normal(0, 0.1, (n, *size))
        flow[:, 1] = 10 * motion[:, 3, None, None]
        group = root.create_group(name)
        group.create_array("flow", data=flow.astype(np.float16), chunks=(CHUNK, 2, *size))
        group.create_array("pairs", data=np.stack([np.arange(n), np.arange(1, n + 1)], axis=1).astype(np.int64))
        group.create_array("pose_rel", data=motion)
        group.attrs.update(complete=True, encoding="float16", scale=1.0, sequence=name.split("_")[0])
        offset += n
    return str(path)


@pytest.fixture
def store(tmp_path: Path) -> str:
    return write_store(tmp_path / "bf.zarr", {"00_d1": 14, "01_d1": 10})


class Spy:
    """A flow group that records its reads."""

    def __init__(self, group):
        self.group, self.reads = group, []

    def __getattr__(self, name):
        return getattr(self.group, name)

    def read(self, start: int, stop: int):
        self.reads.append((start, stop))
        return self.group.read(start, stop)


def loader_for(store: str, shuffle: bool = True, seed: int = 0, batch_size: int = 5, buffer_chunks: int = 2):
    sources = [(store, "00_d1"), (store, "01_d1")]
    groups = [Spy(g) for g in open_sources(sources)]
    train_chunks, _ = split_chunks(groups, [name for _, name in sources], ())
    transform = batch_transform("raw", 1.0, "euler", 32.0)
    loader = ChunkLoader(groups, train_chunks, batch_size, transform, shuffle=shuffle, seed=seed,
                         buffer_chunks=buffer_chunks)
    return loader, groups


def indices(batches) -> list[list[int]]:
    return [y[:, 0].round().int().tolist() for _, y in batches]


def test_loader_every_sample_once_chunk_reads(store):
    loader, groups = loader_for(store)
    assert len(loader) == 5 and loader.samples == 24
    batches = indices(loader.epoch(0))
    assert [len(b) for b in batches] == [5, 5, 5, 5, 4]
    assert sorted(i for b in batches for i in b) == list(range(24))
    # whole stored chunks, each read exactly once
    assert sorted(groups[0].reads) == [(0, 4), (4, 8), (8, 12), (12, 14)]
    assert sorted(groups[1].reads) == [(0, 4), (4, 8), (8, 10)]
    # the first window (two chunks, shuffled within) gives the first batch
    first_two = loader.chunk_order(0)[:2]
    window = {[0, 14][c.source] + i for c in first_two for i in range(c.start, c.stop)}
    assert set(batches[0]) <= window


def test_loader_deterministic_per_seed_and_differs_across_epochs(store):
    a, b = loader_for(store, seed=5)[0], loader_for(store, seed=5)[0]
    assert indices(a.epoch(3)) == indices(b.epoch(3))
    assert indices(a.epoch(0)) != indices(a.epoch(1))
    assert indices(a.epoch(0)) != indices(loader_for(store, seed=6)[0].epoch(0))
    assert a.chunk_order(0) != a.chunk_order(1)


def test_loader_without_shuffle_is_in_order(store):
    loader, _ = loader_for(store, shuffle=False, batch_size=7)
    assert [i for b in indices(loader.epoch(0)) for i in b] == list(range(24))


def test_loader_values_are_the_stored_flow_scaled(store):
    groups = open_sources([(store, "01_d1")])
    loader = ChunkLoader(groups, split_chunks(groups, ["01_d1"], ())[0], 10, batch_transform("raw", 0.5, "quaternion", 32.0))
    (x, y), = list(loader.epoch())
    flow, pose_rel = open_flow_group(store, "01_d1").read(0, 10)
    np.testing.assert_array_equal(x.numpy(), flow * 0.5)
    np.testing.assert_allclose(y.numpy(), pose_to_target(target_to_pose(pose_rel), "quaternion"), rtol=1e-6)


def test_prefetch_reraises_errors_and_stops():
    def broken():
        yield 1
        raise OSError("disk gone")

    items = prefetch(broken())
    assert next(items) == 1
    with pytest.raises(OSError, match="disk gone"):
        next(items)
    assert list(prefetch(iter(range(50)), depth=1)) == list(range(50))


def test_validation_splits(store):
    groups = open_sources([(store, "00_d1"), (store, "01_d1")])
    train_chunks, val = split_chunks(groups, ["00_d1", "01_d1"], val_sequences=("01",))
    assert {c.source for c in train_chunks} == {0} and len(val) == 3 and {c.source for c in val} == {1}
    train_chunks, val = split_chunks(groups, ["00_d1", "01_d1"], val_sequences=())
    assert val == [] and len(train_chunks) == 7
    with pytest.raises(InputError, match="no training data"):
        split_chunks(groups, ["00_d1", "01_d1"], val_sequences=("00", "01"))


def weights(path: Path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path).model


# mirror off: the store's flow is not a camera's (u = 2 tz, pose_rel[:, 0] an index), so a mirrored pair is noise
CONFIG = train_config("lsvo", epochs=2, batch_size=4, lr=1e-4, lr_schedule="constant", seed=0, val_sequences=("01",),
                      buffer_chunks=2, flow_scale=1 / 255, beta=20.0, mirror=False)


def test_resume_equals_uninterrupted_and_is_deterministic(store, tmp_path):
    sources = [(store, "00_d1"), (store, "01_d1")]
    straight = train(sources, tmp_path / "a", CONFIG, num_threads=1)
    first = train(sources, tmp_path / "c", dataclasses.replace(CONFIG, epochs=1), num_threads=1)
    assert without_wall_time(first) == without_wall_time(straight[:1])  # same seed and data: same metrics
    assert load_checkpoint(tmp_path / "c" / "model.pt").epoch == 1
    assert not (tmp_path / "c" / "model.resume.pt").exists()  # a finished run leaves no resume point
    resumed = train(sources, tmp_path / "c", CONFIG, num_threads=1)  # more epochs at a constant rate: from model.pt
    assert without_wall_time(resumed) == without_wall_time(straight)
    a, c = weights(tmp_path / "a" / "model.pt"), weights(tmp_path / "c" / "model.pt")
    assert a.keys() == c.keys() and all(torch.equal(a[k], c[k]) for k in a)
    # the whole file: what DVC hashes (a resumed training reruns no prediction)
    assert (tmp_path / "a" / "model.pt").read_bytes() == (tmp_path / "c" / "model.pt").read_bytes()
    other = train(sources, tmp_path / "d", dataclasses.replace(CONFIG, seed=1, epochs=1), num_threads=1)
    assert other[0]["train_loss"] != straight[0]["train_loss"]


@pytest.mark.parametrize("schedule", ["constant", "cosine"])
def test_interrupted_mid_epoch_resumes_from_last_checkpoint(store, tmp_path, monkeypatch, schedule):
    sources = [(store, "00_d1")]
    config = dataclasses.replace(CONFIG, arch="stvo", val_sequences=(), epochs=3, lr_schedule=schedule)
    straight = train(sources, tmp_path / "a", config, num_threads=1)
    real = ChunkLoader.batches

    def crash_in_epoch_2(self, epoch=0):
        for k, batch in enumerate(real(self, epoch)):
            if epoch == 1 and k == 2:
                raise KeyboardInterrupt
            yield batch

    monkeypatch.setattr(ChunkLoader, "batches", crash_in_epoch_2)
    with pytest.raises(KeyboardInterrupt):
        train(sources, tmp_path / "b", config, num_threads=1, checkpoint_seconds=0)
    # killed mid-run: the resume point beside the output, no model.pt (as DVC leaves a stage it reruns)
    assert load_checkpoint(tmp_path / "b" / "model.resume.pt").epoch == 1
    assert not (tmp_path / "b" / "model.pt").exists()
    assert not list((tmp_path / "b").glob("*partial*"))
    with open(tmp_path / "b" / "log.csv") as handle:
        logged = [{"seconds": float(row["seconds"])} for row in csv.DictReader(handle)]
    monkeypatch.setattr(ChunkLoader, "batches", real)
    resumed = train(sources, tmp_path / "b", config, num_threads=1)
    assert without_wall_time(resumed) == without_wall_time(straight)
    assert resumed[0]["seconds"] == logged[0]["seconds"]  # the resumed epoch keeps the wall time log.csv had
    assert not (tmp_path / "b" / "model.resume.pt").exists()
    a, b = weights(tmp_path / "a" / "model.pt"), weights(tmp_path / "b" / "model.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert (tmp_path / "a" / "model.pt").read_bytes() == (tmp_path / "b" / "model.pt").read_bytes()


def test_resume_point_before_model_pt_and_a_stale_one_ignored(store, tmp_path, monkeypatch, caplog):
    """A run extending a finished model.pt and killed in its last epoch resumes from its resume point, not
    from model.pt; a resume point of another configuration is ignored (model.pt's run goes on)."""
    sources = [(store, "00_d1")]
    config = dataclasses.replace(CONFIG, arch="stvo", val_sequences=(), epochs=3)
    straight = tmp_path / "a" / "model.pt"
    train(sources, straight.parent, config, num_threads=1)
    run = tmp_path / "b"
    train(sources, run, dataclasses.replace(config, epochs=1), num_threads=1)
    real = ChunkLoader.batches

    def crash_in_epoch_3(self, epoch=0):
        if epoch == 2:
            raise KeyboardInterrupt
        yield from real(self, epoch)

    monkeypatch.setattr(ChunkLoader, "batches", crash_in_epoch_3)
    with pytest.raises(KeyboardInterrupt):
        train(sources, run, config, num_threads=1, checkpoint_seconds=0)
    monkeypatch.setattr(ChunkLoader, "batches", real)
    assert (load_checkpoint(run / "model.pt").epoch, load_checkpoint(run / "model.resume.pt").epoch) == (1, 2)
    with caplog.at_level("INFO"):
        train(sources, run, config, num_threads=1)
    assert "model.resume.pt: resuming after epoch 2" in caplog.text
    assert (run / "model.pt").read_bytes() == straight.read_bytes() and not (run / "model.resume.pt").exists()

    other = tmp_path / "c"
    train(sources, other, dataclasses.replace(config, lr=1e-2, epochs=1), num_threads=1)
    (other / "model.pt").rename(run / "model.resume.pt")
    caplog.clear()
    with caplog.at_level("INFO"):
        train(sources, run, config, num_threads=1)
    assert "model.resume.pt: written with another configuration" in caplog.text
    assert "model.pt: resuming after epoch 3" in caplog.text  # nothing left to train
    assert (run / "model.pt").read_bytes() == straight.read_bytes()
    assert (run / "model.resume.pt").exists()  # not this run's: left as it was


def test_killed_before_the_rename_publishes_the_last_resume_point(store, tmp_path, monkeypatch):
    """Killed between writing the last epoch's resume point and renaming it to model.pt: the rerun renames it
    and trains nothing."""
    import pipeline.vo.train

    sources = [(store, "00_d1")]
    config = dataclasses.replace(CONFIG, arch="stvo", val_sequences=(), epochs=1)
    train(sources, tmp_path / "a", config, num_threads=1)
    run = tmp_path / "b"
    run.mkdir()
    for name, target in (("model.pt", "model.resume.pt"), ("log.csv", "log.csv")):
        (run / target).write_bytes((tmp_path / "a" / name).read_bytes())
    monkeypatch.setattr(pipeline.vo.train, "_train_epoch", lambda *args: pytest.fail("trained again"))
    history = train(sources, run, config, num_threads=1)
    assert [row["epoch"] for row in history] == [1]
    assert sorted(p.name for p in run.iterdir()) == ["log.csv", "model.pt"]
    assert (run / "model.pt").read_bytes() == (tmp_path / "a" / "model.pt").read_bytes()


def test_checkpoints_are_written_at_most_every_checkpoint_seconds_and_after_the_last_epoch(store, tmp_path,
                                                                                           monkeypatch):
    import pipeline.vo.train

    sources = [(store, "00_d1")]
    config = dataclasses.replace(CONFIG, arch="stvo", val_sequences=(), epochs=3)
    saves = []
    real = pipeline.vo.train.save_checkpoint
    monkeypatch.setattr(pipeline.vo.train, "save_checkpoint", lambda path, state: (saves.append(state.epoch),
                                                                                   real(path, state)))
    history = train(sources, tmp_path / "a", config, num_threads=1, checkpoint_seconds=3600)
    assert saves == [3]
    train(sources, tmp_path / "b", config, num_threads=1, checkpoint_seconds=0)
    assert saves == [3, 1, 2, 3]
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["log.csv", "model.pt"]  # the last one renamed
    assert len(history) == 3 and len((tmp_path / "a" / "log.csv").read_text().splitlines()) == 4
    a, b = weights(tmp_path / "a" / "model.pt"), weights(tmp_path / "b" / "model.pt")
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert (tmp_path / "a" / "model.pt").read_bytes() == (tmp_path / "b" / "model.pt").read_bytes()


def test_cosine_schedule_decays_per_batch_and_ties_the_weights_to_the_epochs(store, tmp_path):
    sources = [(store, "00_d1")]
    config = dataclasses.replace(CONFIG, arch="stvo", val_sequences=(), epochs=2, lr=1e-3, lr_schedule="cosine")
    train(sources, tmp_path / "a", config, num_threads=1)
    state = load_checkpoint(tmp_path / "a" / "model.pt")
    total = 2 * math.ceil(14 / config.batch_size)  # two epochs of 00_d1's 14 pairs
    last = state.optimizer["param_groups"][0]["lr"]
    assert last == pytest.approx(learning_rate(1e-3, "cosine", total - 1, total)) and last < 1e-4
    data = [{"x": 1}]
    assert config.digest(sources, data) != dataclasses.replace(config, epochs=3).digest(sources, data)
    constant = dataclasses.replace(config, lr_schedule="constant")
    assert constant.digest(sources, data) == dataclasses.replace(constant, epochs=3).digest(sources, data)
    with pytest.raises(InputError, match="unknown learning-rate schedule"):
        train(sources, tmp_path / "b", dataclasses.replace(config, lr_schedule="linear"), num_threads=1)


def test_log_csv_and_checkpoint_contents(store, tmp_path):
    config = dataclasses.replace(CONFIG, epochs=3, rotation="quaternion", pose_loss="published", flow_scale=0.1)
    history = train([(store, "00_d1"), (store, "01_d1")], tmp_path / "run", config, num_threads=1)
    with open(tmp_path / "run" / "log.csv") as handle:
        rows = list(csv.DictReader(handle))
    assert list(rows[0]) == ["epoch", "train_loss", "train_pose", "train_flow", "val_loss", "val_pose", "val_flow",
                             "seconds"]
    assert [int(r["epoch"]) for r in rows] == [1, 2, 3]
    assert [float(r["train_loss"]) for r in rows] == pytest.approx([h["train_loss"] for h in history])
    assert history[-1]["train_loss"] < history[0]["train_loss"]  # it learns
    for row in history:
        assert row["train_loss"] == pytest.approx(row["train_pose"] + row["train_flow"])
    state = load_checkpoint(tmp_path / "run" / "model.pt")
    assert state.arch == "lsvo" and state.input_shape == [2, H, W] and state.output_size == 7
    assert (state.encoding, state.flow_scale, state.rotation, state.epoch) == ("raw", 0.1, "quaternion", 3)
    sources = [(store, "00_d1"), (store, "01_d1")]
    data = data_identity(open_sources(sources))
    assert state.config_hash == config.digest(sources, data)
    assert state.config_hash == dataclasses.replace(config, epochs=9).digest(sources, data)
    assert state.config_hash != dataclasses.replace(config, lr=1).digest(sources, data)
    assert state.optimizer["state"] and "torch" in state.rng and len(state.history) == 3
    assert state.scaler == {}  # no float16 on a CPU: the gradient scaler is off


def test_changed_config_trains_afresh(store, tmp_path):
    sources = [(store, "00_d1")]
    config = dataclasses.replace(CONFIG, arch="stvo", val_sequences=(), epochs=1)
    train(sources, tmp_path / "r", dataclasses.replace(config, lr=1e-2), num_threads=1)
    fresh = train(sources, tmp_path / "r", config, num_threads=1)
    assert without_wall_time(fresh) == without_wall_time(train(sources, tmp_path / "s", config, num_threads=1))


def test_changed_flow_trains_afresh(store, tmp_path):
    """Same config, same group names, but flow from another method: no resume on stale weights."""
    sources = [(store, "00_d1")]
    config = dataclasses.replace(CONFIG, arch="stvo", val_sequences=(), epochs=1)
    train(sources, tmp_path / "r", config, num_threads=1)
    group = zarr.open_group(store, mode="a")["00_d1"]
    group["flow"][:] = group["flow"][:] * 2  # new flow, as a recomputed store would hold
    group.attrs.update(method="other", params={"alpha": 1})
    extended = train(sources, tmp_path / "r", dataclasses.replace(config, epochs=2), num_threads=1)
    assert [row["epoch"] for row in extended] == [1, 2]
    assert load_checkpoint(tmp_path / "r" / "model.pt").epoch == 2
    straight = train(sources, tmp_path / "s", dataclasses.replace(config, epochs=2), num_threads=1)
    assert without_wall_time(extended) == without_wall_time(straight)


@pytest.fixture
def checkpoint(store, tmp_path) -> Path:
    train([(store, "00_d1")], tmp_path / "m", dataclasses.replace(CONFIG, val_sequences=(), epochs=1), num_threads=1)
    return tmp_path / "m" / "model.pt"


def test_predict_trajectory_chains_the_predicted_motions(store, checkpoint, tmp_path):
    targets = predict_targets(checkpoint, store, "01_d1", batch_size=3)
    assert targets.shape == (10, 6) and targets.dtype == np.float64
    predictor = Predictor.load(checkpoint)
    flow, _ = open_flow_group(store, "01_d1").read(0, 10)
    with torch.inference_mode():
        x = torch.from_numpy(flow * np.float32(predictor.facts.flow_scale))
        direct = predictor.model(x)[0].double().numpy()
    np.testing.assert_allclose(predictor.targets(store, "01_d1", batch_size=64), targets, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(targets, direct, rtol=1e-4, atol=1e-6)
    # the same batches as `targets`: a batch of 3 and one of 64 agree to float32 rounding only (above)
    poses = predict_trajectory(checkpoint, store, "01_d1", batch_size=3)
    assert poses.shape == (11, 4, 4)
    np.testing.assert_array_equal(poses[0], np.eye(4))
    np.testing.assert_allclose(poses, trajectory_from_targets(targets), atol=1e-12)
    first = target_to_pose(np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3]))
    shifted = predict_trajectory(checkpoint, store, "01_d1", first_pose=first, batch_size=3)
    np.testing.assert_allclose(shifted, first @ poses, atol=1e-9)
    out = predict_to_file(checkpoint, store, "01_d1", tmp_path / "pred" / "01_d1.txt", first_pose=first)
    np.testing.assert_allclose(read_poses(tmp_path / "pred" / "01_d1.txt"), out, atol=1e-9)


def test_predict_bad_input(store, checkpoint, tmp_path):
    with pytest.raises(InputError, match="02_d1"):
        predict_trajectory(checkpoint, store, "02_d1")
    other = write_store(tmp_path / "big.zarr", {"00_d1": 4}, size=(48, 64))
    with pytest.raises(InputError, match=r"48x64 \(HxW\).*expects 40x56"):
        predict_trajectory(checkpoint, other, "00_d1")
    with pytest.raises(InputError, match="a lsvo checkpoint, not stvo"):
        predict_trajectory(checkpoint, store, "00_d1", arch="stvo")
    text = tmp_path / "notes.txt"
    text.write_text("not a checkpoint\n")
    with pytest.raises(InputError, match="not a readable PyTorch file"):
        Predictor.load(text)
    torch.save({"weights": torch.zeros(3)}, tmp_path / "plain.pt")
    with pytest.raises(InputError, match="not an LS-VO training checkpoint"):
        Predictor.load(tmp_path / "plain.pt")
    torch.save(dataclasses.replace(load_checkpoint(checkpoint), arch="stvo").to_dict(), tmp_path / "liar.pt")
    with pytest.raises(InputError, match="do not fit a stvo network"):
        Predictor.load(tmp_path / "liar.pt")
    with pytest.raises(InputError, match="checkpoint not found"):
        Predictor.load(tmp_path / "missing.pt")


def test_training_bad_input(store, tmp_path):
    with pytest.raises(InputError, match="no flow store groups"):
        train([], tmp_path / "x", CONFIG)
    mixed = write_store(tmp_path / "mixed.zarr", {"05_d1": 4}, size=(48, 64))
    with pytest.raises(InputError, match="differs"):
        train([(store, "00_d1"), (mixed, "05_d1")], tmp_path / "x", CONFIG)
    group = zarr.open_group(store, mode="a")["01_d1"]
    group["pose_rel"][0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        train([(store, "01_d1")], tmp_path / "x", CONFIG)
    group.attrs["complete"] = False
    with pytest.raises(InputError, match="not complete"):
        train([(store, "01_d1")], tmp_path / "x", CONFIG)


def test_colour_encoding_trains_and_predicts(store, tmp_path):
    config = dataclasses.replace(CONFIG, arch="stvo", encoding="color", color_max_norm=4.0, val_sequences=(), epochs=1)
    train([(store, "00_d1")], tmp_path / "colour", config, num_threads=1)
    predictor = Predictor.load(tmp_path / "colour" / "model.pt")
    assert predictor.facts.input_shape == [3, H, W] and predictor.facts.color_max_norm == 4.0
    assert predictor.model.conv1[0].in_channels == 3 and not predictor.facts.optimizer and not predictor.facts.model
    assert predict_trajectory(tmp_path / "colour" / "model.pt", store, "01_d1").shape == (11, 4, 4)


def test_mixed_precision_type_per_device(monkeypatch):
    """float16 on CUDA; bf16 only on a CPU with native bf16 units (emulated bf16 would be slower)."""
    from pipeline.vo import device as training

    assert training.autocast_dtype(torch.device("cuda")) == torch.float16
    monkeypatch.setattr(training, "cpu_has_native_bf16", lambda: True)
    assert training.autocast_dtype(torch.device("cpu")) == torch.bfloat16
    monkeypatch.setattr(training, "cpu_has_native_bf16", lambda: False)
    assert training.autocast_dtype(torch.device("cpu")) is None


def test_float32_and_mixed_precision_training_agree_closely(store, tmp_path):
    """bf16 autocast changes roundings, not the result: one epoch each, the losses within 5 %."""
    if not cpu_has_native_bf16():
        pytest.skip("this CPU has no native bf16: amp trains in float32 here")
    rows = {}
    for amp in (False, True):
        config = train_config("stvo", epochs=1, batch_size=8, precision="auto" if amp else "float32", flow_scale=0.1, lr_schedule="constant", beta=20.0,
                              val_sequences=())
        rows[amp] = train([(store, "00_d1")], tmp_path / str(amp), config, progress=False)[0]
    assert rows[True]["train_loss"] == pytest.approx(rows[False]["train_loss"], rel=0.05)



def test_mirrored_pair_is_the_flow_of_the_mirrored_motion():
    """mirror_pairs on exact flow (depth + motion, principal point at the centre) gives the exact flow
    of the mirrored scene and motion: flow and target are mirrored consistently."""
    from pipeline.datasets.synthetic import gt_flow
    from pipeline.geometry import euler_zyx_to_matrix, pose_to_target

    h, w = 30, 41
    K = np.array([[40.0, 0, (w - 1) / 2], [0, 40.0, (h - 1) / 2], [0, 0, 1]])
    rng = np.random.default_rng(2)
    depth = 5 + rng.uniform(0, 3, (h, w))
    motion = np.eye(4)
    motion[:3, :3] = euler_zyx_to_matrix([0.02, -0.05, 0.01])
    motion[:3, 3] = [0.3, -0.1, 0.8]
    flow, _ = gt_flow(depth, np.eye(4), motion, K)
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    expected, _ = gt_flow(depth[:, ::-1], np.eye(4), mirror @ motion @ mirror, K)
    got_flow, got_target = mirror_pairs(flow[None], pose_to_target(motion)[None], np.array([True]))
    assert np.allclose(got_flow[0], expected, atol=1e-4)
    assert np.allclose(got_target[0], pose_to_target(mirror @ motion @ mirror))
    kept_flow, kept_target = mirror_pairs(flow[None], pose_to_target(motion)[None], np.array([False]))
    assert np.array_equal(kept_flow[0], flow) and np.allclose(kept_target[0], pose_to_target(motion))


def test_mirroring_loader_is_seeded_and_keeps_every_pair(store):
    """With mirror, each pair still comes once per epoch; about half are mirrored (u and tx negated),
    the same ones for the same seed and epoch."""
    sources = [(store, "00_d1"), (store, "01_d1")]
    groups = open_sources(sources)
    chunks, _ = split_chunks(groups, [name for _, name in sources], ())
    transform = batch_transform("raw", 1.0, "euler", 32.0)

    def epoch(e: int):
        loader = ChunkLoader(groups, chunks, 5, transform, shuffle=True, seed=1, mirror=True)
        return [(x.numpy(), y.numpy()) for x, y in loader.epoch(e)]

    a, b = epoch(0), epoch(0)
    assert all(np.array_equal(x1, x2) and np.array_equal(y1, y2) for (x1, y1), (x2, y2) in zip(a, b))
    targets = np.concatenate([y for _, y in a])
    assert sorted(np.abs(targets[:, 0]).round().astype(int)) == list(range(24))
    mirrored = targets[:, 0] < 0  # pose_rel[:, 0] holds each pair's (non-negative) index: negated when mirrored
    assert 4 <= mirrored.sum() <= 20 and (mirrored[targets[:, 0] != 0]).any()


def test_retain_freed_memory_on_glibc():
    import platform

    from pipeline.io import retain_freed_memory

    assert retain_freed_memory() == (platform.libc_ver()[0] == "glibc")


def test_training_recovers_a_learnable_mapping(tmp_path):
    """Flow that encodes the motion (u = 2 tz + noise, v = 10 a): ST-VO trained on one sequence predicts
    tz and a of another, unseen one, within a quarter of their spread (8 epochs: 0.017 and 0.13 of it)."""
    store = write_store(tmp_path / "map.zarr", {"00_d1": 160, "01_d1": 40}, seed=3)
    for name in ("00_d1", "01_d1"):  # write_store's tx is the pair index: no flow explains it, zero it
        group = zarr.open_group(store, mode="a")[name]
        pose = group["pose_rel"][:]
        pose[:, 0] = 0.0
        group["pose_rel"][:] = pose
    config = train_config("stvo", epochs=8, batch_size=16, lr=1e-3, lr_schedule="cosine", flow_scale=0.5,
                          beta=20.0, val_sequences=("01",), mirror=False)  # no camera's flow: mirroring breaks it
    train([(store, "00_d1"), (store, "01_d1")], tmp_path / "m", config, num_threads=1, progress=False)
    predicted = Predictor.load(tmp_path / "m" / "model.pt").targets(store, "01_d1")
    truth = open_flow_group(store, "01_d1").pose_rel
    for column in (2, 3):  # tz, a
        rmse = np.sqrt(np.mean((predicted[:, column] - truth[:, column]) ** 2))
        assert rmse < 0.25 * truth[:, column].std(), (column, rmse, truth[:, column].std())


@pytest.mark.slow  # it saturates the CPUs on purpose: in the serial tier, not beside the unit tier's other worker
@pytest.mark.parametrize("precision", ["float32", "bfloat16"])
def test_training_is_identical_beside_a_cpu_hungry_process(tmp_path, precision):
    """Two trainings of the tiny LS-VO on two threads, the second beside a busy-looping process (one
    of its threads preempted all along) and with a checkpoint after every epoch (timing decides
    nothing): byte-identical weights, optimizer state and losses. bfloat16 too: `auto`'s choice on
    CPUs with bf16 units (emulated by oneDNN here)."""
    store = write_store(tmp_path / "bf.zarr", {"00_d1": 14, "01_d1": 10})
    sources = [(store, "00_d1"), (store, "01_d1")]
    config = dataclasses.replace(CONFIG, epochs=2, precision=precision)
    quiet = train(sources, tmp_path / "quiet", config, num_threads=2, checkpoint_seconds=1e9)
    with busy_cpus(1):
        loaded = train(sources, tmp_path / "loaded", config, num_threads=2, checkpoint_seconds=0)
    assert without_wall_time(quiet) == without_wall_time(loaded)
    a, b = (load_checkpoint(tmp_path / name / "model.pt") for name in ("quiet", "loaded"))
    assert "seconds" not in a.history[0] and "seconds" in quiet[0]  # wall times: log.csv only
    assert a.precision == b.precision == precision
    # the whole file too (what DVC hashes: an equal retraining reruns no prediction)
    assert (tmp_path / "quiet" / "model.pt").read_bytes() == (tmp_path / "loaded" / "model.pt").read_bytes()
