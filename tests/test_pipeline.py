"""The whole DVC pipeline on a tiny synthetic world: it runs, caches exactly, is reproducible,
resumes after being killed, and refuses bad data with one clear line.

Slow (a few minutes on 2 cores): every stage runs as `dvc repro` would run it for a user, in a
copy of the project with a tiny params.yaml.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
import zarr
from conftest import busy_cpus, params_yaml, set_param
from test_flownet import public_file

from pipeline.flow.flownet.networks import Layout

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow

TINY = {
    "datasets.synthetic.sequences": ["00", "01", "09"],
    "datasets.synthetic.train": ["00"],
    "datasets.synthetic.validation": ["01"],
    "datasets.synthetic.test": ["09"],
    "synth.frames": 60,
    "synth.sequence_frames": {"09": 150},  # 165 m: every evaluation has 100 m segments
    "synth.width": 310,
    "synth.height": 94,
    "datasets.synthetic.resolution": [150, 47],
    "flownet.steps": 3,
    "flownet.driving_pairs": 24,
    "flownet.input_hw": [64, 128],
    # two, so that a run killed after its first epoch has one to resume; the same in both profiles, so that
    # switching profile leaves ST-VO's trainings cached and reruns LS-VO's (test_profile_...)
    "train.stvo.epochs": {"quick": 2, "paper": 2},
    "train.lsvo.epochs": {"quick": 1, "paper": 2},
    "train.checkpoint_seconds": 0,  # a checkpoint every epoch: the kill drill resumes from epoch 1
}


FIRST_LOCK = "dvc.lock.first-run"  # the fixture's dvc.lock as its first run wrote it


def tiny_params() -> str:
    """The project's params.yaml with the TINY values."""
    return params_yaml(TINY)


def make_project(target: Path) -> Path:
    """A copy of the project's tracked files (no data, no venv) with the tiny params, as a git repo."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout.split()
    for name in files:
        if name.startswith("data/") or name == "dvc.lock" or not (ROOT / name).is_file():
            continue
        (target / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target / name)
    (target / "params.yaml").write_text(tiny_params())
    subprocess.run(["git", "init", "-q"], cwd=target, check=True)
    return target


def tool_env(project: Path) -> dict:
    """The environment of the tools run in `project`: its own code first (the venv's editable install
    points at this checkout), the venv's commands, CI's quiet output."""
    return {**os.environ, "DVC_NO_ANALYTICS": "1", "CI": "1", "PYTHONPATH": str(project),
            "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}


def repro(project: Path, *args: str) -> list[str]:
    """Run `dvc repro` in `project`; return the names of the stages that ran."""
    result = subprocess.run([sys.executable, "-m", "dvc", "repro", *args], cwd=project, env=tool_env(project),
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return re.findall(r"Running stage '([^']+)'", result.stdout)


def stage_names(project: Path) -> list[str]:
    """Every stage of `project`'s graph, its foreach stages expanded (`dvc stage list`)."""
    result = subprocess.run([sys.executable, "-m", "dvc", "stage", "list", "--name-only"], cwd=project,
                            env=tool_env(project), capture_output=True, text=True, check=True)
    return result.stdout.split()


def kill_repro_when(project: Path, ready, timeout: float = 900) -> None:
    """Start `dvc repro` in `project` and SIGKILL its whole process group once ready() holds."""
    proc = subprocess.Popen([sys.executable, "-m", "dvc", "repro"], cwd=project, env=tool_env(project),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + timeout
    try:
        while not ready():
            assert proc.poll() is None, "dvc repro ended before the moment to kill it"
            assert time.monotonic() < deadline, "timed out waiting to kill dvc repro"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def lsvo(project: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(Path(sys.executable).parent / "lsvo"), *args], cwd=project, env=tool_env(project),
                          capture_output=True, text=True)


def outputs(project: Path) -> dict:
    """Output hashes from dvc.lock: the fingerprint of a run, checkpoints included (they keep no wall
    times, and a resumed one pickles as an uninterrupted one); the training logs, which keep the wall
    times, left out."""
    lock = yaml.safe_load((project / "dvc.lock").read_text())["stages"]
    return {o["path"]: o.get("md5") for stage in lock.values() for o in stage.get("outs", [])
            if not o["path"].endswith("/log.csv")}



