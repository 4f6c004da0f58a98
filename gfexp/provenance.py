"""Where each config default comes from, read back from its field (`gfexp.configbase.cite`).

    rows = param_rows(GaussianParams)     # [ParamRow(key, type, default, allowed, source, released)]
    unsourced(GaussianParams)             # names of the fields without a source (should be none)
    block_model("model.map_params")       # a config block that is not a registry entry

Every field of every registered component's `Params` and of the blocks in `BLOCKS` carries a
`source` "KIND: detail" (KIND in `SOURCE_KINDS`) and, where the authors' released code uses
another value that gfexp can set, `released` (the `official` profile sets exactly those).
`gfexp plugins --params NAME` prints these rows.
"""

from __future__ import annotations

import importlib
import typing
from dataclasses import dataclass
from typing import Any

import annotated_types as at
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

from gfexp.configbase import SOURCE_KINDS

NOT_RELEASED = "-"  # `released` of a field whose released-code value is the default (or has none)

# Config blocks with sources that are not registry entries: dotted key -> "module:Model".
BLOCKS = {
    "model.map_params": "gfexp.models.heads.bev_map:MapLossParams",
    "model.agent_params": "gfexp.models.heads.agents:AgentHeadParams",
    "train": "gfexp.train_config:TrainConfig",
    "data.filter": "gfexp.data.filter:SceneFilter",
    "data.sensors.lidar": "gfexp.world.lidar:LidarConfig",
    "data.sensors.cameras": "gfexp.world.camera:CameraRig",
    "data.sensors.cameras.views[]": "gfexp.world.camera:CameraView",
    "eval.closed_loop": "gfexp.eval.config:ClosedLoopConfig",
    "eval.closed_loop.penalties": "gfexp.eval.config:Penalties",
}


@dataclass(frozen=True)
class ParamRow:
    """One field: its key, type, default, allowed values, source and released-code value."""

    key: str
    type: str
    default: Any
    allowed: str
    source: str | None
    released: Any = NOT_RELEASED

    def as_json(self) -> dict[str, Any]:
        out = {"key": self.key, "type": self.type, "default": self.default, "allowed": self.allowed,
               "source": self.source, "kind": source_kind(self.source)}
        if self.released is not NOT_RELEASED:
            out["released"] = self.released
        return out


def block_model(key: str) -> type[BaseModel]:
    """The pydantic model of a config block in `BLOCKS` (imported on demand: some need torch)."""
    module, name = BLOCKS[key].split(":")
    return getattr(importlib.import_module(module), name)


def extra_of(field: FieldInfo) -> dict[str, Any]:
    extra = field.json_schema_extra
    return extra if isinstance(extra, dict) else {}


def source_kind(source: str | None) -> str | None:
    """"paper: §4.2 ..." -> "paper"; None when the source is missing or its kind unknown."""
    if not source:
        return None
    kind = source.partition(":")[0]
    return kind if kind in SOURCE_KINDS else None


def unsourced(model: type[BaseModel]) -> list[str]:
    """Fields of `model` whose source is missing or does not start with a known kind."""
    return [name for name, f in model.model_fields.items() if source_kind(extra_of(f).get("source")) is None]


def param_rows(model: type[BaseModel]) -> list[ParamRow]:
    """One row per field of `model`, in declaration order."""
    from gfexp.configbase import _type_name  # the type as it is written in code

    rows = []
    for name, f in model.model_fields.items():
        extra = extra_of(f)
        default = "(required)" if f.default is PydanticUndefined else _plain(f.default)
        rows.append(ParamRow(key=name, type=_type_name(f.annotation), default=default, allowed=allowed_values(f),
                             source=extra.get("source"), released=extra.get("released", NOT_RELEASED)))
    return rows


def allowed_values(field: FieldInfo) -> str:
    """'one of a, b' for a Literal, else the numeric bounds ('>= 1, <= 5'), else ''."""
    literals = _literals(field.annotation)
    if literals:
        return "one of " + ", ".join(map(str, literals))
    parts = [f"{sign} {getattr(item, attr)}" for item in field.metadata for cls, (sign, attr) in _BOUNDS.items()
             if isinstance(item, cls)]
    return ", ".join(parts)


_BOUNDS = {at.Ge: (">=", "ge"), at.Gt: (">", "gt"), at.Le: ("<=", "le"), at.Lt: ("<", "lt"),
           at.MinLen: ("length >=", "min_length"), at.MaxLen: ("length <=", "max_length")}


def _literals(annotation: Any) -> list[Any]:
    if typing.get_origin(annotation) is typing.Literal:
        return list(typing.get_args(annotation))
    return [v for arg in typing.get_args(annotation) for v in _literals(arg)]


def _plain(value: Any) -> Any:
    """A default as YAML would write it: models as dicts, tuples as lists."""
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value
