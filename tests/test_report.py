"""The report: table cells (bold, fail, missing), self-contained HTML, metrics.json and CSVs."""

from __future__ import annotations

import base64
import csv
import json
import math
import re
import shutil
import subprocess
from dataclasses import replace

import numpy as np
import pytest
from trajectories import drive, straight, turning

from pipeline.evaluation import kitti_metric as km
from pipeline.evaluation.claims import ONE_SEED, compare, paired_columns
from pipeline.evaluation.driving import yaw_response
from pipeline.evaluation.report import build_report
from pipeline.evaluation.report_table import METHODS, YAW_HEADER, RunResult, over_seeds
from pipeline.evaluation.results import EvaluationFailure
from pipeline.experiments import runs

LOST = EvaluationFailure("09_d1: too few inliers")
TRAINED = runs(["bf", "flownet"], ["lsvo", "stvo"], [0])  # the learned columns of METHODS


def estimate(poses: np.ndarray, factor: float, heading_noise: float = 0.0) -> np.ndarray:
    """Positions scaled by factor, headings perturbed by N(0, heading_noise) rad per frame."""
    out = poses.copy()
    out[:, :3, 3] *= factor
    noise = np.random.default_rng(0).normal(0.0, heading_noise, len(poses))
    c, s = np.cos(noise), np.sin(noise)
    rot = np.zeros((len(poses), 3, 3))
    rot[:, 0, 0], rot[:, 0, 2], rot[:, 1, 1], rot[:, 2, 0], rot[:, 2, 2] = c, s, 1.0, -s, c
    out[:, :3, :3] = poses[:, :3, :3] @ rot
    return out


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    gt = drive()
    # (scale, heading noise): LS-VO (BF) has the best t on d1, geometric the best r.
    errors = {"geometric": (1.08, 0.001), "LS-VO (Flow)": (1.04, 0.01), "LS-VO (BF)": (1.01, 0.004),
              "ST-VO (BF)": (1.06, 0.02), "constant velocity": (1.3, 0.0)}
    results = []
    evaluations = {}
    for method, (factor, noise) in errors.items():
        est = estimate(gt, factor, noise)
        evaluation = km.evaluate_sequences({"09": (gt, est), "10": (gt[:600], est[:600])})
        evaluations[method] = evaluation
        results.append(RunResult(method, "d1", evaluation, {"09": (gt, est)}))
    results.append(RunResult("ST-VO (Flow)", "d1", LOST))
    results.append(RunResult("LS-VO (BF)", "d2blur", evaluations["geometric"]))
    results.append(RunResult("geometric", "d2blur", LOST))
    out = tmp_path_factory.mktemp("report")
    paths = build_report(results, out, dataset="kitti", title="LS-VO on KITTI", trained=TRAINED)
    return {"paths": paths, "out": out, "results": results, "evaluations": evaluations}


def main_table(markdown: str) -> tuple[dict[str, str], dict[str, list[str]]]:
    """The first Markdown table: ({row label: segment count}, {row label: cells in METHODS order})."""
    block = markdown.split("## ")[1]
    rows = [line for line in block.splitlines() if line.startswith("| ")]
    header = [c.strip() for c in rows[0].strip("|").split("|")]
    assert header[1:] == ["segments", *METHODS]
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows[1:]]
    return {c[0]: c[1] for c in cells}, {c[0]: c[2:] for c in cells}


def main_table_rows(markdown: str) -> dict[str, list[str]]:
    return main_table(markdown)[1]


