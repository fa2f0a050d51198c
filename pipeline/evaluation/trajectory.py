"""Alignment, ATE and RPE of an estimated trajectory against ground truth, computed by evo.

Poses are camera-to-world (N, 4, 4) float64 matrices ``P_i = [R_i | p_i]`` (estimate) and
``Q_i = [S_i | q_i]`` (ground truth), the same frames in the same order. evo (github.com/MichaelGrupp/evo)
does the work: ``PosePath3D.align`` / ``align_origin`` (its ``umeyama_alignment``), ``metrics.APE`` and
``metrics.RPE``; it is imported inside the functions, so importing this module stays cheap.

Alignment of the estimate onto the ground truth (``align_trajectory``), Umeyama (1991) on the
positions of the first ``frames`` poses (all by default; evo's ``--n_to_align``):

* ``none``: as given.
* ``scale``: ``p_i -> s p_i``, s the scale of the Sim(3) Umeyama fit, applied alone (evo's
  ``--correct_scale`` without ``--align``; kitti-odom-eval's ``scale_7dof``).
* ``se3``: ``P_i -> [R | t] P_i`` minimising ``sum ||R p_i + t - q_i||^2`` (evo's ``--align``;
  kitti-odom-eval's ``6dof``).
* ``sim3``: ``p_i -> s R p_i + t``, ``R_i -> R R_i`` (evo's ``--align --correct_scale``;
  kitti-odom-eval's ``7dof``).
* ``origin`` (after none or scale; evo refuses it with se3/sim3 and so do we):
  ``P_i -> Q_0 inv(P_0) P_i``, the first poses coincide (evo's ``--align_origin``).

Every alignment is one similarity ``P_i -> [R R_i | s R p_i + t]``, recorded as ``Similarity``.

Metrics (on the aligned estimate), errors ``e_k`` summarised by ``error_statistics``:

* ATE (evo's APE, ``PoseRelation.translation_part``): ``e_i = ||p_i - q_i||`` (m), one per pose.
* RPE (evo's RPE) of a pair (i, j): ``E = inv(inv(Q_i) Q_j) inv(P_i) P_j``; translation
  ``||t_E||`` (m, ``translation_part``) and rotation angle ``|log R_E|`` (deg,
  ``rotation_angle_deg``). Pairs (evo's consecutive pairs, ``all_pairs=False``): ``delta`` frames:
  (0, d), (d, 2d), ...; ``delta`` metres: each pair ends at the first pose with at least d metres of
  ground-truth path since its start, the next pair starts there (evo's ``filter_pairs_by_path`` with
  ``pairs_from_reference=True``: the same pairs for every estimate).

Rotations: a rotation with ``max |R^T R - I| > RIGID_TOLERANCE`` or ``det R <= 0`` is not a rotation
(``first_non_rigid``; the callers reject it). evo's metrics need ``R^T R = I`` to evo's own test
(``lie.is_so3``, about 1e-6), which float32-composed trajectories miss: for evo only, such a rotation
is replaced by its nearest rotation (``U V^T`` of its SVD); ``projected_rotations`` counts them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from pipeline.errors import InputError

Method = Literal["none", "scale", "se3", "sim3"]
DeltaUnit = Literal["frames", "m"]
ALIGNMENTS: tuple[str, ...] = ("none", "scale", "se3", "sim3")
RIGID_TOLERANCE = 1e-3


@dataclass(frozen=True)
class Similarity:
    """The alignment applied to an estimate: ``P_i -> [R R_i | s R p_i + t]``.

    scale s, rotation R (3, 3), translation t (3,); identity for ``none``.
    """

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, poses: np.ndarray) -> np.ndarray:
        """(N, 4, 4) -> (N, 4, 4) ``[R R_i | s R p_i + t]``."""
        out = np.array(poses, dtype=np.float64)
        out[:, :3, :3] = self.rotation @ out[:, :3, :3]
        out[:, :3, 3] = self.scale * out[:, :3, 3] @ self.rotation.T + self.translation
        return out

    def __eq__(self, other: object) -> bool:
        """Equal scale and element-wise equal arrays (the generated == would compare arrays ambiguously)."""
        return (isinstance(other, Similarity) and self.scale == other.scale
                and np.array_equal(self.rotation, other.rotation)
                and np.array_equal(self.translation, other.translation))


@dataclass(frozen=True)
class Statistics:
    """evo's statistics of K errors (``error_statistics``): count K and rmse, mean, median, std, min, max
    (all None for K = 0)."""

    count: int
    rmse: float | None
    mean: float | None
    median: float | None
    std: float | None
    min: float | None
    max: float | None


IDENTITY = Similarity(1.0, np.eye(3), np.zeros(3))


def first_non_rigid(poses: np.ndarray, tolerance: float = RIGID_TOLERANCE) -> int | None:
    """Index of the first (N, 4, 4) pose whose rotation block is no rotation, or None.

    Not a rotation: ``max |R^T R - I| > tolerance`` or ``det R <= 0``.
    """
    rot = poses[:, :3, :3]
    gram = np.swapaxes(rot, 1, 2) @ rot
    bad = (np.abs(gram - np.eye(3)).max(axis=(1, 2)) > tolerance) | (np.linalg.det(rot) <= 0)
    return int(np.argmax(bad)) if bad.any() else None


def _evo_so3(rot: np.ndarray) -> np.ndarray:
    """(N, 3, 3) -> (N,) whether evo's ``lie.is_so3`` accepts each (its ``np.allclose`` tests, vectorised)."""
    gram = np.swapaxes(rot, 1, 2) @ rot
    orthogonal = np.isclose(gram, np.eye(3), rtol=1e-5, atol=1e-6).all(axis=(1, 2))
    return orthogonal & np.isclose(np.linalg.det(rot), 1.0, rtol=1e-5, atol=1e-6)


