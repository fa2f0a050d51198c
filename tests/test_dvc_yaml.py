"""dvc.yaml is what the code runs: its derived stages (flow stores, trainings, predictions) are written
from the records (`lsvo_cli.dvc_yaml`), and each stage depends on the fingerprint of exactly the code it
runs (`lsvo_cli.deps`: the md5s of the import closure of its stage module, computed with `ast`, written by
the `code` stage), so an edit to any file a stage runs reruns it, and an edit to a file it does not run
does not; `lsvo dvc-yaml --write` rewrites dvc.yaml."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import yaml
from typer.testing import CliRunner

from lsvo_cli import app
from lsvo_cli.deps import (
    cli_closure,
    closure,
    fingerprints,
    imported_modules,
    lazy_homes,
    problems,
    registry_homes,
    rewrite,
    stage_modules,
)
from lsvo_cli.dvc_yaml import derived_block, expected
from pipeline import experiments, variants

ROOT = Path(__file__).resolve().parents[1]


def test_every_stage_depends_on_the_fingerprint_of_its_code():
    """`lsvo dvc-yaml` finds nothing to change: every stage but `code` has one code dep, its module's fingerprint."""
    assert problems(ROOT) == []
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    assert stages["code"] == {"cmd": "lsvo code", "deps": ["requirements.lock", "lsvo_cli", "pipeline", "stages"],
                              "outs": ["data/code"]}
    assert stages["flow_flownet_blur"]["deps"][0] == "data/code/flow.txt"
    assert stages["params"]["deps"] == ["data/code/params.txt", "params.yaml"]


def copy_project(target: Path) -> Path:
    """The project's code, dvc.yaml and params.yaml in `target` (no data)."""
    for name in ("dvc.yaml", "params.yaml", "requirements.lock"):
        shutil.copy2(ROOT / name, target / name)
    for folder in ("pipeline", "stages", "lsvo_cli"):
        shutil.copytree(ROOT / folder, target / folder, ignore=shutil.ignore_patterns("__pycache__"))
    return target


def test_lsvo_code_writes_each_modules_closure_and_md5(tmp_path, monkeypatch):
    """`lsvo code` in a copy of the project: one md5sum-format file a stage module, its lines the lock and
    the module's closure; an edit changes the fingerprints of exactly the modules that run the file, a new
    import the importer's, and an edit to a file no stage runs (the CLI's tools) none."""
    project = copy_project(tmp_path)
    monkeypatch.chdir(project)
    runner = CliRunner()

    def run() -> dict[str, str]:
        result = runner.invoke(app, ["code"])
        assert result.exit_code == 0, result.output
        assert result.output == "data/code: the code of 12 stage modules\n"
        return {p.name: p.read_text() for p in sorted((project / "data/code").iterdir())}

    first = run()
    assert set(first) == {f"{module.split('.')[-1]}.txt" for module in stage_modules(project).values()}
    lines = first["train.txt"].splitlines()
    assert lines[0] == f"{hashlib.md5((ROOT / 'requirements.lock').read_bytes()).hexdigest()}  requirements.lock"
    listed = [line.split("  ", 1) for line in lines[1:]]
    assert [path for _, path in listed] == sorted(closure(ROOT, "stages.train") | cli_closure(ROOT))
    assert {"lsvo_cli/stages.py", "lsvo_cli/base.py", "stages/train.py"} <= {path for _, path in listed}
    assert "stages/flow.py" not in first["train.txt"] and "lsvo_cli/tools.py" not in first["train.txt"]
    assert all(md5 == hashlib.md5((ROOT / path).read_bytes()).hexdigest() for md5, path in listed)
    assert first == {Path(k).name: v for k, v in fingerprints(ROOT).items()}

    brox = project / "pipeline/flow/brox.py"
    brox.write_text(brox.read_text() + "\n# edited\n")
    changed = {name for name, text in run().items() if text != first[name]}
    assert changed == {name for name, text in first.items() if "pipeline/flow/brox.py" in text} >= {"flow.txt"}
    assert "train.txt" not in changed and "raw.txt" not in changed
    (project / "pipeline/newmodule.py").write_text('"""A module only the report imports."""\n')
    report = project / "stages/report.py"
    report.write_text(report.read_text() + "\nimport pipeline.newmodule  # noqa: E402,F401\n")
    third = run()
    assert "pipeline/newmodule.py" in third["report.txt"]
    assert [name for name in third if "pipeline/newmodule.py" in third[name]] == ["report.txt"]
    tools = project / "lsvo_cli/tools.py"  # the analysts' commands: no stage runs them
    tools.write_text(tools.read_text() + "\n# edited\n")
    assert run() == third
    commands = project / "lsvo_cli/stages.py"  # every stage command's wrapper
    commands.write_text(commands.read_text() + "\n# edited\n")
    assert all(text != third[name] for name, text in run().items())