def test_table_bold_fail_and_missing(report):
    segments, rows = main_table(report["paths"]["report.md"].read_text())
    assert list(rows) == ["d1", "d2", "d2 + blur"]
    assert segments == {"d1": str(report["evaluations"]["geometric"].segments), "d2": "–",
                        "d2 + blur": str(report["evaluations"]["geometric"].segments)}
    d1 = dict(zip(METHODS, rows["d1"]))
    evaluations = report["evaluations"]
    assert min(evaluations, key=lambda m: evaluations[m].t_err_pct) == "LS-VO (BF)"
    assert min(evaluations, key=lambda m: evaluations[m].r_err_deg_per_m) == "constant velocity"
    best_t, best_r = evaluations["LS-VO (BF)"], evaluations["constant velocity"]
    assert d1["LS-VO (BF)"] == f"**{best_t.t_err_pct:.2f}** / {best_t.r_err_deg_per_m:.4f}"
    assert d1["constant velocity"] == f"{best_r.t_err_pct:.2f} / **{best_r.r_err_deg_per_m:.4f}**"
    assert d1["ST-VO (Flow)"] == "fail" and d1["zero motion"] == "–"
    assert sum(cell.count("**") for cell in rows["d1"]) == 4  # one bold t, one bold r
    assert all(cell == "–" for cell in rows["d2"])
    blur = dict(zip(METHODS, rows["d2 + blur"]))
    only = report["evaluations"]["geometric"]  # the only result of the row is its best
    assert blur["geometric"] == "fail"
    assert blur["LS-VO (BF)"] == f"**{only.t_err_pct:.2f}** / **{only.r_err_deg_per_m:.4f}**"
    html = report["paths"]["report.html"].read_text()
    assert f"<b>{best_t.t_err_pct:.2f}</b>" in html and '<td class="fail">fail</td>' in html


def test_html_is_self_contained(report):
    html = report["paths"]["report.html"].read_text()
    images = re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)
    links = re.findall(r"(?:src|href)\s*=\s*[\"']?([^\"'\s>]*)", html, re.IGNORECASE)
    assert [link[:20] for link in links] == ["data:image/png;base6"] * len(images)
    text = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "", html).lower()  # base64 may spell anything
    assert "http" not in text and "<script" not in text and "@import" not in text and "url(" not in text
    # d1: error vs length and speed, one trajectory figure; d2 + blur: the error figures only.
    assert len(images) == 5
    assert all(base64.b64decode(image)[:8] == b"\x89PNG\r\n\x1a\n" for image in images)


def test_metrics_json_equals_inputs(report):
    metrics = json.loads(report["paths"]["metrics.json"].read_text())
    assert list(metrics) == ["configuration", "d1", "d2 + blur", "claims"]
    assert "ST-VO (Flow)" not in metrics["d1"] and "geometric" not in metrics["d2 + blur"]
    trajectories = {r.method: r.trajectories for r in report["results"] if r.variant == "d1"}
    for method, evaluation in report["evaluations"].items():
        entry = metrics["d1"][method]
        yaw = yaw_response(list(trajectories[method].values()))
        assert entry.pop("yaw") == {"turning": yaw.turning, "straight": yaw.straight, "slope": yaw.slope,
                                    "bias_deg": yaw.bias_deg, "straight_yaw_deg": yaw.straight_yaw_deg}
        assert entry == {"t_err_pct": evaluation.t_err_pct, "r_err_deg_per_m": evaluation.r_err_deg_per_m,
                         "segments": evaluation.segments}
    assert "yaw" not in metrics["d2 + blur"]["LS-VO (BF)"]  # a run without trajectories
    assert metrics["d2 + blur"]["LS-VO (BF)"]["t_err_pct"] == report["evaluations"]["geometric"].t_err_pct


