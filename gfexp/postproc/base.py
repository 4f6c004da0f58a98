"""Post-processors: applied to a planner's trajectories before scoring (`gfexp eval --postproc NAME`)."""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch

from gfexp.errors import UserError


class PostProcessor(ABC):
    """Maps plans to plans. Constructed with keyword-only parameters (the `params` block)."""

    @abstractmethod
    def __call__(self, trajectory: torch.Tensor, status: torch.Tensor) -> torch.Tensor:
        """trajectory [B, 8, 3] (x, y, heading, ego frame), status [B, 8] -> trajectory [B, 8, 3]."""

    @classmethod
    def from_config(cls, params: dict | None = None) -> "PostProcessor":
        try:
            return cls(**(params or {}))
        except TypeError as exc:
            raise UserError(f"bad parameters: {exc}", key="postproc.params", value=params) from None


def build_postproc(name: str | None, params: dict | None = None) -> PostProcessor | None:
    """The registered post-processor `name` (None -> no post-processing)."""
    from gfexp.registry import POSTPROC

    if name is None:
        return None
    return POSTPROC.get(name, key="eval.postproc").from_config(params)
