"""Pretraining FlowNet on synthetic pairs with exact flow: the project's default weights.

FlyingChairs-like pairs (`pipeline.datasets.synthetic.chairs`), optionally mixed with pairs from an
``extra_pairs`` iterator (e.g. the synthetic driving world's ground-truth flow), trained as
FlowNetPytorch trains: multi-scale EPE on flow / div_flow with weights 0.32 .. 0.005 (flow2 ..
flow6), targets area-downsampled, Adam at a constant rate or on a cosine decay (`learning_rate`).
Augmentation: photometric jitter and flips (with the flow sign changed). Resumable: the optimiser,
step and RNG states and the count of extra pairs taken live in ``<out stem>.resume.pt``, beside the
output (which DVC deletes before it reruns the stage), written atomically every ``checkpoint_every``
steps and after the last, and removed once the output is written: a crash resumes, but a finished
run's state is never reused (DVC reruns the stage when its data or code changed, which the state's
settings do not record: resuming a finished state would rewrite the old weights). The final
model is the project checkpoint format (`checkpoints.make_checkpoint`, source "pretrained", clement
normalisation).
"""

import dataclasses
import logging
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F

from pipeline.datasets.synthetic.chairs import render_chairs_pair
from pipeline.errors import InputError
from pipeline.io import interactive, progress_bar, resume_path, retain_freed_memory
from pipeline.schedule import learning_rate, set_learning_rate

from . import default_device, infer_flow
from .checkpoints import NORMALISATIONS, checkpoint_info, make_checkpoint, read_torch_file, save_checkpoint
from .networks import DIV_FLOW, SIZE_MULTIPLE, FlowNetBase, Layout, build_flownet, normalise_pair

log = logging.getLogger(__name__)

# FlowNetPytorch's multiscale weights, flow2 (1/4) first .. flow6 (1/64).
MULTISCALE_WEIGHTS = (0.32, 0.08, 0.02, 0.01, 0.005)

Pair = tuple[np.ndarray, np.ndarray, np.ndarray]  # img1 (H,W,3) uint8, img2, flow (2,H,W) float32


def multiscale_epe(
    flows: tuple[torch.Tensor, ...], target: torch.Tensor, valid: torch.Tensor, div_flow: float = DIV_FLOW,
    weights: tuple[float, ...] = MULTISCALE_WEIGHTS,
) -> torch.Tensor:
    """Weighted sum over scales of the per-sample EPE sum (FlowNetPytorch's ``multiscaleEPE``).

    flows: (flow2, ..., flow6), each (B, 2, h, w) in pixels / div_flow. target: (B, 2, H, W) pixels
    (non-finite where unknown), valid: (B, 1, H, W) 1 where the target is known. The target is
    area-downsampled to each scale; only cells whose pixels are all valid count.
    """
    target = torch.where(valid.bool(), target, torch.zeros_like(target)) / div_flow
    loss = target.new_zeros(())
    for flow, weight in zip(flows, weights):
        size = flow.shape[-2:]
        scaled = F.interpolate(target, size, mode="area")
        known = F.interpolate(valid, size, mode="area") > 0.999
        epe = torch.linalg.vector_norm(flow - scaled, dim=1, keepdim=True)
        loss = loss + weight * (epe * known).sum() / flow.shape[0]
    return loss


def flip(images: np.ndarray, flow: np.ndarray, horizontal: bool, vertical: bool) -> tuple[np.ndarray, np.ndarray]:
    """Mirror a pair: images (2, H, W, 3), flow (2, H, W); u changes sign left-right, v up-down."""
    if horizontal:
        images, flow = images[:, :, ::-1], flow[:, :, ::-1] * np.array([-1, 1], np.float32)[:, None, None]
    if vertical:
        images, flow = images[:, ::-1], flow[:, ::-1] * np.array([1, -1], np.float32)[:, None, None]
    return images, flow


def augment(rng: np.random.Generator, pair: Pair) -> tuple[np.ndarray, np.ndarray]:
    """Random flips and photometric jitter of a pair.

    Returns images (2, H, W, 3) float32 0..255 and flow (2, H, W) float32 (signs follow the flips).
    """
    img1, img2, flow = pair
    images, flow = flip(np.stack([img1, img2]).astype(np.float32), flow, rng.random() < 0.5, rng.random() < 0.5)
    gamma = rng.uniform(0.7, 1.5)
    contrast = rng.uniform(0.6, 1.4)
    brightness = rng.normal(0, 20)
    gains = rng.uniform(0.8, 1.2, 3).astype(np.float32)
    images = 255 * (images / 255) ** gamma
    images = ((images - 128) * contrast + 128 + brightness) * gains
    images[1] += rng.normal(0, 4)  # the second frame slightly brighter or darker
    images += rng.normal(0, rng.uniform(0, 5), images.shape).astype(np.float32)
    return np.clip(images, 0, 255).astype(np.float32), np.ascontiguousarray(flow)


