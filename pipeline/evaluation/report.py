"""The results report: the paper's Table II/III, figures, and machine-readable metrics.

Input: a list of ``RunResult`` (one method on one test variant). Output in ``out_dir``:

* ``report.html``: self-contained (inline CSS, figures as base64 PNG, no scripts, fonts or links);
* ``report.md``: the same tables in Markdown;
* ``metrics.json``: ``{variant: {method: {"t_err_pct", "r_err_deg_per_m", "segments"}}}`` for
  ``dvc metrics show`` (failed and missing runs are absent);
* ``errors_by_length.csv``, ``errors_by_speed.csv``: long format for ``dvc plots`` (one row per
  variant, method and length / speed bin).

Table cells are ``t / r`` (translation %, rotation deg/m, pooled over the variant's sequences);
the best t and the best r of each row are bold (ties all bold, compared as printed); "fail" where
tracking failed; "–" where the run is missing; "n/a" where no sequence reached 100 m.
"""

from __future__ import annotations

import base64
import csv
import html
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
from matplotlib.figure import Figure

from pipeline.evaluation.aggregate import spread
from pipeline.evaluation.plots import error_figure, loss_figure, png_bytes, trajectory_figure
from pipeline.experiments import TEST_VARIANTS, TRIVIAL_LABELS, variant_label
from pipeline.io import atomic_path

METHODS: tuple[str, ...] = (
    "geometric", "ST-VO (Flow)", "ST-VO (BF)", "LS-VO (Flow)", "LS-VO (BF)", "zero motion", "constant velocity",
)
VARIANTS: tuple[str, ...] = tuple(variant_label(v) for v in TEST_VARIANTS)
FAIL = "fail"
MISSING = "–"
T_DIGITS, R_DIGITS = 2, 4
LENGTH_FIELDS = ("variant", "method", "length_m", "segments", "t_err_pct", "r_err_deg_per_m")
SPEED_FIELDS = ("variant", "method", "speed_kmh", "segments", "t_err_pct", "r_err_deg_per_m")
SECONDARY = (
    ("rpe_t_rmse_m", "RPE t [m]", 3), ("rpe_r_rmse_deg", "RPE r [deg]", 3),
    ("ate_unaligned_rmse_m", "ATE, no alignment [m]", 2), ("ate_se3_rmse_m", "ATE, SE(3) aligned [m]", 2),
    ("ate_sim3_rmse_m", "ATE, Sim(3) aligned [m]", 2),
)


