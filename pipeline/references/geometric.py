"""Geometric monocular visual odometry: the VISO2-M / ORB-SLAM2-M style baseline of the tables.

Per frame pair: GFTT corners tracked by pyramidal KLT with a forward-backward check (re-detected
when too few survive), a five-point essential matrix in RANSAC (``cv2.findEssentialMat``), the
pose from ``cv2.recoverPose`` and the metric scale either from the road plane and the known
camera height (``scale="ground"``, see `groundplane`) or from the ground-truth step length
(``scale="gt"``, a diagnosis of rotation and direction alone).

Robustness, as in the paper's tables: a pair without a solution keeps the previous motion
(constant velocity) and is counted; a run of such pairs longer than ``max_failed_run`` (or more
than ``max_failed_fraction`` of all pairs) makes the whole sequence a *fail* with a reason,
never a silent trajectory. Pairs whose median flow is below ``static_flow_px`` (car standing
still) give the identity motion. In ground mode, steps made before the first good road fit (a
car pulling away) take that fit's scale once it comes; a sequence without any fails.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

from pipeline.datasets.sequence import RawSequence, read_image
from pipeline.errors import InputError
from pipeline.geometry import chain, relative_pose, to_homogeneous
from pipeline.references.groundplane import GroundOptions, RoadPitch, ground_scale

Scale = Literal["ground", "gt"]


@dataclass(frozen=True)
class VoOptions:
    """Tunables of the tracker, the pose solver and the failure policy (pixels at native size).

    scale_window: the ground scale is the median of the last this many road-plane estimates
    (a poor fit reuses the previous scale).
    """

    max_features: int = 1000
    min_distance: int = 10
    quality: float = 0.005
    redetect_below: int = 600
    klt_window: int = 15
    klt_levels: int = 4
    klt_iterations: int = 20
    fb_threshold: float = 1.0
    ransac_threshold: float = 1.0
    ransac_prob: float = 0.999
    min_tracks: int = 30
    min_inliers: int = 20
    max_rotation_deg: float = 30.0
    static_flow_px: float = 0.5
    max_failed_run: int = 5
    max_failed_fraction: float = 0.05
    scale_window: int = 3
    ground: GroundOptions = field(default_factory=GroundOptions)
    seed: int = 0

    @classmethod
    def from_settings(cls, values: Mapping) -> VoOptions:
        """The options of a plain mapping of these fields, ``ground`` a mapping of GroundOptions' (params.yaml's
        ``baseline.vo``, as the baseline stage and benchmarks read it)."""
        return cls(**{**values, "ground": GroundOptions(**values["ground"])})


@dataclass
class VoResult:
    """poses: (N, 4, 4) camera-to-world, one per input frame, or None when failed.

    stats: frames, pairs, failed_pairs (held at constant velocity), longest_failed_run, static_pairs,
    scale_fallbacks (ground mode: previous scale reused), mean_inliers, seconds, ms_per_frame, scales.
    """

    poses: np.ndarray | None
    failed: bool
    reason: str
    stats: dict


def iter_images(paths: Iterable[Path], transform: Callable[[np.ndarray], np.ndarray] | None = None) -> Iterator[np.ndarray]:
    """Grey uint8 (H, W) frames read from `paths`, each passed through `transform` (e.g. a blur) if given."""
    for path in paths:
        image = read_image(path, color=False)[..., 0]
        yield image if transform is None else transform(image)


def _grey(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    elif image.ndim == 3 and image.shape[2] == 1:
        image = image[..., 0]
    if image.ndim != 2 or image.dtype != np.uint8:
        raise InputError(f"mono VO needs grey uint8 (H, W) frames, got {image.dtype} {image.shape}")
    return np.ascontiguousarray(image)


def _detect(image: np.ndarray, existing: np.ndarray, options: VoOptions) -> np.ndarray:
    """Existing (M, 2) points topped up with new GFTT corners away from them -> (M', 2) float32."""
    mask = np.full(image.shape, 255, np.uint8)
    for x, y in existing.astype(int):
        cv2.circle(mask, (int(x), int(y)), options.min_distance, 0, -1)
    wanted = options.max_features - len(existing)
    if wanted <= 0:
        return existing
    found = cv2.goodFeaturesToTrack(image, wanted, options.quality, options.min_distance, mask=mask)
    if found is None:
        return existing
    return np.vstack([existing, found.reshape(-1, 2)]).astype(np.float32)


def _track(prev: np.ndarray, cur: np.ndarray, points: np.ndarray, options: VoOptions) -> tuple[np.ndarray, np.ndarray]:
    """KLT prev -> cur with a forward-backward check: matched (M, 2) pairs (p0, p1)."""
    if len(points) == 0:
        return points, points
    lk = dict(
        winSize=(options.klt_window, options.klt_window),
        maxLevel=options.klt_levels,
        criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, options.klt_iterations, 0.03),
    )
    p0 = points.reshape(-1, 1, 2).astype(np.float32)
    p1, ok1, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, None, **lk)
    back, ok2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, **lk)
    p0, p1, back = p0.reshape(-1, 2), p1.reshape(-1, 2), back.reshape(-1, 2)
    height, width = cur.shape
    good = (ok1.ravel() == 1) & (ok2.ravel() == 1) & (np.linalg.norm(back - p0, axis=1) < options.fb_threshold)
    good &= (p1[:, 0] >= 0) & (p1[:, 0] < width - 1) & (p1[:, 1] >= 0) & (p1[:, 1] < height - 1)
    return p0[good], p1[good]


