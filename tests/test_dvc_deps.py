"""dvc.yaml lists exactly the code each stage runs (`lsvo_cli.deps`: the import closure of its stage module,
computed with `ast`), so an edit to any file a stage runs reruns it, and an edit to a file it does not run
does not; `lsvo dvc-deps --write` rewrites the code deps and nothing else."""

from __future__ import annotations

from pathlib import Path

from lsvo_cli.deps import closure, imported_modules, lazy_homes, problems, registry_homes, rewrite

ROOT = Path(__file__).resolve().parents[1]


def test_every_stage_lists_exactly_the_code_it_runs():
    """`lsvo dvc-deps` finds nothing to change: each line names a stage and a missing or never-run file."""
    assert problems(ROOT) == []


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
