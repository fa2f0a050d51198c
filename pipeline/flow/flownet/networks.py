"""FlowNetS and FlowNetC built as the public PyTorch ports build them.

Module names, shapes and block structure follow ClementPinard/FlowNetPytorch and
NVIDIA/flownet2-pytorch (``conv1`` .. ``conv6_1``, ``conv_redir``, ``deconv5..2``,
``predict_flow6..2``, ``upsampled_flow6_to_5 .. 3_to_2``; ``conv`` blocks are
``Sequential(Conv2d, [BatchNorm2d], LeakyReLU(0.1))``), so their checkpoints load with
``strict=True``. The two ports differ only in which layers carry biases and whether batch norm is
used; `Layout` names those differences. `Layout.width` scales every internal channel count (a
narrow network trains in minutes on a CPU); the public ports are width 1.

Both networks take a normalised pair (B, 6, H, W), H and W multiples of 64, and return the
multi-scale predictions ``(flow2, flow3, flow4, flow5, flow6)`` at 1/4 .. 1/64 of the input size, in
input pixels divided by ``div_flow``.
"""

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from .correlation import correlate, correlation_offsets

NEGATIVE_SLOPE = 0.1
DIV_FLOW = 20.0
SIZE_MULTIPLE = 64
CORRELATION_CHANNELS = len(correlation_offsets())  # 441 displacements, whatever the width


@dataclass(frozen=True)
class Layout:
    """Which FlowNet a state dict holds: variant, batch norm, the optional biases and the width.

    width multiplies every internal channel count (`channels`); the inputs (6 channels, or 3 per
    frame for C), the flow outputs (2) and the correlation (441 displacements) keep theirs.
    """

    variant: str  # "S" or "C"
    batch_norm: bool = False
    deconv_bias: bool = False
    predict_bias: bool = False
    upsample_bias: bool = False
    width: float = 1.0

    def channels(self, planes: int) -> int:
        """A layer's channel count at this width: ``planes`` of the public ports, scaled, at least 8."""
        return max(8, round(planes * self.width))

    def as_dict(self) -> dict:
        return asdict(self)


