"""Losses against values computed by hand: both pose losses, both flow losses, the total, gradients."""

from __future__ import annotations

import math

import pytest
import torch

from pipeline.models.losses import flow_loss, pose_loss, total_loss

PRED = torch.tensor([[1.0, 2.0, 3.0, 0.1, 0.2, 0.3], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
TRUE = torch.tensor([[1.0, 1.0, 1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0, 0.0, 0.1]])
# errors: sample 0 t (0, 1, 2), theta (0.1, 0.2, 0.3); sample 1 t (-1, 0, 0), theta (0, 0, -0.1)
T2, R2 = (5.0, 1.0), (0.14, 0.01)  # squared norms per sample


def test_paper_pose_loss():
    expected = ((T2[0] + 20 * R2[0]) + (T2[1] + 20 * R2[1])) / 2  # (7.8 + 1.2) / 2
    assert pose_loss(PRED, TRUE, "paper", 20.0).item() == pytest.approx(4.5, rel=1e-6)
    assert expected == pytest.approx(4.5)
    assert pose_loss(PRED, TRUE, "paper", beta=1.0).item() == pytest.approx((5.14 + 1.01) / 2, rel=1e-6)


def test_published_pose_loss():
    # per sample sqrt(mean over 6 components of w e^2), w = 1 translation, 50 rotation
    expected = (math.sqrt((T2[0] + 50 * R2[0]) / 6) + math.sqrt((T2[1] + 50 * R2[1]) / 6)) / 2
    assert pose_loss(PRED, TRUE, "published", 50.0).item() == pytest.approx(expected, rel=1e-6)
    assert expected == pytest.approx((math.sqrt(2.0) + math.sqrt(0.25)) / 2)


def test_pose_loss_quaternion_targets():
    pred = torch.tensor([[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]])
    true = torch.tensor([[0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]])
    assert pose_loss(pred, true, "paper", 20.0).item() == pytest.approx(1 + 20 * 2)
    assert pose_loss(pred, true, "published", 50.0).item() == pytest.approx(math.sqrt((1 + 50 * 2) / 7), rel=1e-6)


def test_signed_flow_loss():
    recon = torch.zeros(1, 2, 1, 2)
    flow = torch.tensor([[[[math.e - 1, -(math.e**2 - 1)]], [[0.0, 0.0]]]])  # (1, 2, 1, 2)
    # pixel 0: log errors (1, 0) -> sqrt(1/2); pixel 1: (-2, 0) -> sqrt(2)
    expected = (math.sqrt(0.5) + math.sqrt(2.0)) / 2
    assert flow_loss(recon, flow).item() == pytest.approx(expected, rel=1e-6)
    assert flow_loss(-recon, -flow).item() == pytest.approx(expected, rel=1e-6)  # odd: sign-symmetric


def test_clipped_flow_loss_ignores_negative_flow():
    recon = torch.zeros(1, 2, 1, 2)
    flow = torch.tensor([[[[math.e - 1, -(math.e**2 - 1)]], [[0.0, 0.0]]]])
    # clipped at 1e-7: pixel 0 error log(e) - log(1 + 1e-7) ~ 1 in u; pixel 1 both clip to 1e-7: 0
    expected = math.sqrt((1 - math.log1p(1e-7)) ** 2 / 2) / 2
    assert flow_loss(recon, flow, "clipped").item() == pytest.approx(expected, rel=1e-6)
    with pytest.raises(ValueError, match="unknown flow loss"):
        flow_loss(recon, flow, "huber")


def test_total_loss_and_stvo():
    recon = torch.zeros(1, 2, 1, 2)
    flow = torch.tensor([[[[math.e - 1, 0.0]], [[0.0, 0.0]]]])
    pose_pred, pose_true = PRED[:1], TRUE[:1]
    terms = total_loss(pose_pred, pose_true, recon, flow, pose_kind="paper", beta=20.0, flow_kind="signed", flow_weight=0.5)
    assert terms["pose"].item() == pytest.approx(7.8, rel=1e-6)
    assert terms["flow"].item() == pytest.approx(math.sqrt(0.5) / 2, rel=1e-6)
    assert terms["loss"].item() == pytest.approx(7.8 + 0.5 * math.sqrt(0.5) / 2, rel=1e-6)
    stvo = total_loss(pose_pred, pose_true, None, flow, pose_kind="paper", beta=20.0, flow_kind=None, flow_weight=None)
    assert stvo["flow"].item() == 0.0 and stvo["loss"].item() == pytest.approx(7.8, rel=1e-6)


def test_gradients_finite_at_zero_error():
    recon = torch.zeros(1, 2, 3, 3, requires_grad=True)
    flow_loss(recon, torch.zeros(1, 2, 3, 3)).backward()
    assert torch.isfinite(recon.grad).all() and torch.count_nonzero(recon.grad) == 0
    pred = TRUE.clone().requires_grad_()
    pose_loss(pred, TRUE, "published", 50.0).backward()
    assert torch.isfinite(pred.grad).all()


def test_half_precision_inputs_are_computed_in_float32():
    loss = pose_loss(PRED.half(), TRUE.half(), "paper", 20.0)
    assert loss.dtype == torch.float32
    assert loss.item() == pytest.approx(4.5, rel=1e-3)
    with pytest.raises(ValueError, match="unknown pose loss"):
        pose_loss(PRED, TRUE, "l1", 20.0)
