"""mIoU against a direct computation; latency report structure (no timing assertions)."""

import numpy as np
import pytest
import torch

from gfexp.errors import UserError
from gfexp.eval.latency import measure_latency
from gfexp.eval.miou import ConfusionMatrix


def _direct_iou(preds, targets, c):
    p, t = np.concatenate([x.ravel() for x in preds]), np.concatenate([x.ravel() for x in targets])
    inter, union = np.sum((p == c) & (t == c)), np.sum((p == c) | (t == c))
    return inter / union if union else np.nan


def test_miou_matches_a_direct_computation_over_batches():
    g = torch.Generator().manual_seed(0)
    targets = [torch.randint(0, 6, (2, 8, 16), generator=g) for _ in range(3)]  # class 6 never present
    preds = [torch.where(torch.rand(t.shape, generator=g) < 0.7, t, torch.randint(0, 6, t.shape, generator=g))
             for t in targets]
    cm = ConfusionMatrix()
    for p, t in zip(preds, targets):
        cm.update(p, t)
    direct = [_direct_iou([p.numpy() for p in preds], [t.numpy() for t in targets], c) for c in range(7)]
    np.testing.assert_allclose(cm.iou(), direct)
    assert np.isnan(cm.iou()[6])
    assert cm.miou() == pytest.approx(np.nanmean(direct[1:]))
    assert cm.summary()["iou/vehicle"] == pytest.approx(direct[5])


def test_miou_takes_logits_and_checks_shapes():
    target = torch.tensor([[[1, 2], [3, 3]]])
    logits = torch.nn.functional.one_hot(target, 7).permute(0, 3, 1, 2).float()
    cm = ConfusionMatrix()
    cm.update(logits, target)
    assert cm.miou() == 1.0
    with pytest.raises(UserError, match="does not match"):
        cm.update(torch.zeros(1, 3, 3, dtype=torch.long), target)


def test_latency_report_counts_runs_and_records_the_machine():
    calls = []
    rep = measure_latency(lambda: calls.append(1), warmup=3, runs=7)
    assert len(calls) == 10 and rep.runs == 7 and len(rep.samples_ms) == 7
    assert rep.median_ms == pytest.approx(float(np.median(rep.samples_ms)))
    assert rep.p90_ms == pytest.approx(float(np.percentile(rep.samples_ms, 90)))
    assert rep.threads == torch.get_num_threads() and rep.device == "cpu" and rep.device_name
    with pytest.raises(UserError):
        measure_latency(lambda: None, runs=0)
