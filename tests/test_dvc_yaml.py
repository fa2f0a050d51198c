"""dvc.yaml is what the code runs: its derived stages (flow stores, trainings, predictions) are written
from the records (`lsvo_cli.dvc_yaml`), and each stage lists exactly the code it runs (`lsvo_cli.deps`:
the import closure of its stage module, computed with `ast`), so an edit to any file a stage runs reruns
it, and an edit to a file it does not run does not; `lsvo dvc-yaml --write` rewrites both."""

from __future__ import annotations

import shutil
from pathlib import Path

import yaml
from typer.testing import CliRunner

from lsvo_cli import app
from lsvo_cli.deps import closure, imported_modules, lazy_homes, problems, registry_homes, rewrite
from lsvo_cli.dvc_yaml import derived_block, expected
from pipeline import experiments, variants

ROOT = Path(__file__).resolve().parents[1]


def test_every_stage_lists_exactly_the_code_it_runs():
    """`lsvo dvc-yaml` finds nothing to change: each line names a stage and a missing or never-run file."""
    assert problems(ROOT) == []


def test_the_committed_dvc_yaml_is_the_records():
    """The derived stages are the records' and the code deps exact: `expected` leaves the file as it is."""
    assert expected(ROOT) == (ROOT / "dvc.yaml").read_text()
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    assert stages["flow"]["matrix"]["variant"] == ["d1", "d2", "d3"]
    assert stages["flow_blur"]["matrix"]["variant"] == stages["flow_flownet_blur"]["matrix"]["variant"] == ["d2blur"]
    assert "data/models/flownet/flownet.pt" in stages["flow_flownet"]["deps"]
    assert [d for d in stages["predict_d1d3"]["deps"] if d.startswith("data/")] == [
        "data/models/${train_dataset}/${item.flow}-${item.arch}-d1d3-s${item.seed}/model.pt",
        "data/flow/${dataset}/${item.flow}/d2.zarr", "data/flow/${dataset}/${item.flow}/d2blur.zarr"]
    assert stages["train_d1d3"]["cmd"] == "lsvo train --run ${item.flow}-${item.arch}-d1d3-s${item.seed}"


def test_a_new_variant_and_training_are_records_only(monkeypatch):
    """One Variant record and one Training record: the derived stages gain its flow stores, its training
    and its prediction; nothing else in dvc.yaml changes."""
    before = derived_block(ROOT)
    monkeypatch.setitem(variants.VARIANTS, "d4", variants.Variant("d4", 4, label="d4"))
    monkeypatch.setitem(variants.VARIANTS, "d4blur", variants.Variant("d4blur", 4, blurred=True, label="d4 + blur"))
    monkeypatch.setitem(experiments.TRAININGS, "d1d4", experiments.Training("d1d4", train=("d1", "d4"), test=("d4blur",)))
    monkeypatch.setattr(experiments, "TRAIN_VARIANTS", (*experiments.TRAIN_VARIANTS, "d4"))
    monkeypatch.setattr(experiments, "TEST_VARIANTS", (*experiments.TEST_VARIANTS, "d4blur"))
    after = yaml.safe_load("stages:\n" + derived_block(ROOT))["stages"]
    assert after["flow"]["matrix"]["variant"] == after["flow_flownet"]["matrix"]["variant"] == ["d1", "d2", "d3", "d4"]
    assert after["flow_blur"]["matrix"]["variant"] == ["d2blur", "d4blur"]
    assert after["train_d1d4"]["deps"][1:3] == ["data/flow/${train_dataset}/${item.flow}/d1.zarr",
                                                "data/flow/${train_dataset}/${item.flow}/d4.zarr"]
    assert after["predict_d1d4"]["deps"][2] == "data/flow/${dataset}/${item.flow}/d4blur.zarr"
    old = yaml.safe_load("stages:\n" + before)["stages"]
    assert {k: v for k, v in after.items() if not k.startswith("flow") and not k.endswith("d1d4")} == {
        k: v for k, v in old.items() if not k.startswith("flow")}


def test_lsvo_dvc_yaml_checks_and_rewrites(tmp_path, monkeypatch):
    """In a copy of the project: a dropped dep fails the check in one line naming the stage and the file
    (exit 1); --write restores the committed file."""
    for name in ("dvc.yaml", "params.yaml"):
        shutil.copy2(ROOT / name, tmp_path / name)
    for folder in ("pipeline", "stages", "lsvo_cli"):
        shutil.copytree(ROOT / folder, tmp_path / folder, ignore=shutil.ignore_patterns("__pycache__"))
    text = (tmp_path / "dvc.yaml").read_text()
    (tmp_path / "dvc.yaml").write_text(text.replace("      - pipeline/geometry.py\n", "", 1))
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    result = runner.invoke(app, ["dvc-yaml"])
    assert result.exit_code == 1
    assert result.output.strip() == ("error: dvc.yaml stage params runs pipeline/geometry.py without listing it: "
                                     "`lsvo dvc-yaml --write` rewrites dvc.yaml")
    assert runner.invoke(app, ["dvc-yaml", "--write"]).output == "dvc.yaml: rewritten\n"
    assert (tmp_path / "dvc.yaml").read_text() == text
    assert runner.invoke(app, ["dvc-yaml"]).exit_code == 0


def test_rewrite_restores_a_dropped_dep_and_changes_nothing_else():
    text = (ROOT / "dvc.yaml").read_text()
    assert rewrite(ROOT, text) == text
    dropped = text.replace("      - pipeline/flow/brox.py\n", "", 1)
    assert dropped != text and rewrite(ROOT, dropped) == text


def test_the_closure_follows_function_level_and_lazy_imports():
    """The walk itself: stages.common imports pipeline.datasets inside a function; the flowstore package
    resolves names on first use through `_HOMES`."""
    assert "pipeline/datasets/__init__.py" in closure(ROOT, "stages.common")
    assert lazy_homes(ROOT, "pipeline.flowstore")["open_flow_group"] == "read"
    assert "pipeline/flowstore/read.py" in closure(ROOT, "stages.train")
    assert imported_modules(ROOT, ROOT / "pipeline/flow/flownet/pretrain.py") >= {"pipeline.flow.flownet.checkpoints"}
    # the registries: their records' homes run where a method or network runs, not where the records are read
    assert registry_homes(ROOT, "pipeline.flow") == {"pipeline.flow.brox", "pipeline.flow.classic", "pipeline.flow.flownet"}
    assert registry_homes(ROOT, "pipeline.models") == {"pipeline.models.lsvo", "pipeline.models.stvo"}
    assert "pipeline/flow/brox.py" in closure(ROOT, "stages.flow") and "pipeline/flow/brox.py" not in closure(ROOT, "stages.raw")
    assert "pipeline/models/lsvo.py" in closure(ROOT, "stages.train") and "pipeline/models/lsvo.py" not in closure(ROOT, "stages.raw")
