"""The one error type of the config, and pydantic's ValidationError translated into it.

Each message names the field's dotted path (``learner.lr_actor``) and what it allows; several errors are joined.
"""

from __future__ import annotations

import re
from typing import Any

from pydantic import BaseModel, ValidationError


class ConfigError(ValueError):
    """A config value is invalid; the message names the dotted path and what is allowed."""


_KINDS = {
    "bool_type": "must be true or false", "int_type": "must be an integer", "int_from_float": "must be an integer",
    "float_type": "must be a finite number", "finite_number": "must be a finite number",
    "string_type": "must be a string", "tuple_type": "must be a list", "model_type": "must be a section (mapping)",
}  # fmt: skip
_BOUNDS = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}


def _dotted(loc: tuple[Any, ...]) -> str:
    return "".join(f"[{part}]" if isinstance(part, int) else f".{part}" for part in loc).lstrip(".")


def _range(model: type[BaseModel] | None, name: Any) -> str:
    """``in [0, 1]`` / ``in (0, 1]`` for a field bounded on both sides, else "" (the one violated bound is named)."""
    field = model.model_fields.get(name) if model is not None and isinstance(name, str) else None
    bounds = {a: getattr(m, a) for m in (field.metadata if field else ()) for a in ("ge", "gt", "le", "lt")
              if getattr(m, a, None) is not None}  # fmt: skip
    lo = ("[", bounds["ge"]) if "ge" in bounds else ("(", bounds["gt"]) if "gt" in bounds else None
    hi = ("]", bounds["le"]) if "le" in bounds else (")", bounds["lt"]) if "lt" in bounds else None
    return f"in {lo[0]}{lo[1]}, {hi[1]}{hi[0]}" if lo and hi else ""


def _one_error(error: Any, prefix: tuple[str, ...], sections: dict[str, type[BaseModel]]) -> str:
    """One pydantic error (``ValidationError.errors()`` item) in our words, naming its dotted path."""
    loc, kind, ctx, got = (*prefix, *error["loc"]), error["type"], error.get("ctx") or {}, error.get("input")
    path, section = _dotted(loc), _dotted(loc[:-1])
    if kind == "extra_forbidden":
        allowed = ", ".join(sorted(sections[section].model_fields)) if section in sections else "none"
        return f"unknown key {path} in {section or 'the top level'}; allowed: {allowed}"
    if kind == "invalid_key":
        return f"{section or 'the top level'}: keys must be names, got {loc[-1]!r}"
    if kind == "literal_error":
        allowed = re.findall(r"'([^']*)'", ctx["expected"])
        return f"{path} must be one of {', '.join(allowed)}; got {got!r}"
    if kind in _BOUNDS:
        allowed = _range(sections.get(section), loc[-1]) or f"{_BOUNDS[kind]} {next(iter(ctx.values()))}"
        return f"{path} must be {allowed}, got {got!r}"
    if kind in _KINDS:
        return f"{path} {_KINDS[kind]}, got {got!r}"
    if kind == "value_error":  # our validators and GameConfig's name their fields themselves
        return str(ctx.get("error", error["msg"]))
    return f"{path}: {error['msg']}"


def config_error(err: ValidationError, sections: dict[str, type[BaseModel]], section: str = "") -> ConfigError:
    """The ConfigError for a ValidationError of the section at dotted path ``section`` ("" = the top level);
    ``sections``: each section's model by dotted path (what an unknown key's message lists as allowed)."""
    prefix = tuple(section.split(".")) if section else ()
    messages = list(dict.fromkeys(_one_error(e, prefix, sections) for e in err.errors(include_url=False)))
    return ConfigError("; ".join(messages))
