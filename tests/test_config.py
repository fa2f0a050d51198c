"""params.yaml's typed view: profile resolution and dataset specs; and the atomic writer."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from pipeline.config import Params, has_profile_values, resolve
from pipeline.errors import InputError
from pipeline.io import atomic_path

ROOT = Path(__file__).resolve().parents[1]


def test_resolve_profile_values():
    value = {"epochs": {"quick": 2, "study": 8, "paper": 100}, "lr": 0.001, "sizes": [{"quick": 1, "paper": 2}]}
    assert resolve(value, "quick") == {"epochs": 2, "lr": 0.001, "sizes": [1]}
    assert resolve(value, "paper") == {"epochs": 100, "lr": 0.001, "sizes": [2]}
    assert resolve(value, "study") == {"epochs": 8, "lr": 0.001, "sizes": [1]}  # quick's where study has none


def test_study_profile_is_quick_with_longer_trainings_and_three_seeds(tmp_path):
    text = (ROOT / "params.yaml").read_text().replace("profile: quick ", "profile: study ")
    (tmp_path / "one-seed.yaml").write_text(text)
    with pytest.raises(InputError, match=r"one-seed.yaml: train.seeds: the study profile needs at least 3 seeds"):
        Params.load(tmp_path / "one-seed.yaml")
    (tmp_path / "study.yaml").write_text(text.replace("  seeds: [0] ", "  seeds: [0, 1, 2] "))
    study, quick = Params.load(tmp_path / "study.yaml"), Params.load(ROOT / "params.yaml")
    assert study.train.seeds == [0, 1, 2] and study.network("lsvo").epochs > quick.network("lsvo").epochs
    assert study.network("stvo").epochs == study.network("lsvo").epochs
    for section in ("flow", "baseline", "blur"):  # the same BF stores and baseline
        assert getattr(study, section) == getattr(quick, section), section
    # the same world; only the test sequences are longer (quick's are cut to the 20-minute budget)
    spec = quick.spec("synthetic")
    assert study.spec("synthetic") == spec
    assert replace(study.synth, sequence_frames={}) == replace(quick.synth, sequence_frames={})
    for name in spec.train + spec.validation:
        assert study.synth.frames_of(name) == quick.synth.frames_of(name), name
    assert all(study.synth.frames_of(name) > quick.synth.frames_of(name) for name in spec.test)
    assert (study.flownet.steps, quick.flownet.steps) == (1200, 600)  # quick: the 20-minute budget
    # mirroring per flow, chosen on validation 07: on for the FlowNet-flow networks only
    assert study.train.mirror == quick.train.mirror == {"bf": False, "flownet": True, "dis": False, "farneback": False}


@pytest.mark.parametrize("profile", ["quick", "study"])
def test_synthetic_test_sequences_hold_the_segments_the_results_need(tmp_path, profile):
    """The results issue's floor, on the ground-truth trajectories: at least 300 KITTI segments on d1 and
    150 on d2 (d2 + blur keeps d2's frames), pooled over 08-10, every length 100..800 m on d1, and
    segments on every test sequence."""
    from pipeline.datasets.synthetic.dataset import sequence_trajectory
    from pipeline.evaluation.kitti_metric import LENGTHS_M, segment_errors

    text = (ROOT / "params.yaml").read_text().replace("profile: quick ", f"profile: {profile} ")
    (tmp_path / "params.yaml").write_text(text.replace("  seeds: [0] ", "  seeds: [0, 1, 2] "))
    params = Params.load(tmp_path / "params.yaml")
    spec = params.spec("synthetic")
    assert [params.synth.frames_of(name) for name in spec.train] == [params.synth.frames] * len(spec.train)
    counts, lengths = {1: 0, 2: 0}, set()
    for name in spec.test:
        poses = sequence_trajectory(name, params.synth.frames_of(name), params.synth.seed).poses
        for step in counts:
            segments = segment_errors(poses[::step], poses[::step], step=step)
            assert len(segments), (name, step)
            counts[step] += len(segments)
            lengths |= set(segments.length.tolist()) if step == 1 else set()
    assert counts[1] >= 300 and counts[2] >= 150, counts
    assert lengths == set(LENGTHS_M)
    assert counts == ({1: 706, 2: 704} if profile == "quick" else {1: 1064, 2: 1060})  # the README's counts


def test_project_params_load_for_every_profile_and_dataset(tmp_path):
    text = (ROOT / "params.yaml").read_text()
    for profile in ("quick", "study", "paper"):
        path = tmp_path / f"{profile}.yaml"
        text_of = text.replace("profile: quick ", f"profile: {profile} ").replace("  seeds: [0] ", "  seeds: [0, 1, 2] ")
        if profile == "paper":  # imported FlowNet weights: no pretraining stage
            text_of = text_of.replace("flownet_pretraining: [synthetic]", "flownet_pretraining: []")
        path.write_text(text_of)
        params = Params.load(path)
        assert params.profile == profile
        for spec in params.datasets.values():
            assert set(spec.train) | set(spec.test) <= set(spec.sequences)
        assert isinstance(params.network("lsvo").epochs, int) and isinstance(params.network("lsvo").beta, float)
    params = Params.load(ROOT / "params.yaml")
    assert (params.network("lsvo").epochs, Params.load(tmp_path / "paper.yaml").network("lsvo").epochs) == (2, 100)
    kitti = params.spec("kitti")
    assert kitti.train == [f"{i:02d}" for i in range(8)] and kitti.test == ["08", "09", "10"]
    malaga = params.spec("malaga")
    assert malaga.test == ["02", "03", "09"] and (malaga.width, malaga.height) == (224, 170) and malaga.name == "malaga"
    assert params.flow.method_params("bf") == {"preset": "pipeline", "batch_size": 32}


def with_value(tmp_path: Path, dotted: str, value) -> Path:
    """A copy of the project's params.yaml with one key set (or removed, for value ...)."""
    data = yaml.safe_load((ROOT / "params.yaml").read_text())
    *parents, key = dotted.split(".")
    node = data
    for part in parents:
        node = node[part]
    if value is ...:
        del node[key]
    else:
        node[key] = value
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("dotted, value, message", [
    ("train.lsvo.beta", "abc", "train.lsvo.beta: expected a number, got 'abc'"),
    ("train.stvo.epochs", 2.5, "train.stvo.epochs: expected an integer, got 2.5"),
    ("train.mirror.bf", "yes", "train.mirror.bf: expected true or false, got 'yes'"),
    ("train.mirror.flownet", ..., "train.mirror: no entry for the trained flow 'flownet'"),
    ("train.lsvo.lr_schedule", "cosin", "train.lsvo.lr_schedule: expected one of constant, cosine, got 'cosin' (did you mean 'cosine'?)"),
    ("flow.bf.preset", "paper", "flow.bf.preset: expected one of pipeline, opencv, got 'paper'"),
    ("train.seeds", 0, "train.seeds: expected a list, got 0"),
    ("train.flows", ["bf", "raft"], "train.flows[1]: expected one of bf, dis, farneback, flownet, got 'raft'"),
    ("flow.flownet.input_hw", [64], "flow.flownet.input_hw: expected a list of 2 values, got [64]"),
    ("flow.dis", ..., "flow.dis: missing"),  # each method's settings are its record's type
    ("flow.farneback", {"levels": 3}, "flow.farneback: expected no settings (farneback has none), got {'levels': 3}"),
    ("flow.raft", {}, "flow.raft: unknown key"),
    ("train.lsvo.bta", 20, "train.lsvo.bta: unknown key (did you mean 'beta'?)"),
    ("train.lsvo.beta", ..., "train.lsvo.beta: missing"),
    ("dataset", "kiti", "dataset: unknown dataset 'kiti' (did you mean 'kitti'?)"),
    ("profile", "fast", "profile: expected one of quick, study, paper, got 'fast'"),
    ("train.lsvo.epochs", {"quick": 3}, "no 'paper' value in {'quick': 3}"),
    ("datasets.kitti.test", ["08", "11"], "datasets.kitti: train/validation/test sequences 11 not in its sequences"),
    ("datasets.synthetic.validation", ["07", "08"], "datasets.synthetic: sequences 08 in two of train/validation/test"),
    ("datasets.synthetic.validation", ..., "datasets.synthetic.validation: missing"),
    ("build.datasets", ["synthetc"], "build.datasets[0]: unknown dataset 'synthetc' (did you mean 'synthetic'?)"),
    ("build.flownet_pretraining", [], "build.flownet_pretraining: expected [synthetic] under profile quick "
                                     "(flownet.weights: pretrain), got []"),
])
def test_bad_values_are_one_line_errors_naming_the_key(tmp_path, dotted, value, message):
    path = with_value(tmp_path, dotted, value)
    with pytest.raises(InputError) as error:
        Params.load(path)
    assert str(error.value) == f"{path}: {message}"


@pytest.mark.parametrize("changes, message", [
    ({"dataset": "kitti-mini"}, "build.datasets: kitti-mini (dataset) not built: write build.datasets: "
                                "[synthetic, kitti-mini]"),
    ({"dataset": "kitti", "train_dataset": "kitti", "build": {"datasets": ["kitti"], "flownet_pretraining": ["synthetic"]}},
     "build.datasets: synthetic (FlowNet pretrains on its training sequences (flownet.weights: pretrain)) not "
     "built: write build.datasets: [kitti, synthetic]"),
    ({"profile": "paper", "dataset": "kitti", "train_dataset": "kitti"},
     "build.datasets: kitti (dataset, train_dataset) not built: write build.datasets: [synthetic, kitti]"),
    ({"profile": "paper", "dataset": "kitti", "train_dataset": "kitti", "build": {"datasets": ["kitti"]}},
     "build.flownet_pretraining: expected [] under profile paper (flownet.weights: import (the imported checkpoint "
     "is used as it is)), got ['synthetic']"),
])
def test_build_lists_must_cover_what_the_profile_reads(tmp_path, changes, message):
    """dvc.yaml's matrices read `build` as written: a dataset the settings read but the graph does not build,
    or a FlowNet pretraining the weights setting contradicts, stops with the lists to write."""
    data = yaml.safe_load((ROOT / "params.yaml").read_text())
    for key, value in changes.items():
        data[key] = {**data[key], **value} if isinstance(value, dict) else value
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(InputError) as error:
        Params.load(path)
    assert str(error.value) == f"{path}: {message}"


def test_bad_params_files(tmp_path):
    with pytest.raises(InputError, match="params file not found"):
        Params.load(tmp_path / "none.yaml")
    path = tmp_path / "p.yaml"
    path.write_text("profile: [quick\n")
    with pytest.raises(InputError, match="not valid YAML"):
        Params.load(path)


def test_profile_values_mark_stages_that_depend_on_profile():
    assert has_profile_values({"a": 1, "b": [{"quick": 1, "paper": 2}]})
    assert not has_profile_values({"a": 1, "b": [2, {"c": "quick"}]})


def test_atomic_path_keeps_nothing_on_error(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash")
    assert target.read_text() == "old" and list(tmp_path.iterdir()) == [target]
    with atomic_path(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new"
    folder = tmp_path / "dir"
    with atomic_path(folder) as tmp:
        (tmp / "a").parent.mkdir(parents=True)
        (tmp / "a").write_text("1")
    assert (folder / "a").read_text() == "1"


def test_no_param_is_named_like_a_key_dvc_leaves_out_of_its_run_cache():
    """DVC 3 hashes a stage for its run cache without any key named `size` or `nfiles` (output metadata,
    dropped at every depth, params included): a param of that name could change and DVC would restore the
    outputs of the old value (seen: `datasets.synthetic.size` 300x94 -> 150x47 checked out 300x94 frames)."""
    from dvc_data.hashfile.meta import Meta

    dropped = {Meta.PARAM_SIZE, Meta.PARAM_NFILES}

    def keys(node, where=""):
        if isinstance(node, dict):
            for key, value in node.items():
                yield f"{where}.{key}".lstrip("."), key
                yield from keys(value, f"{where}.{key}")
        elif isinstance(node, list):
            for value in node:
                yield from keys(value, where)

    named = [dotted for dotted, key in keys(yaml.safe_load((ROOT / "params.yaml").read_text())) if key in dropped]
    assert named == []


def test_test_data_must_have_the_training_resolution(tmp_path):
    path = with_value(tmp_path, "datasets.kitti-mini.resolution", [300, 94])
    text = path.read_text().replace("dataset: synthetic\n", "dataset: kitti-mini\n", 1)
    path.write_text(text)
    with pytest.raises(InputError, match=r"datasets.kitti-mini.resolution: \[300, 94\] differs from the networks' "
                                         r"training resolution \[150, 47\] \(datasets.synthetic\)"):
        Params.load(path)
