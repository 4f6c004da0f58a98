"""The `train:` block of an experiment config (torch-free, so reading a config imports no torch)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from gfexp.configbase import MAX_BATCH, MAX_WORKERS, Seed, Strict, cite


P42 = "paper: §4.2"
DD = "DiffusionDrive transfuser_agent.py get_coslr_optimizers"  # docs/reference.md §1.6
R_AGENT = "gaussianfusion_agent.py@1bdbbda get_optimizers"  # the released code's recipe (docs/reference.md §8.1)
R_TRAIN = "navsim/planning/script/config/training/default_training.yaml@1bdbbda"


class TrainConfig(Strict):
    """The `train:` block. Defaults are the paper's, else DiffusionDrive's (whose optimiser the paper
    matches); each field's `source` says which, and `released` the released code's value where it
    differs (the `official` profile's training recipe; its Adam is AdamW with weight decay 0)."""

    epochs: int = Field(50, ge=1, json_schema_extra=cite(
        f"{P42}, 50 epochs; released code: max_epochs 30 ({R_TRAIN})", released=30))
    batch_size: int = Field(64, ge=1, le=MAX_BATCH, json_schema_extra=cite(
        "DiffusionDrive: 64 per GPU x 8 GPUs (default_training.yaml; the paper gives none); released code: 16 per "
        f"GPU, ResNet34 ({R_TRAIN}; 8 at a6a3c89)", released=16))
    lr: float = Field(6e-4, gt=0, json_schema_extra=cite(
        f"{P42}, max lr 6e-4 (as DiffusionDrive); released code: Adam at 1e-4 ({R_AGENT}; lr in "
        "navsim/planning/script/config/common/agent/gaussianfusion_agent.yaml@8195ebc)", released=1e-4))
    weight_decay: float = Field(1e-4, ge=0, json_schema_extra=cite(
        f"{P42}, AdamW weight decay 1e-4; released code: Adam, none ({R_AGENT})", released=0.0))
    warmup_epochs: int = Field(3, ge=0, json_schema_extra=cite(
        f"DiffusionDrive: WarmupCosLR's 3 warm-up epochs ({DD}; §4.2 names cosine decay only); released code: no "
        f"scheduler ({R_AGENT})", released=0))
    min_lr: float = Field(1e-6, ge=0, json_schema_extra=cite(
        f"DiffusionDrive: min lr 1e-6 ({DD}); released code: constant lr, min_lr = lr ({R_AGENT})", released=1e-4))
    # After the joint epochs, this many more train the planning head alone on the frozen rest (in eval
    # mode, no map), its lr on a fresh cosine from `lr` to `min_lr`. A head trained with its features
    # lags them: gaussian + mlp's trained head plans 0.78 m off the expert at the small scale, one
    # trained on its frozen final features 0.43 m (results/learning/frozen_probe.json, issue 8).
    head_epochs: int = Field(0, ge=0, json_schema_extra=cite(
        "gfexp: 0, the paper trains everything jointly; > 0 is gfexp's issue-8 option (decoupled head "
        "re-training, as classifier re-training in long-tailed recognition)"))
    grad_clip: float | None = Field(None, gt=0, json_schema_extra=cite(
        f"NAVSIM: no gradient clipping (DiffusionDrive alike; released code: gradient_clip_val 0, {R_TRAIN})"))
    amp: bool = Field(True, json_schema_extra=cite(
        "DiffusionDrive: 16-mixed precision (autocast on CUDA, ignored on CPU); released code: precision 32 "
        f"({R_TRAIN})", released=False))
    amp_dtype: Literal["bfloat16", "float16"] = Field("bfloat16", json_schema_extra=cite(
        "gfexp: bfloat16 needs no GradScaler; float16 adds one"))
    image_lr_mult: float = Field(0.5, gt=0, json_schema_extra=cite(
        f"DiffusionDrive: image encoder at lr x 0.5 ({DD}); released code: one lr for all ({R_AGENT})",
        released=1.0))
    max_steps_per_epoch: int | None = Field(None, ge=1, json_schema_extra=cite(
        "gfexp: a cap for smoke runs; None trains on every batch"))
    seed: Seed = Field(0, json_schema_extra=cite("gfexp: the training seed (sweeps set their own); 0 <= seed < 2^32"))
    num_workers: int = Field(0, ge=0, le=MAX_WORKERS, json_schema_extra=cite(
        "gfexp: loader processes; changes no result"))
    checkpoint_every: int = Field(1, ge=1, json_schema_extra=cite(
        "gfexp: epochs between checkpoints (the last epoch always saves); changes no result"))
    # Curves (gfexp/tracking.py): scalars.csv always; the others when their package imports.
    # Neither changes results, so neither is part of a run's id (sweep.NON_SEMANTIC_KEYS).
    trackers: list[Literal["csv", "tensorboard", "mlflow"]] = Field(["csv", "tensorboard"], json_schema_extra=cite(
        "gfexp: scalars.csv always; TensorBoard and MLflow when their package imports; changes no result"))
    log_every: int = Field(1, ge=1, json_schema_extra=cite(
        "gfexp: steps between per-step scalars (per-epoch ones: every epoch); changes no result"))
