"""A frozen, strict pydantic base whose range errors name the field and the whole allowed range.

Pydantic's own message for ``Field(ge=1, le=64)`` names one bound ("greater than or equal to
1"); users need both, so every config model in the project derives from :class:`FrozenModel`.
"""

from __future__ import annotations

from typing import Any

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
        try:
            return handler(value)
        except ValidationError as exc:
            name = info.field_name or "value"
            field = cls.model_fields.get(name)
            allowed = range_text(field.metadata) if field is not None else None
            if allowed is None or not all(e["type"] in _RANGE_ERRORS for e in exc.errors()):
                raise
            raise ValueError(f"{name} must be {allowed}, got {value!r}") from None