@dataclass
class _Pair:
    """Outcome of one frame pair: a unit-scale motion, 'static', or a failure reason."""

    rotation: np.ndarray | None = None
    translation: np.ndarray | None = None  # x1 = R x0 + t, unit norm
    inliers: tuple[np.ndarray, np.ndarray] | None = None
    static: bool = False
    reason: str = ""


def _solve_pair(p0: np.ndarray, p1: np.ndarray, K: np.ndarray, options: VoOptions) -> _Pair:
    if len(p0) < options.min_tracks:
        return _Pair(reason=f"too few tracked features ({len(p0)} < {options.min_tracks})")
    if np.median(np.linalg.norm(p1 - p0, axis=1)) < options.static_flow_px:
        return _Pair(static=True)
    E, mask = cv2.findEssentialMat(p0, p1, K, cv2.RANSAC, options.ransac_prob, options.ransac_threshold)
    if E is None or E.shape != (3, 3):
        return _Pair(reason="no essential matrix")
    # A far distance threshold: OpenCV's default (50 baselines) drops every point of a slow pair.
    good, R, t, mask, _ = cv2.recoverPose(E, p0, p1, K, distanceThresh=1e6, mask=mask)
    if good < options.min_inliers:
        return _Pair(reason=f"too few inliers ({good} < {options.min_inliers})")
    angle = np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))
    if angle > options.max_rotation_deg:
        return _Pair(reason=f"implausible rotation ({angle:.1f} deg)")
    keep = mask.ravel() > 0
    return _Pair(rotation=R, translation=t.ravel() / np.linalg.norm(t), inliers=(p0[keep], p1[keep]))


def _motion(rotation: np.ndarray, translation: np.ndarray, length: float) -> np.ndarray:
    """Camera-to-camera motion (4, 4) of frame 1 in frame 0 from x1 = R x0 + t, |t| set to `length`."""
    motion = np.eye(4)
    motion[:3, :3] = rotation.T
    motion[:3, 3] = -rotation.T @ translation * length
    return motion


def _with_length(motion: np.ndarray, length: float) -> np.ndarray:
    out = motion.copy()
    norm = np.linalg.norm(motion[:3, 3])
    out[:3, 3] = motion[:3, 3] / norm * length if norm > 0 else 0.0
    return out


class _RoadScale:
    """Metric step length from road-height fits: the median of the last `scale_window` fits; a poor
    fit reuses the previous length (counted in `fallbacks`); None until a first fit succeeds. It
    keeps the drive's camera pitch (`groundplane.RoadPitch`)."""

    def __init__(self, K: np.ndarray, camera_height: float, options: VoOptions, rng: np.random.Generator):
        self.K, self.camera_height, self.options, self.rng = K, camera_height, options, rng
        self.pitch = RoadPitch(options.ground.pitch_deg, options.ground.pitch_warmup)
        self.recent: deque[float] = deque(maxlen=options.scale_window)
        self.fallbacks = 0

    def __call__(self, pair: _Pair, image_height: int) -> float | None:
        fit = ground_scale(*pair.inliers, self.K, pair.rotation, pair.translation, image_height,
                           self.camera_height, self.options.ground, self.pitch, self.rng)
        if fit is not None:
            self.recent.append(fit[0])
        elif self.recent:
            self.fallbacks += 1
        return self.length

    @property
    def length(self) -> float | None:
        return float(np.median(self.recent)) if self.recent else None


@dataclass
class _Tally:
    """What a run of `run_mono_vo` counts: failed and static pairs, the current and longest failed run."""

    run: int = 0
    longest_run: int = 0
    failed_pairs: int = 0
    static_pairs: int = 0
    inliers: list[int] = field(default_factory=list)
    last_reason: str = ""

    def motion(self, pair, length: float | None, velocity: np.ndarray, scale: Scale) -> np.ndarray:
        """The motion of one pair: identity when static, the solved one, else the previous motion held
        (constant velocity; at the gt step length in gt mode)."""
        self.run = self.run + 1 if pair.reason else 0
        self.longest_run = max(self.longest_run, self.run)
        if pair.static:
            self.static_pairs += 1
            return np.eye(4)
        if pair.rotation is not None:
            self.inliers.append(len(pair.inliers[0]))
            return _motion(pair.rotation, pair.translation, length)
        self.failed_pairs += 1
        self.last_reason = pair.reason
        return velocity if scale == "ground" else _with_length(velocity, length)


