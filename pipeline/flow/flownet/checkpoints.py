"""FlowNet checkpoints: import the public files, write and read the project's own format.

The project checkpoint (``MODEL.pt``) is a dict::

    {"format": "lsvo-flownet", "version": 1, "state_dict": {...},
     "layout": {"variant", "batch_norm", "deconv_bias", "predict_bias", "upsample_bias", "width"},
     "normalisation": {"order", "mean", "scale"}, "div_flow": 20.0,
     "source": "clement" | "clement-caffe" | "nvidia" | "pretrained", "source_sha256": str | None,
     "training": {...} (pretrained only)}

Public checkpoints (FlowNetPytorch's ``flownets_EPE1.951``, ``flownets_bn_EPE2.459``,
``flownetc_EPE1.766``, ``flownets_from_caffe``; flownet2-pytorch's ``FlowNet2-S``, ``FlowNet2-C``)
are dicts with a ``state_dict``; the layout is detected from its keys, the input normalisation
cannot be and comes from ``source``. Public files are width 1; a layout without ``width`` (written
before it existed) is width 1 too.
"""

from pathlib import Path

import torch

from pipeline.errors import InputError
from pipeline.io import load_torch, save_torch, sha256_file

from .networks import DIV_FLOW, FlowNetBase, Layout, build_flownet

FORMAT = "lsvo-flownet"
VERSION = 1

# Input normalisation of each source. FlowNetPytorch trains on RGB / 255 minus a per-colour mean
# (R 0.45, G 0.432, B 0.411); weights converted from Caffe take the same colours in BGR order;
# flownet2-pytorch subtracts the per-channel mean over both frames of the pair, then divides by 255.
NORMALISATIONS = {
    "clement": {"order": "rgb", "mean": [0.45, 0.432, 0.411], "scale": 255.0},
    "clement-caffe": {"order": "bgr", "mean": [0.411, 0.432, 0.45], "scale": 255.0},
    "nvidia": {"order": "rgb", "mean": "pair", "scale": 255.0},
}
NORMALISATIONS["pretrained"] = NORMALISATIONS["random"] = NORMALISATIONS["clement"]

_OPTIONAL_KEY_SUFFIX = ".num_batches_tracked"  # absent from files saved by old PyTorch versions


def detect_layout(state_dict: dict) -> Layout:
    """Variant, batch norm and biases from a state dict's keys."""
    keys = set(state_dict)
    return Layout(
        variant="C" if "conv_redir.0.weight" in keys else "S",
        batch_norm="conv1.1.running_mean" in keys,
        deconv_bias="deconv5.0.bias" in keys,
        predict_bias="predict_flow6.bias" in keys,
        upsample_bias="upsampled_flow6_to_5.bias" in keys,
    )


def _few(names: list[str], shown: int = 4) -> str:
    head = ", ".join(names[:shown])
    return head if len(names) <= shown else f"{head} and {len(names) - shown} more"


def load_state_dict_strict(model: FlowNetBase, state_dict: dict, path: Path) -> None:
    """Load with ``strict=True`` (and ``assign=True``: the model may live on the meta device), failing
    with an InputError that names the missing, unexpected or misshapen keys."""
    expected = model.state_dict()
    state_dict = dict(state_dict)
    for key in expected:
        if key.endswith(_OPTIONAL_KEY_SUFFIX) and key not in state_dict:
            state_dict[key] = torch.zeros((), dtype=torch.long)
    missing = sorted(set(expected) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(expected))
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing keys ({_few(missing)})")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected keys ({_few(unexpected)})")
    wrong = [
        f"{k} {tuple(state_dict[k].shape)} != {tuple(v.shape)}"
        for k, v in expected.items()
        if k in state_dict and tuple(state_dict[k].shape) != tuple(v.shape)
    ]
    if wrong:
        problems.append(f"{len(wrong)} keys of the wrong shape ({_few(wrong, 2)})")
    if problems:
        layout = model.layout
        raise InputError(
            f"{path}: not a FlowNet{layout.variant} state dict of the public layout: " + "; ".join(problems)
        )
    model.load_state_dict(state_dict, strict=True, assign=True)


