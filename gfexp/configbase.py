"""Base of every typed config block: strict (unknown keys are errors), frozen, hashable-ready.

Every component owns its block in its home module (data/config.py, models/config.py, train.py,
eval/config.py); `gfexp/config.py` composes them into the experiment config and turns pydantic's
errors into messages naming the file, the dotted key, the bad value and what is allowed.

Every block inherits three refusals from `Strict`: unknown keys, non-finite floats (`.inf`, `.nan`
are never a meaningful learning rate, weight or threshold) and booleans where a number is typed
(pydantic would read `seeds: [true, false]` as `[1, 0]`). Names that become paths are `SafeName`.

Where a default comes from is part of its field: `Field(128, json_schema_extra=cite("paper: §4.2 ..."))`
(`cite`, `SOURCE_KINDS`; read back by `gfexp.provenance`, shown by `gfexp plugins --params NAME`).
"""

from __future__ import annotations

import re
import types
import typing
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, ValidationInfo, field_validator

from gfexp.errors import UserError

# A name that becomes a file or folder name (a sweep's frozen list, a run folder): no separators,
# nothing hidden or relative ('.', '..'), nothing a shell or another filesystem mangles.
NAME_RULE = "1 to 100 of letters, digits, '.', '_', '-', not starting with '.'"
_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,99}")


def check_name(value: str) -> str:
    """`value` if it is a safe file name (`NAME_RULE`), else ValueError stating the rule."""
    if not isinstance(value, str) or not _NAME.fullmatch(value):
        raise ValueError(f"a name that becomes a path must be {NAME_RULE}")
    return value


SafeName = Annotated[str, AfterValidator(check_name)]

# Seeds: numpy takes 32 bits (`np.random.seed(seed % 2**32)` would make seeds 2^32 apart the same
# run) and `default_rng` no negative one; the training loop's generators take seed * 100003 + epoch.
SEED_LIMIT = 2**32
Seed = Annotated[int, Field(ge=0, lt=SEED_LIMIT)]
# Sizes: far above anything a CPU or a node trains on, far below what allocates without end.
MAX_SCENES = 1_000_000  # per split (gfexp.data.sources.synthetic.GeneratorConfig.scenes)
MAX_BATCH = 65_536
MAX_WORKERS = 256


# What a field's `source` may start with ("KIND: where, and why"): the GaussianFusion paper; the
# authors' released code (Say2L/GaussianFusion, cited as file@commit); another paper or codebase the
# default follows; a gfexp choice whose reason is recorded (a switch no paper has, a measurement of
# an issue, an implementation knob that changes no result); or a gfexp guess nothing states.
SOURCE_KINDS = ("paper", "released", "TransFuser", "NAVSIM", "DiffusionDrive", "GaussianFormer",
                "GaussianFormer-2", "BEVFormer", "Deformable DETR", "DAB-DETR", "Hydra-MDP", "nuPlan",
                "CARLA", "Bench2Drive", "gfexp", "gfexp guess")
_UNSET = object()


def cite(source: str, *, released: Any = _UNSET) -> dict[str, Any]:
    """The `json_schema_extra` of a config field: where its default comes from.

    Args:
        source: "KIND: detail", KIND one of `SOURCE_KINDS`; where the released code differs, the
            detail says so ("paper: §4.2, D = 128; released code uses 256 (gaussianfusion_config.py@1bdbbda)").
        released: the value the released code uses where it differs from the default and gfexp can
            set it; the `official` profile (sweeps/base/official.yaml) sets exactly these.

    Raises:
        ValueError: at import, for an unknown KIND or an empty detail.
    """
    kind, _, detail = source.partition(":")
    if kind not in SOURCE_KINDS or not detail.strip():
        raise ValueError(f"source must be 'KIND: detail' with KIND one of {', '.join(SOURCE_KINDS)}: {source!r}")
    extra: dict[str, Any] = {"source": source}
    if released is not _UNSET:
        extra["released"] = list(released) if isinstance(released, tuple) else released
    return extra


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_for_number(cls, value: Any, info: ValidationInfo) -> Any:
        if _bool_where_number(cls.model_fields[info.field_name].annotation, value):
            raise ValueError("a boolean is not a number")
        return value


class Component(Strict):
    """A registry entry chosen by name, with its own typed parameter block (checked by the entry)."""

    name: str
    params: dict[str, Any] = {}


