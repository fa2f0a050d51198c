"""Networks: every layer's shape for KITTI and Malaga inputs, parameter counts, exact-size
reconstruction, output sizes, input encoding, and the summary dict and table."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.models import build_model, input_channels, prepare_input
from pipeline.models.summary import render_summary, summarize, training_flops


def shapes(arch: str, input_hw=(94, 300), channels: int = 2) -> dict[str, list[int]]:
    return {layer["name"]: layer["output_shape"] for layer in summarize(arch, input_hw, channels)["layers"]}


def test_the_registry_builds_each_network_and_names_it_once():
    """`Arch` (the params parser's and type checkers' names) equals the registry's; each record builds its
    class; only LS-VO reconstructs its input; reading the registry imports no network code."""
    import subprocess
    import sys
    import typing

    from pipeline.models import ARCHS, Arch

    assert typing.get_args(Arch) == tuple(ARCHS)
    for name, record in ARCHS.items():
        pose, recon = build_model(name, (47, 150))(torch.zeros(1, 2, 47, 150))
        assert type(build_model(name, (47, 150))).__name__ == record.network and pose.shape == (1, 6)
        assert (recon is not None) == record.reconstructs
    loaded = subprocess.run([sys.executable, "-c", "import sys, pipeline.models, pipeline.flow, pipeline.config; "
                             "print(sorted(m for m in sys.modules if m.startswith(('torch', 'pipeline.models.', "
                             "'pipeline.flow.'))))"], capture_output=True, text=True, check=True).stdout
    assert loaded.strip() == "['pipeline.flow.settings']"  # the records' settings types: dataclasses, no method code


def test_lsvo_shapes_kitti():
    assert shapes("lsvo") == {
        "conv1": [64, 47, 150], "conv2": [64, 47, 150], "conv3": [64, 12, 38], "conv4": [64, 12, 38],
        "pool4": [64, 6, 19], "concat": [36480], "fc1": [1000], "fc2": [1000], "pose": [6],
        "upconv1": [6, 47, 150], "upconv2": [2, 94, 300],
    }


def test_stvo_shapes_kitti():
    assert shapes("stvo") == {
        "conv1": [64, 46, 149], "pool1": [64, 11, 37], "conv2": [20, 9, 35], "pool2": [20, 4, 17],
        "concat": [27408], "fc1": [1000], "pose": [6],
    }


def test_malaga_colour_shapes_follow_the_input():
    ls = shapes("lsvo", (170, 224), 3)
    assert ls["conv3"] == [64, 22, 28] and ls["pool4"] == [64, 11, 14]
    assert ls["concat"] == [64 * 22 * 28 + 64 * 11 * 14] and ls["upconv2"] == [3, 170, 224]
    st = shapes("stvo", (170, 224), 3)
    # conv1 84x111 -> pool 21x27 -> conv2 19x25 -> pool 9x12
    assert st["pool1"] == [64, 21, 27] and st["pool2"] == [20, 9, 12] and st["concat"] == [64 * 21 * 27 + 20 * 9 * 12]


def test_parameter_counts():
    lsvo = summarize("lsvo")
    per_layer = {layer["name"]: layer["params"] for layer in lsvo["layers"]}
    assert per_layer == {
        "conv1": 2 * 64 * 49 + 64, "conv2": 64 * 64 * 25 + 64, "conv3": 64 * 64 * 9 + 64, "conv4": 64 * 64 * 9 + 64,
        "pool4": 0, "concat": 0, "fc1": 36480 * 1000 + 1000, "fc2": 1000 * 1000 + 1000, "pose": 6006,
        "upconv1": 64 * 6 * 9 + 6, "upconv2": 6 * 2 + 2,
    }
    assert lsvo["params"] == 37_674_138 == sum(per_layer.values())
    assert sum(p.numel() for p in build_model("lsvo").parameters()) == 37_674_138
    stvo = summarize("stvo")
    assert stvo["params"] == 1216 + 11540 + 27408 * 1000 + 1000 + 6006 == 27_427_762
    assert summarize("lsvo", channels=3)["params"] == 37_674_138 + 64 * 49 + 6 + 1  # conv1 and upconv2 grow


def test_flops_are_counted_from_the_layer_shapes():
    lsvo = summarize("lsvo")
    per_layer = {layer["name"]: layer["flops"] for layer in lsvo["layers"]}
    assert per_layer == {
        "conv1": 2 * 2 * 49 * 64 * 47 * 150, "conv2": 2 * 64 * 25 * 64 * 47 * 150, "conv3": 2 * 64 * 9 * 64 * 12 * 38,
        "conv4": 2 * 64 * 9 * 64 * 12 * 38, "pool4": 0, "concat": 0, "fc1": 2 * 36480 * 1000, "fc2": 2 * 1000 * 1000,
        "pose": 2 * 1000 * 6, "upconv1": 2 * 64 * 12 * 38 * 9 * 6, "upconv2": 2 * 6 * 47 * 150 * 2,
    }
    assert lsvo["flops"] == sum(per_layer.values()) == 1_677_808_208
    # forward, weight and input gradients; the first layer's input (the flow) needs no gradient
    assert training_flops(lsvo) == 3 * lsvo["flops"] - per_layer["conv1"] == 4_944_989_424
    stvo = summarize("stvo", (47, 150))
    assert training_flops(stvo) == 3 * stvo["flops"] - 2 * 2 * 9 * 64 * 23 * 74


@pytest.mark.parametrize("hw", [(94, 300), (93, 301), (95, 299), (96, 298), (97, 297), (170, 224), (40, 56)])
def test_reconstruction_is_exactly_the_input_size(hw):
    with torch.device("meta"):  # shapes only; real forward passes run in the tests below
        pose, recon = build_model("lsvo", hw, 2)(torch.empty(2, 2, *hw))
    assert pose.shape == (2, 6) and recon.shape == (2, 2, *hw)


def test_quaternion_output_and_real_forward_matches_summary():
    for arch in ("lsvo", "stvo"):
        model = build_model(arch, (94, 300), 2, output_size=7)
        with torch.no_grad():
            pose, recon = model(torch.randn(1, 2, 94, 300))
        assert pose.shape == (1, 7)
        assert (recon is None) == (arch == "stvo")
        assert summarize(arch, output_size=7)["layers"][-1 if arch == "stvo" else 8]["output_shape"] == [7]


def test_decoder_only_writes_the_even_grid():
    """upconv2 is 1x1 stride 2: odd rows/columns of the reconstruction hold only its bias."""
    model = build_model("lsvo", (40, 56), 2)
    with torch.no_grad():
        _, recon = model(torch.randn(1, 2, 40, 56))
    bias = model.upconv2.bias.view(1, 2, 1)
    assert torch.equal(recon[:, :, 1::2, :].flatten(2), bias.expand(1, 2, 20 * 56))
    assert torch.equal(recon[:, :, :, 1::2].flatten(2), bias.expand(1, 2, 40 * 28))


@pytest.mark.parametrize("hw, size", [((47, 150), (94, 300)), ((5, 7), (9, 14)), ((5, 7), None)])
def test_pointwise_transposed_conv_equals_torch_layer(hw, size):
    """The scatter form of upconv2 gives nn.ConvTranspose2d's values and gradients, in both layouts."""
    from torch import nn

    from pipeline.models.lsvo import PointwiseTransposedConv

    torch.manual_seed(0)
    ours = PointwiseTransposedConv(6, 2, stride=2)
    reference = nn.ConvTranspose2d(6, 2, 1, stride=2)
    reference.load_state_dict(ours.state_dict())
    x = torch.randn(3, 6, *hw, requires_grad=True)
    expected = reference(x, output_size=size)
    (grad_x,) = torch.autograd.grad(expected.square().sum(), x)
    for layout in (torch.contiguous_format, torch.channels_last):
        xl = x.detach().contiguous(memory_format=layout).requires_grad_()
        got = ours(xl, output_size=size)
        torch.testing.assert_close(got, expected, rtol=0, atol=1e-6)
        torch.testing.assert_close(torch.autograd.grad(got.square().sum(), xl)[0], grad_x)
    with pytest.raises(ValueError, match="does not fit"):
        ours(x, output_size=(hw[0] * 2 + 1, hw[1] * 2))


