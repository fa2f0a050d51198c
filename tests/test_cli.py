"""The `lsvo` command line: help for every stage, one-line errors and exit codes on bad input."""

from __future__ import annotations

import errno
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from lsvo_cli import app

runner = CliRunner()
STAGE_COMMANDS = [["params"], ["data"], ["prepare"], ["variants"], ["blur"], ["flow", "compute"], ["flownet", "pretrain"],
                  ["train"], ["predict"], ["baseline"], ["evaluate", "run"], ["report"]]


@pytest.mark.parametrize("command", STAGE_COMMANDS, ids=" ".join)
def test_every_stage_has_help(command):
    result = runner.invoke(app, [*command, "--help"])
    assert result.exit_code == 0, result.output
    assert "Usage" in result.output and "data/" in result.output


def test_help_is_fast_and_lazy():
    code = "import sys, lsvo_cli; print(sorted(m for m in ('torch', 'zarr', 'dask', 'cv2') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_bad_input_is_one_line_error(tmp_path):
    result = runner.invoke(app, ["prepare", "--params", str(tmp_path / "missing.yaml")])
    assert result.exit_code == 1
    assert result.output.strip().splitlines() == [f"error: {tmp_path / 'missing.yaml'}: params file not found (run from the project root)"]


class Pickled:
    """A Python object a safe (weights-only) load refuses."""


def test_flownet_import_of_pickled_objects_is_one_line(tmp_path):
    """torch's refusal of a file that is not plain weights is a paragraph; the error stays one line naming
    the file and the refused class, and nothing is written."""
    import torch

    path, out = tmp_path / "flownets.pth.tar", tmp_path / "flownet.pt"
    torch.save({"state_dict": {}, "extra": Pickled()}, path)
    result = runner.invoke(app, ["flownet", "import", str(path), "--source", "clement", "--out", str(out)])
    assert result.exit_code == 1
    [line] = result.output.strip().splitlines()
    assert line == (f"error: {path}: not plain weights: it holds Python objects a safe load refuses (the class "
                    f"{Pickled.__module__}.Pickled)"), line
    assert not out.exists()


def test_flow_pair_rejects_corrupt_image(tmp_path):
    bad = tmp_path / "a.png"
    bad.write_bytes(b"not a png")
    result = runner.invoke(app, ["flow", "pair", str(bad), str(bad), "--out", str(tmp_path / "f.flo")])
    assert result.exit_code == 1 and "a.png: truncated or corrupt image" in result.output
    assert not (tmp_path / "f.flo").exists()


def test_train_rejects_bad_run_name():
    result = runner.invoke(app, ["train", "--run", "bf-xvo-d1", "--params", str(Path(__file__).parents[1] / "params.yaml")])
    assert result.exit_code == 1 and "bad run name 'bf-xvo-d1'" in result.output


def test_flow_pair_on_real_kitti_frames(reference, tmp_path):
    """Real consecutive KITTI frames (1.19 m forward): DIS flow written as .flo, colour PNG beside it."""
    import numpy as np

    from pipeline.flow.encode import read_flow

    frames = reference / "kitti06_frames"
    out, png = tmp_path / "f.flo", tmp_path / "f.png"
    result = runner.invoke(app, ["flow", "pair", str(frames / "kitti06-12.png"), str(frames / "kitti06-13.png"),
                                 "--method", "dis", "--size", "300x94", "--out", str(out), "--png", str(png)])
    assert result.exit_code == 0, result.output
    flow = read_flow(out)
    assert flow.shape == (2, 94, 300) and png.stat().st_size > 1000
    # Forward motion: flow points away from the centre, rightwards on the right half, leftwards on the left.
    assert np.median(flow[0, 30:80, 200:290]) > 0.3 > -0.3 > np.median(flow[0, 30:80, 10:100])


@pytest.mark.slow  # 24 s: a stage run to a full disk
def test_full_disk_is_one_line_error(tmp_path, monkeypatch):
    """A write that runs out of space, reported as torch.save does (a RuntimeError raised while
    handling the OSError), ends in one line and exit code 1, not a traceback."""
    import pipeline.flow.encode

    def full(path, flow):
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError:
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 6499264 vs 6499156")  # noqa: B904 (torch chains implicitly)

    monkeypatch.setattr(pipeline.flow.encode, "write_flow", full)
    frame = tmp_path / "a.png"
    cv2.imwrite(str(frame), np.zeros((32, 48), np.uint8))
    result = runner.invoke(app, ["flow", "pair", str(frame), str(frame), "--out", str(tmp_path / "f.flo")])
    assert result.exit_code == 1
    assert result.output.strip().splitlines() == [
        "error: no space left on device: free some and rerun the same command (outputs are renamed into place "
        "only when complete)"]
