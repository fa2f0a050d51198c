"""The whole DVC pipeline on a tiny synthetic world: it runs, caches exactly, and is reproducible.

Slow (a few minutes on 2 cores): every stage runs as `dvc repro` would run it for a user, in a
copy of the project with a tiny params.yaml.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow

TINY = {
    "datasets.synthetic.sequences": ["00", "01", "02"],
    "datasets.synthetic.train": ["00", "01"],
    "datasets.synthetic.test": ["02"],
    "synth.frames": 60,
    "synth.width": 310,
    "synth.height": 94,
    "flownet.steps": 3,
    "flownet.size": [64, 128],
    "train.stvo.epochs": 1,
    "train.lsvo.epochs": 1,
}


def set_param(params: dict, dotted: str, value) -> None:
    *path, key = dotted.split(".")
    for part in path:
        params = params[part]
    params[key] = value


def make_project(target: Path) -> Path:
    """A copy of the project's tracked files (no data, no venv) with the tiny params, as a git repo."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout.split()
    for name in files:
        if name.startswith("data/") or name == "dvc.lock" or not (ROOT / name).is_file():
            continue
        (target / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target / name)
    params = yaml.safe_load((target / "params.yaml").read_text())
    for dotted, value in TINY.items():
        set_param(params, dotted, value)
    (target / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    subprocess.run(["git", "init", "-q"], cwd=target, check=True)
    return target


def repro(project: Path, *args: str) -> list[str]:
    """Run `dvc repro` in `project`; return the names of the stages that ran."""
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "CI": "1",
           "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    result = subprocess.run([sys.executable, "-m", "dvc", "repro", *args], cwd=project, env=env,
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return re.findall(r"Running stage '([^']+)'", result.stdout)


# FlowNet inference under Dask threads is not bit-reproducible on CPU: a few int16 roundings of the
# stored flow differ between runs (the FlowNet weights themselves are identical), and with them
# everything downstream of the FlowNet stores. Known gap; every other branch must be identical.
FLOWNET_DOWNSTREAM = ("data/flow/synthetic/flownet/", "data/predictions/synthetic/flownet-", "data/evaluation/",
                      "data/report/")


def outputs(project: Path) -> dict:
    """Output hashes from dvc.lock: the fingerprint of a run (training logs hold wall times: left out)."""
    lock = yaml.safe_load((project / "dvc.lock").read_text())["stages"]
    return {o["path"]: o.get("md5") for stage in lock.values() for o in stage.get("outs", [])
            if (not o["path"].startswith("data/models/") or o["path"].endswith("flownet.pt"))
            and not o["path"].startswith(FLOWNET_DOWNSTREAM)}


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    project = make_project(tmp_path_factory.mktemp("pipeline"))
    ran = repro(project)
    assert {"data", "prepare", "variants", "blur", "flownet_pretrain", "baseline", "evaluate", "report"} <= set(ran)
    assert len(ran) == 36
    return project


def test_pipeline_outputs(project):
    report = project / "data/report/synthetic"
    metrics = json.loads((report / "metrics.json").read_text())
    html = (report / "report.html").read_text()
    assert "LS-VO (BF)" in html and "<img" in html and "http" not in re.sub(r"<a [^>]*>", "", html).split("<body")[0]
    assert set(metrics) <= {"d1", "d2", "d2 + blur"}
    for run in ("bf-lsvo-d1", "flownet-stvo-d1"):
        poses = (project / f"data/predictions/synthetic/{run}/02_d1.txt").read_text().splitlines()
        assert len(poses) == 60 and all(len(p.split()) == 12 for p in poses)
    d2 = (project / "data/predictions/synthetic/bf-lsvo-d1d3/02_d2blur.txt").read_text().splitlines()
    assert len(d2) == 30


def test_second_repro_does_nothing(project):
    assert repro(project) == []


def test_blur_radius_reruns_only_the_blurred_branch(project):
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["blur"]["radius"] = 5
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    ran = set(repro(project))
    assert ran == {"blur", "flow_blur@bf", "flow_blur@dis", "flow_flownet_blur", "baseline",
                   *(f"predict_d1d3@{f}-{a}" for f in ("bf", "flownet") for a in ("stvo", "lsvo")),
                   "evaluate", "report"}


def test_learning_rate_reruns_only_that_network(project):
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["train"]["lsvo"]["lr"] = 0.0005
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    ran = set(repro(project))
    runs = {f"{stage}@{flow}-lsvo" for stage in ("train_d1", "train_d1d3", "predict_d1", "predict_d1d3")
            for flow in ("bf", "flownet")}
    assert ran == runs | {"evaluate", "report"}


def test_two_runs_from_scratch_are_identical(project, tmp_path):
    # the module's project has changed params by now: compare a fresh run with the same params
    other = make_project(tmp_path)
    shutil.copy2(project / "params.yaml", other / "params.yaml")
    repro(other)
    assert outputs(other) == outputs(project)
