"""`profile: paper` is the paper (and, where it is silent, the published Keras code): its resolved settings,
its refusal to self-pretrain FlowNet, and a run on public-layout FlowNet weights."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from test_flownet import public_file

from pipeline.config import Params
from pipeline.errors import InputError
from pipeline.experiments import Run
from pipeline.flow.flownet.checkpoints import check_imported
from pipeline.flow.flownet.networks import Layout
from stages import params as params_stage
from stages.train import config as train_config

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def paper(tmp_path, monkeypatch) -> Params:
    """The project's params.yaml under the paper profile, run from an empty folder."""
    data = yaml.safe_load((ROOT / "params.yaml").read_text())
    data["profile"] = "paper"
    data["build"]["flownet_pretraining"] = []
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(data))
    monkeypatch.chdir(tmp_path)
    return Params.load(tmp_path / "params.yaml")


def test_paper_settings(paper):
    bf = train_config(paper, Run("bf", "lsvo", "d1", 0))
    assert (bf.beta, bf.lr_schedule, bf.flow_loss, bf.pose_loss, bf.encoding) == (20.0, "constant", "clipped", "paper", "color")
    assert bf.flow_scale == pytest.approx(1 / 255) and bf.network == "published" and bf.lr == 1e-3
    assert (bf.mirror, bf.buffer_chunks) == (False, None)  # no mirroring; one shuffle over the whole set
    stvo = train_config(paper, Run("flownet", "stvo", "d1d3", 0))
    assert (stvo.beta, stvo.encoding, stvo.network, stvo.flow_loss, stvo.mirror) == (20.0, "raw", "published", None, False)
    assert paper.flow.settings["bf"].preset == "opencv" and paper.flownet.weights == "import"
    assert (paper.spec("kitti").width, paper.spec("kitti").height) == (300, 94)
    assert (paper.spec("malaga").width, paper.spec("malaga").height) == (224, 170)
    assert paper.blur.radius == 10


def test_paper_profile_refuses_to_self_pretrain_flownet(paper):
    """The `params` stage, upstream of every other, stops before any work without public weights."""
    checkpoint = Path(paper.flow.settings["flownet"].checkpoint)
    with pytest.raises(InputError) as error:
        params_stage.run(paper)
    assert str(error.value).startswith(f"{checkpoint}: no FlowNet checkpoint: import the public FlowNetS weights")
    assert "`lsvo flownet import flownets_EPE1.951.pth.tar --source clement" in str(error.value)
    assert not checkpoint.exists() and not params_stage.RESOLVED.exists()  # nothing trained, nothing written


def test_paper_profile_runs_on_public_weights(paper, tmp_path):
    """A random-weights FlowNetS in FlowNetPytorch's layout, imported as a user would: the stage accepts
    it and the FlowNet flow of the paper profile's network size comes out finite at the frame size."""
    from typer.testing import CliRunner

    from lsvo_cli import app
    from pipeline.flow import compute_flow
    from pipeline.flow.flownet.pretrain import pretrain

    checkpoint = Path(paper.flow.settings["flownet"].checkpoint)
    public_file(tmp_path / "flownets_EPE1.951.pth.tar", Layout("S"), "clement")
    result = CliRunner().invoke(app, ["flownet", "import", str(tmp_path / "flownets_EPE1.951.pth.tar"),
                                      "--source", "clement", "--out", str(checkpoint)])
    assert result.exit_code == 0, result.output
    params_stage.run(paper)
    assert check_imported(checkpoint)["source"] == "clement" and params_stage.RESOLVED.is_file()
    frames = np.random.default_rng(0).integers(0, 255, (2, 1, 94, 300, 3), dtype=np.uint8)
    flow = compute_flow(frames[0], frames[1], "flownet", **{**paper.flow.method_params("flownet"),
                                                           "checkpoint": str(checkpoint)})
    assert flow.shape == (1, 2, 94, 300) and np.isfinite(flow).all()
    pretrain(tmp_path / "own.pt", variant="S", steps=1, batch_size=2, size=(64, 128), width=0.25, n_pairs=2,
             progress=False)
    with pytest.raises(InputError, match="self-pretrained, not public weights"):
        check_imported(tmp_path / "own.pt")