def conv(batch_norm: bool, in_planes: int, out_planes: int, kernel_size: int = 3, stride: int = 1) -> nn.Sequential:
    """Conv2d (bias only without batch norm), optional BatchNorm2d, LeakyReLU(0.1)."""
    layers: list[nn.Module] = [
        nn.Conv2d(in_planes, out_planes, kernel_size, stride, (kernel_size - 1) // 2, bias=not batch_norm)
    ]
    if batch_norm:
        layers.append(nn.BatchNorm2d(out_planes))
    layers.append(nn.LeakyReLU(NEGATIVE_SLOPE, inplace=True))
    return nn.Sequential(*layers)


def deconv(in_planes: int, out_planes: int, bias: bool) -> nn.Sequential:
    """2x up-convolution followed by LeakyReLU(0.1)."""
    return nn.Sequential(
        nn.ConvTranspose2d(in_planes, out_planes, 4, 2, 1, bias=bias),
        nn.LeakyReLU(NEGATIVE_SLOPE, inplace=True),
    )


def predict_flow(in_planes: int, bias: bool) -> nn.Conv2d:
    """3x3 convolution to the two flow channels."""
    return nn.Conv2d(in_planes, 2, 3, 1, 1, bias=bias)


def upsample_flow(bias: bool) -> nn.ConvTranspose2d:
    """Learned 2x upsampling of a coarser flow estimate."""
    return nn.ConvTranspose2d(2, 2, 4, 2, 1, bias=bias)


class FlowNetBase(nn.Module):
    """The layers both variants share: conv3_1 .. conv6_1 and the refinement decoder."""

    def __init__(self, layout: Layout, conv3_1_in: int):
        """conv3_1_in: channels into conv3_1 (the variant's encoder head); conv2 has 128 at width 1."""
        super().__init__()
        self.layout = layout
        bn = layout.batch_norm
        c2, c3, c4, c5, c6 = (layout.channels(c) for c in (128, 256, 512, 512, 1024))
        d5, d4, d3, d2 = (layout.channels(c) for c in (512, 256, 128, 64))
        self.conv3_1 = conv(bn, conv3_1_in, c3)
        self.conv4 = conv(bn, c3, c4, stride=2)
        self.conv4_1 = conv(bn, c4, c4)
        self.conv5 = conv(bn, c4, c5, stride=2)
        self.conv5_1 = conv(bn, c5, c5)
        self.conv6 = conv(bn, c5, c6, stride=2)
        self.conv6_1 = conv(bn, c6, c6)

        # Each decoder level sees the encoder features, the up-convolved coarser level and its flow.
        concat5, concat4, concat3, concat2 = c5 + d5 + 2, c4 + d4 + 2, c3 + d3 + 2, c2 + d2 + 2
        self.deconv5 = deconv(c6, d5, layout.deconv_bias)
        self.deconv4 = deconv(concat5, d4, layout.deconv_bias)
        self.deconv3 = deconv(concat4, d3, layout.deconv_bias)
        self.deconv2 = deconv(concat3, d2, layout.deconv_bias)

        self.predict_flow6 = predict_flow(c6, layout.predict_bias)
        self.predict_flow5 = predict_flow(concat5, layout.predict_bias)
        self.predict_flow4 = predict_flow(concat4, layout.predict_bias)
        self.predict_flow3 = predict_flow(concat3, layout.predict_bias)
        self.predict_flow2 = predict_flow(concat2, layout.predict_bias)

        self.upsampled_flow6_to_5 = upsample_flow(layout.upsample_bias)
        self.upsampled_flow5_to_4 = upsample_flow(layout.upsample_bias)
        self.upsampled_flow4_to_3 = upsample_flow(layout.upsample_bias)
        self.upsampled_flow3_to_2 = upsample_flow(layout.upsample_bias)

    def init_weights(self) -> None:
        """FlowNetPytorch's initialisation: Kaiming normal (a = 0.1), zero biases, unit batch norm."""
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
                nn.init.kaiming_normal_(m.weight, 0.1)
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                m.reset_running_stats()
                m.reset_parameters()

    def decode(self, out_conv2: torch.Tensor, in_conv3_1: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Encoder tail and decoder: (flow2, flow3, flow4, flow5, flow6)."""
        out_conv3 = self.conv3_1(in_conv3_1)
        out_conv4 = self.conv4_1(self.conv4(out_conv3))
        out_conv5 = self.conv5_1(self.conv5(out_conv4))
        out_conv6 = self.conv6_1(self.conv6(out_conv5))

        flow6 = self.predict_flow6(out_conv6)
        concat5 = torch.cat((out_conv5, self.deconv5(out_conv6), self.upsampled_flow6_to_5(flow6)), 1)
        flow5 = self.predict_flow5(concat5)
        concat4 = torch.cat((out_conv4, self.deconv4(concat5), self.upsampled_flow5_to_4(flow5)), 1)
        flow4 = self.predict_flow4(concat4)
        concat3 = torch.cat((out_conv3, self.deconv3(concat4), self.upsampled_flow4_to_3(flow4)), 1)
        flow3 = self.predict_flow3(concat3)
        concat2 = torch.cat((out_conv2, self.deconv2(concat3), self.upsampled_flow3_to_2(flow3)), 1)
        flow2 = self.predict_flow2(concat2)
        return flow2, flow3, flow4, flow5, flow6


class FlowNetS(FlowNetBase):
    """FlowNetSimple: both frames stacked as six input channels."""

    def __init__(self, layout: Layout):
        super().__init__(layout, conv3_1_in=layout.channels(256))
        bn, ch = layout.batch_norm, layout.channels
        self.conv1 = conv(bn, 6, ch(64), kernel_size=7, stride=2)
        self.conv2 = conv(bn, ch(64), ch(128), kernel_size=5, stride=2)
        self.conv3 = conv(bn, ch(128), ch(256), kernel_size=5, stride=2)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """x: (B, 6, H, W) -> (flow2, ..., flow6)."""
        out_conv2 = self.conv2(self.conv1(x))
        return self.decode(out_conv2, self.conv3(out_conv2))


class FlowNetC(FlowNetBase):
    """FlowNetCorr: a shared three-layer tower per frame, joined by a correlation layer."""

    def __init__(self, layout: Layout):
        super().__init__(layout, conv3_1_in=layout.channels(32) + CORRELATION_CHANNELS)
        bn, ch = layout.batch_norm, layout.channels
        self.conv1 = conv(bn, 3, ch(64), kernel_size=7, stride=2)
        self.conv2 = conv(bn, ch(64), ch(128), kernel_size=5, stride=2)
        self.conv3 = conv(bn, ch(128), ch(256), kernel_size=5, stride=2)
        self.conv_redir = conv(bn, ch(256), ch(32), kernel_size=1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """x: (B, 6, H, W) -> (flow2, ..., flow6)."""
        # One pass of the shared tower over both frames (batch-concatenated).
        batch = x.shape[0]
        out_conv2 = self.conv2(self.conv1(torch.cat((x[:, :3], x[:, 3:]), 0)))
        out_conv3 = self.conv3(out_conv2)
        out_corr = F.leaky_relu(correlate(out_conv3[:batch], out_conv3[batch:]), NEGATIVE_SLOPE)
        in_conv3_1 = torch.cat((self.conv_redir(out_conv3[:batch]), out_corr), 1)
        return self.decode(out_conv2[:batch], in_conv3_1)


def build_flownet(layout: Layout, init: bool = True) -> FlowNetBase:
    """A FlowNetS or FlowNetC for a layout, initialised as FlowNetPytorch does.

    The modules are built on the meta device, so PyTorch's default initialisation is skipped;
    ``init=False`` leaves them there, to be filled by ``load_state_dict(..., assign=True)``
    (loading a checkpoint then costs no random initialisation of 38M parameters).
    """
    networks = {"S": FlowNetS, "C": FlowNetC}
    if layout.variant not in networks:
        raise ValueError(f"FlowNet variant must be 'S' or 'C', got {layout.variant!r}")
    with torch.device("meta"):
        model = networks[layout.variant](layout)
    if init:
        model.to_empty(device="cpu")
        model.init_weights()
    return model


def normalise_pair(first: torch.Tensor, second: torch.Tensor, normalisation: dict) -> torch.Tensor:
    """Network input from two RGB frames.

    first, second: (B, 3, H, W) float, RGB, 0..255. ``normalisation``: ``order`` "rgb"/"bgr" (the
    channel order the weights expect), ``scale`` (divisor), ``mean``: three values subtracted after
    scaling, in the fed order, or "pair" for flownet2's per-sample, per-channel mean over both frames.
    Returns (B, 6, H, W): first's three channels then second's.
    """
    pair = torch.stack((first, second), dim=2)  # (B, 3, 2, H, W)
    if normalisation["order"] == "bgr":
        pair = pair.flip(1)
    if normalisation["mean"] == "pair":
        mean = pair.mean(dim=(2, 3, 4), keepdim=True)
    else:
        mean = torch.tensor(normalisation["mean"], dtype=pair.dtype, device=pair.device).view(1, 3, 1, 1, 1)
        mean = mean * normalisation["scale"]
    x = (pair - mean) / normalisation["scale"]
    return torch.cat((x[:, :, 0], x[:, :, 1]), dim=1)
