"""Each stage module on its own, in a tiny workspace: its `run` called as the `lsvo` command calls it, its
outputs checked against what its inputs determine (frame counts, sizes, intrinsics, exact flow, the
trivial references' formulas, the metric recomputed from the files).

Fast (the unit tier): a 3-sequence world at 310x94, DIS flow (no compilation), one ST-VO epoch, a
2-step FlowNet. The slow end-to-end runs through DVC are tests/test_pipeline.py.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import params_yaml

from pipeline import experiments
from pipeline.config import Params
from pipeline.datasets.kitti import read_poses
from pipeline.frames import FrameStore
from pipeline.geometry import pose_to_target, relative_pose, to_homogeneous

STAGE_TINY = {
    "datasets.synthetic.sequences": ["00", "01", "09"],
    "datasets.synthetic.train": ["00"],
    "datasets.synthetic.validation": ["01"],
    "datasets.synthetic.test": ["09"],
    "synth.frames": 30,
    "synth.sequence_frames": {"09": 150},  # long enough for 100 m segments
    "synth.width": 310,
    "synth.height": 94,
    "synth.workers": 1,
    "flow.methods": ["dis"],
    "train.flows": ["dis"],
    "train.archs": ["stvo"],
    "train.stvo.epochs": 1,
    "flownet.steps": 2,
    "flownet.batch_size": 2,
    "flownet.driving_pairs": 4,
    "flownet.input_hw": [64, 128],
    "flownet.width": 0.25,
    "train.phases": "all",  # d3's three phases: the variants, flow and train stages' path for them
}
SPEC = "synthetic"


@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> Iterator[Path]:
    """A folder holding only the tiny params.yaml, the working directory of every stage below."""
    root = tmp_path_factory.mktemp("stages")
    (root / "params.yaml").write_text(params_yaml(STAGE_TINY))
    before = Path.cwd()
    os.chdir(root)
    try:
        yield root
    finally:
        os.chdir(before)


@pytest.fixture(scope="module")
def params(workspace) -> Params:
    from stages import params as stage

    loaded = Params.load(workspace / "params.yaml")
    stage.run(loaded)
    return loaded


@pytest.fixture(scope="module")
def world(params) -> Params:
    """raw, prepare, variants and blur run."""
    from stages import blur, prepare, raw, variants

    for stage in (raw, prepare, variants, blur):
        stage.run(params, SPEC)
    return params


@pytest.fixture(scope="module")
def stores(world) -> Params:
    from stages import flow

    for variant in ("d1", "d2", "d3", "d2blur"):
        flow.run(world, SPEC, "dis", variant)
    return world


@pytest.fixture(scope="module")
def predicted(stores) -> Params:
    from stages import predict, train

    for run in experiments.runs(["dis"], ["stvo"], [0]):
        train.run(stores, run.name)
        predict.run(stores, run.name)
    return stores


@pytest.fixture(scope="module")
def evaluated(predicted) -> Params:
    from stages import baseline, evaluate, flownet

    flownet.run(predicted)  # the report names the FlowNet weights it was given
    baseline.run(predicted)
    evaluate.run(predicted)
    return predicted


def test_params_writes_every_setting_resolved(params):
    resolved = yaml.safe_load(Path("data/params.resolved.yaml").read_text())
    assert resolved["train"]["stvo"]["epochs"] == 1 and resolved["train"]["lsvo"]["epochs"] == 2  # {quick: 2, ...}: quick's
    assert resolved["flow"]["farneback"] == {} and resolved["flow"]["dis"] == {"preset": "medium"}
    assert resolved["train"]["buffer_chunks"] is None and resolved["train"]["mirror"]["bf"] is False


def test_raw_and_prepare_write_the_sequences_at_the_network_size(world):
    spec = world.spec(SPEC)
    for name in spec.sequences:
        frames = world.synth.frames_of(name)
        assert len(read_poses(experiments.raw_dir(SPEC) / "poses" / f"{name}.txt")) == frames
        with FrameStore(experiments.frame_store(SPEC, name)) as store:
            assert store.images.shape == (frames, spec.height, spec.width, 3)
            assert list(store.frames) == list(range(frames))
            assert int(store.attrs["native_width"]) == 310
            # intrinsics scaled with the image: fx at 150 px is 150/310 of the native one
            native = np.loadtxt(experiments.raw_dir(SPEC) / "sequences" / name / "calib.txt", usecols=range(1, 13),
                                max_rows=1).reshape(3, 4)
            assert store.K[0, 0] == pytest.approx(native[0, 0] * spec.width / 310)


def test_variants_index_keeps_every_kth_frame(world):
    index = json.loads(experiments.variant_index(SPEC).read_text())
    assert sorted(index) == ["00_d1", "00_d3", "00_d3.p1", "00_d3.p2", "01_d1", "01_d3", "01_d3.p1", "01_d3.p2",
                             "09_d1", "09_d2"]  # d3's phases on the training and validation sequences only
    assert index["00_d3"]["frames"] == list(range(0, 30, 3)) and index["09_d2"]["frames"] == list(range(0, 150, 2))
    assert index["01_d3.p2"]["frames"] == list(range(2, 30, 3))
    blurred = json.loads((experiments.blur_dir(SPEC) / "index.json").read_text())
    assert list(blurred) == ["09_d2blur"] and len(blurred["09_d2blur"]["frames"]) == 75


def test_blur_smooths_the_kept_frames(world):
    """The blurred store holds d2's frames with less high-frequency energy (Laplacian variance)."""
    import cv2

    blurred = json.loads((experiments.blur_dir(SPEC) / "index.json").read_text())["09_d2blur"]
    with FrameStore(blurred["frame_store"]) as soft, FrameStore(experiments.frame_store(SPEC, "09")) as sharp:
        for k in (0, 40):
            lap = [cv2.Laplacian(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.CV_64F).var()
                   for img in (sharp.read([2 * k])[0], soft.read([k])[0])]
            assert lap[1] < 0.5 * lap[0]


