"""Base of every typed config block: strict (unknown keys are errors), frozen, hashable-ready.

Every component owns its block in its home module (data/config.py, models/config.py, train.py,
eval/config.py); `gfexp/config.py` composes them into the experiment config and turns pydantic's
errors into messages naming the file, the dotted key, the bad value and what is allowed.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Component(Strict):
    """A registry entry chosen by name, with its own typed parameter block (checked by the entry)."""

    name: str
    params: dict[str, Any] = {}
