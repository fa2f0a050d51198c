"""The params.yaml settings of each flow method (`flow.<method>`), typed: the `settings` of its record.

Plain dataclasses with no code behind them, so that reading the registry stays cheap; `pipeline.config`
checks `flow.<method>` against its record's type, and the flow store records them with each group.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class BroxSettings:
    preset: Literal["pipeline", "opencv"]
    batch_size: int


@dataclass(frozen=True)
class DisSettings:
    preset: Literal["ultrafast", "fast", "medium"]


@dataclass(frozen=True)
class FlowNetSettings:
    checkpoint: str
    batch_size: int
    input_hw: tuple[int, int]         # network input (H, W)