def test_yaw_tables(report, tmp_path):
    """A yaw table per variant with trajectories, a row per method that has them: the response's numbers,
    mean ± std over seeds."""
    markdown = report["paths"]["report.md"].read_text()
    captions = [line for line in markdown.splitlines() if "yaw response" in line]
    assert len(captions) == 1 and captions[0].startswith("## d1: yaw response")  # d2 + blur has no trajectories

    true = 3.0 * np.sin(np.arange(300) / 15.0)  # turns both ways up to 3 deg a frame
    gt = turning(true)
    answers = {("LS-VO (BF)", 0): 0.5 * true + 0.2, ("LS-VO (BF)", 1): 0.5 * true + 0.4,
               ("constant velocity", None): true}
    results = [RunResult(method, "d1", km.evaluate_sequences({"09": (gt, est := turning(yaws))}), {"09": (gt, est)},
                         seed=seed) for (method, seed), yaws in answers.items()]
    # d2: a kept pair spans 2 recording frames; yaws are per recording frame, so the fit is d1's
    gt2, est2 = gt[::2], turning(answers[("LS-VO (BF)", 0)])[::2]
    results.append(RunResult("LS-VO (BF)", "d2", km.evaluate_sequences({"09": (gt2, est2)}, step=2), {"09": (gt2, est2)},
                             seed=0))
    markdown = build_report(results, tmp_path, dataset="kitti", title="t", trained=TRAINED)["report.md"].read_text()
    caption = next(line for line in markdown.splitlines() if "yaw response" in line)
    block = markdown.split(caption)[1].split("## ")[0]
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in block.splitlines() if line.startswith("| ")]
    turns, straight = int(np.sum(np.abs(true) > 1.0)), np.abs(true) < 0.25
    on_straights = float(np.mean(true[straight]))  # the truth's own small turns there
    assert rows == [YAW_HEADER,
                    ["LS-VO (BF)", str(turns), "0.500 ± 0.000", "0.300 ± 0.141", str(straight.sum()),
                     f"{0.5 * on_straights + 0.3:.3f} ± 0.141"],
                    ["constant velocity", str(turns), "1.000", "0.000", str(straight.sum()), f"{on_straights:.3f}"]]
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    std = math.sqrt(2 * 0.1**2)  # of 0.2 and 0.4, ddof 1
    assert metrics["d1"]["LS-VO (BF)"]["yaw"] == pytest.approx({
        "turning": turns, "straight": int(straight.sum()), "slope": 0.5, "slope_std": 0.0, "bias_deg": 0.3,
        "bias_deg_std": std, "straight_yaw_deg": 0.5 * on_straights + 0.3, "straight_yaw_deg_std": std}, abs=1e-9)
    yaw = metrics["d2"]["LS-VO (BF)"]["yaw"]
    assert yaw["slope"] == pytest.approx(0.5, abs=0.01) and yaw["bias_deg"] == pytest.approx(0.2, abs=0.01)


def test_drive_table_marks_the_figures_outside_kittis_range(tmp_path):
    from pipeline.evaluation.driving import TARGETS, driving_figures

    drives = {"10": turning(3.0 * np.sin(np.arange(300) / 15.0)), "08": straight(101)}
    gt = drives["08"]
    results = [RunResult("zero motion", "d1", km.evaluate_sequences({"08": (gt, gt)}), {"08": (gt, gt)})]
    markdown = build_report(results, tmp_path, "kitti", "t", drives=drives)["report.md"].read_text()
    block = markdown.split("## The test drives against KITTI's range")[1].split("## ")[0]
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in block.splitlines() if line.startswith("| ")]
    assert rows[0] == ["drive", "km", *(f"{f} ({rng})" for f, rng in zip(TARGETS, [
        ">= 2.2", ">= 6.0", ">= 4.0", ">= 4.0", "<= 3.0", "-0.03 .. -0.008", "0.7 .. 1.6", ">= 0.2", ">= 0.15"])),
        "in KITTI's range"]
    assert [row[0] for row in rows[1:]] == ["08", "10", "all, pooled"]
    # a level straight drive at 36 km/h: only "no stops" in range; its lateral step per yaw has no turn (nan)
    assert rows[1][1] == "0.10" and rows[1][2:] == ["0.000 *", "0.000 *", "0.000 *", "0.000 *", "0.000",
                                                    "0.000 *", "nan *", "0.000 *", "0.000 *", "1 of 9"]
    turns = driving_figures([drives["10"]])
    assert rows[2][2] == f"{turns['yaw_p95_deg']:.3f}" and turns["yaw_p95_deg"] > 2.2  # in range: no mark
    pooled = driving_figures([drives["08"], drives["10"]])
    assert rows[3][1] == f"{pooled['distance_km']:.2f}" == "0.40" and rows[3][6] == f"{pooled['stopped_pct']:.3f}"


