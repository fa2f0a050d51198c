"""Building a registered network (`pipeline.models.ARCHS`) and encoding its input.

`build_model(arch, input_hw, channels, output_size)` makes an LS-VO (`lsvo`) or ST-VO (`stvo`);
both map a flow batch (B, C, H, W) to ``(pose (B, output_size), reconstruction or None)``.
`prepare_input` turns stored flow (pixels) into what the networks see, in one place for training
and prediction.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Literal

import numpy as np

from pipeline.models import ARCHS, Arch

if TYPE_CHECKING:
    from torch import nn

Encoding = Literal["raw", "color"]
Network = Literal["ours", "published"]
NETWORKS = ("ours", "published")
CHANNELS: dict[str, int] = {"raw": 2, "color": 3}


def build_model(
    arch: Arch, input_hw: tuple[int, int] = (94, 300), channels: int = 2, output_size: int = 6,
    network: Network = "ours",
) -> nn.Module:
    """A freshly initialised network for (channels, *input_hw) inputs; output_size 7 for quaternions;
    network "published": the published Keras model's activations and initialisation (see each model)."""
    if arch not in ARCHS:
        raise ValueError(f"unknown architecture {arch!r}; expected one of {sorted(ARCHS)}")
    if network not in NETWORKS:
        raise ValueError(f"unknown network flavour {network!r}; expected one of {', '.join(NETWORKS)}")
    record = ARCHS[arch]
    cls = getattr(import_module(f"pipeline.models.{record.home}"), record.network)
    return cls(tuple(input_hw), channels, output_size, published=network == "published")


def input_channels(encoding: Encoding) -> int:
    """Channels the networks see for an input encoding: 2 for raw (u, v), 3 for the colour wheel."""
    if encoding not in CHANNELS:
        raise ValueError(f"unknown input encoding {encoding!r}; expected one of {sorted(CHANNELS)}")
    return CHANNELS[encoding]


def prepare_input(
    flow: np.ndarray,
    encoding: Encoding,
    flow_scale: float,
    color_max_norm: float,
) -> np.ndarray:
    """Flow (B, 2, H, W) pixels -> network input (B, C, H, W) float32.

    raw: u, v times flow_scale (params.yaml `train.flow_scale`; the published code: 1/255); color:
    the colour-wheel RGB in [0, 1] (`pipeline.flowcolor`), saturated at color_max_norm pixels
    (`train.color_max_norm`: one value for the whole dataset so that colour keeps the magnitude),
    flow_scale unused.
    """
    input_channels(encoding)
    if encoding == "color":
        from pipeline.flowcolor import flow_to_color_batch

        return flow_to_color_batch(flow, color_max_norm)
    return np.ascontiguousarray(flow, dtype=np.float32) * np.float32(flow_scale)
