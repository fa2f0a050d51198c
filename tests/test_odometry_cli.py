"""`lsvo evaluate odometry`: one-line errors on bad input, several runs, JSON, plots and devkit files."""

from __future__ import annotations

import json

import numpy as np
import pytest
from trajectories import drive as curve
from typer.testing import CliRunner

from lsvo_cli import app
from pipeline.datasets.kitti import write_poses
from pipeline.evaluation.odometry_io import read_evaluation
from pipeline.evaluation.results import Alignment

runner = CliRunner()


def scaled(poses: np.ndarray, factor: float) -> np.ndarray:
    out = poses.copy()
    out[:, :3, 3] *= factor
    return out


def odometry(*args: str):
    return runner.invoke(app, ["evaluate", "odometry", *map(str, args)])


def one_line_error(result) -> str:
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1, result.output
    return lines[0]


@pytest.fixture
def files(tmp_path):
    gt = tmp_path / "gt.txt"
    write_poses(gt, curve(20))
    return tmp_path, gt


def test_pose_count_mismatch(files):
    tmp_path, gt = files
    write_poses(tmp_path / "est.txt", curve(19))
    assert one_line_error(odometry("--gt", gt, "--est", tmp_path / "est.txt")) == (
        f"error: {tmp_path / 'est.txt'}: 19 poses, but {gt} has 20")


def test_nan_pose(files):
    tmp_path, gt = files
    lines = gt.read_text().splitlines()
    lines[7] = " ".join(["nan"] + lines[7].split()[1:])
    (tmp_path / "est.txt").write_text("\n".join(lines) + "\n")
    assert one_line_error(odometry("--gt", gt, "--est", tmp_path / "est.txt")) == (
        f"error: {tmp_path / 'est.txt'}:8: pose line holds NaN or infinity")


def test_non_rigid_rotation(files):
    tmp_path, gt = files
    est = curve(20)
    est[3, :3, :3] = 1.1 * np.eye(3)
    write_poses(tmp_path / "est.txt", est)
    assert one_line_error(odometry("--gt", gt, "--est", tmp_path / "est.txt")) == (
        f"error: {tmp_path / 'est.txt'}: pose 3 has a non-rigid rotation (max |R^T R - I| = 0.21, det R = 1.331)")


def test_unknown_sequence_names(tmp_path):
    write_poses(tmp_path / "gt" / "00.txt", curve(20))
    write_poses(tmp_path / "est" / "00.txt", curve(20))
    write_poses(tmp_path / "est" / "05.txt", curve(20))
    assert one_line_error(odometry("--gt", tmp_path / "gt", "--est", tmp_path / "est")) == (
        f"error: {tmp_path / 'est'}: estimates without ground truth in {tmp_path / 'gt'}: 05")


def test_empty_and_missing_files(files):
    tmp_path, gt = files
    (tmp_path / "empty.txt").write_text("\n")
    assert one_line_error(odometry("--gt", gt, "--est", tmp_path / "empty.txt")) == (
        f"error: {tmp_path / 'empty.txt'}: empty pose file")
    assert one_line_error(odometry("--gt", gt, "--est", tmp_path / "nope.txt")) == (
        f"error: {tmp_path / 'nope.txt'}: no such file or folder")
    assert one_line_error(odometry("--gt", gt, "--est", tmp_path / "runs" / "*.txt")) == (
        f"error: --est {tmp_path / 'runs' / '*.txt'}: no file or folder matches")