def _bool_where_number(annotation: Any, value: Any) -> bool:
    """True when `value` holds a bool (itself, or in its lists and mapping values) where the
    field's type admits int or float but neither bool nor Any; nested models check themselves."""
    leaves = _leaf_types(annotation)
    if not leaves & {int, float} or leaves & {bool, Any} or any(
            isinstance(t, type) and issubclass(t, BaseModel) for t in leaves):
        return False
    return _holds_bool(value)


def _leaf_types(annotation: Any) -> set:
    args = typing.get_args(annotation)
    if annotation is Any or (isinstance(annotation, type) and not args):
        return {annotation}
    return set().union(*(_leaf_types(a) for a in args)) if args else set()


def _holds_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    if isinstance(value, dict):
        value = value.values()
    elif not isinstance(value, (list, tuple)):
        return False
    return any(_holds_bool(v) for v in value)


# ---- pydantic errors -> UserError ---------------------------------------------------------------
# The one converter: every block and every component's params is validated through `parse_block`
# (or `user_error_from` where the caller validates itself), so all of them name a bad key the same way.


def parse_block(model: type[BaseModel], values: dict | None, *, key: str | None = None,
                file: str | None = None):
    """`model` validated from `values` (None: all defaults); a bad value is a UserError naming the
    dotted key under `key` (`model.fusion.params`), the value and what is allowed."""
    try:
        return model.model_validate(values or {})
    except ValidationError as exc:
        raise user_error_from(exc, model, file=file, prefix=key.split(".") if key else None) from None



def user_error_from(exc: ValidationError, model: type[BaseModel] | None, *, file: str | None,
                    prefix: list[str] | None = None) -> UserError:
    """Turn pydantic's first error into a UserError with dotted key, value and allowed values."""
    # An unknown key usually explains the other errors (a misspelt key leaves its field missing).
    errors = sorted(exc.errors(), key=lambda e: e["type"] != "extra_forbidden")
    first = errors[0]
    loc = [str(p) for p in first["loc"]]
    key = dotted_key((prefix or []) + list(first["loc"]))
    rest = "".join(f"\n  also: {dotted_key(e['loc'])}: {e['msg']}" for e in errors[1:])
    details = rest.lstrip("\n") or None
    if first["type"] == "extra_forbidden":
        allowed = _fields_at(model, loc[:-1]) if model else None
        return UserError("unknown key", file=file, key=key, value=loc[-1], allowed=allowed,
                         details=details)
    allowed = _allowed_at(model, loc) if model else None
    return UserError(first["msg"], file=file, key=key, value=first.get("input"), allowed=allowed,
                     details=details)


def dotted_key(loc) -> str:
    """('metrics', 0, 'goal') -> 'metrics[0].goal'."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _model_at(model: type[BaseModel], loc: list[str]) -> type[BaseModel] | None:
    """The pydantic model class reached by following field names in `loc`, or None."""
    for part in loc:
        if isinstance(part, int) or str(part).isdigit():
            continue  # a list index: the element's model is the list's item model
        field = model.model_fields.get(part)
        if field is None:
            return None
        sub = _model_in(field.annotation)
        if sub is None:
            return None
        model = sub
    return model


def _model_in(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        sub = _model_in(arg)
        if sub is not None:
            return sub
    return None


def _fields_at(model: type[BaseModel], loc: list[str]) -> list[str] | None:
    sub = _model_at(model, loc)
    return list(sub.model_fields) if sub is not None else None


def _allowed_at(model: type[BaseModel], loc: list[str]) -> list[str] | None:
    """Allowed values of a Literal field, else the field's type written out, else None."""
    parent = _model_at(model, loc[:-1]) if loc else None
    field = parent.model_fields.get(loc[-1]) if parent is not None else None
    if field is None:
        return None
    ann = field.annotation
    literals = _literals(ann)
    if literals:
        return literals
    return [_type_name(ann)]


def _literals(annotation: Any) -> list[Any]:
    if typing.get_origin(annotation) is Literal:
        return list(typing.get_args(annotation))
    out: list[Any] = []
    for arg in typing.get_args(annotation):
        out += _literals(arg)
    return out


def _type_name(annotation: Any) -> str:
    """A type as it is written in code (`dict[str, float] | None`), constraints left out."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Annotated:
        return _type_name(args[0])
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in args)
    if args and origin is not Literal:
        return f"{getattr(origin, '__name__', origin)}[{', '.join(map(_type_name, args))}]"
    if annotation is type(None):
        return "None"
    if annotation is Ellipsis:
        return "..."
    if isinstance(annotation, type):
        return annotation.__name__
    return str(annotation).replace("typing.", "")