@dataclass(frozen=True)
class RunResult:
    """One method on one test variant.

    method: a column (METHODS, others are appended); variant: a row ("d1", "d2", "d2 + blur" or the
    data names "d2blur"...); evaluation: kitti_metric.evaluate_sequences' dict, or FAIL when
    tracking failed; trajectories: {sequence: (gt (N, 4, 4), est (N, 4, 4))} for the figures;
    seed: the training seed of a network's run (several seeds of one method and variant become one
    cell, mean ± std), None for a reference.
    """

    method: str
    variant: str
    evaluation: Mapping | Literal["fail"]
    trajectories: Mapping[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    seed: int | None = None

    @property
    def failed(self) -> bool:
        return isinstance(self.evaluation, str)


Cell = Mapping | Literal["fail"] | None  # evaluation (or one sequence of it), FAIL, or missing


@dataclass(frozen=True)
class _Grid:
    """Runs by (variant label, method): one per seed, with the row and column order of the table."""

    variants: tuple[str, ...]
    methods: tuple[str, ...]
    runs: dict[tuple[str, str], list[RunResult]]

    def first(self, variant: str, method: str) -> RunResult | None:
        """The run of the first seed (figures show it)."""
        runs = self.runs.get((variant, method))
        return runs[0] if runs else None

    def cell(self, variant: str, method: str, sequence: str | None = None) -> Cell:
        """The evaluation of a table cell: one run's, or the mean ± std over seeds (`_over_seeds`)."""
        runs = self.runs.get((variant, method))
        if runs is None or runs[0].failed:
            return None if runs is None else FAIL
        entries = [run.evaluation if sequence is None else run.evaluation["sequences"].get(sequence) for run in runs]
        if any(entry is None for entry in entries):
            return None
        return entries[0] if len(entries) == 1 else _over_seeds(entries)

    def sequences(self, variant: str) -> list[str]:
        runs = [run for (v, _), group in self.runs.items() if v == variant for run in group if not run.failed]
        return sorted({name for run in runs for name in run.evaluation["sequences"]})


def _over_seeds(entries: Sequence[Mapping]) -> dict:
    """Several seeds' evaluations of one cell -> the mean of each number, with the spread of t and r
    (`aggregate.spread`: sample std, ddof 1) and the per-seed values; segments are the ground truth's,
    the same for every seed."""
    keys = ("t_err_pct", "r_err_deg_per_m", *(k for k, _, _ in SECONDARY))
    out: dict = {"segments": entries[0]["segments"], "seeds": len(entries)}
    for key in keys:
        values = [entry.get(key) for entry in entries]
        if any(v is None for v in values):
            out[key] = None
            continue
        stats = spread(values)
        out[key] = stats["mean"]
        if key in ("t_err_pct", "r_err_deg_per_m"):
            out[f"{key}_std"], out[f"{key}_per_seed"] = stats["std"], values
    return out


def _ordered(preferred: Sequence[str], seen: Sequence[str]) -> tuple[str, ...]:
    extra = [name for name in dict.fromkeys(seen) if name not in preferred]
    return (*preferred, *extra)


def _grid(results: Sequence[RunResult]) -> _Grid:
    runs: dict[tuple[str, str], list[RunResult]] = {}
    for run in results:
        key = (variant_label(run.variant), run.method)
        if any(other.seed == run.seed for other in runs.get(key, [])):
            raise ValueError(f"two results for {run.method!r} on {key[0]!r}" + (f", seed {run.seed}" if run.seed is not None else ""))
        if run.evaluation != FAIL and not (isinstance(run.evaluation, Mapping) and "t_err_pct" in run.evaluation):
            raise ValueError(f"{run.method!r} on {key[0]!r}: evaluation must be an evaluation dict or {FAIL!r}")
        runs.setdefault(key, []).append(run)
    variants = _ordered(VARIANTS, [v for v, _ in runs])
    methods = _ordered(METHODS, [m for _, m in runs])
    return _Grid(variants, methods, runs)


def _number(value: float, digits: int) -> str:
    return f"{value:.{digits}f}"


def _best(cells: Sequence[Cell], key: str, digits: int) -> str | None:
    """The smallest `key` among cells with a result, as printed (so ties are all bold)."""
    printed = [_number(c[key], digits) for c in cells if isinstance(c, Mapping) and c.get(key) is not None]
    return min(printed, key=float) if printed else None


Piece = tuple[str, bool]  # (text, bold)
Table = tuple[str, list[str], list[list[tuple[Piece, ...]]]]  # caption, header, rows of cells


def _plain(text: str) -> tuple[Piece, ...]:
    return ((text, False),)


def _row_cells(cells: Sequence[Cell]) -> list[tuple[Piece, ...]]:
    """Cells as (text, bold) pieces: "t / r" with the row's best t and best r bold."""
    best_t, best_r = _best(cells, "t_err_pct", T_DIGITS), _best(cells, "r_err_deg_per_m", R_DIGITS)
    out = []
    for cell in cells:
        if cell is None or cell == FAIL:
            out.append(_plain(MISSING if cell is None else FAIL))
        elif cell["t_err_pct"] is None:
            out.append(_plain("n/a"))
        else:
            t, r = _number(cell["t_err_pct"], T_DIGITS), _number(cell["r_err_deg_per_m"], R_DIGITS)
            if cell.get("t_err_pct_std") is not None:
                out.append(((t, t == best_t), (f" ± {_number(cell['t_err_pct_std'], T_DIGITS)} / ", False),
                            (r, r == best_r), (f" ± {_number(cell['r_err_deg_per_m_std'], R_DIGITS)}", False)))
            else:
                out.append(((t, t == best_t), (" / ", False), (r, r == best_r)))
    return out


def _segments(cells: Sequence[Cell]) -> tuple[Piece, ...]:
    """The row's segment count: every method of a row is scored against the same ground truth."""
    counts = {c["segments"] for c in cells if isinstance(c, Mapping)}
    return _plain(", ".join(str(n) for n in sorted(counts)) if counts else MISSING)


def _tables(grid: _Grid) -> list[Table]:
    """The main table, then per variant the per-sequence table and the secondary numbers."""
    def row(label: str, cells: list[Cell]) -> list[tuple[Piece, ...]]:
        return [_plain(label), _segments(cells), *_row_cells(cells)]

    tables = [("KITTI error, pooled over the test sequences: t [%] / r [deg/m]", ["", "segments", *grid.methods],
               [row(v, [grid.cell(v, m) for m in grid.methods]) for v in grid.variants])]
    for variant in grid.variants:
        rows = [row(s, [grid.cell(variant, m, s) for m in grid.methods]) for s in grid.sequences(variant)]
        if rows:
            tables.append((f"{variant}: per sequence, t [%] / r [deg/m]", ["sequence", "segments", *grid.methods],
                           rows))
    for variant in grid.variants:
        done = {m: c for m in grid.methods if isinstance(c := grid.cell(variant, m), Mapping)}
        rows = [[_plain(m), *(_plain(MISSING if c.get(k) is None else _number(c[k], d)) for k, _, d in SECONDARY)]
                for m, c in done.items()]
        if rows:
            caption = f"{variant}: secondary numbers (not the KITTI metric), RMSE over all frames"
            tables.append((caption, ["method", *(label for _, label, _ in SECONDARY)], rows))
    return tables


RULE = ("A is ahead of B on t when both have at least 2 seeds (a reference counts as every seed), every seed "
        "of A is below B's value of the same seed, and the gap of the means exceeds both standard deviations; "
        "otherwise they are within the spread. One seed cannot rank.")
def compare(a: Cell, b: Cell, a_reference: bool = False, b_reference: bool = False) -> str:
    """The verdict on t of cell a against cell b by RULE: 'ahead of', 'behind', 'within the spread of' or
    'cannot rank'; a reference (deterministic) holds one value, the same for every seed."""
    if not all(isinstance(c, Mapping) and c["t_err_pct"] is not None for c in (a, b)):
        return "cannot rank"
    seeds = [len(c.get("t_err_pct_per_seed") or [c["t_err_pct"]]) for c, ref in ((a, a_reference), (b, b_reference))
             if not ref]
    if not seeds or min(seeds) < 2:
        return "cannot rank"
    n = min(seeds)

    def values(cell: Mapping, reference: bool) -> list[float]:
        return [cell["t_err_pct"]] * n if reference else list(cell["t_err_pct_per_seed"])[:n]

    pairs = list(zip(values(a, a_reference), values(b, b_reference)))
    gap = b["t_err_pct"] - a["t_err_pct"]
    spread_ = max(a.get("t_err_pct_std") or 0.0, b.get("t_err_pct_std") or 0.0)
    if all(x < y for x, y in pairs) and gap > spread_:
        return "ahead of"
    if all(x > y for x, y in pairs) and -gap > spread_:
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
        return self.verdict != "cannot rank"

    def text(self) -> str:
        return (f"{self.variant}: {self.a} {self.verdict} {self.b} (t {self.numbers})" if self.ranked
                else f"{self.variant}: {self.a} vs {self.b}: cannot rank, fewer than 2 seeds (t {self.numbers})")


ONE_SEED = ("No claim can be ranked: the cells hold one training seed each, and the rule needs at least 2 "
            "(the study profile trains 3: make study). The numbers are in the table above.")


def _claims(grid: _Grid) -> list[Claim]:
    """The paper's claims per variant: LS-VO against ST-VO for each flow, and each learned method against
    each trivial reference (zero motion, constant velocity)."""
    claims = []
    learned = [m for m in grid.methods if m not in (*TRIVIAL_LABELS, "geometric")]
    for variant in grid.variants:
        pairs = [(m, m.replace("LS-VO", "ST-VO")) for m in learned
                 if m.startswith("LS-VO") and m.replace("LS-VO", "ST-VO") in learned]
        pairs += [(m, ref) for m in learned for ref in TRIVIAL_LABELS]
        for a, b in pairs:
            cells = (grid.cell(variant, a), grid.cell(variant, b))
            if any(c is None for c in cells):
                continue
            claims.append(Claim(variant, a, b, compare(*cells, b_reference=b in TRIVIAL_LABELS),
                                " vs ".join(_t_text(c) for c in cells)))
    return claims


def _verdicts(claims: Sequence[Claim]) -> list[str]:
    """What the pages say of the claims, a few lines: one sentence when none can be ranked; else each LS-VO
    against ST-VO claim, then the comparisons with the trivial references in one line when every learned
    cell is ahead of them (each exception on its own line)."""
    if claims and not any(claim.ranked for claim in claims):
        return [ONE_SEED]
    references = [claim for claim in claims if claim.b in TRIVIAL_LABELS]
    lines = [claim.text() for claim in claims if claim.b not in TRIVIAL_LABELS]
    behind = [claim.text() for claim in references if claim.verdict != "ahead of"]
    if references and not behind:
        return lines + [f"Every learned cell is ahead of {' and '.join(TRIVIAL_LABELS)} by the rule "
                        f"({len(references)} of {len(references)} comparisons; each in metrics.json)."]
    return lines + behind + ([f"The other {len(references) - len(behind)} comparisons with {' and '.join(TRIVIAL_LABELS)}: "
                              "ahead by the rule."] if len(behind) < len(references) else [])


def _t_text(cell: Cell) -> str:
    if not isinstance(cell, Mapping) or cell["t_err_pct"] is None:
        return "fail" if cell == FAIL else "n/a"
    std, seeds = cell.get("t_err_pct_std"), cell.get("seeds", 1)
    spread_ = f" ± {_number(std, T_DIGITS)}" if std is not None else ""
    return f"{_number(cell['t_err_pct'], T_DIGITS)}{spread_} % over {seeds} seed{'s' if seeds != 1 else ''}"


NOTE = ("KITTI odometry metric with the devkit's rules (segments of 100..800 m every 10 frames, no alignment, "
        "no scale correction); segments: how many the row's numbers average. With several training seeds a "
        "cell is mean ± sample std over the seeds (figures show the first seed). Best t and r of each row in "
        "bold (of the means). fail = tracking failed; – = not run; n/a = no sequence reached 100 m.")


def _config_lines(configuration: Mapping) -> list[str]:
    """'key: value' lines of the configuration block (nested mappings as key.sub)."""
    lines = []
    for key, value in configuration.items():
        if isinstance(value, Mapping):
            lines += [f"{key}.{line}" for line in _config_lines(value)]
        else:
            lines.append(f"{key}: {value}")
    return lines


def _markdown(title: str, dataset: str, tables: list[Table], configuration: Mapping, verdicts: list[str]) -> str:
    """The headline table, the verdicts, the other tables, then the configuration."""
    lines = [f"# {title}", "", f"Dataset: {dataset}. {NOTE}", ""]
    for index, (caption, header, rows) in enumerate(tables):
        lines += [f"## {caption}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for row in rows:
            lines.append("| " + " | ".join("".join(f"**{t}**" if b else t for t, b in cell) for cell in row) + " |")
        lines.append("")
        if index == 0:
            lines += ["## The paper's claims", "", RULE, "", *(f"- {line}" for line in verdicts), ""]
    if configuration:
        lines += ["## Configuration", "", *(f"- {line}" for line in _config_lines(configuration)), ""]
    return "\n".join(lines)


_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 2em auto; max-width: 1200px;
       color: #222; padding: 0 1em; }
h1 { font-size: 1.6em; } h2 { font-size: 1.2em; margin-top: 2em; } h3 { font-size: 1em; }
table { border-collapse: collapse; margin: 0.5em 0 1.5em; font-size: 0.9em; }
caption { text-align: left; font-weight: 600; padding-bottom: 0.4em; }
th, td { border: 1px solid #ccc; padding: 0.3em 0.7em; text-align: center; white-space: nowrap; }
th { background: #f2f2f2; } td:first-child, th:first-child { text-align: left; font-weight: 600; }
td.fail { color: #b00; } td.missing { color: #999; }
figure { margin: 0.5em 0 1.5em; } figure img { max-width: 100%; border: 1px solid #eee; }
.trajectories { display: flex; flex-wrap: wrap; gap: 1em; } .trajectories figure { width: 48%; }
p.note { color: #555; font-size: 0.9em; }
summary { cursor: pointer; } summary h2 { display: inline; }
"""


def _html_table(caption: str, header: list[str], rows: list[list[tuple[Piece, ...]]]) -> str:
    def td(cell: tuple[Piece, ...]) -> str:
        text = "".join(t for t, _ in cell)
        cls = {FAIL: ' class="fail"', MISSING: ' class="missing"'}.get(text, "")
        return f"<td{cls}>" + "".join(f"<b>{html.escape(t)}</b>" if b else html.escape(t) for t, b in cell) + "</td>"

    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(td(c) for c in row) + "</tr>\n" for row in rows)
    return f"<table><caption>{html.escape(caption)}</caption>\n<tr>{head}</tr>\n{body}</table>\n"


def _img(fig: Figure, caption: str) -> str:
    """A figure as an inline base64 PNG with its caption."""
    data = base64.b64encode(png_bytes(fig)).decode("ascii")
    text = html.escape(caption)
    return f'<figure><img alt="{text}" src="data:image/png;base64,{data}"><figcaption>{text}</figcaption></figure>\n'


def _figures(grid: _Grid) -> str:
    parts = []
    for variant in grid.variants:
        firsts = {m: grid.first(variant, m) for m in grid.methods}
        evaluations = {m: run.evaluation for m, run in firsts.items() if run is not None and not run.failed}
        if evaluations:
            parts.append(f"<h2>{html.escape(variant)}: error vs path length and speed</h2>\n")
            for axis in ("length", "speed"):
                caption = f"{variant}: KITTI error vs {axis} (dashed: trivial references, they may run off the top)"
                parts.append(_img(error_figure(evaluations, axis), caption))
        sequences = sorted({s for m in grid.methods if (run := grid.first(variant, m)) for s in run.trajectories})
        if sequences:
            parts.append(f"<h2>{html.escape(variant)}: trajectories (top view)</h2>\n<div class=\"trajectories\">\n")
            for sequence in sequences:
                runs = [r for m in grid.methods if (r := grid.first(variant, m)) and sequence in r.trajectories]
                gt = runs[0].trajectories[sequence][0]
                estimates = {r.method: r.trajectories[sequence][1] for r in runs}
                title = f"{variant}, sequence {sequence}"
                parts.append(_img(trajectory_figure(gt, estimates, title), title))
            parts.append("</div>\n")
    return "".join(parts)


def _html_list(heading: str, items: list[str], intro: str = "") -> str:
    intro = f'<p class="note">{html.escape(intro)}</p>\n' if intro else ""
    entries = "".join(f"<li>{html.escape(item)}</li>\n" for item in items)
    return f"<h2>{html.escape(heading)}</h2>\n{intro}<ul>\n{entries}</ul>\n"


def _loss_figures(histories: Mapping[str, Mapping[str, Sequence[Mapping]]]) -> str:
    """Training and validation loss per epoch, one figure per training set."""
    parts = [_img(loss_figure(runs, f"training on {training}"), f"pose loss per epoch, training on {training} "
                  "(solid: training pairs, dashed: the validation sequence; the model is the last epoch's)")
             for training, runs in histories.items() if runs]
    return ("<h2>Training curves</h2>\n" + "".join(parts)) if parts else ""


def _html(title: str, dataset: str, tables: list[Table], figures: str, configuration: Mapping,
          verdicts: list[str]) -> str:
    """The answer first (headline table and verdicts), then the other tables and the figures, then the
    configuration, collapsed."""
    headline, *others = [_html_table(*table) for table in tables] or [""]
    claims = _html_list("The paper's claims", verdicts, RULE)
    config = ""
    if configuration:
        entries = "".join(f"<li>{html.escape(line)}</li>\n" for line in _config_lines(configuration))
        config = f"<details>\n<summary><h2>Configuration</h2></summary>\n<ul>\n{entries}</ul>\n</details>\n"
    return (
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>\n'
        f"<style>{_CSS}</style></head><body>\n<h1>{html.escape(title)}</h1>\n"
        f'<p class="note">Dataset: {html.escape(dataset)}. {html.escape(NOTE)}</p>\n'
        f"{headline}{claims}{''.join(others)}{figures}{config}</body></html>\n"
    )


def _metrics(grid: _Grid) -> dict:
    """{variant: {method: {t_err_pct, r_err_deg_per_m, segments[, seeds, *_std, *_per_seed]}}}."""
    keys = ("t_err_pct", "r_err_deg_per_m", "segments", "seeds", "t_err_pct_std", "r_err_deg_per_m_std",
            "t_err_pct_per_seed", "r_err_deg_per_m_per_seed")
    out: dict = {}
    for variant in grid.variants:
        for method in grid.methods:
            if isinstance(cell := grid.cell(variant, method), Mapping):
                out.setdefault(variant, {})[method] = {k: cell[k] for k in keys if k in cell}
    return out


def _curve_rows(grid: _Grid, rows_key: str, x_key: str) -> list[dict]:
    return [
        {"variant": variant, "method": method, x_key: row[x_key], "segments": row["segments"],
         "t_err_pct": row["t_err_pct"], "r_err_deg_per_m": row["r_err_deg_per_m"]}
        for variant in grid.variants
        for method in grid.methods
        if (run := grid.first(variant, method)) is not None and not run.failed
        for row in run.evaluation.get(rows_key, [])
    ]


def _write_csv(path: Path, fields: Sequence[str], rows: list[dict]) -> None:
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def _write_text(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def build_report(results: Sequence[RunResult], out_dir: Path, dataset: str, title: str,
                 configuration: Mapping | None = None,
                 histories: Mapping[str, Mapping[str, Sequence[Mapping]]] | None = None) -> dict[str, Path]:
    """Write report.html, report.md, metrics.json and the two CSVs into out_dir; return their paths.

    configuration: what produced the results (profile, seeds, epochs, versions, ...), shown last in
    both pages (collapsed in the HTML) and kept in metrics.json under "configuration", beside "claims"
    (`_claims`: every claim, ranked or not; the pages say "cannot rank" once when none can be).
    histories: {training set: {'LS-VO (BF) s0': per-epoch loss rows}}, drawn as training and validation curves.
    """
    grid = _grid(results)
    tables = _tables(grid)
    configuration = dict(configuration or {})
    claims = _claims(grid)
    out_dir = Path(out_dir)
    paths = {name: out_dir / name for name in
             ("report.html", "report.md", "metrics.json", "errors_by_length.csv", "errors_by_speed.csv")}
    figures = _figures(grid) + _loss_figures(histories or {})
    _write_text(paths["report.html"], _html(title, dataset, tables, figures, configuration, _verdicts(claims)))
    _write_text(paths["report.md"], _markdown(title, dataset, tables, configuration, _verdicts(claims)))
    metrics = {"configuration": configuration, **_metrics(grid), "claims": [claim.text() for claim in claims]}
    _write_text(paths["metrics.json"], json.dumps(metrics, indent=2, ensure_ascii=False, default=str) + "\n")
    _write_csv(paths["errors_by_length.csv"], LENGTH_FIELDS, _curve_rows(grid, "per_length", "length_m"))
    _write_csv(paths["errors_by_speed.csv"], SPEED_FIELDS, _curve_rows(grid, "per_speed", "speed_kmh"))
    return paths
