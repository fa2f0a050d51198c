"""Dense optical flow: one entry point, `compute_flow`, over the methods registered in `METHODS`.

- ``bf``: Brox et al. 2004 as OpenCV's CUDA BroxOpticalFlow computes it (`brox.py`), torch on CUDA,
  a numba kernel on CPU;
- ``dis``, ``farneback``: OpenCV's CPU methods (`classic.py`);
- ``flownet``: FlowNetS/C from a checkpoint (`flownet/`).

Each method is one `FlowMethod` record (name, report label, whether it needs a checkpoint, whether
its store chunks run one at a time, the type of its params.yaml settings (`settings.py`), and its
home: the module whose ``make_flow(method, device, params)`` makes it); config, the flow store, the experiment table and the CLI read the records, and
a new method is its module plus one `register` call. This package holds only the records:
`compute_flow` (`dispatch.py`) is imported on first use, and imports a method's home when the method
runs, so reading `METHODS` is cheap and a stage that only reads it does not depend on any method's code.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import import_module

from pipeline.flow.settings import BroxSettings, DisSettings, FlowNetSettings

_HOMES = {"compute_flow": "dispatch", "DEFAULT_BATCH_SIZE": "dispatch", "Pairs": "dispatch"}


@dataclass(frozen=True)
class FlowMethod:
    """One flow method of the registry."""

    name: str                 # 'bf': params.yaml's flow.methods / train.flows, store and run names
    label: str                # 'BF': the report's columns, 'LS-VO (BF)'
    home: str                 # its module in this package: 'brox' -> pipeline.flow.brox.make_flow
    checkpoint: bool = False  # computes from weights (a `checkpoint` param): its stores depend on that file
    serial: bool = False      # its store chunks run one at a time on a local scheduler (see compute_store)
    settings: type | None = None  # the dataclass of params.yaml's flow.<name> (None: the method has no settings)


METHODS: dict[str, FlowMethod] = {}


def register(method: FlowMethod) -> FlowMethod:
    """Add `method` to `METHODS` (a name registered twice is a programming error)."""
    if method.name in METHODS:
        raise ValueError(f"flow method {method.name!r} is registered already")
    METHODS[method.name] = method
    return method


register(FlowMethod("bf", "BF", "brox", settings=BroxSettings))
register(FlowMethod("dis", "DIS", "classic", settings=DisSettings))
register(FlowMethod("farneback", "Farneback", "classic"))
# batched inference is parallel already, and two threads at once rounded a few int16 values differently
register(FlowMethod("flownet", "Flow", "flownet", checkpoint=True, serial=True, settings=FlowNetSettings))


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(import_module(f"pipeline.flow.{_HOMES[name]}"), name)