@pytest.fixture(scope="module")
def project(tmp_path_factory, request) -> Iterator[Path]:
    """The tiny pipeline, run once for the module; removed after it unless one of its tests failed (the
    copy holds about 3 GB of checkpoints, more than a disk shared with CI may spare)."""
    project = make_project(tmp_path_factory.mktemp("pipeline"))
    failed = request.session.testsfailed
    ran = repro(project)
    shutil.copy2(project / "dvc.lock", project / FIRST_LOCK)
    assert {"code", "data@synthetic", "prepare@synthetic", "variants@synthetic", "blur@synthetic", "flownet_pretrain@synthetic",
            "baseline", "evaluate", "report"} <= set(ran)
    assert sorted(ran) == sorted(stage_names(project))  # every stage, once
    yield project
    if request.session.testsfailed == failed:
        shutil.rmtree(project, ignore_errors=True)


def test_pipeline_outputs(project):
    report = project / "data/report/synthetic"
    metrics = json.loads((report / "metrics.json").read_text())
    html = (report / "report.html").read_text()
    assert "LS-VO (BF)" in html and "<img" in html and "http" not in re.sub(r"<a [^>]*>", "", html).split("<body")[0]
    assert list(metrics)[0] == "configuration" and list(metrics)[-1] == "claims"
    assert set(metrics) - {"configuration", "claims"} <= {"d1", "d2", "d2 + blur"}
    config = metrics["configuration"]
    assert config["profile"] == "quick" and config["seeds"] == [0] and config["epochs"] == {"stvo": 2, "lsvo": 1}
    assert set(config["runs"]) == {f"{f}-{a}-{t}-s0" for f in ("bf", "flownet") for a in ("stvo", "lsvo")
                                   for t in ("d1", "d1d3")}
    assert all(value.startswith("trained on cpu in ") for value in config["runs"].values())
    assert config["versions"]["numpy"] == np.__version__ and len(config["flownet_weights_sha256"]) == 64
    for run in ("bf-lsvo-d1-s0", "flownet-stvo-d1-s0"):
        poses = (project / f"data/predictions/synthetic/{run}/09_d1.txt").read_text().splitlines()
        assert len(poses) == 150 and all(len(p.split()) == 12 for p in poses)
    d2 = (project / "data/predictions/synthetic/bf-lsvo-d1d3-s0/09_d2blur.txt").read_text().splitlines()
    assert len(d2) == 75
    for variant in ("d1", "d2", "d2 + blur"):
        cells = metrics[variant]
        zero = cells["zero motion"]["t_err_pct"]
        for column, cell in cells.items():
            assert cell["segments"] > 0 and math.isfinite(cell["t_err_pct"]), (variant, column)
            assert math.isfinite(cell["r_err_deg_per_m"]), (variant, column)
            if column.startswith(("ST-VO", "LS-VO")):
                assert cell["t_err_pct"] < zero, (variant, column, cell["t_err_pct"], zero)


def test_second_repro_does_nothing(project):
    assert repro(project) == []


def status(project: Path) -> set[str]:
    """The stages `dvc status` lists as changed, after the `params` stage has resolved params.yaml (and,
    upstream of it, the `code` stage has written the code fingerprints)."""
    repro(project, "params")
    result = subprocess.run([sys.executable, "-m", "dvc", "status", "--json"], cwd=project, env=tool_env(project),
                            capture_output=True, text=True, check=True)
    return set(json.loads(result.stdout))


def edited(path: Path, change) -> Iterator[None]:
    """`path` changed by `change(text) -> text` for the duration of a with block, then restored."""
    original = path.read_text()
    path.write_text(change(original))
    try:
        yield
    finally:
        path.write_text(original)


