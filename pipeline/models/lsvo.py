"""LS-VO: a flow auto-encoder whose latent space feeds the pose estimator (Costante & Ciarfuglia).

Layer sizes for a (2, 94, 300) KITTI input (any size works; dense sizes follow from it):

    conv1   7x7 s2 p3  -> (64, 47, 150)
    conv2   5x5 s1 p2  -> (64, 47, 150)
    conv3   3x3 s4 p1  -> (64, 12, 38)      shared encoder
    conv4   3x3 s1 p1  -> (64, 12, 38)      latent variables
    pool4   max 2      -> (64, 6, 19)
    concat  flatten(conv3) ++ flatten(pool4) = 29,184 + 7,296 = 36,480
    fc1 -> 1000, fc2 -> 1000, pose -> 6 (7 for quaternions)
    upconv1 3x3 s4 p1 -> (6, 47, 150)       decoder, on conv4
    upconv2 1x1 s2    -> (C, 94, 300)       reconstruction of the input

The reconstruction is exactly the input's size (the published code gave 90x304 for 94x300):
the transposed convolutions are asked for the encoder's own grid sizes (`output_size`), so the
"crop" of the published decoder is upconv1's padding of 1 (one row/column off each border, which
also centres each upsampled 3x3 footprint on the conv3 sample it came from) and PyTorch picks the
output padding (< stride) that lands on conv1's grid and then on the input's. This holds for every
input size. ReLU after every layer except the pose and reconstruction outputs. Weights start
Glorot-uniform with zero biases (`glorot_init`); `published=True` builds the published Keras
model's initialisation instead (Glorot-normal on the convolutions and hidden dense layers,
Keras' Glorot-uniform default on the pose output and the transposed convolutions) and a pose head
without the target standardisation (`PoseHead`).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from pipeline.models.fastconv import FastConv2d


def conv_out(size: int, kernel: int, stride: int = 1, padding: int = 0) -> int:
    """Output length of a convolution or pooling along one axis (floor mode)."""
    return (size + 2 * padding - kernel) // stride + 1


class _FlattenKeepingLayout(torch.autograd.Function):
    """(B, C, H, W) -> (B, C H W) in channel-first order, whose gradient comes back in the input's
    memory format. Autograd's own flatten of a channels-last tensor returns a channel-first gradient,
    and max pooling's CPU backward with a channels-last input and a channel-first gradient runs about
    7x slower (67 against 10 ms for ST-VO's pool1 at 2x94x300, batch 32): a fifth of an ST-VO step."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        ctx.shape = x.shape
        ctx.layout = (torch.channels_last if x.dim() == 4 and not x.is_contiguous()
                      and x.is_contiguous(memory_format=torch.channels_last) else torch.contiguous_format)
        return x.flatten(1)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        return grad.reshape(ctx.shape).contiguous(memory_format=ctx.layout)


class FlattenConcat(nn.Module):
    """(B, ...) tensors -> (B, sum of their sizes), each flattened channel-first: the fused features of
    the estimators."""

    def forward(self, *tensors: torch.Tensor) -> torch.Tensor:
        return torch.cat([_FlattenKeepingLayout.apply(t) for t in tensors], dim=1)


def conv_relu(c_in: int, c_out: int, kernel: int, stride: int = 1, padding: int = 0,
              conv: type[nn.Conv2d] = nn.Conv2d) -> nn.Sequential:
    return nn.Sequential(conv(c_in, c_out, kernel, stride, padding), nn.ReLU(inplace=True))


class Dense(nn.Linear):
    """nn.Linear that computes in float32 under autocast on the devices in `float32_devices` (CPU).

    Casting fc1's 27-36 M weights to bfloat16 at every step, and their gradient back, costs a CPU
    more than the bfloat16 product saves: a float32 fc1 makes a training step of 32 pairs 8-17 %
    faster on 2 cores (ST-VO 257 -> 236 ms, LS-VO 642 -> 574 ms). On CUDA autocast applies.
    """

    float32_devices: tuple[str, ...] = ("cpu",)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        device = x.device.type
        if device in self.float32_devices and torch.is_autocast_enabled(device):
            with torch.autocast(device, enabled=False):
                return super().forward(x.float())
        return super().forward(x)


def dense_relu(n_in: int, n_out: int) -> nn.Sequential:
    return nn.Sequential(Dense(n_in, n_out), nn.ReLU(inplace=True))


class PoseHead(Dense):
    """The last dense layer, regressing the pose target around the training set's statistics.

    pose = mean + scale * (W x + b): `mean` and `scale` (buffers, saved with the weights) are set
    by training to the per-component mean and standard deviation of the training targets, so an
    untrained network starts at the constant-velocity answer and every component (metres and
    radians alike) is learned at a comparable rate. The loss is still on the pose itself. Always
    computed in float32, under autocast too: its output is the regression.
    """

    float32_devices = ("cpu", "cuda")

    def __init__(self, n_in: int, n_out: int):
        super().__init__(n_in, n_out)
        self.register_buffer("mean", torch.zeros(n_out))
        self.register_buffer("scale", torch.ones(n_out))

    def set_target_statistics(self, mean: torch.Tensor, scale: torch.Tensor) -> None:
        self.mean.copy_(mean)
        self.scale.copy_(scale)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mean + self.scale * super().forward(x)


def glorot_init(model: nn.Module, published: bool = False) -> None:
    """Zero biases and Glorot weights for every conv and dense layer: uniform everywhere (Keras' default),
    or, `published`, the published models' `kernel_initializer='glorot_normal'` on the convolutions and
    hidden dense layers, Keras' uniform default on the pose output and the transposed convolutions."""
    for module in model.modules():
        if isinstance(module, (nn.Conv2d, nn.ConvTranspose2d, nn.Linear)):
            normal = published and not isinstance(module, (PoseHead, nn.ConvTranspose2d))
            (nn.init.xavier_normal_ if normal else nn.init.xavier_uniform_)(module.weight)
            nn.init.zeros_(module.bias)


class LSVO(nn.Module):
    """Flow (B, C, H, W) -> (pose (B, output_size), reconstruction (B, C, H, W))."""

    def __init__(self, input_hw: tuple[int, int] = (94, 300), channels: int = 2, output_size: int = 6,
                 published: bool = False):
        super().__init__()
        height, width = input_hw
        h3 = conv_out(conv_out(height, 7, 2, 3), 3, 4, 1)
        w3 = conv_out(conv_out(width, 7, 2, 3), 3, 4, 1)
        if min(h3, w3) < 2:
            raise ValueError(f"input {height}x{width} is too small for LS-VO: conv3 would be {h3}x{w3}, pool4 empty")
        self.conv1 = conv_relu(channels, 64, 7, 2, 3)
        self.conv2 = conv_relu(64, 64, 5, 1, 2, FastConv2d)
        self.conv3 = conv_relu(64, 64, 3, 4, 1)
        self.conv4 = conv_relu(64, 64, 3, 1, 1)
        self.pool4 = nn.MaxPool2d(2)
        self.concat = FlattenConcat()
        self.fc1 = dense_relu(64 * h3 * w3 + 64 * (h3 // 2) * (w3 // 2), 1000)
        self.fc2 = dense_relu(1000, 1000)
        self.pose = PoseHead(1000, output_size)
        self.upconv1 = nn.ConvTranspose2d(64, 6, 3, stride=4, padding=1)
        self.upconv2 = PointwiseTransposedConv(6, channels, stride=2)
        glorot_init(self, published)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c1 = self.conv1(x)
        c3 = self.conv3(self.conv2(c1))
        latent = self.conv4(c3)
        pose = self.pose(self.fc2(self.fc1(self.concat(c3, self.pool4(latent)))))
        up = torch.relu(self.upconv1(latent, output_size=c1.shape[-2:]))
        return pose, self.upconv2(up, output_size=x.shape[-2:])



class PointwiseTransposedConv(nn.ConvTranspose2d):
    """A 1x1 strided transposed convolution computed as a scatter: the bias everywhere plus W x at
    every stride-th pixel. The same values as nn.ConvTranspose2d; computed this way because torch
    2.13's CPU backward of that layer corrupts the heap on channels-last tensors, the layout
    training runs in."""

    def __init__(self, c_in: int, c_out: int, stride: int):
        super().__init__(c_in, c_out, 1, stride=stride)

    def forward(self, x: torch.Tensor, output_size: Sequence[int] | None = None) -> torch.Tensor:
        """(B, C, h, w) -> (B, C', *output_size); default output (h - 1) * stride + 1 like the parent."""
        sy, sx = self.stride
        h, w = x.shape[2:]
        size = tuple(output_size[-2:]) if output_size is not None else (sy * (h - 1) + 1, sx * (w - 1) + 1)
        if not (sy * (h - 1) < size[0] <= sy * h and sx * (w - 1) < size[1] <= sx * w):
            raise ValueError(f"output size {size} does not fit a stride {self.stride} upsampling of {(h, w)}")
        out = self.bias.view(1, -1, 1, 1).expand(x.shape[0], -1, *size).clone()
        out[:, :, ::sy, ::sx] += torch.einsum("bchw,cd->bdhw", x, self.weight[:, :, 0, 0])
        return out
