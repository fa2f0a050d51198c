"""The report's table model: results by (variant, method), table cells, and the tables as text pieces.

Input: a list of ``RunResult`` (one method on one test variant, one seed). A ``Grid`` holds them by
(variant label, method), rows in ``VARIANTS`` order and columns in ``METHODS`` order (others
appended as seen). A cell is a ``Cell`` (numbers), an ``EvaluationFailure`` (shown "fail") or None
(not run, "–"); over several seeds a Cell holds the mean of each number and the spread of t and r.

The yaw tables (one per variant) give each method's ``driving.yaw_response`` over the variant's sequences:
how its per-frame yaw follows the truth's in the turns (slope, bias) and on the straights (mean yaw);
``mean ± std`` over seeds.

The drive table gives the test drives' figures (``driving.driving_figures``) against KITTI's range
(``driving.TARGETS``): a row per drive and one of all of them pooled, ``*`` where a figure falls outside.

Table cells are ``t / r`` (translation %, rotation deg/m, pooled over the variant's sequences;
``t ± std / r ± std`` over seeds); the best t and the best r of each row are bold (ties all bold,
compared as printed); "n/a" where no sequence reached 100 m.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.evaluation.aggregate import spread
from pipeline.evaluation.driving import (
    STRAIGHT_DEG,
    TARGETS,
    TURNING_DEG,
    YawResponse,
    driving_figures,
    meets,
    target_text,
    yaw_response,
)
from pipeline.evaluation.results import Errors, Evaluation, EvaluationFailure, Spread
from pipeline.experiments import TEST_VARIANTS, variant_label
from pipeline.variants import VARIANTS as VARIANTS_BY_NAME

METHODS: tuple[str, ...] = (
    "geometric", "ST-VO (Flow)", "ST-VO (BF)", "LS-VO (Flow)", "LS-VO (BF)", "zero motion", "constant velocity",
)
VARIANTS: tuple[str, ...] = tuple(variant_label(v) for v in TEST_VARIANTS)
FAIL, MISSING, NOT_AVAILABLE = "fail", "–", "n/a"  # what a failed, a not-run and a segment-less cell show
T_DIGITS, R_DIGITS = 2, 4
SECONDARY: tuple[tuple[str, int, Callable[[Errors], float | None]], ...] = (  # (header, digits, number)
    ("RPE t [m]", 3, lambda e: e.rpe_t_rmse_m), ("RPE r [deg]", 3, lambda e: e.rpe_r_rmse_deg),
    ("ATE, no alignment [m]", 2, lambda e: e.ate_unaligned_rmse_m),
    ("ATE, SE(3) aligned [m]", 2, lambda e: e.ate_se3_rmse_m),
    ("ATE, Sim(3) aligned [m]", 2, lambda e: e.ate_sim3_rmse_m),
)


@dataclass(frozen=True)
class RunResult:
    """One method on one test variant.

    method: a column (METHODS, others are appended); variant: a row ("d1", "d2", "d2 + blur" or the
    data names "d2blur"...); evaluation: its Evaluation, or the EvaluationFailure of a method that
    lost track; trajectories: {sequence: (gt (N, 4, 4), est (N, 4, 4))} for the figures; seed: the
    training seed of a network's run (several seeds of one method and variant become one cell,
    mean ± std), None for a reference.
    """

    method: str
    variant: str
    evaluation: Evaluation | EvaluationFailure
    trajectories: Mapping[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    seed: int | None = None

    @property
    def failed(self) -> bool:
        return isinstance(self.evaluation, EvaluationFailure)


@dataclass(frozen=True)
class Cell:
    """The numbers of one table cell: one run's errors, or the mean of each over its seeds.

    t_err_pct, r_err_deg_per_m: None without a segment; secondary: SECONDARY's numbers (None where
    any seed has none); seeds: how many runs; t_seeds, r_seeds: the spread of t and r over several
    seeds (`aggregate.spread`: sample std, ddof 1, each seed's value), else None.
    """

    segments: int
    t_err_pct: float | None
    r_err_deg_per_m: float | None
    secondary: tuple[float | None, ...]
    seeds: int = 1
    t_seeds: Spread | None = None
    r_seeds: Spread | None = None


def seeds_spread(values: Sequence[float | None]) -> Spread | None:
    """The spread of one number over a cell's seeds, None where any seed has none."""
    return None if any(v is None for v in values) else spread(values)


def over_seeds(entries: Sequence[Errors]) -> Cell:
    """One or several seeds' errors of a cell -> its Cell; segments are the ground truth's, the same
    for every seed."""
    if len(entries) == 1:
        (e,) = entries
        return Cell(e.segments, e.t_err_pct, e.r_err_deg_per_m, tuple(number(e) for _, _, number in SECONDARY))

    def spread_of(number: Callable[[Errors], float | None]) -> Spread | None:
        return seeds_spread([number(entry) for entry in entries])

    t, r = spread_of(lambda e: e.t_err_pct), spread_of(lambda e: e.r_err_deg_per_m)
    secondary = tuple(None if (s := spread_of(number)) is None else s.mean for _, _, number in SECONDARY)
    return Cell(entries[0].segments, None if t is None else t.mean, None if r is None else r.mean, secondary,
                len(entries), t, r)


Outcome = Cell | EvaluationFailure | None  # a table cell: numbers, a failure, or not run


@dataclass(frozen=True)
class Grid:
    """Results by (variant label, method): one per seed, with the row and column order of the table."""

    variants: tuple[str, ...]
    methods: tuple[str, ...]
    runs: Mapping[tuple[str, str], list[RunResult]]

    def first(self, variant: str, method: str) -> RunResult | None:
        """The run of the first seed (figures show it)."""
        runs = self.runs.get((variant, method))
        return runs[0] if runs else None

    def cell(self, variant: str, method: str, sequence: str | None = None) -> Outcome:
        """A table cell, pooled over the variant's sequences or of one `sequence`: a failure if any seed
        failed, None if not run (or the sequence missing)."""
        runs = self.runs.get((variant, method), [])
        failure = next((run.evaluation for run in runs if run.failed), None)
        if failure is not None:
            return failure
        entries = [run.evaluation if sequence is None else run.evaluation.sequences.get(sequence) for run in runs]
        return over_seeds(entries) if entries and all(entry is not None for entry in entries) else None

    def yaw(self, variant: str, method: str) -> list[YawResponse]:
        """The yaw response of each seed's run with trajectories (none for a failure or a missing run), per
        frame of the recording (a d2 pair's yaw halved)."""
        runs = self.runs.get((variant, method), [])
        if not runs or any(run.failed or not run.trajectories for run in runs):
            return []
        return [yaw_response(list(run.trajectories.values()), _step(run.variant)) for run in runs]

    def sequences(self, variant: str) -> list[str]:
        runs = [run for (v, _), group in self.runs.items() if v == variant for run in group if not run.failed]
        return sorted({name for run in runs for name in run.evaluation.sequences})


def _step(variant: str) -> int:
    """The frame step of a row's variant, by data name or label; 1 for a row no variant record names."""
    return next((v.step for v in VARIANTS_BY_NAME.values() if variant in (v.name, v.label)), 1)


def _ordered(preferred: Sequence[str], seen: Sequence[str]) -> tuple[str, ...]:
    extra = [name for name in dict.fromkeys(seen) if name not in preferred]
    return (*preferred, *extra)


def grid(results: Sequence[RunResult]) -> Grid:
    """The Grid of the results; ValueError for two results of one method, variant and seed, or an
    evaluation that is neither an Evaluation nor an EvaluationFailure."""
    runs: dict[tuple[str, str], list[RunResult]] = {}
    for run in results:
        key = (variant_label(run.variant), run.method)
        if any(other.seed == run.seed for other in runs.get(key, [])):
            seed = f", seed {run.seed}" if run.seed is not None else ""
            raise ValueError(f"two results for {run.method!r} on {key[0]!r}{seed}")
        if not isinstance(run.evaluation, (Evaluation, EvaluationFailure)):
            raise ValueError(f"{run.method!r} on {key[0]!r}: evaluation must be an Evaluation or an EvaluationFailure")
        runs.setdefault(key, []).append(run)
    return Grid(_ordered(VARIANTS, [v for v, _ in runs]), _ordered(METHODS, [m for _, m in runs]), runs)


def number(value: float, digits: int) -> str:
    return f"{value:.{digits}f}"


Piece = tuple[str, bool]  # (text, bold)


@dataclass(frozen=True)
class Table:
    """A table to render: caption, header, and rows of cells, each cell a run of (text, bold) pieces."""

    caption: str
    header: list[str]
    rows: list[list[tuple[Piece, ...]]]


def _plain(text: str) -> tuple[Piece, ...]:
    return ((text, False),)


def _best(values: Sequence[float | None], digits: int) -> str | None:
    """The smallest value, as printed (so ties are all bold)."""
    printed = [number(v, digits) for v in values if v is not None]
    return min(printed, key=float) if printed else None


def _row_cells(cells: Sequence[Outcome]) -> list[tuple[Piece, ...]]:
    """Cells as (text, bold) pieces: "t / r" with the row's best t and best r bold."""
    numbers = [c for c in cells if isinstance(c, Cell)]
    best_t = _best([c.t_err_pct for c in numbers], T_DIGITS)
    best_r = _best([c.r_err_deg_per_m for c in numbers], R_DIGITS)
    out = []
    for cell in cells:
        if not isinstance(cell, Cell):
            out.append(_plain(MISSING if cell is None else FAIL))
        elif cell.t_err_pct is None:
            out.append(_plain(NOT_AVAILABLE))
        else:
            t, r = number(cell.t_err_pct, T_DIGITS), number(cell.r_err_deg_per_m, R_DIGITS)
            if cell.t_seeds is not None and cell.r_seeds is not None:
                out.append(((t, t == best_t), (f" ± {number(cell.t_seeds.std, T_DIGITS)} / ", False),
                            (r, r == best_r), (f" ± {number(cell.r_seeds.std, R_DIGITS)}", False)))
            else:
                out.append(((t, t == best_t), (" / ", False), (r, r == best_r)))
    return out


def _segments(cells: Sequence[Outcome]) -> tuple[Piece, ...]:
    """The row's segment count: every method of a row is scored against the same ground truth."""
    counts = {c.segments for c in cells if isinstance(c, Cell)}
    return _plain(", ".join(str(n) for n in sorted(counts)) if counts else MISSING)


YAW_DIGITS = 3
YAW_HEADER = ["method", f"turning frames (true yaw over {TURNING_DEG:g} deg either way)", "slope", "bias [deg]",
              f"straight frames (true yaw under {STRAIGHT_DEG:g} deg)", "mean yaw there [deg/frame]"]


def _seed_text(values: Sequence[float | None]) -> str:
    """One seed's value, or mean ± std of several; "–" where a seed has none."""
    s = seeds_spread(values)
    if s is None:
        return MISSING
    return number(s.mean, YAW_DIGITS) if len(values) == 1 else f"{number(s.mean, YAW_DIGITS)} ± {number(s.std, YAW_DIGITS)}"


def yaw_rows(responses: Sequence[YawResponse]) -> list[str]:
    """A yaw table's cells (after the method) of one method's seeds; frame counts are the truth's, one per row."""
    return [str(responses[0].turning), _seed_text([r.slope for r in responses]),
            _seed_text([r.bias_deg for r in responses]), str(responses[0].straight),
            _seed_text([r.straight_yaw_deg for r in responses])]


def tables(grid: Grid) -> list[Table]:
    """The main table, then per variant the per-sequence table, the secondary numbers and the yaw response."""
    def row(label: str, cells: list[Outcome]) -> list[tuple[Piece, ...]]:
        return [_plain(label), _segments(cells), *_row_cells(cells)]

    out = [Table("KITTI error, pooled over the test sequences: t [%] / r [deg/m]", ["", "segments", *grid.methods],
                 [row(v, [grid.cell(v, m) for m in grid.methods]) for v in grid.variants])]
    for variant in grid.variants:
        rows = [row(s, [grid.cell(variant, m, s) for m in grid.methods]) for s in grid.sequences(variant)]
        if rows:
            out.append(Table(f"{variant}: per sequence, t [%] / r [deg/m]", ["sequence", "segments", *grid.methods],
                             rows))
    for variant in grid.variants:
        done = {m: c for m in grid.methods if isinstance(c := grid.cell(variant, m), Cell)}
        rows = [[_plain(m), *(_plain(MISSING if v is None else number(v, digits))
                              for (_, digits, _), v in zip(SECONDARY, c.secondary))] for m, c in done.items()]
        if rows:
            caption = f"{variant}: secondary numbers (not the KITTI metric), RMSE over all frames"
            out.append(Table(caption, ["method", *(header for header, _, _ in SECONDARY)], rows))
    for variant in grid.variants:
        rows = [[_plain(m), *map(_plain, yaw_rows(responses))] for m in grid.methods
                if (responses := grid.yaw(variant, m))]
        if rows:
            caption = (f"{variant}: yaw response, estimated per-frame yaw against the true one (the line "
                       "e = slope g + bias over the turning frames; 1 and 0 follow every turn)")
            out.append(Table(caption, YAW_HEADER, rows))
    return out


def drive_table(drives: Mapping[str, np.ndarray], fps: float) -> Table:
    """The drives' ({name: (N, 4, 4) ground-truth poses at `fps`}) figures against KITTI's range."""
    def row(label: str, figures: Mapping[str, float]) -> list[tuple[Piece, ...]]:
        cells = [_plain(f"{figures[f]:.3f}" + ("" if meets(f, figures[f]) else " *")) for f in TARGETS]
        met = sum(meets(f, figures[f]) for f in TARGETS)
        return [_plain(label), _plain(f"{figures['distance_km']:.2f}"), *cells, _plain(f"{met} of {len(TARGETS)}")]

    rows = [row(name, driving_figures([poses], fps)) for name, poses in sorted(drives.items())]
    if len(drives) > 1:
        rows.append(row("all, pooled", driving_figures([drives[name] for name in sorted(drives)], fps)))
    return Table("The test drives against KITTI's range (pipeline.evaluation.driving; * outside the range)",
                 ["drive", "km", *(f"{f} ({target_text(f)})" for f in TARGETS), "in KITTI's range"], rows)
