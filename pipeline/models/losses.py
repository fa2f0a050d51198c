"""Training losses: pose regression and flow reconstruction (LS-VO), computed in float32.

Pose targets are `pipeline.geometry` targets: translation first (3 values), then the rotation
(3 Euler angles or a 4-value quaternion).

- ``pose_loss="paper"`` (default): ||t_hat - t||^2 + beta ||theta_hat - theta||^2, beta = 20,
  mean over the batch.
- ``pose_loss="published"``: the published code's per-sample RMS over the components with the
  squared rotation errors weighted by beta = 50, sqrt(mean_k(w_k e_k^2)), mean over the batch.
- Flow loss: per-pixel RMSLE, sqrt of the mean over channels of (L(u_hat) - L(u))^2, mean over
  pixels and batch. ``flow_loss="signed"`` (default) uses L(u) = sign(u) log(1 + |u|), defined for
  all flow and odd, so left and right motion count alike; ``"clipped"`` is the published
  L(u) = log(max(u, 1e-7) + 1), which ignores negative flow.
- Total = pose + flow_weight (lambda, default 1) * flow.
"""

from __future__ import annotations

from typing import Literal

import torch

PoseLoss = Literal["paper", "published"]
FlowLoss = Literal["signed", "clipped"]
POSE_LOSSES = ("paper", "published")
CLIP = 1e-7  # Keras' epsilon, what the published code clipped at
TINY = 1e-30  # keeps sqrt's gradient finite where a pixel's error is exactly zero


def pose_loss(
    pred: torch.Tensor, target: torch.Tensor, kind: PoseLoss, beta: float
) -> torch.Tensor:
    """pred, target (B, 6|7) -> scalar; beta weighs the rotation terms (the paper: 20, the published code: 50)."""
    if kind not in POSE_LOSSES:
        raise ValueError(f"unknown pose loss {kind!r}; expected one of {', '.join(POSE_LOSSES)}")
    sq = (pred.float() - target.float()) ** 2
    trans, rot = sq[:, :3].sum(1), sq[:, 3:].sum(1)
    if kind == "paper":
        return (trans + beta * rot).mean()
    return _safe_sqrt((trans + beta * rot) / sq.shape[1]).mean()


def flow_loss(recon: torch.Tensor, flow: torch.Tensor, kind: FlowLoss = "signed") -> torch.Tensor:
    """recon, flow (B, C, H, W) -> scalar per-pixel RMSLE (see the module docstring)."""
    diff = _log_flow(recon.float(), kind) - _log_flow(flow.float(), kind)
    return _safe_sqrt((diff**2).mean(1)).mean()


def total_loss(
    pose_pred: torch.Tensor,
    pose_true: torch.Tensor,
    recon: torch.Tensor | None,
    flow: torch.Tensor,
    *,
    pose_kind: PoseLoss,
    beta: float,
    flow_kind: FlowLoss | None,
    flow_weight: float | None,
) -> dict[str, torch.Tensor]:
    """``{"loss", "pose", "flow"}``: pose + flow_weight * flow; flow is 0 without a reconstruction (ST-VO,
    whose flow_kind and flow_weight are None)."""
    pose = pose_loss(pose_pred, pose_true, pose_kind, beta)
    if recon is None:
        return {"loss": pose, "pose": pose, "flow": pose.new_zeros(())}
    flow_term = flow_loss(recon, flow, flow_kind)
    return {"loss": pose + flow_weight * flow_term, "pose": pose, "flow": flow_term}


def _log_flow(u: torch.Tensor, kind: FlowLoss) -> torch.Tensor:
    if kind == "signed":
        return torch.sign(u) * torch.log1p(u.abs())
    if kind == "clipped":
        return torch.log1p(u.clamp_min(CLIP))
    raise ValueError(f"unknown flow loss {kind!r}; expected 'signed' or 'clipped'")


def _safe_sqrt(x: torch.Tensor) -> torch.Tensor:
    return torch.sqrt(x.clamp_min(TINY))
