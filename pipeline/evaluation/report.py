"""The results report: the paper's Table II/III, the verdicts on its claims, figures, and machine-readable metrics.

Input: a list of ``report_table.RunResult`` (one method on one test variant) and the experiment
table's runs behind the learned columns. Output in ``out_dir``:

* ``report.html``, ``report.md``: the pages (``report_pages``) of the tables (``report_table``: the
  results, the yaw responses, the test drives against KITTI's range) and the claims (``claims``);
* ``metrics.json``: ``{"configuration": ..., variant: {method: {"t_err_pct", "r_err_deg_per_m",
  "segments"[, "seeds", "t_err_pct_std", "r_err_deg_per_m_std", "t_err_pct_per_seed",
  "r_err_deg_per_m_per_seed"], "yaw": {"turning", "straight", "slope", "bias_deg", "straight_yaw_deg"[, their
  "_std"]}}}, "claims":
  [...]}`` for ``dvc metrics show`` (failed and missing runs are absent; the seed fields with several
  seeds; yaw: ``driving.yaw_response``, its means over seeds, where the runs have trajectories);
* ``errors_by_length.csv``, ``errors_by_speed.csv``: long format for ``dvc plots`` (one row per
  variant, method and length / speed bin, of the first seed).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from pipeline.evaluation.claims import claims, verdicts
from pipeline.evaluation.driving import YawResponse
from pipeline.evaluation.report_pages import figures, html_page, loss_figures, markdown
from pipeline.evaluation.report_table import Cell, Grid, RunResult, drive_table, grid, seeds_spread, tables
from pipeline.evaluation.results import CENTRES, Axis
from pipeline.experiments import Run
from pipeline.io import atomic_path


def _metrics_entry(cell: Cell) -> dict:
    """A cell in metrics.json: t, r and segments; with several seeds their count, the stds and per-seed values."""
    entry: dict = {"t_err_pct": cell.t_err_pct, "r_err_deg_per_m": cell.r_err_deg_per_m, "segments": cell.segments}
    if cell.seeds > 1:
        entry["seeds"] = cell.seeds
        spreads = {"t_err_pct": cell.t_seeds, "r_err_deg_per_m": cell.r_seeds}
        entry |= {f"{key}_std": s.std for key, s in spreads.items() if s is not None}
        entry |= {f"{key}_per_seed": list(s.values) for key, s in spreads.items() if s is not None}
    return entry


def _yaw_entry(responses: Sequence[YawResponse]) -> dict:
    """A method's yaw response in metrics.json: the truth's turning and straight frames, the seeds' mean of each
    number (and with several seeds its std)."""
    entry: dict = {"turning": responses[0].turning, "straight": responses[0].straight}
    for key in ("slope", "bias_deg", "straight_yaw_deg"):
        s = seeds_spread([getattr(r, key) for r in responses])
        entry[key] = None if s is None else s.mean
        if len(responses) > 1:
            entry[f"{key}_std"] = None if s is None else s.std
    return entry


def _metrics(grid: Grid) -> dict:
    """{variant: {method: _metrics_entry (+ its yaw entry)}} of every cell with numbers."""
    out: dict = {}
    for variant in grid.variants:
        for method in grid.methods:
            if isinstance(cell := grid.cell(variant, method), Cell):
                entry = out.setdefault(variant, {})[method] = _metrics_entry(cell)
                if responses := grid.yaw(variant, method):
                    entry["yaw"] = _yaw_entry(responses)
    return out


def _write_curves(path: Path, grid: Grid, axis: Axis) -> None:
    """The CSV of the first seed's per-length or per-speed rows of every method and variant."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(("variant", "method", CENTRES[axis], "segments", "t_err_pct", "r_err_deg_per_m"))
        writer.writerows((variant, method, row.centre, row.segments, row.t_err_pct, row.r_err_deg_per_m)
                         for variant in grid.variants for method in grid.methods
                         if (run := grid.first(variant, method)) is not None and not run.failed
                         for row in run.evaluation.rows(axis))


def _write_text(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def build_report(results: Sequence[RunResult], out_dir: Path, dataset: str, title: str,
                 configuration: Mapping | None = None,
                 histories: Mapping[str, Mapping[str, Sequence[Mapping]]] | None = None,
                 trained: Sequence[Run] = (), colours: Mapping[str, str] | None = None,
                 drives: Mapping[str, np.ndarray] | None = None) -> dict[str, Path]:
    """Write report.html, report.md, metrics.json and the two CSVs into out_dir; return their paths.

    configuration: what produced the results (profile, seeds, epochs, versions, ...), shown last in
    both pages (collapsed in the HTML) and kept in metrics.json under "configuration", beside "claims"
    (`claims.claims`: every claim, ranked or not; the pages say "cannot rank" once when none can be).
    histories: {training set: {'LS-VO (BF) s0': per-epoch loss rows}}, drawn as training and validation curves.
    trained: the runs (`experiments.runs`) of the learned columns: which columns are learned and which
    LS-VO column pairs with which ST-VO column in the claims. colours: {column or history key: colour} of
    the figures (`experiments.colours`; others from a fallback cycle). drives: {sequence: (N, 4, 4) ground
    truth at every frame} of the test drives, tabled against KITTI's range at the evaluations' frame rate.
    """
    table = grid(results)
    scored = [run.evaluation for run in results if not run.failed]
    pages = tables(table) + ([drive_table(drives, scored[0].settings.fps)] if drives and scored else [])
    configuration = dict(configuration or {})
    found = claims(table, trained)
    said = verdicts(found)
    out_dir = Path(out_dir)
    paths = {name: out_dir / name for name in
             ("report.html", "report.md", "metrics.json", "errors_by_length.csv", "errors_by_speed.csv")}
    drawn = figures(table, colours) + loss_figures(histories or {}, colours)
    _write_text(paths["report.html"], html_page(title, dataset, pages, drawn, configuration, said))
    _write_text(paths["report.md"], markdown(title, dataset, pages, configuration, said))
    metrics = {"configuration": configuration, **_metrics(table), "claims": [claim.text() for claim in found]}
    _write_text(paths["metrics.json"], json.dumps(metrics, indent=2, ensure_ascii=False, default=str) + "\n")
    _write_curves(paths["errors_by_length.csv"], table, "length")
    _write_curves(paths["errors_by_speed.csv"], table, "speed")
    return paths
