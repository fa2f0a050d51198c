"""Layer-by-layer summary of a network: output shapes and parameter counts, as a dict or a table.

Shapes come from a forward pass on the meta device (no memory, no arithmetic), so they are the
shapes the real network produces for that input size.
"""

from __future__ import annotations

import torch

from pipeline.models import Arch, build_model


def summarize(arch: Arch, input_hw: tuple[int, int] = (94, 300), channels: int = 2, output_size: int = 6) -> dict:
    """``{"arch", "input": [C, H, W], "params", "layers": [{"name", "output_shape", "params"}]}``.

    One entry per top-level layer in the order the forward pass runs them; output shapes without
    the batch dimension, [C, H, W] or [features].
    """
    with torch.device("meta"):
        model = build_model(arch, input_hw, channels, output_size)
        probe = torch.empty(1, channels, *input_hw)
    layers: list[dict] = []

    def record(name: str, module: torch.nn.Module):
        def hook(_module, _inputs, output):
            params = sum(p.numel() for p in module.parameters())
            layers.append({"name": name, "output_shape": list(output.shape[1:]), "params": params})

        return hook

    handles = [module.register_forward_hook(record(name, module)) for name, module in model.named_children()]
    with torch.no_grad():
        model(probe)
    for handle in handles:
        handle.remove()
    return {
        "arch": arch,
        "input": [channels, *input_hw],
        "params": sum(p.numel() for p in model.parameters()),
        "layers": layers,
    }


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
