"""Checkpoint files of both trainings: the LS-VO / ST-VO record (its written keys pinned: model.pt's bytes
must not change with the code that writes them), old checkpoints, and FlowNet pretraining's resume point
beside its output."""

from __future__ import annotations

import dataclasses
import sys

import pytest
import torch
from conftest import pretraining_killed_in_step

from pipeline.errors import InputError
from pipeline.flow.flownet.pretrain import chairs_test_pairs, pretrain, resume_path
from pipeline.models import build_model
from pipeline.vo.checkpoints import CHECKPOINT_FORMAT, Checkpoint, load_checkpoint, save_checkpoint
from pipeline.vo.predict import Predictor

# model.pt's keys in their written order: pickle writes them so, and DVC hashes those bytes.
WRITTEN_KEYS = [
    "format", "arch", "input_shape", "output_size", "encoding", "flow_scale", "color_max_norm", "rotation",
    "network", "config", "config_hash", "device", "precision", "sources", "epoch", "history", "model",
    "optimizer", "scaler", "rng",
]


def record(**overrides) -> Checkpoint:
    """A checkpoint of a tiny ST-VO network, every field set."""
    model = build_model("stvo", (40, 56), 2, 6)
    optimizer = torch.optim.Adam(model.parameters())
    fields = dict(
        arch="stvo", input_shape=[2, 40, 56], output_size=6, encoding="raw", flow_scale=0.5, color_max_norm=32.0,
        rotation="euler", network="ours", config={"lr": 1e-4, "val_sequences": ("07",)}, config_hash="abc",
        device="cpu", precision="float32", sources=[["store.zarr", "00_d1"]], epoch=2,
        history=[{"epoch": 1, "train_loss": 1.0}, {"epoch": 2, "train_loss": 0.5}], model=model.state_dict(),
        optimizer=optimizer.state_dict(), scaler={"scale": 1.0}, rng={"torch": torch.get_rng_state()},
    )
    return Checkpoint(**{**fields, **overrides})


def test_written_keys_and_their_order_are_pinned():
    state = record().to_dict()
    assert list(state) == WRITTEN_KEYS and state["format"] == CHECKPOINT_FORMAT
    assert WRITTEN_KEYS[1:] == [field.name for field in dataclasses.fields(Checkpoint)]


def test_record_round_trip_in_memory_and_through_a_file(tmp_path):
    saved = record()
    assert Checkpoint.from_dict(saved.to_dict(), "memory") == saved
    save_checkpoint(tmp_path / "model.pt", saved)
    loaded = load_checkpoint(tmp_path / "model.pt")
    for field in dataclasses.fields(Checkpoint):
        if field.name not in ("model", "optimizer", "rng"):
            assert getattr(loaded, field.name) == getattr(saved, field.name), field.name
    assert loaded.model.keys() == saved.model.keys()
    assert all(torch.equal(loaded.model[k], saved.model[k]) for k in saved.model)
    assert torch.equal(loaded.rng["torch"], saved.rng["torch"])
    assert loaded.optimizer["param_groups"] == saved.optimizer["param_groups"]


def test_written_dict_is_canonical_but_keeps_the_weights_as_given():
    """Strings interned and containers rebuilt (a resumed run pickles as an uninterrupted one); the state_dict
    itself, with its `_metadata`, as given."""
    saved = record(history=[{"epoch": 1, "".join(["train_", "loss"]): 1.0}])
    state = saved.to_dict()
    assert state["model"] is saved.model and hasattr(state["model"], "_metadata")
    assert state["history"] == saved.history and state["history"] is not saved.history
    key = next(iter(state["history"][0].keys() - {"epoch"}))
    assert key is sys.intern("train_loss")


def test_old_checkpoints_load(tmp_path):
    """A file in the writer's format before the record, and one from before network, device and precision
    were recorded: both read, the missing facts as the defaults prediction falls back on."""
    full = record()
    old = {"format": CHECKPOINT_FORMAT, **{field.name: getattr(full, field.name) for field in dataclasses.fields(full)}}
    torch.save(old, tmp_path / "old.pt")
    assert load_checkpoint(tmp_path / "old.pt").config_hash == "abc"
    for key in ("network", "device", "precision"):
        del old[key]
    torch.save(old, tmp_path / "older.pt")
    older = load_checkpoint(tmp_path / "older.pt")
    assert (older.network, older.device, older.precision) == ("ours", "unrecorded", "unrecorded")
    predictor = Predictor.load(tmp_path / "older.pt")
    assert predictor.provenance()["train"] == {"device": "unrecorded", "precision": "unrecorded"}
    assert predictor.facts.epoch == 2 and not predictor.facts.model


def test_checkpoint_errors_are_one_line(tmp_path):
    torch.save({"format": "other"}, tmp_path / "other.pt")
    with pytest.raises(InputError, match="not an LS-VO training checkpoint"):
        load_checkpoint(tmp_path / "other.pt")
    state = record().to_dict()
    del state["model"], state["rotation"]
    torch.save(state, tmp_path / "partial.pt")
    with pytest.raises(InputError, match=r"partial.pt: checkpoint lacks rotation, model$"):
        load_checkpoint(tmp_path / "partial.pt")


PRETRAIN = dict(variant="S", batch_size=2, size=(64, 64), n_pairs=1, seed=2, progress=False, width=0.125)


def test_pretraining_with_its_output_deleted_trains_afresh_to_the_same_file(tmp_path):
    """DVC deletes flownet.pt before it reruns the stage (its data or code changed): a finished run left no
    state to resume from, so the rerun trains afresh (here, unchanged inputs: the same bytes); a run killed
    mid-way with its output deleted resumes from its state to the same file as well."""
    out = tmp_path / "flownet.pt"
    pretrain(out, steps=2, **PRETRAIN)
    first = out.read_bytes()
    assert not resume_path(out).exists()
    out.unlink()
    pretrain(out, steps=2, **PRETRAIN)
    assert out.read_bytes() == first
    out.unlink()
    with pretraining_killed_in_step(2):
        pretrain(out, steps=2, checkpoint_every=1, **PRETRAIN)
    assert not out.exists() and resume_path(out).exists()
    pretrain(out, steps=2, checkpoint_every=1, **PRETRAIN)
    assert out.read_bytes() == first


def test_pretraining_resume_skips_the_extra_pairs_taken(tmp_path):
    """With extra pairs (the stage's driving-world pairs), a resumed pretraining draws the pairs an
    uninterrupted one draws: it skips those its saved steps took from a fresh iterator."""
    from pipeline.datasets.synthetic.pairs import cycle_random

    pool = chairs_test_pairs(3, 64, 64, seed=5)
    settings = dict(PRETRAIN, extra_fraction=0.5)
    pretrain(tmp_path / "straight.pt", steps=3, extra_pairs=cycle_random(pool, 2), **settings)
    out = tmp_path / "resumed.pt"
    with pretraining_killed_in_step(3):
        pretrain(out, steps=3, checkpoint_every=1, extra_pairs=cycle_random(pool, 2), **settings)
    assert torch.load(resume_path(out), weights_only=True)["extra_taken"] > 0
    pretrain(out, steps=3, checkpoint_every=1, extra_pairs=cycle_random(pool, 2), **settings)
    assert out.read_bytes() == (tmp_path / "straight.pt").read_bytes()
