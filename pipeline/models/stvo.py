"""ST-VO: the single-task baseline, a plain CNN regressor of the pose from flow.

Layer sizes for a (2, 94, 300) input (dense size follows from the input):

    conv1   3x3 s2 valid -> (64, 46, 149)
    pool1   max 4        -> (64, 11, 37)
    conv2   3x3 valid    -> (20, 9, 35)     (the paper's table says 4x4 s4: that cannot give 9x35)
    pool2   max 2        -> (20, 4, 17)
    concat  flatten(pool1) ++ flatten(pool2) = 26,048 + 1,360 = 27,408
    fc1 -> 1000, pose -> 6 (7 for quaternions)

ReLU after conv1, conv2 and fc1; `published=True` builds the published Keras SingleTaskModel
instead: conv1 and conv2 without activation, one ReLU after the concatenation, its initialisation
(`glorot_init`).
"""

from __future__ import annotations

import torch
from torch import nn

from pipeline.models.lsvo import FlattenConcat, PoseHead, conv_out, conv_relu, dense_relu, glorot_init


class STVO(nn.Module):
    """Flow (B, C, H, W) -> (pose (B, output_size), None): no reconstruction."""

    def __init__(self, input_hw: tuple[int, int] = (94, 300), channels: int = 2, output_size: int = 6,
                 published: bool = False):
        super().__init__()
        height, width = input_hw
        h1, w1 = conv_out(conv_out(height, 3, 2), 4, 4), conv_out(conv_out(width, 3, 2), 4, 4)
        h2, w2 = conv_out(h1, 3) // 2, conv_out(w1, 3) // 2
        if min(h2, w2) < 1:
            raise ValueError(f"input {height}x{width} is too small for ST-VO: pool2 would be {h2}x{w2}")
        conv = (lambda c_in, c_out, k, s=1: nn.Sequential(nn.Conv2d(c_in, c_out, k, s))) if published else conv_relu
        self.published = published
        self.conv1 = conv(channels, 64, 3, 2)
        self.pool1 = nn.MaxPool2d(4)
        self.conv2 = conv(64, 20, 3)
        self.pool2 = nn.MaxPool2d(2)
        self.concat = FlattenConcat()
        self.fc1 = dense_relu(64 * h1 * w1 + 20 * h2 * w2, 1000)
        self.pose = PoseHead(1000, output_size)
        glorot_init(self, published)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, None]:
        p1 = self.pool1(self.conv1(x))
        p2 = self.pool2(self.conv2(p1))
        merged = self.concat(p1, p2)
        return self.pose(self.fc1(torch.relu(merged) if self.published else merged)), None