def test_flow_stores_every_group_of_a_variant_near_the_exact_flow(stores):
    from pipeline.datasets.synthetic import sequence_gt_flow
    from pipeline.flowstore import open_flow_group

    spec = stores.spec(SPEC)
    group = open_flow_group(str(experiments.flow_store(SPEC, "dis", "d1")), "00_d1")
    flow, pose_rel = group.read(0, len(group))
    assert flow.shape == (29, 2, spec.height, spec.width)
    poses = to_homogeneous(read_poses(experiments.raw_dir(SPEC) / "poses" / "00.txt"))
    assert np.allclose(pose_rel[5], pose_to_target(relative_pose(poses[5], poses[6])), atol=1e-6)
    truth, valid = sequence_gt_flow(experiments.raw_dir(SPEC), "00", 5, 6, spec.width, spec.height)
    epe = np.linalg.norm(flow[5] - truth, axis=0)[valid].mean()
    assert epe < 0.5 * np.linalg.norm(truth, axis=0)[valid].mean()
    blurred = open_flow_group(str(experiments.flow_store(SPEC, "dis", "d2blur")), "09_d2blur")
    assert len(blurred) == 74


def test_train_and_predict_write_a_checkpoint_and_every_test_trajectory(predicted):
    from pipeline.vo.checkpoints import load_checkpoint

    for run in experiments.runs(["dis"], ["stvo"], [0]):
        checkpoint = load_checkpoint(experiments.model_dir(SPEC, run) / "model.pt")
        assert checkpoint.epoch == 1 and checkpoint.arch == "stvo"
        groups = sorted(group for _, group in checkpoint.sources)
        assert groups == (["00_d1", "01_d1"] if run.training == "d1" else
                          ["00_d1", "00_d3", "00_d3.p1", "00_d3.p2", "01_d1", "01_d3", "01_d3.p1", "01_d3.p2"])
        rows = (experiments.model_dir(SPEC, run) / "log.csv").read_text().splitlines()
        assert len(rows) == 2 and all(np.isfinite(float(v)) for v in rows[1].split(",")[1:])
        folder = experiments.predictions_dir(SPEC, run)
        gt = read_poses(experiments.raw_dir(SPEC) / "poses" / "09.txt")
        for variant in run.test_variants:
            poses = read_poses(folder / f"09_{variant}.txt")
            assert len(poses) == (150 if variant == "d1" else 75)
            assert np.allclose(poses[0], gt[0])  # every trajectory starts at the ground truth's first pose
        assert json.loads((folder / "run.json").read_text())["train"]["device"] == "cpu"