def read_torch_file(path: Path) -> dict:
    """A checkpoint's dict (weights-only load, `pipeline.io.load_torch`); InputError when it is not one."""
    data = load_torch(path)
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a dict, found {type(data).__name__}")
    return data


def save_checkpoint(path: Path, checkpoint: dict) -> None:
    """Write any checkpoint dict atomically (temporary name, then rename)."""
    save_torch(path, checkpoint)


def make_checkpoint(
    model: FlowNetBase, source: str, div_flow: float = DIV_FLOW, source_sha256: str | None = None, **extra
) -> dict:
    """The project checkpoint dict for a model (weights moved to CPU)."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "layout": model.layout.as_dict(),
        "normalisation": NORMALISATIONS[source],
        "div_flow": float(div_flow),
        "source": source,
        "source_sha256": source_sha256,
        **extra,
    }


def import_checkpoint(path: str | Path, source: str, out: str | Path) -> dict:
    """Convert a public FlowNet checkpoint into the project format.

    source: "clement" (FlowNetPytorch), "clement-caffe" (its ``flownets_from_caffe``) or "nvidia"
    (flownet2-pytorch). Returns the checkpoint's info (everything but the weights).
    """
    path = Path(path)
    if source not in ("clement", "clement-caffe", "nvidia"):
        raise InputError(f"{path}: source must be 'clement', 'clement-caffe' or 'nvidia', got {source!r}")
    data = read_torch_file(path)
    state_dict = data.get("state_dict", data)
    state_dict = {k.removeprefix("module."): v for k, v in state_dict.items()}
    if not all(isinstance(v, torch.Tensor) for v in state_dict.values()):
        raise InputError(f"{path}: no 'state_dict' of tensors in the checkpoint")
    model = build_flownet(detect_layout(state_dict), init=False)
    load_state_dict_strict(model, state_dict, path)
    checkpoint = make_checkpoint(
        model, source, div_flow=float(data.get("div_flow", DIV_FLOW)), source_sha256=sha256_file(path)
    )
    save_checkpoint(Path(out), checkpoint)
    return checkpoint_info(checkpoint)


def checkpoint_info(checkpoint: dict) -> dict:
    """A checkpoint without its weights."""
    return {k: v for k, v in checkpoint.items() if k != "state_dict"}


def load_checkpoint(path: str | Path) -> tuple[FlowNetBase, dict]:
    """A project checkpoint as (model in eval mode on CPU, info)."""
    path = Path(path)
    data = read_torch_file(path)
    if data.get("format") != FORMAT:
        raise InputError(
            f"{path}: not a project FlowNet checkpoint (import public files with import_checkpoint first)"
        )
    model = build_flownet(Layout(**data["layout"]), init=False)
    load_state_dict_strict(model, data["state_dict"], path)
    return model.eval(), checkpoint_info(data)


def random_model(variant: str = "S") -> tuple[FlowNetBase, dict]:
    """Randomly initialised weights (FlowNetPytorch layout, clement normalisation), for tests."""
    model = build_flownet(Layout(variant=variant))
    return model.eval(), checkpoint_info(make_checkpoint(model, "random"))


def check_imported(path: str | Path) -> dict:
    """The info of an imported public checkpoint at `path`; InputError naming `lsvo flownet import` otherwise
    (the paper's FlowNet features come from the public FlowNetS weights, never from self-pretraining)."""
    path = Path(path)
    how = (f"import the public FlowNetS weights first: `lsvo flownet import flownets_EPE1.951.pth.tar --source "
           f"clement --out {path}` (or set flownet.weights: pretrain)")
    if not path.is_file():
        raise InputError(f"{path}: no FlowNet checkpoint: {how}")
    _, info = load_checkpoint(path)
    if info.get("source") == "pretrained":
        raise InputError(f"{path}: self-pretrained, not public weights: {how}")
    return {k: info.get(k) for k in ("variant", "source", "source_sha256")}