def fit_pair(rng: np.random.Generator, pair: Pair, size: tuple[int, int]) -> Pair:
    """A random crop of ``size`` (or a resize, flow rescaled, when the pair is smaller)."""
    img1, img2, flow = pair
    height, width = size
    h, w = img1.shape[:2]
    if h >= height and w >= width:
        y, x = int(rng.integers(0, h - height + 1)), int(rng.integers(0, w - width + 1))
        rows, cols = slice(y, y + height), slice(x, x + width)
        return img1[rows, cols], img2[rows, cols], flow[:, rows, cols]
    scale = np.array([width / w, height / h], np.float32)[:, None, None]
    resized = [cv2.resize(a, (width, height), interpolation=cv2.INTER_LINEAR) for a in (img1, img2)]
    flow = np.stack([cv2.resize(c, (width, height), interpolation=cv2.INTER_LINEAR) for c in flow]) * scale
    return resized[0], resized[1], flow


def _batch(rng, batch_size, size, render_size, fixed_pairs, extra_pairs, extra_fraction, device):
    """A training batch: normalised input (B, 6, H, W), target flow (B, 2, H, W), valid (B, 1, H, W)."""
    images, flows = [], []
    for _ in range(batch_size):
        if extra_pairs is not None and rng.random() < extra_fraction:
            pair = next(extra_pairs)
        elif fixed_pairs is not None:
            pair = fixed_pairs[int(rng.integers(len(fixed_pairs)))]
        else:
            pair = render_chairs_pair(rng, *render_size)
        pair = fit_pair(rng, pair, size)
        pair_images, flow = augment(rng, pair)
        images.append(pair_images)
        flows.append(flow)
    images = torch.from_numpy(np.stack(images)).to(device).permute(1, 0, 4, 2, 3)  # (2, B, 3, H, W)
    target = torch.from_numpy(np.stack(flows)).to(device)
    valid = torch.isfinite(target).all(dim=1, keepdim=True).float()
    return normalise_pair(images[0], images[1], NORMALISATIONS["pretrained"]), target, valid


class _Counted(Iterator[Pair]):
    """An iterator that counts the items taken from it: a resume skips as many from a fresh one."""

    def __init__(self, items: Iterator[Pair]) -> None:
        self.items, self.taken = items, 0

    def __next__(self) -> Pair:
        item = next(self.items)
        self.taken += 1
        return item

    def skip(self, count: int) -> None:
        for _ in range(count):
            next(self)


def pretrain(
    out: str | Path,
    variant: str = "S",
    steps: int = 200,
    batch_size: int = 4,
    lr: float = 1e-4,
    lr_schedule: str = "constant",
    size: tuple[int, int] = (64, 128),
    render_size: tuple[int, int] | None = None,
    seed: int = 0,
    resume: bool = True,
    batch_norm: bool = True,
    width: float = 1.0,
    n_pairs: int | None = None,
    extra_pairs: Iterator[Pair] | None = None,
    extra_fraction: float = 0.5,
    checkpoint_every: int = 100,
    device: str | torch.device | None = None,
    progress: bool | None = None,
) -> dict:
    """Train FlowNet from scratch on synthetic pairs and write the project checkpoint ``out``.

    size: training crop (H, W), multiples of 64. lr_schedule: constant | cosine (`learning_rate`;
    a cosine run resumes only into the same number of steps). render_size: chairs pairs are
    rendered at this size (default ``size``) and cropped; their motions scale with the render size. n_pairs: train
    on a fixed set of that many chairs pairs (None: a new pair for every sample). extra_pairs: an iterator of (img1, img2, flow)
    pairs (flow may be non-finite where unknown) used for a fraction ``extra_fraction`` of the
    samples; a resume skips the pairs the saved steps took, so it must yield the same pairs on every
    run (as `cycle_random` does). width: the channel-width multiplier
    (`Layout.width`). Deterministic on CPU for a seed, also across a resume. Returns the checkpoint info (``training`` holds the settings and losses).
    """
    out = Path(out)
    size = tuple(size)
    render_size = tuple(render_size or size)
    if size[0] % SIZE_MULTIPLE or size[1] % SIZE_MULTIPLE:
        raise InputError(f"{out}: pretraining size must be multiples of {SIZE_MULTIPLE}, got {size[0]}x{size[1]}")
    settings = {
        "variant": variant, "batch_size": batch_size, "lr": lr, "size": list(size),
        "render_size": list(render_size), "seed": seed,
        "batch_norm": batch_norm, "width": float(width), "n_pairs": n_pairs,
        "extra_fraction": extra_fraction if extra_pairs else 0.0, "lr_schedule": lr_schedule,
        **({"steps": steps} if lr_schedule != "constant" else {}),
    }
    learning_rate(lr, lr_schedule, 0, steps)  # an unknown schedule fails before any work
    device = torch.device(device) if device is not None else default_device()
    run = _setup(settings, device, extra_pairs)
    state_file = resume_path(out)
    if resume and state_file.exists():
        _resume(run, state_file, steps)
    show = interactive() if progress is None else progress
    with progress_bar(show, f"pretrain FlowNet{variant}", steps - min(run.step, steps)) as advance:
        while run.step < steps:
            loss = _train_step(run, steps)
            advance(text=f"loss {loss:.1f}")
            if run.step % checkpoint_every == 0 or run.step == steps:
                save_checkpoint(state_file, run.state())

    checkpoint = make_checkpoint(run.model.eval(), "pretrained",
                                 training={**settings, "steps": run.step, "losses": run.losses})
    save_checkpoint(out, checkpoint)
    state_file.unlink(missing_ok=True)  # finished: a rerun (new data or code) must not rewrite these weights
    return checkpoint_info(checkpoint)


