"""Typed, frozen configuration objects, validated once at the edge.

Every configuration class in the package derives from :class:`Frozen`: unknown keys are
rejected, values are validated, and instances cannot be mutated. :func:`load` reads a JSON
file into one of them and turns a validation failure into a single
:class:`~platoonmpc.errors.ConfigError` naming the offending field and the allowed range.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

from .errors import ConfigError

T = TypeVar("T", bound="Frozen")


class Frozen(BaseModel):
    """Base of all configuration: frozen, strict about unknown keys."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)

    def replace(self: T, **changes: Any) -> T:
        """Return a validated copy with ``changes`` applied (nested dicts merge)."""
        data = self.model_dump()
        deep_merge(data, changes)
        return build(type(self), data)


def deep_merge(base: dict, changes: dict) -> None:
    """Merge ``changes`` into ``base`` in place; nested dicts merge key by key."""
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            deep_merge(base[key], value)
        else:
            base[key] = value


def format_validation_error(cls: type, err: ValidationError) -> str:
    """One line per problem: ``Class.field.sub: message (got value)``."""
    lines = []
    for e in err.errors():
        loc = ".".join(str(p) for p in e["loc"]) or "<root>"
        got = e.get("input")
        got_s = "" if isinstance(got, dict) else f" (got {got!r})"
        lines.append(f"{cls.__name__}.{loc}: {e['msg']}{got_s}")
    return "; ".join(lines)


def build(cls: type[T], data: dict[str, Any]) -> T:
    """Validate ``data`` into ``cls``; raise :class:`ConfigError` naming the field."""
    try:
        return cls.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(cls, err)) from None


def load(cls: type[T], path: str | Path) -> T:
    """Read a JSON file into ``cls`` (see :func:`build`)."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except json.JSONDecodeError as err:
        raise ConfigError(f"{path}: not valid JSON (line {err.lineno}: {err.msg})") from None
    return build(cls, data)