def test_baseline_writes_the_trivial_references_by_their_formulas(evaluated):
    from pipeline.references.trivial import constant_velocity
    from stages.baseline import mean_training_target

    references = experiments.references_dir(SPEC)
    gt = read_poses(experiments.raw_dir(SPEC) / "poses" / "09.txt")
    zero = read_poses(references / "zero" / "09_d1.txt")
    assert len(zero) == 150 and np.allclose(zero, gt[0])
    constant = read_poses(references / "constant" / "09_d2.txt")
    assert np.allclose(constant, constant_velocity(75, mean_training_target(evaluated, 2), gt[0]), atol=1e-6)
    status = json.loads((references / "status.json").read_text())
    assert sorted(status) == ["09_d1", "09_d2", "09_d2blur"]


def test_evaluate_scores_each_trajectory_by_the_kitti_metric(evaluated):
    """The zero-motion evaluation file holds exactly what the metric gives on the two trajectory files."""
    from pipeline.evaluation.kitti_metric import evaluate_sequences
    from pipeline.evaluation.odometry_io import read_evaluation

    gt = read_poses(experiments.raw_dir(SPEC) / "poses" / "09.txt")
    zero = read_poses(experiments.references_dir(SPEC) / "zero" / "09_d1.txt")
    expected = evaluate_sequences({"09": (gt, zero)}, fps=10.0, step=1)
    stored = read_evaluation(experiments.reference_evaluation(SPEC, "zero", "d1"))
    assert expected.segments > 0
    assert (stored.t_err_pct, stored.r_err_deg_per_m, stored.segments) == (
        expected.t_err_pct, expected.r_err_deg_per_m, expected.segments)


def test_report_leads_with_the_evaluations(evaluated):
    from pipeline.evaluation.odometry_io import read_evaluation
    from stages import report

    report.run(evaluated)
    folder = experiments.report_dir(SPEC)
    metrics = json.loads((folder / "metrics.json").read_text())
    zero = read_evaluation(experiments.reference_evaluation(SPEC, "zero", "d1"))
    assert metrics["d1"]["zero motion"]["segments"] == zero.segments
    assert metrics["d1"]["zero motion"]["t_err_pct"] == pytest.approx(zero.t_err_pct)
    text = (folder / "report.md").read_text()
    assert text.index("KITTI error, pooled") < text.index("per sequence") and "ST-VO (DIS)" in text
    # the zero-motion reference never turns: no yaw on the straights (the tiny drives have no turning frame)
    yaw = metrics["d1"]["zero motion"]["yaw"]
    assert 0 < yaw["straight"] < 150 and yaw == {"turning": 0, "straight": yaw["straight"], "slope": None,
                                              "bias_deg": None, "straight_yaw_deg": 0.0}
    # the test drives at every frame against KITTI's range
    drives = text.split("## The test drives against KITTI's range")[1].split("## ")[0]
    rows = [line.split("|")[1].strip() for line in drives.splitlines() if line.startswith("| ")]
    assert rows == ["drive", "09"]  # one test drive: no pooled row
    assert (folder / "report.html").read_text().startswith("<!DOCTYPE html>")


def test_stages_refuse_a_missing_input_in_one_line(workspace, tmp_path):
    """A stage run before its inputs exist names the file it lacks (here: a fresh folder)."""
    from pipeline.errors import InputError
    from stages import predict

    os.chdir(tmp_path)
    try:
        (tmp_path / "params.yaml").write_text((workspace / "params.yaml").read_text())
        with pytest.raises(InputError) as error:
            predict.run(Params.load(tmp_path / "params.yaml"), "dis-stvo-d1-s0")
        assert "model.pt" in str(error.value) and "\n" not in str(error.value)
    finally:
        os.chdir(workspace)