@dataclasses.dataclass
class _Pretraining:
    """What a pretraining works with and how far it got: built by `_setup`, restored by `_resume`,
    advanced by `_train_step`."""

    settings: dict  # what decides the weights (a resume needs the same)
    device: torch.device
    model: FlowNetBase
    optimizer: torch.optim.Optimizer
    rng: np.random.Generator
    fixed_pairs: list[Pair] | None
    extra_pairs: _Counted | None
    step: int = 0
    losses: list[float] = dataclasses.field(default_factory=list)

    def state(self) -> dict:
        """The resume state: settings, step, losses, weights, optimiser, generators and extra pairs taken."""
        return {
            "settings": self.settings, "step": self.step, "losses": self.losses,
            "state_dict": {k: v.detach().cpu() for k, v in self.model.state_dict().items()},
            "optimizer": self.optimizer.state_dict(), "numpy_rng": self.rng.bit_generator.state,
            "torch_rng": torch.get_rng_state(), "extra_taken": self.extra_pairs.taken if self.extra_pairs else 0,
        }


def _setup(settings: dict, device: torch.device, extra_pairs: Iterator[Pair] | None) -> _Pretraining:
    """The seeded generators, the model (prediction heads at zero), its optimiser and the fixed chairs pairs."""
    retain_freed_memory()
    seed = settings["seed"]
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    model = build_flownet(Layout(variant=settings["variant"], batch_norm=settings["batch_norm"],
                                 width=settings["width"])).to(device)
    with torch.no_grad():  # start from zero flow: a short run then improves on "no motion" at once
        for name in ("predict_flow6", "predict_flow5", "predict_flow4", "predict_flow3", "predict_flow2"):
            getattr(model, name).weight.zero_()
    optimizer = torch.optim.Adam(model.parameters(), lr=settings["lr"], fused=True)  # fused: 3-5x faster on CPU
    n_pairs, render_size = settings["n_pairs"], settings["render_size"]
    chairs_needed = extra_pairs is None or settings["extra_fraction"] < 1.0
    fixed_pairs = [render_chairs_pair(rng, *render_size) for _ in range(n_pairs)] if n_pairs and chairs_needed else None
    return _Pretraining(settings, device, model.train(), optimizer, rng, fixed_pairs,
                        _Counted(extra_pairs) if extra_pairs is not None else None)


def _resume(run: _Pretraining, state_file: Path, steps: int) -> None:
    """Continue from `state_file` when it was saved with the same settings after at most `steps` steps."""
    state = read_torch_file(state_file)
    if state["settings"] != run.settings:
        log.warning("%s: saved with other settings %s: starting afresh", state_file, state["settings"])
        return
    if state["step"] > steps:
        log.warning("%s: saved after %d steps, more than the %d asked: starting afresh", state_file, state["step"], steps)
        return
    run.model.load_state_dict(state["state_dict"])
    run.optimizer.load_state_dict(state["optimizer"])
    run.rng.bit_generator.state = state["numpy_rng"]
    torch.set_rng_state(state["torch_rng"])
    if run.extra_pairs is not None:
        run.extra_pairs.skip(state.get("extra_taken", 0))  # resume states before 2026-12-20 did not count them
    run.step, run.losses = state["step"], list(state["losses"])


def _train_step(run: _Pretraining, steps: int) -> float:
    """One optimiser step of a run of `steps` steps (its learning rate by the schedule); returns its loss."""
    settings = run.settings
    x, target, valid = _batch(run.rng, settings["batch_size"], tuple(settings["size"]), settings["render_size"],
                              run.fixed_pairs, run.extra_pairs, settings["extra_fraction"], run.device)
    set_learning_rate(run.optimizer, learning_rate(settings["lr"], settings["lr_schedule"], run.step, steps))
    loss = multiscale_epe(run.model(x), target, valid)
    run.optimizer.zero_grad()
    loss.backward()
    run.optimizer.step()
    run.step += 1
    run.losses.append(loss.item())
    return run.losses[-1]


def chairs_test_pairs(count: int, height: int, width: int, seed: int = 12345) -> list[Pair]:
    """A fixed set of held-out chairs pairs (use a seed other than the training seed)."""
    rng = np.random.default_rng(seed)
    return [render_chairs_pair(rng, height, width) for _ in range(count)]


def mean_epe(model: FlowNetBase, info: dict, pairs: list[Pair], device=None) -> float:
    """Mean end-point error of the model's flow over pairs, at the pairs' resolution."""
    first = np.stack([p[0] for p in pairs])
    second = np.stack([p[1] for p in pairs])
    truth = np.stack([p[2] for p in pairs])
    flow = infer_flow(model, info, first, second, device=device)
    return float(np.linalg.norm(flow - truth, axis=1).mean())