@pytest.mark.parametrize(("options", "message"), [
    (["--align", "affine"], "--align affine: choose none, scale, se3 or sim3"),
    (["--align", "sim3", "--align-origin"], "--align-origin cannot follow --align sim3 (evo refuses it too): "
                                            "use none or scale"),
    (["--align-frames", "5"], "--align-frames needs --align scale, se3 or sim3"),
    (["--align", "se3", "--align-frames", "0"], "--align-frames 0: must be at least 1"),
    (["--step", "0"], "--step 0: must be at least 1 (the sequences keep every step-th frame)"),
    (["--fps", "0"], "--fps 0: must be positive"),
    (["--mode", "double"], "--mode double: choose float64 or devkit"),
    (["--lengths", "10,x"], "--lengths 10,x: give positive metres separated by commas, e.g. 10,20,40"),
    (["--rpe-frames", "0"], "--rpe-frames 0: must be at least 1"),
])
def test_bad_options(files, options, message):
    _, gt = files
    assert one_line_error(odometry("--gt", gt, "--est", gt, *options)) == f"error: {message}"


def test_align_frames_beyond_the_trajectory(files):
    _, gt = files
    assert one_line_error(odometry("--gt", gt, "--est", gt, "--align", "sim3", "--align-frames", "50")) == (
        f"error: {gt}: --align-frames 50 but it has 20 poses")


def test_single_run_json_and_table(tmp_path):
    write_poses(tmp_path / "gt.txt", curve())
    write_poses(tmp_path / "est.txt", scaled(curve(), 2.5))
    result = odometry("--gt", tmp_path / "gt.txt", "--est", tmp_path / "est.txt", "--align", "scale",
                      "--json", tmp_path / "e.json")
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].startswith("KITTI odometry: alignment scale; mode float64; 10 Hz, step 1")
    assert lines[-1].endswith("every number after alignment scale")
    evaluation = read_evaluation(tmp_path / "e.json")
    assert evaluation.settings.align == Alignment("scale", None, False)
    assert evaluation.sequences["gt"].alignment.scale == pytest.approx(0.4, rel=1e-12)
    assert evaluation.t_err_pct == pytest.approx(0.0, abs=1e-9)


def test_several_runs(tmp_path):
    gt = curve()
    write_poses(tmp_path / "gt" / "09.txt", gt)
    write_poses(tmp_path / "gt" / "10.txt", gt[:700])
    factors = {"seed0": 1.01, "seed1": 1.02, "seed2": 1.04}
    for seed, factor in factors.items():
        write_poses(tmp_path / "runs" / seed / "09.txt", scaled(gt, factor))
        write_poses(tmp_path / "runs" / seed / "10.txt", scaled(gt[:700], factor))
    result = odometry("--gt", tmp_path / "gt", "--est", tmp_path / "runs" / "seed[01]", "--est",
                      tmp_path / "runs" / "seed2", "--json", tmp_path / "all.json", "--plots", tmp_path / "plots",
                      "--devkit-out", tmp_path / "devkit", "--mode", "devkit")
    assert result.exit_code == 0, result.output
    assert "run seed0" in result.output and "mean ± std over 3 runs (sample std, ddof 1)" in result.output
    data = json.loads((tmp_path / "all.json").read_text())
    assert list(data["runs"]) == list(factors)
    t = data["aggregate"]["metrics"]["t_err_pct"]
    assert t["values"] == [data["runs"][seed]["t_err_pct"] for seed in factors] and t["n"] == 3
    assert t["mean"] == pytest.approx(np.mean(t["values"]), rel=1e-12)
    assert t["std"] == pytest.approx(np.std(t["values"], ddof=1), rel=1e-12)
    # A scale error of f - 1 gives t about 100 (f - 1) % of the chord: 1, 2, 4 times the same number.
    assert t["values"][1] / t["values"][0] == pytest.approx(2.0, rel=1e-4)
    assert set(data["aggregate"]["sequences"]) == {"09", "10"}
    plots = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert plots == sorted(["error_vs_length.png", "error_vs_speed.png"] + [
        f"{kind}_{seq}.png" for kind in ("trajectory", "error_vs_length", "error_vs_speed") for seq in ("09", "10")])
    for seed in factors:
        stats = (tmp_path / "devkit" / seed / "stats.txt").read_text().split()
        assert float(stats[0]) == pytest.approx(data["runs"][seed]["t_err_pct"] / 100, abs=1e-6)
        assert (tmp_path / "devkit" / seed / "errors" / "10.txt").is_file()