def test_dvc_status_lists_exactly_the_stages_a_change_affects(project):
    """Switching the profile, a BF parameter, one network's learning rate, the Brox code, the report code:
    each marks exactly the stages that read what changed (downstream stages follow once those rerun)."""
    from contextlib import contextmanager

    change = contextmanager(edited)
    params = project / "params.yaml"

    def set_value(dotted: str, value):
        def apply(text: str) -> str:
            data = yaml.safe_load(text)
            set_param(data, dotted, value)
            return yaml.safe_dump(data, sort_keys=False)
        return apply

    flownet_flow = {"flow_flownet@synthetic-d1", "flow_flownet@synthetic-d2", "flow_flownet@synthetic-d3",
                    "flow_flownet_blur@synthetic-d2blur"}
    lsvo_trainings = {f"{stage}@{flow}-lsvo-0" for stage in ("train_d1", "train_d1d3") for flow in ("bf", "flownet")}
    bf_flow = {"flow@synthetic-bf-d1", "flow@synthetic-bf-d2", "flow@synthetic-bf-d3", "flow_blur@synthetic-bf-d2blur"}
    trainings = {f"{stage}@{flow}-{arch}-0" for stage in ("train_d1", "train_d1d3") for flow in ("bf", "flownet")
                 for arch in ("stvo", "lsvo")}
    def paper(text: str) -> str:
        return set_value("build.flownet_pretraining", [])(set_value("profile", "paper")(text))

    checkpoint = project / "data/models/flownet/flownet.pt"
    pretrained = checkpoint.read_bytes()
    public_file(project / "flownets.pth.tar", Layout("S"), "clement")
    assert lsvo(project, "flownet", "import", "flownets.pth.tar", "--source", "clement", "--out",
                str(checkpoint)).returncode == 0
    try:
        with change(params, paper):
            # the paper profile's FlowNet weights (imported: no pretraining stage), Brox preset, training recipe
            # and networks differ; the world, its frames, variants and blur, the geometric VO and the
            # evaluation's settings do not
            assert status(project) == flownet_flow | bf_flow | trainings | {"report"}
    finally:
        checkpoint.write_bytes(pretrained)
    with change(params, set_value("flow.bf.batch_size", 16)):
        assert status(project) == bf_flow
    with change(params, set_value("train.lsvo.lr", 0.0005)):
        assert status(project) == lsvo_trainings
    assert status(project) == set()
    with change(project / "pipeline/flow/brox.py", lambda text: text + "\n# edited\n"):
        assert status(project) == bf_flow | flownet_flow  # the flow stages run any method; pretraining runs no BF
    with change(project / "pipeline/evaluation/report.py", lambda text: text + "\n# edited\n"):
        assert status(project) == {"report"}
    assert status(project) == set()


def test_blur_radius_reruns_only_the_blurred_branch(project):
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["blur"]["radius"] = 5
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    ran = set(repro(project))
    assert ran == {"params", "blur@synthetic", "flow_blur@synthetic-bf-d2blur", "flow_flownet_blur@synthetic-d2blur", "baseline",
                   *(f"predict_d1d3@{f}-{a}-0" for f in ("bf", "flownet") for a in ("stvo", "lsvo")),
                   "evaluate", "report"}


def test_learning_rate_reruns_only_that_network(project):
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["train"]["lsvo"]["lr"] = 0.0005
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    ran = set(repro(project))
    runs = {f"{stage}@{flow}-lsvo-0" for stage in ("train_d1", "train_d1d3", "predict_d1", "predict_d1d3")
            for flow in ("bf", "flownet")}
    assert ran == runs | {"params", "evaluate", "report"}


def test_a_configuration_that_has_run_is_restored_not_recomputed(project):
    """Back to the first run's params after the two changes above (blur radius, LS-VO's learning rate):
    DVC's run cache restores every stage those reran (flow stores and trained networks included: no
    output is `persist`), in seconds, and every output equals the first run's."""
    (project / "params.yaml").write_text(tiny_params())
    began = time.monotonic()
    ran = repro(project)
    seconds = time.monotonic() - began
    assert ran == []
    first = yaml.safe_load((project / FIRST_LOCK).read_text())["stages"]
    assert outputs(project) == {o["path"]: o.get("md5") for stage in first.values() for o in stage.get("outs", [])
                                if not o["path"].endswith("/log.csv")}
    # `ran == []` is the evidence (no stage recomputed); the bound only catches a pathological restore. It is
    # loose because the restore's wall time follows the machine's load (75 s beside two other pipelines here)
    assert seconds < 240


