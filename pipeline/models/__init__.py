"""Networks that regress frame-to-frame motion from dense optical flow: their registry.

`ARCHS` holds one record per network (name, report label, whether it reconstructs the flow, and its
home: the module and class that build it); config, the experiment table and the CLI read it, and a
new network is one module plus one record. This package holds only the records: `build_model`,
`prepare_input` and the input encodings (`build.py`) are imported on first use, and `build_model`
imports a network's home when it builds one, so reading `ARCHS` is cheap and a stage that only
reads it does not depend on any network's code.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import import_module
from typing import Literal

_HOMES = {"build_model": "build", "input_channels": "build", "prepare_input": "build", "Encoding": "build",
          "Network": "build", "NETWORKS": "build", "CHANNELS": "build"}


@dataclass(frozen=True)
class Architecture:
    """One network of the registry."""

    name: str                 # 'lsvo': run names, params.yaml's train.archs and train.<name>
    label: str                # 'LS-VO': the report's columns
    home: str                 # its module in this package: 'lsvo' -> pipeline.models.lsvo
    network: str              # the nn.Module class there, built as cls(input_hw, channels, output_size, published=)
    reconstructs: bool        # an auto-encoder: its loss has a flow term (train.<name>.flow_weight)


ARCHS: dict[str, Architecture] = {a.name: a for a in (
    Architecture("stvo", "ST-VO", "stvo", "STVO", reconstructs=False),
    Architecture("lsvo", "LS-VO", "lsvo", "LSVO", reconstructs=True),
)}
Arch = Literal["stvo", "lsvo"]  # the names of ARCHS, for type checkers and the params parser (a test keeps them equal)


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"pipeline.models.{_HOMES[name]}"), name)