def test_lsvo_trains_channels_last():
    """A training step in the layout `train` uses (channels-last, fused Adam) runs and matches the
    contiguous step: the torch 2.13 heap bug of a 1x1 strided transposed convolution is avoided."""
    torch.manual_seed(0)
    x, y = torch.randn(4, 2, 40, 56), torch.randn(4, 6)
    results = []
    for layout in (torch.contiguous_format, torch.channels_last):
        torch.manual_seed(1)
        model = build_model("lsvo", (40, 56), 2).to(memory_format=layout)
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-3, fused=True)
        for _ in range(2):
            pose, recon = model(x.contiguous(memory_format=layout))
            loss = (pose - y).square().mean() + (recon - x).square().mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        results.append(model(x)[0].detach())
    torch.testing.assert_close(results[0], results[1], rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("layout", [torch.contiguous_format, torch.channels_last])
def test_flatten_concat_is_channel_first_with_gradients_in_the_input_layout(layout):
    """The fused features are torch's channel-first flatten whatever the layout, and each input's
    gradient comes back in that input's memory format (max pooling's backward runs 7x slower when a
    channels-last input gets a channel-first gradient), with the values of torch's own flatten."""
    from pipeline.models.lsvo import FlattenConcat

    torch.manual_seed(0)
    a = torch.randn(3, 4, 5, 6).contiguous(memory_format=layout).requires_grad_()
    b = torch.randn(3, 7, requires_grad=True)
    fused = FlattenConcat()(a, b)
    expected = torch.cat([a.detach().contiguous().flatten(1), b.detach()], dim=1)
    assert torch.equal(fused, expected)
    weights = torch.randn_like(fused)
    grad_a, grad_b = torch.autograd.grad((fused * weights).sum(), (a, b))
    assert grad_a.is_contiguous(memory_format=layout)
    assert torch.equal(grad_a, weights[:, :120].reshape(3, 4, 5, 6))
    assert torch.equal(grad_b, weights[:, 120:])


def test_glorot_init_is_seeded():
    torch.manual_seed(3)
    a = build_model("stvo", (40, 56))
    torch.manual_seed(3)
    b = build_model("stvo", (40, 56))
    assert all(torch.equal(p, q) for p, q in zip(a.state_dict().values(), b.state_dict().values()))
    assert torch.count_nonzero(a.fc1[0].bias) == 0
    limit = (6 / (1000 + a.fc1[0].in_features)) ** 0.5
    assert a.fc1[0].weight.abs().max() <= limit


def test_bad_arguments():
    with pytest.raises(ValueError, match="unknown architecture"):
        build_model("resnet")
    with pytest.raises(ValueError, match="too small for ST-VO"):
        build_model("stvo", (20, 20))
    with pytest.raises(ValueError, match="too small for LS-VO"):
        build_model("lsvo", (8, 300))
    with pytest.raises(ValueError, match="unknown input encoding"):
        input_channels("hsv")


def test_prepare_input_raw_scales_pixels():
    flow = np.arange(2 * 2 * 3 * 4, dtype=np.float32).reshape(2, 2, 3, 4)
    out = prepare_input(flow, "raw", 0.5, 32.0)
    assert out.dtype == np.float32 and out.shape == (2, 2, 3, 4)
    np.testing.assert_array_equal(out, flow * 0.5)
    assert input_channels("raw") == 2 and input_channels("color") == 3


def test_prepare_input_colour_is_channels_first():
    from pipeline import flowcolor as encode
    flow = np.zeros((2, 2, 6, 8), np.float32)
    flow[0, 0] = 8.0  # rightward at a quarter of the saturation magnitude
    out = prepare_input(flow, "color", flow_scale=123.0, color_max_norm=32.0)  # flow_scale unused
    assert out.shape == (2, 3, 6, 8) and out.dtype == np.float32
    np.testing.assert_array_equal(out, encode.flow_to_color_batch(flow, 32.0))
    np.testing.assert_array_equal(out[1], 1.0)  # no motion is white
    assert out[0].min() >= 0 and out[0].max() <= 1 and not np.allclose(out[0], 1.0)


def test_render_summary_table():
    text = render_summary(summarize("stvo"))
    lines = text.splitlines()
    assert lines[0] == "stvo"
    assert lines[3].split() == ["input", "2", "x", "94", "x", "300"]
    assert lines[-1] == "total parameters: 27,427,762"
    assert any(line.split() == ["concat", "27408", "0"] for line in lines)
    assert any(line.split() == ["fc1", "1000", "27,409,000"] for line in lines)


def test_dense_layers_compute_in_float32_under_cpu_autocast():
    """Convolutions follow autocast (bfloat16), the dense layers and the pose head stay float32 and
    give exactly what they give outside autocast."""
    model = build_model("stvo", (94, 300), 2, 6)
    flow, features = torch.randn(2, 2, 94, 300), torch.randn(2, 27408)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        pose, _ = model(flow)
        conv = model.conv1(flow)
        hidden = model.fc1(features)
        head = model.pose(hidden.to(torch.bfloat16))
    assert conv.dtype == torch.bfloat16
    assert pose.dtype == hidden.dtype == head.dtype == torch.float32
    assert torch.equal(hidden, model.fc1(features))


def test_published_networks_follow_the_keras_models():
    """network "published": ST-VO's convolutions without activation and a ReLU after the concatenation,
    Glorot-normal kernels (values beyond the Glorot-uniform bound) except the pose output's."""
    import math

    torch.manual_seed(0)
    ours, published = build_model("stvo", (94, 300)), build_model("stvo", (94, 300), network="published")
    assert [type(m).__name__ for m in published.conv1] == ["Conv2d"]
    assert [type(m).__name__ for m in ours.conv1] == ["Conv2d", "ReLU"]
    x = torch.randn(2, 2, 94, 300)
    p1 = published.pool1(published.conv1(x))
    assert (p1 < 0).any()  # no activation before the pooling
    merged = torch.relu(published.concat(p1, published.pool2(published.conv2(p1))))
    torch.testing.assert_close(published(x)[0], published.pose(published.fc1(merged)))
    for model, beyond in ((ours, False), (published, True)):
        weight = model.fc1[0].weight
        bound = math.sqrt(6.0 / sum(weight.shape))
        assert bool((weight.abs() > bound).any()) == beyond
        assert float(model.pose.weight.detach().abs().max()) <= math.sqrt(6.0 / sum(model.pose.weight.shape))
    lsvo = build_model("lsvo", (94, 300), network="published")
    assert float(lsvo.conv1[0].weight.std()) == pytest.approx(math.sqrt(2.0 / (64 * 49 + 2 * 49)), rel=0.05)
    with pytest.raises(ValueError, match="unknown network flavour"):
        build_model("stvo", network="keras")