def test_csv_rows(report):
    for name, axis, x_key in (("errors_by_length.csv", "length", "length_m"),
                              ("errors_by_speed.csv", "speed", "speed_kmh")):
        with open(report["paths"][name], newline="") as handle:
            rows = list(csv.DictReader(handle))
        scored = [r for r in report["results"] if not r.failed]
        assert len(rows) == sum(len(r.evaluation.rows(axis)) for r in scored) > 0
        first = next(r for r in rows if r["method"] == "LS-VO (BF)" and r["variant"] == "d1")
        expected = report["evaluations"]["LS-VO (BF)"].rows(axis)[0]
        assert float(first[x_key]) == expected.centre and float(first["t_err_pct"]) == expected.t_err_pct
        assert set(rows[0]) == {"variant", "method", x_key, "segments", "t_err_pct", "r_err_deg_per_m"}


def test_per_sequence_table_and_duplicates(report, tmp_path):
    markdown = report["paths"]["report.md"].read_text()
    assert "## d1: per sequence" in markdown and "| 09 |" in markdown and "| 10 |" in markdown
    with pytest.raises(ValueError, match="two results"):
        build_report([RunResult("geometric", "d1", LOST), RunResult("geometric", "d1", LOST)], tmp_path, "k", "t")
    with pytest.raises(ValueError, match="must be an Evaluation or an EvaluationFailure"):
        build_report([RunResult("geometric", "d1", {"x": 1})], tmp_path, "k", "t")


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("chromium") is None, reason="chromium not installed")
def test_html_renders_in_headless_chromium(report, tmp_path):
    shot = tmp_path / "shot.png"
    command = [
        "chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        f"--user-data-dir={tmp_path / 'profile'}", f"--screenshot={shot}", "--window-size=1280,2000",
        report["paths"]["report.html"].resolve().as_uri(),
    ]
    subprocess.run(command, check=True, capture_output=True, timeout=60)
    import matplotlib.image

    pixels = matplotlib.image.imread(shot)
    assert pixels.shape[:2] == (2000, 1280)
    assert pixels[..., :3].std() > 0.05  # not a blank page


def test_several_seeds_make_one_cell_with_mean_and_spread(report, tmp_path):
    """Two seeds of a method: the cell is their mean ± sample std, metrics.json keeps each seed's value."""
    gt = drive()
    evaluations = [km.evaluate_sequences({"09": (gt, estimate(gt, factor, 0.004))}) for factor in (1.01, 1.05)]
    results = [RunResult("LS-VO (BF)", "d1", e, seed=seed) for seed, e in enumerate(evaluations)]
    paths = build_report(results, tmp_path, "kitti", "seeds")
    t = [e.t_err_pct for e in evaluations]
    r = [e.r_err_deg_per_m for e in evaluations]
    mean, std = np.mean(t), np.std(t, ddof=1)
    cell = dict(zip(METHODS, main_table_rows(paths["report.md"].read_text())["d1"]))["LS-VO (BF)"]
    assert cell == f"**{mean:.2f}** ± {std:.2f} / **{np.mean(r):.4f}** ± {np.std(r, ddof=1):.4f}"
    metrics = json.loads(paths["metrics.json"].read_text())
    entry = metrics["d1"]["LS-VO (BF)"]
    assert entry["seeds"] == 2 and entry["t_err_pct_per_seed"] == t and entry["segments"] == evaluations[0].segments
    assert entry["t_err_pct"] == pytest.approx(mean) and entry["t_err_pct_std"] == pytest.approx(std)
    with pytest.raises(ValueError, match="two results .* seed 1"):
        build_report([*results, RunResult("LS-VO (BF)", "d1", evaluations[0], seed=1)], tmp_path, "k", "t")


@pytest.fixture(scope="module")
def one_run():
    gt = drive(300)
    return km.evaluate_sequences({"09": (gt, estimate(gt, 1.01))})