def test_the_committed_dvc_yaml_is_the_records():
    """The derived stages are the records' and the code deps exact: `expected` leaves the file as it is."""
    assert expected(ROOT) == (ROOT / "dvc.yaml").read_text()
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    assert stages["flow"]["matrix"]["variant"] == ["d1", "d2", "d3"]
    assert stages["flow_blur"]["matrix"]["variant"] == stages["flow_flownet_blur"]["matrix"]["variant"] == ["d2blur"]
    assert "data/models/flownet/flownet.pt" in stages["flow_flownet"]["deps"]
    assert stages["predict_d1d3"]["deps"] == [
        "data/code/predict.txt", "data/models/${train_dataset}/${item.flow}-${item.arch}-d1d3-s${item.seed}/model.pt",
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
    """In a copy of the project: a code file listed in place of a stage's fingerprint fails the check in one
    line naming the stage and the file (exit 1); --write restores the committed file."""
    copy_project(tmp_path)
    text = (tmp_path / "dvc.yaml").read_text()
    (tmp_path / "dvc.yaml").write_text(text.replace("      - data/code/prepare.txt\n", "      - pipeline/geometry.py\n", 1))
    monkeypatch.chdir(tmp_path)
    runner = CliRunner()
    result = runner.invoke(app, ["dvc-yaml"])
    assert result.exit_code == 1
    assert result.output.strip() == ("error: dvc.yaml stage prepare lists pipeline/geometry.py as code, not only "
                                     "data/code/prepare.txt: `lsvo dvc-yaml --write` rewrites dvc.yaml")
    assert runner.invoke(app, ["dvc-yaml", "--write"]).output == "dvc.yaml: rewritten\n"
    assert (tmp_path / "dvc.yaml").read_text() == text
    assert runner.invoke(app, ["dvc-yaml"]).exit_code == 0


def test_rewrite_puts_the_fingerprint_in_place_of_code_files_and_changes_nothing_else():
    text = (ROOT / "dvc.yaml").read_text()
    assert rewrite(ROOT, text) == text
    listed = text.replace("      - data/code/report.txt\n", "      - requirements.lock\n      - pipeline/io.py\n", 1)
    assert listed != text and rewrite(ROOT, listed) == text
    dropped = text.replace("      - data/code/prepare.txt\n", "", 1)
    assert dropped != text and rewrite(ROOT, dropped) == text
    new_stage = "stages:\n  report:\n    cmd: lsvo report\n    outs:\n      - data/report\n"
    assert rewrite(ROOT, new_stage) == ("stages:\n  report:\n    cmd: lsvo report\n    deps:\n"
                                        "      - data/code/report.txt\n    outs:\n      - data/report\n")


def test_a_command_that_is_no_stage_is_one_line_error(tmp_path, monkeypatch):
    copy_project(tmp_path)
    text = (tmp_path / "dvc.yaml").read_text()
    (tmp_path / "dvc.yaml").write_text(text.replace("cmd: lsvo report", "cmd: lsvo nosuch", 1))
    monkeypatch.chdir(tmp_path)
    result = CliRunner().invoke(app, ["dvc-yaml"])
    assert result.exit_code == 1
    assert result.output == "error: dvc.yaml: 'lsvo nosuch' is not a stage command of lsvo_cli/stages.py\n"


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