def test_bad_data_gives_one_clear_line_and_nothing_downstream(project):
    """A corrupted frame, a truncated pose file, a store chunk deleted by hand: the stage that reads
    it exits non-zero with one line naming the file, and leaves its previous output untouched."""
    raw = project / "data/raw/synthetic"
    frames = project / "data/frames/synthetic/09.h5"
    before = frames.read_bytes()
    cases = [
        (raw / "sequences/09/image_0/000010.png", lambda b: b[: len(b) // 2], "prepare", "000010.png"),
        (raw / "poses/09.txt", lambda b: b"\n".join(b.split(b"\n")[:20]), "prepare", "poses/09.txt"),
    ]
    for path, damage, command, named in cases:
        good = path.read_bytes()
        path.write_bytes(damage(good))
        try:
            result = lsvo(project, command)
        finally:
            path.write_bytes(good)
        assert result.returncode != 0
        lines = [line for line in result.stderr.splitlines() if line.startswith("error:")]
        assert len(lines) == 1 and named in lines[0], result.stderr[-2000:]
        assert frames.read_bytes() == before  # nothing half-written, nothing replaced
    chunk = project / "data/flow/synthetic/bf/d1.zarr/09_d1/flow/c/0/0/0/0"
    saved = chunk.read_bytes()
    chunk.unlink()
    try:
        result = lsvo(project, "predict", "--run", "bf-stvo-d1-s0")
    finally:
        chunk.write_bytes(saved)
    assert result.returncode != 0 and "09_d1/flow" in result.stderr and "missing" in result.stderr


def test_killed_runs_resume_to_the_same_results(project, tmp_path):
    """A fresh copy, run beside two busy-looping processes (other thread interleavings than the first
    run's), killed (SIGKILL, the whole dvc process group) while BF flow chunks are being written and
    again after the first epoch of a training, then `dvc repro` to the end: its outputs equal those of
    the uninterrupted, unloaded run, the killed training's model.pt byte for byte among them (two runs
    from scratch are identical too)."""
    other = make_project(tmp_path)
    shutil.copy2(project / "params.yaml", other / "params.yaml")  # the module's project has changed params
    lock = other / "dvc.lock"
    store = other / "data/flow/synthetic/bf/d1.zarr"
    chunks = other / "data/flow/synthetic/bf/d1.resume.zarr/00_d1/flow/c"  # filled beside the output
    epochs = other / "data/models/synthetic/bf-stvo-d1-s0/log.csv"
    with busy_cpus(2, niceness=10):  # niced (CFS weight 110 against 1024): they preempt the run, take ~10 % of it
        kill_repro_when(other, lambda: chunks.is_dir() and any(f.is_file() for f in chunks.rglob("*")))
        assert "flow@synthetic-bf-d1" not in (lock.read_text() if lock.is_file() else "")  # killed inside the stage
        assert not store.exists()  # nothing half-written at the output's name
        kill_repro_when(other, epochs.is_file)
        assert len(epochs.read_text().splitlines()) == 2  # header and epoch 1 of 2: killed inside epoch 2
        assert "train_d1@bf-stvo-0" not in lock.read_text()
        repro(other)
    ours, theirs = outputs(other), outputs(project)
    # FlowNet inference has been seen to round a few flow values differently between two runs from
    # scratch (1 of 2 full test runs, 2026-12-15; not reproduced in isolation): its stores must agree
    # to 0.02 px, everything computed from them (evaluation, report: its metrics.json) to 1 %; all else
    # to the byte.
    from_flownet = {path for path in ours
                    if "/flownet" in path or path.startswith(("data/evaluation/", "data/report/"))}
    assert {k: v for k, v in ours.items() if k not in from_flownet} == \
        {k: v for k, v in theirs.items() if k not in from_flownet}
    assert set(ours) == set(theirs)
    for path in sorted(p for p in from_flownet if p.endswith(".zarr")):
        stores = [zarr.open_group(str(root / path), mode="r") for root in (other, project)]
        for group in stores[1].group_keys():
            a, b = (store[group]["flow"][:].astype(np.int32) for store in stores)
            assert np.abs(a - b).max() <= 2, (path, group)  # int16 steps of 0.01 px
    metrics = [json.loads((p / "data/report/synthetic/metrics.json").read_text()) for p in (other, project)]
    assert metrics[0].pop("configuration") == metrics[1].pop("configuration")
    assert len(metrics[0].pop("claims")) == len(metrics[1].pop("claims"))
    for experiment, columns in metrics[1].items():
        for column, values in columns.items():
            others = dict(leaves(metrics[0][experiment][column]))
            for key, value in leaves(values):  # t, r, segments, yaw.slope, ...
                assert others[key] == (value if value is None else pytest.approx(value, rel=1e-2, abs=1e-4)), \
                    (experiment, column, key)


def leaves(entry: dict, prefix: str = ""):
    """(dotted key, value) of a metrics.json entry's numbers: {"yaw": {"slope": 1.0}} -> ("yaw.slope", 1.0)."""
    for key, value in entry.items():
        if isinstance(value, dict):
            yield from leaves(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


THROWAWAY = '''"""A flow method added for tests/test_pipeline.py: DIS at OpenCV's ultrafast preset."""

from __future__ import annotations


def make_flow(method: str, device, params: dict):
    """The registry's factory: uint8 batches -> (B, 2, H, W) flow."""
    from pipeline.flow.classic import dis_flow
    from pipeline.imaging import to_grey

    return lambda a, b: dis_flow(to_grey(a), to_grey(b), preset="ultrafast")
'''


def test_a_new_flow_method_is_its_module_and_one_record(project):
    """A flow method added as a maintainer would: its module, one `register` line in pipeline/flow/__init__.py,
    and params.yaml choosing it (flow.methods, train.flows, its encoding and mirroring); no other file is edited, dvc.yaml
    included (`lsvo dvc-yaml` finds it exact: the flow stages' fingerprint picks up the module). `dvc repro` computes its stores, trains and predicts its runs and reports ST-VO (Throwaway)
    and LS-VO (Throwaway). The registry is read by every stage, so everything reruns: every output but
    FlowNet's (see the kill drill), the evaluations and the report comes back byte-identical."""
    before = outputs(project)
    (project / "pipeline/flow/throwaway.py").write_text(THROWAWAY)
    with open(project / "pipeline/flow/__init__.py", "a") as registry:
        registry.write('\nregister(FlowMethod("throwaway", "Throwaway", "throwaway"))\n')
    assert lsvo(project, "dvc-yaml").returncode == 0
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["flow"]["methods"].append("throwaway")
    params["train"]["flows"].append("throwaway")
    params["train"]["encoding"]["throwaway"] = "raw"
    params["train"]["mirror"]["throwaway"] = False
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    ran = set(repro(project))
    runs = {f"{stage}@throwaway-{arch}-0" for stage in ("train_d1", "train_d1d3", "predict_d1", "predict_d1d3")
            for arch in ("stvo", "lsvo")}
    assert {"flow@synthetic-throwaway-d1", "flow@synthetic-throwaway-d2", "flow@synthetic-throwaway-d3",
            "flow_blur@synthetic-throwaway-d2blur", *runs, "evaluate", "report"} <= ran
    assert "pipeline/flow/throwaway.py" in (project / "data/code/flow.txt").read_text()
    metrics = json.loads((project / "data/report/synthetic/metrics.json").read_text())
    for variant in ("d1", "d2", "d2 + blur"):
        for column in ("ST-VO (Throwaway)", "LS-VO (Throwaway)"):
            assert metrics[variant][column]["segments"] > 0, (variant, column)
    assert "LS-VO (Throwaway)" in (project / "data/report/synthetic/report.md").read_text()
    after = outputs(project)
    kept = {path for path in before if "/flownet" not in path
            and not path.startswith(("data/code", "data/params.resolved.yaml", "data/evaluation/", "data/report/"))}
    assert {path: after[path] for path in kept} == {path: before[path] for path in kept}