def test_a_cell_over_seeds_is_the_mean_and_spread_of_each_number(one_run):
    cell = over_seeds([replace(one_run, t_err_pct=t, rpe_t_rmse_m=e) for t, e in ((1.0, 0.5), (2.0, 1.5), (3.0, None))])
    assert (cell.segments, cell.seeds, cell.t_err_pct, cell.t_seeds.std) == (one_run.segments, 3, 2.0, 1.0)
    assert cell.t_seeds.values == (1.0, 2.0, 3.0) and cell.r_err_deg_per_m == pytest.approx(one_run.r_err_deg_per_m)
    assert cell.secondary[0] is None and cell.secondary[2] == pytest.approx(one_run.ate_unaligned_rmse_m)
    single = over_seeds([one_run])
    assert single.seeds == 1 and single.t_seeds is None and single.t_err_pct == one_run.t_err_pct


@pytest.mark.parametrize("a_seeds, b_seeds, verdict", [
    ([1.0, 1.2, 1.1], [2.0, 2.2, 2.1], "ahead of"),
    ([2.0, 2.2, 2.1], [1.0, 1.2, 1.1], "behind"),
    ([1.0, 2.5, 1.1], [2.0, 2.2, 2.1], "within the spread of"),   # one seed disagrees
    ([0.1, 1.95, 1.95], [2.0, 2.0, 2.0], "within the spread of"),  # every seed agrees, gap 0.67 < std 1.07
    ([1.0], [2.0], "cannot rank"),
])
def test_ranking_rule(a_seeds, b_seeds, verdict, one_run):
    def cell(values):
        return over_seeds([replace(one_run, t_err_pct=v) for v in values])

    assert compare(cell(a_seeds), cell(b_seeds)) == verdict
    reference = cell([50.0])
    assert compare(cell([1.0, 1.1]), reference, b_reference=True) == "ahead of"
    assert compare(cell([1.0]), reference, b_reference=True) == "cannot rank"
    assert compare(cell([1.0, 1.1]), LOST) == compare(cell([1.0, 1.1]), cell([None, None])) == "cannot rank"


def test_report_states_configuration_and_claims(tmp_path):
    gt = drive()
    results = [RunResult("LS-VO (BF)", "d1", km.evaluate_sequences({"09": (gt, estimate(gt, 1.01))}), seed=0),
               RunResult("ST-VO (BF)", "d1", km.evaluate_sequences({"09": (gt, estimate(gt, 1.05))}), seed=0),
               RunResult("constant velocity", "d1", km.evaluate_sequences({"09": (gt, estimate(gt, 1.3))}))]
    paths = build_report(results, tmp_path, "kitti", "t", configuration={"profile": "quick", "seeds": [0],
                                                                        "versions": {"torch": "2.13.0"}},
                         trained=TRAINED)
    markdown = paths["report.md"].read_text()
    assert "- profile: quick" in markdown and "- versions.torch: 2.13.0" in markdown
    # the answer first: headline table, then the verdicts (one sentence for one seed), configuration last
    assert "fewer than 2 seeds" not in markdown and markdown.count(ONE_SEED) == 1
    assert markdown.index("## KITTI error, pooled") < markdown.index(ONE_SEED) < markdown.index("## Configuration")
    html = paths["report.html"].read_text()
    assert html.index("<caption>KITTI error, pooled") < html.index(ONE_SEED) < html.index("<details>") \
        < html.index("<li>profile: quick</li>")
    metrics = json.loads(paths["metrics.json"].read_text())  # every claim kept, ranked or not
    assert metrics["configuration"]["seeds"] == [0] and len(metrics["claims"]) == 3
    assert metrics["claims"][0] == ("d1: LS-VO (BF) vs ST-VO (BF): cannot rank, fewer than 2 seeds "
                                    "(t 0.97 % over 1 seed vs 4.86 % over 1 seed)")


