"""params.yaml's typed view: profile resolution and dataset specs; and the atomic writer."""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.config import Params, resolve
from pipeline.errors import InputError
from pipeline.io import atomic_path

ROOT = Path(__file__).resolve().parents[1]


def test_resolve_profile_values():
    value = {"epochs": {"quick": 2, "paper": 100}, "lr": 0.001, "sizes": [{"quick": 1, "paper": 2}]}
    assert resolve(value, "quick") == {"epochs": 2, "lr": 0.001, "sizes": [1]}
    assert resolve(value, "paper") == {"epochs": 100, "lr": 0.001, "sizes": [2]}


def test_project_params_load_for_every_profile_and_dataset(tmp_path):
    text = (ROOT / "params.yaml").read_text()
    for profile in ("quick", "paper"):
        path = tmp_path / f"{profile}.yaml"
        path.write_text(text.replace("profile: quick ", f"profile: {profile} "))
        params = Params.load(path)
        assert params.profile == profile
        for name in params.raw["datasets"]:
            spec = params.dataset(name)
            assert set(spec.train) | set(spec.test) <= set(spec.sequences)
        assert isinstance(params.section("train")["lsvo"]["epochs"], int)
    kitti = Params.load(ROOT / "params.yaml").dataset("kitti")
    assert kitti.train == [f"{i:02d}" for i in range(8)] and kitti.test == ["08", "09", "10"]
    malaga = Params.load(ROOT / "params.yaml").dataset("malaga")
    assert malaga.test == ["02", "03", "09"] and (malaga.width, malaga.height) == (224, 170)


def test_bad_params(tmp_path):
    with pytest.raises(InputError, match="params file not found"):
        Params.load(tmp_path / "none.yaml")
    path = tmp_path / "p.yaml"
    path.write_text("profile: fast\n")
    with pytest.raises(InputError, match="unknown profile 'fast'"):
        Params.load(path)
    path.write_text("dataset: nope\ndatasets: {a: {}}\n")
    with pytest.raises(InputError, match="unknown dataset 'nope'"):
        Params.load(path).dataset()


def test_atomic_path_keeps_nothing_on_error(tmp_path):
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash")
    assert target.read_text() == "old" and list(tmp_path.iterdir()) == [target]
    with atomic_path(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new"
    folder = tmp_path / "dir"
    with atomic_path(folder) as tmp:
        (tmp / "a").parent.mkdir(parents=True)
        (tmp / "a").write_text("1")
    assert (folder / "a").read_text() == "1"
