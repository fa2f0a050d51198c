"""The DVC graph of every documented dataset and profile switch is complete: each dependency of each
stage is a file of the project or the output of a stage of the same graph (only imported FlowNet
weights come from the user), so `dvc repro` never stops on a missing input and `dvc exp run` owns every
output it keeps. Read from dvc.yaml by DVC itself, nothing is run."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from pipeline.config import Params

ROOT = Path(__file__).resolve().parents[1]
IMPORTED = "data/models/flownet/flownet.pt"  # `lsvo flownet import` writes it (paper profile)

SWITCHES = {
    "default": {},
    "kitti-mini": {"dataset": "kitti-mini", "build.datasets": ["synthetic", "kitti-mini"]},
    "kitti": {"dataset": "kitti", "train_dataset": "kitti", "build.datasets": ["kitti", "synthetic"]},
    "kitti paper": {"profile": "paper", "dataset": "kitti", "train_dataset": "kitti", "build.datasets": ["kitti"],
                    "build.flownet_pretraining": []},
    "malaga paper": {"profile": "paper", "dataset": "malaga", "train_dataset": "malaga",
                     "build.datasets": ["malaga"], "build.flownet_pretraining": []},
}


def graph(project: Path) -> dict[str, tuple[set[str], set[str]]]:
    """Stage name -> (dependency paths, output paths), relative to `project`, as DVC reads dvc.yaml."""
    from dvc.repo import Repo

    with Repo(str(project)) as repo:
        return {stage.name: ({str(Path(d.fs_path).relative_to(project)) for d in stage.deps},
                                   {str(Path(o.fs_path).relative_to(project)) for o in stage.outs})
                for stage in repo.index.stages}


@pytest.mark.parametrize("switch", SWITCHES)
def test_every_dependency_is_a_project_file_or_a_stage_output(tmp_path, switch):
    data = yaml.safe_load((ROOT / "params.yaml").read_text())
    for dotted, value in SWITCHES[switch].items():
        *parents, key = dotted.split(".")
        node = data
        for part in parents:
            node = node[part]
        node[key] = value
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
    params = Params.load(tmp_path / "params.yaml")  # the switch as documented is valid
    shutil.copy2(ROOT / "dvc.yaml", tmp_path / "dvc.yaml")
    shutil.copytree(ROOT / ".dvc", tmp_path / ".dvc", ignore=shutil.ignore_patterns("tmp", "cache"))
    subprocess.run(["git", "init", "-q"], cwd=tmp_path, check=True)

    stages = graph(tmp_path)
    produced = {out for _, outs in stages.values() for out in outs}
    missing = {(name, dep) for name, (deps, _) in stages.items() for dep in deps  # a folder of outputs counts
               if not (ROOT / dep).exists()
               and not any(dep == o or dep.startswith(o + "/") or o.startswith(dep + "/") for o in produced)}
    expected = {(name, IMPORTED) for name, (deps, _) in stages.items() if IMPORTED in deps} \
        if params.flownet.weights == "import" else set()
    assert missing == expected
    built = {name.split("@")[1] for name in stages if name.startswith("data@")}
    assert built == set(params.build.datasets) >= {params.dataset, params.train_dataset}
    assert any(name.startswith("flownet_pretrain@") for name in stages) == (params.flownet.weights == "pretrain")
    assert {n for n in stages if n.startswith("predict_d1@")} == {
        f"predict_d1@{flow}-{arch}-{seed}" for flow in params.train.flows for arch in params.train.archs
        for seed in params.train.seeds}


def test_the_committed_lock_holds_only_stages_of_the_graph():
    """DVC never drops the lock entry of a stage that left dvc.yaml, and it parses and rewrites the whole
    dvc.lock around every stage it runs (pure-Python round-trip YAML): 33 stale entries cost the pipeline
    about a second a stage. The committed lock is the default graph's, entries of other graphs pruned."""
    locked = set(yaml.safe_load((ROOT / "dvc.lock").read_text())["stages"])
    assert locked <= set(graph(ROOT))


def test_every_stage_can_be_restored_from_the_run_cache():
    """DVC's run cache skips a stage with a `persist` output, and one with an uncached output that is not a
    metric or a plot (dvc/stage: `_can_hash`, `no_cache_outs`): no stage of dvc.yaml has either, so a
    configuration that has run is restored, not recomputed (tests/test_pipeline.py drills it)."""
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    for name, stage in stages.items():
        for out in stage.get("outs", []):
            path, options = next(iter(out.items())) if isinstance(out, dict) else (out, {})
            assert not options.get("persist") and options.get("cache", True), f"{name}: {path} {options}"
        for kind in ("metrics", "plots"):
            for out in stage.get(kind, []):
                path, options = next(iter(out.items())) if isinstance(out, dict) else (out, {})
                assert not options.get("persist"), f"{name}: {path} {options}"
