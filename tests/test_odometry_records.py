"""The evaluation records and their one writer and reader: record -> file -> record, the exact bytes."""

from __future__ import annotations

import json
from dataclasses import fields

import numpy as np
import pytest
from trajectories import drive

from pipeline.errors import InputError
from pipeline.evaluation import kitti_metric as km
from pipeline.evaluation import odometry_io
from pipeline.evaluation.aggregate import aggregate_runs
from pipeline.evaluation.results import (
    Alignment,
    BinErrors,
    Errors,
    Evaluation,
    RelativeErrors,
    Rpe,
    SequenceErrors,
    SequenceMean,
    Settings,
)
from pipeline.evaluation.trajectory import Similarity, Statistics


def stats(value: float) -> Statistics:
    return Statistics(1, value, value, value, 0.0, value, value)


NONE = Statistics(0, None, None, None, None, None, None)
SEQUENCE = SequenceErrors(
    segments=3, t_err_pct=1.5, r_err_deg_per_m=0.25, r_err_rad_per_m=0.004,
    per_length=(BinErrors(100.0, 3, 1.5, 0.25),), per_speed=(BinErrors(36.0, 3, 1.25, 0.5),),
    ate=stats(2.0), rpe=Rpe(RelativeErrors(stats(0.1), stats(0.2)), RelativeErrors(NONE, NONE)),
    rpe_t_rmse_m=0.1, rpe_r_rmse_deg=0.2, ate_unaligned_rmse_m=2.0, ate_se3_rmse_m=None, ate_sim3_rmse_m=1.0,
    alignment=Similarity(0.5, np.eye(3), np.array([1.0, 0.0, -2.0])), projected_rotations=4)
POOLED = {f.name: getattr(SEQUENCE, f.name) for f in fields(Errors)}
SETTINGS = Settings("devkit", 10, 2, (100.0,), 5, Alignment("scale", 100, True), 1, 100.0)
EVALUATION = Evaluation(**POOLED, settings=SETTINGS, sequence_mean=SequenceMean(1, 1.5, 0.25, 0.004),
                        sequences={"09": SEQUENCE})


def written_stats(value: float | None, count: int = 1) -> dict:
    return {"count": count, "rmse": value, "mean": value, "median": value, "std": None if value is None else 0.0,
            "min": value, "max": value}


ERRORS = {
    "segments": 3, "t_err_pct": 1.5, "r_err_deg_per_m": 0.25, "r_err_rad_per_m": 0.004,
    "per_length": [{"length_m": 100.0, "segments": 3, "t_err_pct": 1.5, "r_err_deg_per_m": 0.25}],
    "per_speed": [{"speed_kmh": 36.0, "segments": 3, "t_err_pct": 1.25, "r_err_deg_per_m": 0.5}],
    "ate": written_stats(2.0),
    "rpe": {"frames": {"t": written_stats(0.1), "r": written_stats(0.2)},
            "metres": {"t": written_stats(None, 0), "r": written_stats(None, 0)}},
    "rpe_t_rmse_m": 0.1, "rpe_r_rmse_deg": 0.2, "ate_unaligned_rmse_m": 2.0, "ate_se3_rmse_m": None,
    "ate_sim3_rmse_m": 1.0,
}
WRITTEN = {  # the file's exact content, in order
    "mode": "devkit", "fps": 10, "step": 2, "lengths_m": [100.0], "segment_start_every": 5,
    "align": {"method": "scale", "frames": 100, "origin": True}, "rpe_delta_frames": 1, "rpe_delta_m": 100.0,
    "average": "pooled: mean over all segments of all sequences (the devkit's average)", **ERRORS,
    "sequence_mean": {"average": "mean over sequences of each sequence's pooled error (sequences without segments "
                                 "left out)", "sequences": 1, "t_err_pct": 1.5, "r_err_deg_per_m": 0.25,
                      "r_err_rad_per_m": 0.004},
    "sequences": {"09": {**ERRORS, "alignment": {"scale": 0.5, "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                                                                             [0.0, 0.0, 1.0]],
                                                 "translation": [1.0, 0.0, -2.0]},
                         "projected_rotations": 4}},
}


def test_written_bytes_are_pinned_and_read_back_to_the_record(tmp_path):
    odometry_io.write_evaluation(tmp_path / "e.json", EVALUATION)
    assert (tmp_path / "e.json").read_text() == json.dumps(WRITTEN, indent=2) + "\n"
    back = odometry_io.read_evaluation(tmp_path / "e.json")
    assert back == EVALUATION and back.settings.fps == 10 and isinstance(back.settings.fps, int)
    assert back.sequences["09"].alignment.translation.tolist() == [1.0, 0.0, -2.0]
    assert back.per_speed[0].centre == 36.0 and back.sequences["09"].projected_rotations == 4


@pytest.mark.parametrize("options", [{}, {"mode": "devkit", "step": 2, "align": "scale", "align_frames": 50,
                                          "align_origin": True, "rpe_delta_frames": 3, "rpe_delta_m": 30.0}])
def test_real_evaluation_round_trips_to_the_same_record_and_bytes(tmp_path, options):
    gt = drive(700)
    est = gt.copy()
    est[:, :3, 3] *= 1.02
    evaluation = km.evaluate_sequences({"09": (gt, est), "10": (drive(60), drive(60))}, **options)
    odometry_io.write_evaluation(tmp_path / "e.json", evaluation)
    back = odometry_io.read_outcome(tmp_path / "e.json")
    assert back == evaluation and back.sequences["10"].t_err_pct is None and back.sequences["10"].per_length == ()
    odometry_io.write_evaluation(tmp_path / "again.json", back)
    assert (tmp_path / "again.json").read_bytes() == (tmp_path / "e.json").read_bytes()


def test_several_runs_file(tmp_path):
    runs = {"a": EVALUATION, "b": Evaluation(**{**POOLED, "t_err_pct": 2.5}, settings=EVALUATION.settings,
                                             sequence_mean=EVALUATION.sequence_mean, sequences={})}
    odometry_io.write_runs(tmp_path / "all.json", runs, aggregate_runs(list(runs.values())))
    data = json.loads((tmp_path / "all.json").read_text())
    assert data["runs"]["a"] == WRITTEN and data["runs"]["b"]["t_err_pct"] == 2.5
    assert data["aggregate"]["metrics"]["t_err_pct"] == {"mean": 2.0, "std": pytest.approx(0.5 ** 0.5), "n": 2,
                                                         "values": [1.5, 2.5]}
    assert data["aggregate"]["settings"] == {key: WRITTEN[key] for key in list(WRITTEN)[:8]}
    assert data["aggregate"]["sequences"]["09"]["projected_rotations"] == {"mean": 4.0, "std": None, "n": 1,
                                                                           "values": [4, None]}


@pytest.mark.parametrize(("text", "message"), [
    ("[1, 2]", "not a KITTI evaluation"),
    (json.dumps({**WRITTEN, "ate": {"count": 1}}), r"not a KITTI evaluation \(missing or malformed 'rmse'\)"),
    (json.dumps({key: value for key, value in WRITTEN.items() if key != "step"}), "not a KITTI evaluation"),
])
def test_malformed_evaluations_are_input_errors(tmp_path, text, message):
    (tmp_path / "e.json").write_text(text)
    with pytest.raises(InputError, match=message):
        odometry_io.read_evaluation(tmp_path / "e.json")
