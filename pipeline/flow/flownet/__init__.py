"""FlowNet optical flow: FlowNetS / FlowNetC inference on uint8 frame batches.

`flownet_flow` is what `pipeline.flow.compute_flow(method="flownet")` calls: it loads a project
checkpoint (written by `import_checkpoint` or `pretrain`), resizes the frames to multiples of 64,
runs the network and returns the flow in pixels at the input resolution.
"""

from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from pipeline.errors import InputError

from .checkpoints import import_checkpoint, load_checkpoint, random_model
from .networks import SIZE_MULTIPLE, FlowNetBase, FlowNetC, FlowNetS, Layout, build_flownet, normalise_pair

__all__ = [
    "FlowNetC",
    "FlowNetS",
    "Layout",
    "build_flownet",
    "flownet_flow",
    "import_checkpoint",
    "infer_flow",
    "load_checkpoint",
    "network_size",
]


def network_size(height: int, width: int) -> tuple[int, int]:
    """Network input size for frames of (height, width): height up to the next multiple of 64, width
    scaled by the same factor and rounded to the nearest multiple of 64 (94x300 -> 128x384)."""
    net_h = -(-height // SIZE_MULTIPLE) * SIZE_MULTIPLE
    net_w = max(SIZE_MULTIPLE, round(width * net_h / height / SIZE_MULTIPLE) * SIZE_MULTIPLE)
    return net_h, net_w


def default_device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def _as_rgb(frames: np.ndarray, name: str) -> np.ndarray:
    """(B, H, W) or (B, H, W, 3) uint8 -> (B, H, W, 3); grey is replicated to three channels."""
    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.ndim not in (3, 4) or (frames.ndim == 4 and frames.shape[-1] != 3):
        raise InputError(f"{name}: expected uint8 frames (B,H,W) or (B,H,W,3), got {frames.dtype} {frames.shape}")
    return np.repeat(frames[..., None], 3, axis=-1) if frames.ndim == 3 else frames


def infer_flow(
    model: FlowNetBase,
    info: dict,
    first: np.ndarray,
    second: np.ndarray,
    device: str | torch.device | None = None,
    batch_size: int = 8,
    input_hw: tuple[int, int] | None = None,
) -> np.ndarray:
    """Flow first -> second with a loaded model.

    first, second: uint8 (B, H, W) or (B, H, W, 3) RGB. info: the checkpoint info
    (``normalisation``, ``div_flow``). input_hw: network input (H', W'), multiples of 64; default
    `network_size`. Returns float32 (B, 2, H, W): u then v in pixels of the input frames.
    """
    first, second = _as_rgb(first, "first"), _as_rgb(second, "second")
    if first.shape != second.shape:
        raise InputError(f"first and second frames differ in shape: {first.shape} vs {second.shape}")
    count, height, width, _ = first.shape
    net_h, net_w = input_hw or network_size(height, width)
    if net_h % SIZE_MULTIPLE or net_w % SIZE_MULTIPLE:
        raise InputError(f"FlowNet input size must be multiples of {SIZE_MULTIPLE}, got {net_h}x{net_w}")
    device = torch.device(device) if device is not None else default_device()
    model = model.to(device).eval()
    # Flow is predicted in network pixels; scale u and v back to the input frames.
    rescale = torch.tensor([width / net_w, height / net_h], device=device).view(1, 2, 1, 1)
    out = np.empty((count, 2, height, width), np.float32)
    with torch.inference_mode():
        for start in range(0, count, batch_size):
            rows = slice(start, start + batch_size)
            pair = [
                torch.from_numpy(np.ascontiguousarray(frames[rows])).to(device).permute(0, 3, 1, 2).float()
                for frames in (first, second)
            ]
            if (height, width) != (net_h, net_w):
                pair = [F.interpolate(t, (net_h, net_w), mode="bilinear", align_corners=False) for t in pair]
            flow2 = model(normalise_pair(*pair, info["normalisation"]))[0] * info["div_flow"]
            flow = F.interpolate(flow2, (height, width), mode="bilinear", align_corners=False) * rescale
            out[rows] = flow.cpu().numpy()
    return out


@lru_cache(maxsize=2)
def _load_cached(path: str, mtime_ns: int) -> tuple[FlowNetBase, dict]:
    return load_checkpoint(path)


def flownet_flow(
    first: np.ndarray,
    second: np.ndarray,
    checkpoint: str | Path | None,
    device: str | torch.device | None = None,
    batch_size: int = 8,
    input_hw: tuple[int, int] | None = None,
    allow_random: bool = False,
) -> np.ndarray:
    """FlowNet flow first -> second: float32 (B, 2, H, W) in pixels at the input resolution.

    checkpoint: a project checkpoint (``MODEL.pt``); None means random FlowNetS weights and is
    accepted only with ``allow_random=True`` (tests). input_hw: the network input (H, W), as in
    `infer_flow`. The loaded model is cached per file.
    """
    if checkpoint is None:
        if not allow_random:
            raise InputError("flownet: no checkpoint given (import or pretrain one; random weights need allow_random)")
        model, info = random_model("S")
    else:
        path = Path(checkpoint)
        if not path.is_file():
            raise InputError(f"{path}: FlowNet checkpoint not found")
        model, info = _load_cached(str(path.resolve()), path.stat().st_mtime_ns)
    return infer_flow(model, info, first, second, device=device, batch_size=batch_size, input_hw=input_hw)


def make_flow(method: str, device, params: dict):
    """The registry's factory (`pipeline.flow.METHODS`): `flownet_flow` with the method's params."""
    return lambda a, b: flownet_flow(a, b, device=device, **params)
