"""The report's two pages from its tables, verdicts and figures: Markdown, and self-contained HTML
(inline CSS, figures as base64 PNG, no scripts, fonts or links).

Both open with the headline table and the verdicts on the paper's claims, then the other tables
(and in the HTML the figures), then the configuration (collapsed in the HTML).
"""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping, Sequence

from matplotlib.figure import Figure

from pipeline.evaluation.claims import RULE
from pipeline.evaluation.plots import error_figure, loss_figure, png_bytes, trajectory_figure
from pipeline.evaluation.report_table import FAIL, MISSING, Grid, Piece, Table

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


def markdown(title: str, dataset: str, tables: list[Table], configuration: Mapping, verdicts: list[str]) -> str:
    """The headline table, the verdicts, the other tables, then the configuration."""
    lines = [f"# {title}", "", f"Dataset: {dataset}. {NOTE}", ""]
    for index, table in enumerate(tables):
        header = table.header
        lines += [f"## {table.caption}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for row in table.rows:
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
th, td { border: 1px solid #ccc; padding: 0.3em 0.7em; text-align: center; }
th, td:first-child, .nw { white-space: nowrap; }
th { background: #f2f2f2; } td:first-child, th:first-child { text-align: left; font-weight: 600; }
td.fail { color: #b00; } td.missing { color: #999; }
figure { margin: 0.5em 0 1.5em; } figure img { max-width: 100%; border: 1px solid #eee; }
.trajectories { display: flex; flex-wrap: wrap; gap: 1em; } .trajectories figure { width: 48%; }
p.note { color: #555; font-size: 0.9em; }
summary { cursor: pointer; } summary h2 { display: inline; }
"""


def _html_table(table: Table) -> str:
    def td(cell: tuple[Piece, ...]) -> str:
        text = "".join(t for t, _ in cell)
        cls = {FAIL: ' class="fail"', MISSING: ' class="missing"'}.get(text, "")
        text = "".join(f"<b>{html.escape(t)}</b>" if b else html.escape(t) for t, b in cell)
        t_part, separator, r_part = text.partition(" / ")  # t and r each unbroken, the line may break between
        if separator:
            text = f'<span class="nw">{t_part}</span> / <span class="nw">{r_part}</span>'
        return f"<td{cls}>{text}</td>"

    head = "".join(f"<th>{html.escape(h)}</th>" for h in table.header)
    body = "".join("<tr>" + "".join(td(c) for c in row) + "</tr>\n" for row in table.rows)
    return f"<table><caption>{html.escape(table.caption)}</caption>\n<tr>{head}</tr>\n{body}</table>\n"


def _img(fig: Figure, caption: str) -> str:
    """A figure as an inline base64 PNG with its caption."""
    data = base64.b64encode(png_bytes(fig)).decode("ascii")
    text = html.escape(caption)
    return f'<figure><img alt="{text}" src="data:image/png;base64,{data}"><figcaption>{text}</figcaption></figure>\n'


def figures(grid: Grid, colours: Mapping[str, str] | None = None) -> str:
    """Per variant: error vs length and speed of each method's first seed, and each sequence's trajectories,
    each column in its colour (`experiments.colours`)."""
    parts = []
    for variant in grid.variants:
        firsts = {m: grid.first(variant, m) for m in grid.methods}
        evaluations = {m: run.evaluation for m, run in firsts.items() if run is not None and not run.failed}
        if evaluations:
            parts.append(f"<h2>{html.escape(variant)}: error vs path length and speed</h2>\n")
            for axis in ("length", "speed"):
                caption = f"{variant}: KITTI error vs {axis} (dashed: trivial references, they may run off the top)"
                parts.append(_img(error_figure(evaluations, axis, colours=colours), caption))
        sequences = sorted({s for m in grid.methods if (run := grid.first(variant, m)) for s in run.trajectories})
        if sequences:
            parts.append(f"<h2>{html.escape(variant)}: trajectories (top view)</h2>\n<div class=\"trajectories\">\n")
            for sequence in sequences:
                runs = [r for m in grid.methods if (r := grid.first(variant, m)) and sequence in r.trajectories]
                gt = runs[0].trajectories[sequence][0]
                estimates = {r.method: r.trajectories[sequence][1] for r in runs}
                title = f"{variant}, sequence {sequence}"
                parts.append(_img(trajectory_figure(gt, estimates, title, colours), title))
            parts.append("</div>\n")
    return "".join(parts)


def loss_figures(histories: Mapping[str, Mapping[str, Sequence[Mapping]]], colours: Mapping[str, str] | None = None) -> str:
    """Training and validation loss per epoch, one figure per training set (colours: by history key)."""
    parts = [_img(loss_figure(runs, f"training on {training}", colours), f"pose loss per epoch, training on {training} "
                  "(solid: training pairs, dashed: the validation sequence; the model is the last epoch's)")
             for training, runs in histories.items() if runs]
    return ("<h2>Training curves</h2>\n" + "".join(parts)) if parts else ""


def _html_list(heading: str, items: list[str], intro: str = "") -> str:
    intro = f'<p class="note">{html.escape(intro)}</p>\n' if intro else ""
    entries = "".join(f"<li>{html.escape(item)}</li>\n" for item in items)
    return f"<h2>{html.escape(heading)}</h2>\n{intro}<ul>\n{entries}</ul>\n"


def html_page(title: str, dataset: str, tables: list[Table], figures: str, configuration: Mapping,
              verdicts: list[str]) -> str:
    """The answer first (headline table and verdicts), then the other tables and the figures, then the
    configuration, collapsed."""
    headline, *others = [_html_table(table) for table in tables] or [""]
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