def projected_rotations(poses: np.ndarray) -> int:
    """How many of the (N, 4, 4) poses evo's SO(3) test rejects (replaced for evo, see module docstring)."""
    return int((~_evo_so3(poses[:, :3, :3])).sum())


def _path(poses: np.ndarray):
    """(N, 4, 4) -> evo PosePath3D, rotations evo rejects replaced by their nearest rotation."""
    from evo.core.trajectory import PosePath3D

    poses = np.array(poses, dtype=np.float64)
    bad = ~_evo_so3(poses[:, :3, :3])
    if bad.any():
        u, _, vt = np.linalg.svd(poses[bad, :3, :3])
        poses[bad, :3, :3] = u @ vt
    return PosePath3D(poses_se3=list(poses))


def align_trajectory(
    gt: np.ndarray, est: np.ndarray, method: Method = "none", frames: int | None = None, origin: bool = False
) -> tuple[np.ndarray, Similarity]:
    """Align est (N, 4, 4) onto gt (N, 4, 4) with evo -> (aligned est (N, 4, 4), the Similarity applied).

    method: none | scale | se3 | sim3; frames: Umeyama on the first `frames` poses (None: all);
    origin: then move the first pose onto gt's first pose. Formulas: module docstring. evo finds the
    similarity; it is applied to est as given (rotations evo needed projected stay as they were),
    and est itself is returned when there is nothing to align.
    ValueError for a bad combination of arguments; InputError when `frames` exceeds N or the fit is
    degenerate (collinear or constant positions).
    """
    from evo.core.geometry import GeometryException

    if method not in ALIGNMENTS:
        raise ValueError(f"unknown alignment {method!r} (choose from {', '.join(ALIGNMENTS)})")
    if origin and method in ("se3", "sim3"):
        raise ValueError(f"origin alignment cannot follow {method} alignment (evo refuses the combination too)")
    if frames is not None and method == "none":
        raise ValueError("align frames given without an alignment (scale, se3 or sim3)")
    if frames is not None and not 1 <= frames <= len(est):
        raise InputError(f"align frames {frames} is not within the {len(est)} poses")
    if method == "none" and not origin:
        return est, IDENTITY
    path_gt, path_est = _path(gt), _path(est)
    similarity = IDENTITY
    if method != "none":
        try:
            rot, trans, scale = path_est.align(path_gt, correct_scale=method in ("scale", "sim3"),
                                               correct_only_scale=method == "scale", n=frames or -1)
        except GeometryException:
            raise InputError(f"{method} alignment on {frames or len(est)} poses is degenerate: "
                             "collinear or constant positions") from None
        similarity = Similarity(float(scale), IDENTITY.rotation, IDENTITY.translation) if method == "scale" else (
            Similarity(float(scale), rot, trans))
    if origin:
        move = path_est.align_origin(path_gt)
        similarity = Similarity(similarity.scale, move[:3, :3] @ similarity.rotation,
                                move[:3, :3] @ similarity.translation + move[:3, 3])
    return similarity.apply(est), similarity


