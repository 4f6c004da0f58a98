"""Semantic BEV map mIoU, accumulated over a split with a confusion matrix.

IoU_c = TP_c / (TP_c + FP_c + FN_c) per class on the target grid (contract `bev_semantic`,
classes 0..6); the map mIoU is the mean over the foreground classes 1..6 (road, walkway,
centerline, static object, vehicle, pedestrian), as the paper's "map mIoU" column. A class that
never appears in either prediction or target over the whole split has no IoU (NaN) and is left
out of the mean; `miou` is NaN when no class qualifies.
"""

from __future__ import annotations

import numpy as np
import torch

from gfexp.data.contract import BEV_CLASSES, NUM_BEV_CLASSES
from gfexp.errors import UserError

FOREGROUND = tuple(range(1, NUM_BEV_CLASSES))


class ConfusionMatrix:
    """Counts [C, C] of (target row, predicted column) over every cell seen."""

    def __init__(self, num_classes: int = NUM_BEV_CLASSES):
        self.num_classes = num_classes
        self.counts = np.zeros((num_classes, num_classes), dtype=np.int64)

    def update(self, prediction: torch.Tensor, target: torch.Tensor) -> None:
        """Add a batch.

        Args:
            prediction: [B, Hb, Wb] class indices, or [B, C, Hb, Wb] logits / probabilities (argmax).
            target: [B, Hb, Wb] class indices.
        """
        if prediction.dim() == target.dim() + 1:
            prediction = prediction.argmax(1)
        if prediction.shape != target.shape:
            raise UserError(f"map prediction {tuple(prediction.shape)} does not match the target "
                            f"{tuple(target.shape)}", key="bev_semantic")
        p = prediction.reshape(-1).long().cpu()
        t = target.reshape(-1).long().cpu()
        c = self.num_classes
        if (t.min() < 0 or t.max() >= c) if t.numel() else False:
            raise UserError(f"target classes must be in 0..{c - 1}", key="bev_semantic")
        self.counts += torch.bincount(t * c + p.clamp(0, c - 1), minlength=c * c).reshape(c, c).numpy()

    def iou(self) -> np.ndarray:
        """[C] IoU per class (NaN where the class is absent from both prediction and target)."""
        tp = np.diag(self.counts).astype(float)
        union = self.counts.sum(0) + self.counts.sum(1) - tp
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(union > 0, tp / union, np.nan)

    def miou(self, classes=FOREGROUND) -> float:
        vals = self.iou()[list(classes)]
        return float(np.nanmean(vals)) if np.isfinite(vals).any() else float("nan")

    def summary(self) -> dict:
        """{"miou": mean over 1..6, "iou/<class>": per class} as plain floats."""
        out = {"miou": self.miou()}
        out.update({f"iou/{name}": float(v) for name, v in zip(BEV_CLASSES, self.iou())})
        return out