@pytest.mark.slow
def test_paper_profile_runs_end_to_end(tmp_path):
    """`dvc repro` under `profile: paper` on the tiny world of tests/test_pipeline.py (one epoch per network),
    on a random-weights FlowNetS imported as a user would: every stage but FlowNet's pretraining runs, the
    paper's settings are the ones in force (colour-encoded BF input, the published networks, the clipped
    flow loss, OpenCV's Brox preset, the imported weights), the tiny world's overrides hold (150x47
    network input), and every cell of the report is finite with segments, or a recorded failure."""
    import json
    import math
    import shutil

    import zarr
    from test_pipeline import lsvo, make_project, repro, set_param, stage_names

    from pipeline import experiments
    from pipeline.io import load_torch, sha256_file

    project = make_project(tmp_path / "project")
    params = yaml.safe_load((project / "params.yaml").read_text())
    set_param(params, "profile", "paper")
    set_param(params, "build.flownet_pretraining", [])
    for arch in ("stvo", "lsvo"):
        set_param(params, f"train.{arch}.epochs", {**params["train"][arch]["epochs"], "paper": 1})
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    checkpoint = Params.load(project / "params.yaml").flow.settings["flownet"].checkpoint
    public_file(tmp_path / "flownets_EPE1.951.pth.tar", Layout("S"), "clement")
    result = lsvo(project, "flownet", "import", str(tmp_path / "flownets_EPE1.951.pth.tar"), "--source", "clement",
                  "--out", checkpoint)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    weights = sha256_file(project / checkpoint)

    ran = repro(project)
    assert {"code", "params", "data@synthetic", "prepare@synthetic", "variants@synthetic", "blur@synthetic",
            "baseline", "evaluate", "report"} <= set(ran)
    # every stage of the graph ran once, but FlowNet's pretraining (the paper's FlowNet is imported)
    assert sorted(ran) == sorted(s for s in stage_names(project) if not s.startswith("flownet_pretrain"))
    assert sha256_file(project / checkpoint) == weights and check_imported(project / checkpoint)["source"] == "clement"

    # the paper's settings, as the stages read them (data/params.resolved.yaml) ...
    resolved = yaml.safe_load((project / "data/params.resolved.yaml").read_text())
    train = resolved["train"]
    assert resolved["profile"] == "paper" and resolved["flownet"]["weights"] == "import"
    assert train["encoding"]["bf"] == "color" and train["encoding"]["flownet"] == "raw"
    assert train["network"] == "published" and train["lsvo"]["flow_loss"] == "clipped"
    assert (train["lsvo"]["beta"], train["stvo"]["beta"]) == (20, 20)
    assert (train["lsvo"]["lr_schedule"], train["stvo"]["lr_schedule"]) == ("constant", "constant")
    assert resolved["flow"]["bf"]["preset"] == "opencv" and resolved["flow"]["flownet"]["input_hw"] == [128, 384]
    # ... with the tiny world's overrides in force over the paper's 300x94 input and 620x188 renders
    assert resolved["datasets"]["synthetic"]["resolution"] == [150, 47]
    assert (resolved["synth"]["width"], resolved["synth"]["height"], resolved["synth"]["frames"]) == (310, 94, 60)
    assert (train["stvo"]["epochs"], train["lsvo"]["epochs"]) == (1, 1)
    # ... as the flow stores and the trained networks recorded them
    bf = zarr.open_group(str(project / "data/flow/synthetic/bf/d1.zarr"), mode="r")["09_d1"].attrs
    assert bf["params"]["preset"] == "opencv" and bf["size"] == [47, 150]
    for name, encoding in (("bf-lsvo-d1-s0", "color"), ("flownet-stvo-d1-s0", "raw")):
        state = load_torch(project / experiments.model_dir("synthetic", experiments.parse_run(name)) / "model.pt")
        assert (state["network"], state["encoding"], state["epoch"]) == ("published", encoding, 1), name
        assert state["input_shape"][1:] == [47, 150], name
        if name.startswith("bf-lsvo"):
            assert state["config"]["flow_loss"] == "clipped" and state["config"]["beta"] == 20, name
    # ... and as the report states them
    metrics = json.loads((project / "data/report/synthetic/metrics.json").read_text())
    config = metrics["configuration"]
    assert config["profile"] == "paper" and config["seeds"] == [0] and config["epochs"] == {"stvo": 1, "lsvo": 1}
    assert config["flow_encoding"] == {"bf": "color", "flownet": "raw"} and config["bf_preset"] == "opencv"
    assert config["beta"] == {"stvo": 20, "lsvo": 20} and config["flownet_weights_sha256"] == weights
    assert set(config["runs"]) == {f"{f}-{a}-{t}-s0" for f in ("bf", "flownet") for a in ("stvo", "lsvo")
                                   for t in ("d1", "d1d3")}
    assert all(value.startswith("trained on cpu in ") for value in config["runs"].values())

    # every learned column and reference on every test variant: finite, with segments, or a recorded failure
    scored = experiments.scored("synthetic", ["bf", "flownet"], ["stvo", "lsvo"], [0])
    assert {item.label for item in scored} == {"ST-VO (BF)", "LS-VO (BF)", "ST-VO (Flow)", "LS-VO (Flow)",
                                                "geometric", "zero motion", "constant velocity"}
    for item in scored:
        variant = experiments.variant_label(item.variant)
        record = json.loads((project / item.evaluation).read_text())
        if record.get("failed") is True:
            assert item.label not in metrics.get(variant, {}), (variant, item.label)
            continue
        cell = metrics[variant][item.label]
        assert cell["segments"] > 0 and math.isfinite(cell["t_err_pct"]), (variant, item.label, cell)
        assert math.isfinite(cell["r_err_deg_per_m"]), (variant, item.label, cell)
    failed = [(i.label, i.variant) for i in scored
              if json.loads((project / i.evaluation).read_text()).get("failed") is True]
    assert {label for label, _ in failed} <= {"geometric"}, failed  # the only method that may give up (stages/evaluate.py)
    shutil.rmtree(project, ignore_errors=True)  # its checkpoints: no use once passed
