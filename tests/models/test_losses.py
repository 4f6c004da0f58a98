"""Loss functions against hand-computed values."""

import math

import pytest
import torch

from gfexp.models.losses import (agent_loss, hungarian_match, lovasz_grad, lovasz_softmax,
                                 nll_from_log_probs, sigmoid_focal_loss)


def test_focal_loss_hand_computed():
    # logit 0 -> p = 0.5: positive 0.25 * 0.5^2 * ln 2, negative 0.75 * 0.5^2 * ln 2.
    # logit ln 3 -> p = 0.75 on a positive: 0.25 * 0.25^2 * ln(4/3).
    logits = torch.tensor([0.0, 0.0, math.log(3.0)])
    targets = torch.tensor([1.0, 0.0, 1.0])
    expected = (0.25 * 0.25 * math.log(2) + 0.75 * 0.25 * math.log(2) + 0.25 * 0.0625 * math.log(4 / 3)) / 3
    assert sigmoid_focal_loss(logits, targets).item() == pytest.approx(expected, rel=1e-6)


def test_focal_loss_gamma_zero_is_weighted_bce():
    logits = torch.tensor([2.0, -1.0])
    targets = torch.tensor([1.0, 0.0])
    got = sigmoid_focal_loss(logits, targets, gamma=0.0, alpha=0.5)
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, targets)
    assert got.item() == pytest.approx(0.5 * bce.item(), rel=1e-6)


def test_lovasz_grad_hand_computed():
    # fg sorted [0, 1, 0]: J = [1/2, 1, 1] -> increments [1/2, 1/2, 0]
    assert lovasz_grad(torch.tensor([0.0, 1.0, 0.0])).tolist() == pytest.approx([0.5, 0.5, 0.0])
    # fg sorted [1, 0, 1]: J = [1/2, 2/3, 1] -> [1/2, 1/6, 1/3]
    assert lovasz_grad(torch.tensor([1.0, 0.0, 1.0])).tolist() == pytest.approx([0.5, 1 / 6, 1 / 3])


def _probs(p1):
    p1 = torch.tensor(p1)
    return torch.stack([1 - p1, p1])[None, :, None, :]  # [1, 2, 1, N]


def test_lovasz_softmax_hand_computed():
    # 3 pixels, labels [1, 1, 0], p(class 1) = [0.9, 0.4, 0.2].
    # class 0: errors [0.1, 0.6, 0.2] sorted (0.6, 0.2, 0.1) with fg (0, 1, 0): 0.6/2 + 0.2/2 = 0.4
    # class 1: errors [0.1, 0.6, 0.2] sorted with fg (1, 0, 1): 0.6/2 + 0.2/6 + 0.1/3 = 0.36667
    loss = lovasz_softmax(_probs([0.9, 0.4, 0.2]), torch.tensor([[[1, 1, 0]]]))
    assert loss.item() == pytest.approx((0.4 + 0.3 + 0.2 / 6 + 0.1 / 3) / 2, rel=1e-6)


def test_lovasz_softmax_on_hard_predictions_is_one_minus_iou():
    # prediction [1, 0, 0] vs labels [1, 1, 0]: IoU(class 0) = 1/2, IoU(class 1) = 1/2
    loss = lovasz_softmax(_probs([1.0, 0.0, 0.0]), torch.tensor([[[1, 1, 0]]]))
    assert loss.item() == pytest.approx(0.5, abs=1e-6)
    perfect = lovasz_softmax(_probs([1.0, 1.0, 0.0]), torch.tensor([[[1, 1, 0]]]))
    assert perfect.item() == pytest.approx(0.0, abs=1e-7)


def test_lovasz_softmax_skips_absent_classes():
    probs = torch.tensor([0.7, 0.2, 0.1])[None, :, None, None]  # 1 pixel, 3 classes
    loss = lovasz_softmax(probs, torch.tensor([[[0]]]))
    assert loss.item() == pytest.approx(0.3, rel=1e-6)  # only class 0 counts: error 1 - 0.7
    assert lovasz_softmax(probs, torch.tensor([[[0]]]), classes="all").item() == pytest.approx(
        (0.3 + 0.2 + 0.1) / 3, rel=1e-6)


def test_nll_from_log_probs():
    p = torch.tensor([0.2, 0.5, 0.3])[None, :, None, None]
    assert nll_from_log_probs(p.log(), torch.tensor([[[1]]])).item() == pytest.approx(-math.log(0.5))


def _agents():
    gt = torch.zeros(1, 4, 5)
    gt[0, 0] = torch.tensor([10.0, 2.0, 0.1, 4.5, 1.8])
    gt[0, 1] = torch.tensor([-5.0, 8.0, 1.0, 4.0, 2.0])
    mask = torch.tensor([[True, True, False, False]])
    return gt, mask


def test_hungarian_recovers_a_permutation():
    gt, mask = _agents()
    pred = torch.zeros(1, 4, 5)
    pred[0, 3] = gt[0, 0]
    pred[0, 1] = gt[0, 1]
    logits = torch.tensor([[-8.0, 8.0, -8.0, 8.0]])
    (q, g), = hungarian_match(pred, logits, gt, mask)
    pairs = dict(zip(g.tolist(), q.tolist()))
    assert pairs[0] == 3 and pairs[1] == 1


def test_agent_loss_hand_computed():
    gt, mask = _agents()
    pred = torch.zeros(1, 4, 5)
    pred[0, 0] = gt[0, 0] + torch.tensor([1.0, 0.0, 0.0, 0.5, 0.0])  # L1 1.5
    pred[0, 1] = gt[0, 1]
    logits = torch.zeros(1, 4)  # BCE ln 2 for every matched query
    terms = agent_loss(pred, logits, gt, mask)
    assert terms["agent_box"].item() == pytest.approx(1.5 / 2, rel=1e-6)  # sum over boxes / 2 GT
    assert terms["agent_cls"].item() == pytest.approx(math.log(2), rel=1e-6)
