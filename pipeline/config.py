"""Typed view of `params.yaml`: the profile resolution and the dataset spec, in one place.

Only stages and the CLI call this; library functions take plain values.
A value written as ``{quick: A, paper: B}`` resolves to the active profile's entry.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.errors import InputError

PROFILES = ("quick", "paper")
DATA = Path("data")


def resolve(value: Any, profile: str) -> Any:
    """Replace every {quick: ..., paper: ...} mapping by its `profile` entry, recursively."""
    if isinstance(value, dict):
        if value and set(value) <= set(PROFILES):
            if profile not in value:
                raise InputError(f"params.yaml: no {profile!r} value in {value}")
            return resolve(value[profile], profile)
        return {k: resolve(v, profile) for k, v in value.items()}
    if isinstance(value, list):
        return [resolve(v, profile) for v in value]
    return value


@dataclass(frozen=True)
class DatasetSpec:
    """One entry of params.yaml's `datasets`."""

    name: str
    source: str
    sequences: list[str]
    train: list[str]
    test: list[str]
    width: int
    height: int
    color: bool
    camera: str
    layout: str = "kitti"
    poses: str | None = None

    @property
    def raw(self) -> Path:
        return DATA / "raw" / self.name

    @property
    def frames(self) -> Path:
        return DATA / "frames" / self.name

    def frame_store(self, sequence: str) -> Path:
        return self.frames / f"{sequence}.h5"

    @property
    def variants(self) -> Path:
        return DATA / "variants" / self.name


@dataclass(frozen=True)
class Params:
    raw: dict

    @classmethod
    def load(cls, path: str | Path = "params.yaml") -> "Params":
        import yaml

        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: params file not found (run from the project root)")
        data = yaml.safe_load(path.read_text()) or {}
        profile = data.get("profile", "quick")
        if profile not in PROFILES:
            raise InputError(f"{path}: unknown profile {profile!r} (choose from {', '.join(PROFILES)})")
        return cls(resolve(data, profile))

    @property
    def profile(self) -> str:
        return self.raw.get("profile", "quick")

    def section(self, name: str) -> dict:
        return dict(self.raw.get(name) or {})

    def dataset(self, name: str | None = None) -> DatasetSpec:
        """The spec of dataset `name` (default: the active `dataset`)."""
        name = name or self.raw["dataset"]
        datasets = self.raw.get("datasets", {})
        if name not in datasets:
            raise InputError(f"params.yaml: unknown dataset {name!r} (choose from {', '.join(datasets)})")
        spec = datasets[name]
        width, height = spec["size"]
        return DatasetSpec(
            name=name, source=str(spec["source"]), sequences=[str(s) for s in spec["sequences"]],
            train=[str(s) for s in spec.get("train", [])], test=[str(s) for s in spec.get("test", [])],
            width=int(width), height=int(height), color=bool(spec.get("color", True)),
            camera=str(spec.get("camera", "auto")), layout=str(spec.get("layout", "kitti")),
            poses=spec.get("poses"),
        )

    @property
    def train_dataset(self) -> DatasetSpec:
        return self.dataset(self.raw.get("train_dataset") or self.raw["dataset"])