def run_mono_vo(
    images: Iterable[np.ndarray],
    K: np.ndarray,
    camera_height: float = 1.65,
    scale: Scale = "ground",
    gt_poses: np.ndarray | None = None,
    options: VoOptions | None = None,
) -> VoResult:
    """Monocular VO over consecutive `images` (grey uint8 (H, W); colour or (H, W, 1) is converted).

    K: (3, 3) intrinsics at the images' size. scale="gt" needs gt_poses (N, 3|4, 4), one per
    image, and sets every step's length to the ground-truth one. Returns poses (N, 4, 4) starting
    at gt_poses[0] (identity without ground truth), or failed=True with a reason.
    """
    options = options or VoOptions()
    if scale not in ("ground", "gt"):
        raise InputError(f"unknown scale mode {scale!r} (choose ground or gt)")
    K = np.asarray(K, dtype=np.float64)[:3, :3]
    gt = None if gt_poses is None else to_homogeneous(gt_poses)
    if scale == "gt" and gt is None:
        raise InputError("scale='gt' needs gt_poses")
    cv2.setRNGSeed(options.seed)
    rng = np.random.default_rng(options.seed)
    start = time.perf_counter()

    road = _RoadScale(K, camera_height, options, rng)
    tally = _Tally()
    motions: list[np.ndarray] = []
    pending: list[int] = []  # ground mode: motions made before the first road fit, rescaled by it
    velocity = np.eye(4)
    prev = points = None
    for index, image in enumerate(images):
        image = _grey(image)
        if prev is None:
            prev, points = image, _detect(image, np.empty((0, 2), np.float32), options)
            continue
        if gt is not None and index >= len(gt):
            raise InputError(f"gt_poses has {len(gt)} poses, fewer than the images")
        if len(points) < options.redetect_below:
            points = _detect(prev, points, options)
        p0, p1 = _track(prev, image, points, options)
        pair = _solve_pair(p0, p1, K, options)
        length = None if gt is None else float(np.linalg.norm(relative_pose(gt[index - 1], gt[index])[:3, 3]))
        if pair.rotation is not None and scale == "ground":
            length = road(pair, image.shape[0]) or 1.0
        motion = tally.motion(pair, length, velocity, scale)
        if not pair.reason:
            velocity = motion
        motions.append(motion)
        if scale == "ground" and road.length is None:
            pending.append(len(motions) - 1)
        elif pending:
            for i in pending:
                motions[i] = _with_length(motions[i], road.length)
            pending.clear()
        if tally.run > options.max_failed_run:
            break
        prev, points = image, p1
    return _result(motions, tally, road, bool(pending), prev is not None, time.perf_counter() - start,
                   None if gt is None else gt[0], options)


def _result(motions: list[np.ndarray], tally: _Tally, road: _RoadScale, unscaled: bool, any_frame: bool,
            seconds: float, first: np.ndarray | None, options: VoOptions) -> VoResult:
    """The trajectory of a finished run, or its failure (the first reason that holds), with its stats."""
    pairs = len(motions)
    stats = {
        "frames": pairs + any_frame, "pairs": pairs, "failed_pairs": tally.failed_pairs,
        "longest_failed_run": tally.longest_run, "static_pairs": tally.static_pairs, "scale_fallbacks": road.fallbacks,
        "mean_inliers": float(np.mean(tally.inliers)) if tally.inliers else 0.0,
        "seconds": seconds, "ms_per_frame": 1000 * seconds / max(pairs + 1, 1),
        "scales": [float(np.linalg.norm(m[:3, 3])) for m in motions],
    }
    failed = tally.failed_pairs
    if not any_frame or pairs == 0:
        return VoResult(None, True, "fewer than two frames", stats)
    if tally.run > options.max_failed_run:
        return VoResult(None, True, f"tracking lost for more than {options.max_failed_run} consecutive frames at frame {pairs}: {tally.last_reason}", stats)
    if failed > options.max_failed_fraction * pairs and failed > 1:
        return VoResult(None, True, f"{failed} of {pairs} frame pairs failed (> {options.max_failed_fraction:.0%}): {tally.last_reason}", stats)
    if tally.static_pairs == pairs:
        return VoResult(None, True, "no motion: every frame pair below the static-flow threshold", stats)
    if unscaled:
        return VoResult(None, True, "no road plane found for the scale", stats)
    return VoResult(chain(np.stack(motions), first), False, "", stats)


def run_variant(
    sequence: RawSequence,
    frames: Sequence[int],
    transform: Callable[[np.ndarray], np.ndarray] | None = None,
    scale: Scale = "ground",
    camera_height: float = 1.65,
    options: VoOptions | None = None,
) -> VoResult:
    """Mono VO on the kept `frames` (indices) of a raw sequence at native resolution.

    transform: applied to each grey frame before tracking (e.g. the d2blur Gaussian blur).
    Ground truth (for scale="gt") is the sequence's poses at the kept frames.
    """
    frames = list(frames)
    gt = None if sequence.poses is None else sequence.poses[frames]
    paths = [sequence.image_paths[i] for i in frames]
    return run_mono_vo(iter_images(paths, transform), sequence.camera[:, :3], camera_height, scale, gt, options)
