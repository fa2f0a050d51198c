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
    stvo = train_config(paper, Run("flownet", "stvo", "d1d3", 0))
    assert (stvo.beta, stvo.encoding, stvo.network, stvo.flow_loss) == (20.0, "raw", "published", None)
    assert paper.flow.bf.preset == "opencv" and paper.flownet.weights == "import"
    assert (paper.spec("kitti").width, paper.spec("kitti").height) == (300, 94)
    assert (paper.spec("malaga").width, paper.spec("malaga").height) == (224, 170)
    assert paper.blur.radius == 10


def test_paper_profile_refuses_to_self_pretrain_flownet(paper):
    """The `params` stage, upstream of every other, stops before any work without public weights."""
    checkpoint = Path(paper.flow.flownet.checkpoint)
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

    checkpoint = Path(paper.flow.flownet.checkpoint)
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
