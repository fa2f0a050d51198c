"""Layer-by-layer summary of a network: output shapes, parameter counts and arithmetic, as a dict or a table.

Shapes come from a forward pass on the meta device (no memory, no arithmetic), so they are the
shapes the real network produces for that input size. Arithmetic is counted from those shapes as a
direct computation does it, 2 FLOP per multiply-add (`layer_flops`); a training step costs each
weighted layer its forward, its weight gradient (the same count) and, where the layer's input needs
a gradient (every layer but the first), its input gradient (the same count again): `training_flops`.
Elementwise work (activations, pooling, the losses, the optimizer) is left out.
"""

from __future__ import annotations

import torch

from pipeline.models import Arch, build_model


def layer_flops(module: torch.nn.Module, inputs: tuple, output: torch.Tensor) -> int:
    """Forward FLOP of one batch-1 call of a convolution, transposed convolution or dense layer
    (2 per multiply-add; the bias and everything else: 0)."""
    if isinstance(module, torch.nn.ConvTranspose2d):  # every input pixel scatters a k x k x C' block
        kh, kw = module.kernel_size
        return 2 * inputs[0].shape[1:].numel() * kh * kw * module.out_channels // module.groups
    if isinstance(module, torch.nn.Conv2d):
        kh, kw = module.kernel_size
        return 2 * output.shape[1:].numel() * kh * kw * module.in_channels // module.groups
    if isinstance(module, torch.nn.Linear):
        return 2 * module.in_features * module.out_features
    return 0


def summarize(arch: Arch, input_hw: tuple[int, int] = (94, 300), channels: int = 2, output_size: int = 6) -> dict:
    """``{"arch", "input": [C, H, W], "params", "flops", "layers": [{"name", "output_shape", "params", "flops"}]}``.

    One entry per top-level layer in the order the forward pass runs them; output shapes without
    the batch dimension, [C, H, W] or [features]; flops: forward FLOP per sample (`layer_flops`).
    """
    with torch.device("meta"):
        model = build_model(arch, input_hw, channels, output_size)
        probe = torch.empty(1, channels, *input_hw)
    layers: list[dict] = []
    flops: dict[str, int] = {}

    def record(name: str, module: torch.nn.Module):
        def hook(_module, _inputs, output):
            params = sum(p.numel() for p in module.parameters())
            layers.append({"name": name, "output_shape": list(output.shape[1:]), "params": params,
                           "flops": flops.pop(name, 0)})

        return hook

    def count(name: str):
        def hook(module, inputs, output):
            flops[name] = flops.get(name, 0) + layer_flops(module, inputs, output)

        return hook

    # leaves count before their top-level layer records (a leaf may be that layer itself)
    handles = [leaf.register_forward_hook(count(name)) for name, module in model.named_children()
               for leaf in module.modules() if next(leaf.children(), None) is None]
    handles += [module.register_forward_hook(record(name, module)) for name, module in model.named_children()]
    with torch.no_grad():
        model(probe)
    for handle in handles:
        handle.remove()
    return {
        "arch": arch,
        "input": [channels, *input_hw],
        "params": sum(p.numel() for p in model.parameters()),
        "flops": sum(layer["flops"] for layer in layers),
        "layers": layers,
    }


def training_flops(summary: dict) -> int:
    """FLOP of one training sample (forward and backward) of a `summarize` dict: 3x each weighted
    layer's forward, 2x for the first (its input, the flow, needs no gradient)."""
    weighted = [layer["flops"] for layer in summary["layers"] if layer["flops"]]
    return 3 * sum(weighted) - (weighted[0] if weighted else 0)


def render_summary(summary: dict) -> str:
    """The summary as a plain-text table (layer, output shape, parameters) with a total line."""
    rows = [(layer["name"], " x ".join(map(str, layer["output_shape"])), f"{layer['params']:,}")
            for layer in summary["layers"]]
    rows.insert(0, ("input", " x ".join(map(str, summary["input"])), ""))
    header = ("layer", "output shape", "params")
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(3)]

    def line(row: tuple[str, str, str]) -> str:
        return f"{row[0]:<{widths[0]}}  {row[1]:<{widths[1]}}  {row[2]:>{widths[2]}}"

    rule = "-" * (sum(widths) + 4)
    body = [line(header), rule, *map(line, rows), rule]
    return "\n".join([f"{summary['arch']}", *body, f"total parameters: {summary['params']:,}"]) + "\n"
