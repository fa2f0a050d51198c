"""The paper's claims, checked by one ranking rule (RULE) on the report's cells.

Claims per variant: each LS-VO column against the ST-VO column of the same flow (paired from the
experiment table's runs, ``pipeline.experiments.Run``), then each learned column against each
trivial reference (zero motion, constant velocity). ``verdicts`` says them in a few lines.

The rule on t, for cells A and B with seed values ``a_i``, ``b_i`` over the first n seeds (n the
smaller seed count, at least 2; a reference holds one value, the same for every seed), means
``mean_A``, ``mean_B`` and sample stds ``std_A``, ``std_B``: A is ahead of B when every ``a_i < b_i``
and ``mean_B - mean_A > max(std_A, std_B)``; behind when the mirror holds; else within the spread.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pipeline.evaluation.report_table import FAIL, NOT_AVAILABLE, T_DIGITS, Cell, Grid, Outcome, number
from pipeline.experiments import TRIVIAL_LABELS, Run

RULE = ("A is ahead of B on t when both have at least 2 seeds (a reference counts as every seed), every seed "
        "of A is below B's value of the same seed, and the gap of the means exceeds both standard deviations; "
        "otherwise they are within the spread. One seed cannot rank.")
ONE_SEED = ("No claim can be ranked: the cells hold one training seed each, and the rule needs at least 2 "
            "(the study profile trains 3: make study). The numbers are in the table above.")
CLAIMED = ("lsvo", "stvo")  # the paper's claim: the first architecture ahead of the second, on the same flow
CANNOT_RANK = "cannot rank"


def _std(cell: Cell) -> float:
    return (cell.t_seeds.std or 0.0) if cell.t_seeds is not None else 0.0


def compare(a: Outcome, b: Outcome, a_reference: bool = False, b_reference: bool = False) -> str:
    """The verdict on t of cell a against cell b by RULE: 'ahead of', 'behind', 'within the spread of' or
    'cannot rank'; a reference (deterministic) holds one value, the same for every seed."""
    if not (isinstance(a, Cell) and isinstance(b, Cell) and a.t_err_pct is not None and b.t_err_pct is not None):
        return CANNOT_RANK
    seeds = [cell.seeds for cell, reference in ((a, a_reference), (b, b_reference)) if not reference]
    if not seeds or min(seeds) < 2:
        return CANNOT_RANK
    n = min(seeds)

    def values(cell: Cell, reference: bool) -> list[float]:
        return [cell.t_err_pct] * n if reference else list(cell.t_seeds.values)[:n]

    pairs = list(zip(values(a, a_reference), values(b, b_reference)))
    gap = b.t_err_pct - a.t_err_pct
    spread = max(_std(a), _std(b))
    if all(x < y for x, y in pairs) and gap > spread:
        return "ahead of"
    if all(x > y for x, y in pairs) and -gap > spread:
        return "behind"
    return "within the spread of"


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims checked on one variant: method `a` against `b` by RULE."""

    variant: str
    a: str
    b: str
    verdict: str  # `compare`'s: ahead of, behind, within the spread of, cannot rank
    numbers: str  # both cells' t, e.g. "7.10 ± 0.40 % over 3 seeds vs 9.00 % over 1 seed"

    @property
    def ranked(self) -> bool:
        return self.verdict != CANNOT_RANK

    def text(self) -> str:
        return (f"{self.variant}: {self.a} {self.verdict} {self.b} (t {self.numbers})" if self.ranked
                else f"{self.variant}: {self.a} vs {self.b}: cannot rank, fewer than 2 seeds (t {self.numbers})")


def paired_columns(runs: Sequence[Run]) -> dict[str, str]:
    """{LS-VO column: the ST-VO column of the same flow} for every flow with runs of both (CLAIMED)."""
    labels = {(run.flow, run.arch): run.label for run in runs}
    first, second = CLAIMED
    return {label: labels[(flow, second)] for (flow, arch), label in labels.items()
            if arch == first and (flow, second) in labels}


def _t_text(cell: Outcome) -> str:
    if not isinstance(cell, Cell) or cell.t_err_pct is None:
        return NOT_AVAILABLE if isinstance(cell, Cell) else FAIL
    std = "" if cell.t_seeds is None else f" ± {number(cell.t_seeds.std, T_DIGITS)}"
    return f"{number(cell.t_err_pct, T_DIGITS)}{std} % over {cell.seeds} seed{'s' if cell.seeds != 1 else ''}"


def claims(grid: Grid, runs: Sequence[Run]) -> list[Claim]:
    """The paper's claims per variant among the cells that ran: each LS-VO column against its ST-VO
    column (`paired_columns`), then each learned column (a run's) against each trivial reference."""
    trained = {run.label for run in runs}
    learned = [m for m in grid.methods if m in trained]
    partners = paired_columns(runs)
    pairs = [(m, partners[m]) for m in learned if m in partners] + [(m, ref) for m in learned for ref in TRIVIAL_LABELS]
    out = []
    for variant in grid.variants:
        for a, b in pairs:
            cells = (grid.cell(variant, a), grid.cell(variant, b))
            if any(c is None for c in cells):
                continue
            out.append(Claim(variant, a, b, compare(*cells, b_reference=b in TRIVIAL_LABELS),
                             " vs ".join(_t_text(c) for c in cells)))
    return out


def verdicts(claims: Sequence[Claim]) -> list[str]:
    """What the pages say of the claims, a few lines: one sentence when none can be ranked; else each LS-VO
    against ST-VO claim, then the comparisons with the trivial references in one line when every learned
    cell is ahead of them (each exception on its own line)."""
    if claims and not any(claim.ranked for claim in claims):
        return [ONE_SEED]
    references = [claim for claim in claims if claim.b in TRIVIAL_LABELS]
    lines = [claim.text() for claim in claims if claim.b not in TRIVIAL_LABELS]
    behind = [claim.text() for claim in references if claim.verdict != "ahead of"]
    both = " and ".join(TRIVIAL_LABELS)
    if references and not behind:
        return lines + [f"Every learned cell is ahead of {both} by the rule "
                        f"({len(references)} of {len(references)} comparisons; each in metrics.json)."]
    return lines + behind + ([f"The other {len(references) - len(behind)} comparisons with {both}: "
                              "ahead by the rule."] if len(behind) < len(references) else [])