@pytest.mark.parametrize("constant_factor", [1.3, 1.03])
def test_verdicts_lead_with_the_papers_claims_and_summarise_the_references(tmp_path, constant_factor):
    """With seeds the pages list each LS-VO against ST-VO claim, then one line for the trivial references
    when every learned cell is ahead of them, else each exception and a count of the rest; metrics.json
    keeps every claim."""
    gt = drive()
    results = [RunResult(label, "d1", km.evaluate_sequences({"09": (gt, estimate(gt, factor + 0.002 * seed))}), seed=seed)
               for label, factor in (("LS-VO (BF)", 1.01), ("ST-VO (BF)", 1.05)) for seed in (0, 1, 2)]
    results += [RunResult("zero motion", "d1", km.evaluate_sequences({"09": (gt, estimate(gt, 0.01))})),
                RunResult("constant velocity", "d1", km.evaluate_sequences({"09": (gt, estimate(gt, constant_factor))}))]
    paths = build_report(results, tmp_path, "kitti", "t", trained=TRAINED)
    markdown = paths["report.md"].read_text()
    claims = markdown.split("## The paper's claims")[1].split("\n## ")[0]
    lines = [line for line in claims.splitlines() if line.startswith("- ")]
    assert lines[0] == "- d1: LS-VO (BF) ahead of ST-VO (BF) (t 1.17 ± 0.19 % over 3 seeds vs 5.05 ± 0.19 % over 3 seeds)"
    if constant_factor == 1.3:
        assert lines[1:] == ["- Every learned cell is ahead of zero motion and constant velocity by the rule "
                             "(4 of 4 comparisons; each in metrics.json)."]
    else:  # constant velocity at 3 % beats ST-VO's 5 %: that comparison is listed, the other three counted
        assert lines[1].startswith("- d1: ST-VO (BF) behind constant velocity") and len(lines) == 3
        assert lines[2] == "- The other 3 comparisons with zero motion and constant velocity: ahead by the rule."
    assert len(json.loads(paths["metrics.json"].read_text())["claims"]) == 5


def test_training_curves(tmp_path):
    gt = drive()
    rows = [{"epoch": e, "train_pose": 1.0 / e, "val_pose": 1.2 / e} for e in (1, 2, 3)]
    paths = build_report([RunResult("LS-VO (BF)", "d1", km.evaluate_sequences({"09": (gt, estimate(gt, 1.01))}), seed=0)],
                         tmp_path, "kitti", "t", histories={"d1": {"LS-VO (BF) s0": rows}, "d1d3": {}})
    html = paths["report.html"].read_text()
    assert html.count("<figure><img alt=\"pose loss per epoch, training on d1") == 1 and "<h2>Training curves</h2>" in html


def test_claims_pair_the_columns_of_the_runs_of_one_flow(tmp_path):
    """LS-VO pairs with the ST-VO run of its flow (from the runs, not the labels); only the runs' columns
    are learned: a reference column, however labelled, is not compared with the trivial references."""
    assert paired_columns(runs(["bf", "dis"], ["stvo", "lsvo"], [0, 1])) == {"LS-VO (BF)": "ST-VO (BF)",
                                                                          "LS-VO (DIS)": "ST-VO (DIS)"}
    assert paired_columns(runs(["bf"], ["lsvo"], [0])) == {}
    gt = drive()
    results = [RunResult(label, "d1", km.evaluate_sequences({"09": (gt, estimate(gt, f + 0.002 * seed))}), seed=seed)
               for label, f in (("LS-VO (DIS)", 1.01), ("ST-VO (DIS)", 1.05)) for seed in (0, 1)]
    results += [RunResult("geometric (GT scale)", "d1", km.evaluate_sequences({"09": (gt, estimate(gt, 1.02))})),
                RunResult("zero motion", "d1", km.evaluate_sequences({"09": (gt, estimate(gt, 0.01))}))]
    claims = json.loads(build_report(results, tmp_path, "kitti", "t", trained=runs(["dis"], ["lsvo", "stvo"], [0, 1]))
                        ["metrics.json"].read_text())["claims"]
    assert [claim.split(" (t ")[0] for claim in claims] == [
        "d1: LS-VO (DIS) ahead of ST-VO (DIS)", "d1: LS-VO (DIS) ahead of zero motion",
        "d1: ST-VO (DIS) ahead of zero motion"]  # columns beyond METHODS in the order seen