def ate_errors(gt: np.ndarray, est: np.ndarray) -> np.ndarray:
    """(N,) ATE ``||p_i - q_i||`` (m) of est against gt as given (align first), by evo's APE."""
    from evo.core import metrics

    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((_path(gt), _path(est)))
    return np.asarray(ape.error, dtype=np.float64)


def rpe_errors(gt: np.ndarray, est: np.ndarray, delta: float, unit: DeltaUnit) -> tuple[np.ndarray, np.ndarray]:
    """RPE of est against gt by evo: ((K,) translation errors (m), (K,) rotation errors (deg)).

    delta in frames (an integer >= 1) or metres of ground-truth path (unit "m"); pairs as in the
    module docstring; K = 0 (two empty arrays) when the trajectory is too short for one pair. evo's RPE
    gives the relative pose errors E_k and their translation norms; their rotation angles are evo's
    ``so3_log_angle`` of each, taken over all K at once (evo's per-matrix loop is most of its run time).
    """
    from evo.core import filters, metrics

    evo_unit = {"frames": metrics.Unit.frames, "m": metrics.Unit.meters}[unit]
    rpe = metrics.RPE(metrics.PoseRelation.translation_part, delta, evo_unit, all_pairs=False,
                      pairs_from_reference=True)
    try:
        rpe.process_data((_path(gt), _path(est)))
    except filters.FilterException:
        return np.zeros(0), np.zeros(0)
    return np.asarray(rpe.error, dtype=np.float64), _rotation_angles_deg(
        np.asarray(rpe.E, dtype=np.float64).reshape(-1, 4, 4)[:, :3, :3], delta, unit)


def _rotation_angles_deg(rotations: np.ndarray, delta: float, unit: DeltaUnit) -> np.ndarray:
    """(K, 3, 3) rotations -> (K,) their angles |log R| (deg), as evo's ``so3_log_angle`` gives them (its
    SO(3) check, then scipy's rotation vector), for all K at once; InputError (naming the RPE delta) where
    a matrix fails evo's check."""
    from evo.core.lie_algebra import sst_rotation_from_matrix

    if not len(rotations):
        return np.zeros(0)
    if not _evo_so3(rotations).all():
        raise InputError(f"a relative rotation at delta {delta} {unit} is not a rotation to evo's tolerance "
                         "(re-orthonormalise the rotations)")
    return np.abs(np.degrees(np.linalg.norm(sst_rotation_from_matrix(rotations).as_rotvec(), axis=1)))


def error_statistics(errors: np.ndarray) -> Statistics:
    """(K,) errors -> Statistics, evo's: rmse = sqrt(mean e^2), std = sqrt(mean (e - mean e)^2) (population,
    as evo); all but the count None when K = 0."""
    errors = np.asarray(errors, dtype=np.float64)
    if not len(errors):
        return Statistics(0, None, None, None, None, None, None)
    return Statistics(len(errors), float(np.sqrt(np.mean(errors**2))), float(np.mean(errors)), float(np.median(errors)),
                      float(np.std(errors)), float(np.min(errors)), float(np.max(errors)))
