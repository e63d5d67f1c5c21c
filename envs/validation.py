"""A frozen, strict pydantic base whose range errors name the field and the whole allowed range.

Pydantic's own message for ``Field(ge=1, le=64)`` names one bound ("greater than or equal to
1"); users need both, so every config model in the project derives from :class:`FrozenModel`.
"""

from __future__ import annotations

from types import UnionType
from typing import Annotated, Any, Union, get_args, get_origin

import annotated_types as at
from pydantic import BaseModel, ConfigDict, ValidationError, ValidationInfo, field_validator
from pydantic_core.core_schema import ValidatorFunctionWrapHandler

_RANGE_ERRORS = {"greater_than", "greater_than_equal", "less_than", "less_than_equal"}


def range_text(metadata: list[Any]) -> str | None:
    """Describe the bounds in a field's metadata, e.g. ``between 1 and 64`` or ``> 0``."""
    lo: Any = None
    hi: Any = None
    lo_open = hi_open = False
    for item in metadata:
        if isinstance(item, at.Ge):
            lo = item.ge
        elif isinstance(item, at.Gt):
            lo, lo_open = item.gt, True
        elif isinstance(item, at.Le):
            hi = item.le
        elif isinstance(item, at.Lt):
            hi, hi_open = item.lt, True
    if lo is None and hi is None:
        return None
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '>='} {_num(lo)}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '<='} {_num(hi)}")
    if len(parts) == 2 and not (lo_open or hi_open):
        return f"between {_num(lo)} and {_num(hi)}"
    return " and ".join(parts)


def _plain(annotation: Any) -> Any:
    """The type under ``Annotated[...]`` and ``| None``; None where it is a union of more."""
    if get_origin(annotation) is Annotated:
        annotation = get_args(annotation)[0]
    options = [a for a in get_args(annotation) if a is not type(None)]
    if get_origin(annotation) in (Union, UnionType):
        return _plain(options[0]) if len(options) == 1 else None
    return annotation


def _scalar_kind(annotation: Any) -> str | None:
    """``"bool"`` or ``"number"`` for a field typed as one."""
    plain = _plain(annotation)
    if plain is bool:
        return "bool"
    return "number" if plain in (int, float) else None


def refuse_coercion(name: str, annotation: Any, value: Any) -> None:
    """Refuse what pydantic's lax mode would turn into a bool or a number but JSON Schema
    calls another type: ``1`` or ``"yes"`` for a bool, ``true`` or ``"5"`` for a number, in
    a field or in the items of a list or tuple field.  The schema that clients read (the
    control plane's OpenAPI) is then what is enforced."""
    plain = _plain(annotation)
    if get_origin(plain) in (list, tuple) and isinstance(value, list | tuple):
        items = [a for a in get_args(plain) if a is not Ellipsis]
        if len(items) == 1:
            for i, item in enumerate(value):
                refuse_coercion(f"{name}[{i}]", items[0], item)
        return
    kind = _scalar_kind(plain)
    if kind == "bool" and isinstance(value, int | float | str) and not isinstance(value, bool):
        raise ValueError(f"{name} must be true or false, got {value!r}")
    if kind == "number" and isinstance(value, bool | str):
        raise ValueError(f"{name} must be a number, got {value!r}")


def _num(x: Any) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


class FrozenModel(BaseModel):
    """Immutable config model: unknown fields are refused, range errors name the range."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    @field_validator("*", mode="wrap")
    @classmethod
    def _name_the_range(
        cls, value: Any, handler: ValidatorFunctionWrapHandler, info: ValidationInfo
    ) -> Any:
        name = info.field_name or "value"
        field = cls.model_fields.get(name)
        if field is not None:
            refuse_coercion(name, field.annotation, value)
        try:
            return handler(value)
        except ValidationError as exc:
            allowed = range_text(field.metadata) if field is not None else None
            if allowed is None or not all(e["type"] in _RANGE_ERRORS for e in exc.errors()):
                raise
            raise ValueError(f"{name} must be {allowed}, got {value!r}") from None


def _kind_required(schema: dict[str, Any]) -> None:
    required = schema.setdefault("required", [])
    if "kind" not in required:
        required.insert(0, "kind")


class KindModel(FrozenModel):
    """A FrozenModel that a union picks by its ``kind``: the union reads ``kind`` from what
    is sent, so the JSON schema marks it required (the Python default stays)."""

    model_config = ConfigDict(json_schema_extra=_kind_required)
