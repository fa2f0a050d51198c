"""The devkit's output files (--devkit-out): formats, exact rows, and the published figure in stats.txt."""

from __future__ import annotations

import re

import numpy as np
import pytest
from trajectories import straight

from pipeline.evaluation import kitti_metric as km
from pipeline.evaluation import odometry_io
from pipeline.evaluation.devkit_files import devkit_files, write_devkit_files


def files_of(pairs: dict, **kwargs) -> dict[str, str]:
    detail = km.evaluate_detailed(pairs, **kwargs)
    return devkit_files(detail.segments, detail.aligned, kwargs.get("lengths", km.LENGTHS_M))


@pytest.mark.parametrize("mode", km.MODES)
def test_exact_rows_of_a_ten_percent_scale_error(mode):
    # 1 m a frame: a segment of L ends at a + L + 1, so t = 0.1 (L + 1) / L and v = L / (0.1 (L + 2)).
    gt = straight(400)
    est = gt.copy()
    est[:, :3, 3] *= 1.1
    files = files_of({"00": (gt, est), "01": (straight(50), straight(50))}, mode=mode)
    assert sorted(files) == sorted(
        ["stats.txt", "errors/00.txt", "errors/01.txt", "plot_path/00.txt", "plot_path/01.txt"]
        + [f"plot_error/{p}_{s}.txt" for p in ("00", "01", "avg") for s in ("tl", "rl", "ts", "rs")])
    rows = files["errors/00.txt"].splitlines()
    assert len(rows) == 30 + 20 + 10  # starts 0, 10, ... with a + L + 1 <= 399
    assert rows[:4] == ["0 0.000000 0.101000 100.000000 9.803922", "0 0.000000 0.100500 200.000000 9.900990",
                        "0 0.000000 0.100333 300.000000 9.933775", "10 0.000000 0.101000 100.000000 9.803922"]
    assert files["errors/01.txt"] == ""  # 49 m: no segment
    mean_t = (30 * 0.101 + 20 * 0.1005 + 10 * 0.1 * 301 / 300) / 60
    assert files["stats.txt"] == f"{mean_t:f} 0.000000\n" == "0.100722 0.000000\n"
    assert files["plot_error/00_tl.txt"] == "100.000000 0.101000\n200.000000 0.100500\n300.000000 0.100333\n"
    assert files["plot_error/00_rl.txt"] == "100.000000 0.000000\n200.000000 0.000000\n300.000000 0.000000\n"
    # Every speed is just under 10 m/s: the overlapping 8 and 10 m/s bins, nothing else.
    assert files["plot_error/avg_ts.txt"] == "8.000000 0.100722\n10.000000 0.100722\n"
    assert files["plot_error/01_tl.txt"] == files["plot_error/01_ts.txt"] == ""
    path = files["plot_path/00.txt"].splitlines()
    assert len(path) == 134 and path[1] == "0.000000 3.000000 0.000000 3.300000"


def test_published_figure_in_stats_txt(reference, tmp_path):
    folder = reference / "kitti_trajectories"
    pairs = odometry_io.load_pairs(folder / "00_gt.txt", folder / "00_orbslam2.txt")
    detail = km.evaluate_detailed(pairs, mode="devkit")
    files = devkit_files(detail.segments, detail.aligned)
    assert files["stats.txt"] == "0.006997 0.000044\n"  # 0.6997 %, 4.4218e-05 rad/m
    rows = files["errors/00_gt.txt"].splitlines()
    assert len(rows) == 3283
    assert all(re.fullmatch(r"\d+ \d+\.\d{6} \d+\.\d{6} \d+\.000000 \d+\.\d{6}", row) for row in rows)
    seg = detail.segments["00_gt"]
    assert rows[-1] == f"{seg.first[-1]} {seg.r_err[-1]:f} {seg.t_err[-1]:f} {seg.length[-1]:f} {seg.speed[-1]:f}"
    by_length = [line.split() for line in files["plot_error/avg_tl.txt"].splitlines()]
    assert [float(length) for length, _ in by_length] == list(km.LENGTHS_M)
    np.testing.assert_allclose([float(t) for _, t in by_length],
                               [row.t_err_pct / 100 for row in detail.result.per_length], atol=5e-7)
    assert len(files["plot_path/00_gt.txt"].splitlines()) == len(range(0, 4541, 3))
    write_devkit_files(tmp_path / "devkit", files)
    assert (tmp_path / "devkit" / "stats.txt").read_text() == "0.006997 0.000044\n"
    assert (tmp_path / "devkit" / "plot_error" / "00_gt_rs.txt").read_text() == files["plot_error/00_gt_rs.txt"]
