"""The typed records of an evaluation: what ``kitti_metric.evaluate_sequences`` returns, what the
evaluation JSON holds (``odometry_io`` writes and reads it), and what the report, plots and aggregate read.

The records mirror the JSON field for field (``odometry_io.evaluation_json`` says where the file
differs): an ``Evaluation`` is its ``Errors`` pooled over every segment, pose and pair of all
sequences, its ``Settings``, the ``SequenceMean`` and one ``SequenceErrors`` per sequence. Units are in the names: t in % of the
segment length, r in deg/m (and rad/m), ATE and RPE translation in m, RPE rotation in deg.
A method that wrote no trajectory has an ``EvaluationFailure`` in place of its evaluation. Several
runs' evaluations make an ``Aggregate`` of each metric's ``Spread``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Literal

from pipeline.evaluation.trajectory import Similarity, Statistics

Axis = Literal["length", "speed"]  # what a row of errors is binned by
CENTRES: dict[Axis, str] = {"length": "length_m", "speed": "speed_kmh"}  # a row's centre, as the files name it
NOT_A_METRIC = {"metric": False}  # field metadata: a number that says what was averaged, not how well (aggregate)


@dataclass(frozen=True)
class EvaluationFailure:
    """What the evaluation of a method that wrote no trajectory holds (the geometric VO lost track on
    some test group): why, per group. The tables show it as "fail", as the paper's do."""

    reason: str


@dataclass(frozen=True)
class BinErrors:
    """KITTI errors of the segments of one per-length or per-speed row (at least 3 segments).

    centre: the nominal length (m) of a per-length row, the speed (km/h) of a per-speed row.
    """

    centre: float
    segments: int
    t_err_pct: float
    r_err_deg_per_m: float


@dataclass(frozen=True)
class KittiErrors:
    """The KITTI metric of a set of segments: t = 100 mean(t_err), r = mean(r_err); None without a segment."""

    segments: int
    t_err_pct: float | None
    r_err_deg_per_m: float | None
    r_err_rad_per_m: float | None
    per_length: tuple[BinErrors, ...]
    per_speed: tuple[BinErrors, ...]

    def rows(self, axis: Axis) -> tuple[BinErrors, ...]:
        """The per-length or the per-speed rows."""
        return self.per_length if axis == "length" else self.per_speed


@dataclass(frozen=True)
class RelativeErrors:
    """RPE of one set of pose pairs: translation t (m) and rotation angle r (deg)."""

    t: Statistics
    r: Statistics


@dataclass(frozen=True)
class Rpe:
    """RPE with pairs ``rpe_delta_frames`` frames apart and ``rpe_delta_m`` metres of ground-truth path apart."""

    frames: RelativeErrors
    metres: RelativeErrors


@dataclass(frozen=True)
class Errors(KittiErrors):
    """Every number of one sequence or of several pooled: the KITTI metric, ATE and RPE after the
    evaluation's alignment, and the report's secondary numbers (RMSE, from the estimate as given;
    None where a fit is degenerate)."""

    ate: Statistics
    rpe: Rpe
    rpe_t_rmse_m: float | None
    rpe_r_rmse_deg: float | None
    ate_unaligned_rmse_m: float | None
    ate_se3_rmse_m: float | None
    ate_sim3_rmse_m: float | None


@dataclass(frozen=True)
class SequenceErrors(Errors):
    """One sequence's errors, the similarity its estimate was aligned by, and how many of its poses
    needed a projected rotation for evo."""

    alignment: Similarity
    projected_rotations: int


@dataclass(frozen=True)
class Alignment:
    """The alignment asked for: method none | scale | se3 | sim3, on the first `frames` poses (None: all),
    then the first pose moved onto the ground truth's (`origin`)."""

    method: str
    frames: int | None
    origin: bool


@dataclass(frozen=True)
class Settings:
    """How an evaluation was made (``kitti_metric.evaluate_sequences``' arguments, checked)."""

    mode: str
    fps: float
    step: int
    lengths_m: tuple[float, ...]
    segment_start_every: int
    align: Alignment
    rpe_delta_frames: int
    rpe_delta_m: float


@dataclass(frozen=True)
class SequenceMean:
    """The mean over the k sequences with a segment of each one's KITTI errors (None for k = 0)."""

    sequences: int = field(metadata=NOT_A_METRIC)
    t_err_pct: float | None
    r_err_deg_per_m: float | None
    r_err_rad_per_m: float | None


@dataclass(frozen=True)
class Evaluation(Errors):
    """An evaluation of a set of sequences: its errors pooled over them all, how it was made, the
    sequence mean and each sequence's errors (by name, sorted)."""

    settings: Settings
    sequence_mean: SequenceMean
    sequences: Mapping[str, SequenceErrors]


@dataclass(frozen=True)
class Spread:
    """One metric over the runs: mean, std (ddof 1), n values present, and every run's value (None kept)."""

    mean: float | None
    std: float | None
    n: int
    values: tuple[float | None, ...]


@dataclass(frozen=True)
class Aggregate:
    """R runs' evaluations in one (``aggregate.aggregate_runs``): each metric's Spread by dotted path, run-level
    (pooled, ``sequence_mean.*``, ...) and per sequence."""

    runs: int
    ddof: int
    settings: Settings
    metrics: Mapping[str, Spread]
    sequences: Mapping[str, Mapping[str, Spread]]
