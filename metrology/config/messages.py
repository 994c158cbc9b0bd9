"""pydantic's validation errors as the one-line messages users read: `key.path: message (got
value)`."""

from __future__ import annotations

import difflib
import re
import reprlib
from typing import Any

from pydantic import ValidationError

from metrology.config.schema import Section

_SHORT = reprlib.Repr()
_SHORT.maxlevel, _SHORT.maxdict, _SHORT.maxlist = 3, 4, 4


def format_errors(exc: ValidationError, model: type[Section]) -> list[str]:
    """One line per distinct problem, each `loc: message`; validators name the key they reject
    by starting their message with `key: `."""
    lines = []
    seen = set()
    for err in exc.errors():
        loc, message = _loc_path(err["loc"]), _message(err, model)
        if err["type"] == "value_error" and re.match(r"^[a-z_][a-z0-9_.]*: ", message):
            key, message = message.split(": ", 1)  # validators name the key they reject
            loc = f"{loc}.{key}" if loc else key
        line = f"{loc}: {message}" if loc else message
        if line not in seen:
            seen.add(line)
            lines.append(line)
    return lines


def _loc_path(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def _got(value: Any) -> str:
    if isinstance(value, str):
        text = repr(value)
    elif isinstance(
        value, dict | list | tuple
    ):  # reprlib bounds the depth: a table can nest 5,000 deep
        text = _SHORT.repr(value).replace("True", "true").replace("False", "false")
    else:
        text = str(value).replace("True", "true").replace("False", "false")
    return text if len(text) <= 60 else text[:57] + "..."


def _message(err: Any, model: type[Section]) -> str:
    kind, ctx, value = err["type"], err.get("ctx") or {}, err.get("input")
    got = f" (got {_got(value)})"
    if kind == "extra_forbidden":
        return "unknown key" + _suggest(err["loc"], model)
    if kind == "missing":
        if err["loc"] and isinstance(err["loc"][-1], int):
            return "missing value (expected 3 numbers)"
        return "required key missing"
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {
            "greater_than": ">",
            "greater_than_equal": ">=",
            "less_than": "<",
            "less_than_equal": "<=",
        }[kind]
        bound = next(iter(ctx.values()))
        if isinstance(bound, float) and bound.is_integer():
            bound = int(bound)
        return f"must be {op} {_got(bound)}{got}"
    if kind == "literal_error":
        return f"must be one of {ctx['expected']}{got}"
    if kind in ("float_type", "float_parsing"):
        return f"expected a number{got}"
    if kind in ("int_type", "int_parsing", "int_from_float"):
        return f"expected an integer{got}"
    if kind in ("bool_type", "bool_parsing"):
        return f"expected true or false{got}"
    if kind == "string_type":
        return f"expected a string{got}"
    if kind in ("tuple_type", "list_type"):
        return f"expected an array{got}"
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        return f"expected a table{got}"
    if kind == "too_long":
        return f"expected at most {ctx.get('max_length')} values (got {ctx.get('actual_length')})"
    if kind == "too_short":
        return f"expected at least {ctx.get('min_length')} values (got {ctx.get('actual_length')})"
    if kind == "finite_number":
        return f"must be a finite number{got}"
    if kind == "string_pattern_mismatch":
        return f"must use only letters, digits, '_', '.', '-'{got}"
    if kind == "string_too_long":
        return f"must be at most {ctx.get('max_length')} characters"
    if kind == "value_error":
        return str(ctx.get("error", err["msg"]))
    return f"{err['msg']}{got}"


def _suggest(loc: tuple, model: type[Section]) -> str:
    """For an unknown key, name the known keys of its table (and the closest one)."""
    fields = _fields_at(model, loc[:-1])
    if not fields:
        return ""
    close = difflib.get_close_matches(str(loc[-1]), fields, n=1)
    if close:
        return f" (did you mean {close[0]!r}?)"
    return f" (expected one of: {', '.join(fields)})"


def _fields_at(model: Any, loc: tuple) -> list[str]:
    for part in loc:
        if isinstance(part, int):
            continue
        field = getattr(model, "model_fields", {}).get(part)
        if field is None:
            return []
        model = _section_type(field.annotation)
        if model is None:
            return []
    return list(getattr(model, "model_fields", {}))


def _section_type(annotation: Any) -> type[Section] | None:
    if isinstance(annotation, type) and issubclass(annotation, Section):
        return annotation
    for arg in getattr(annotation, "__args__", ()):
        found = _section_type(arg)
        if found is not None:
            return found
    return None


def field_range(model: type[Section], name: str) -> str:
    """The physical range of a key as the README's job reference prints it: `[0.0001, 0.1]`,
    `(0, 200]`, `each [-2000, 2000]` for a vector, `at most 200` for a list; "" for none."""
    info = model.model_fields[name]
    found = _bounds(info.metadata) or _bounds_in(info.annotation)
    if found is None:
        return ""
    kind, (lo, lo_open, hi, hi_open) = found
    if kind == "list":
        return f"at most {hi} {'characters' if info.annotation is str else 'entries'}"
    if lo is None and hi is None:
        return ""
    if hi is None:
        text = f"{'>' if lo_open else '≥'} {_num(lo)}"
    elif lo is None:
        text = f"{'<' if hi_open else '≤'} {_num(hi)}"
    else:
        text = f"{'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}"
    return f"each {text}" if kind == "each" else text


def _num(value: float) -> str:
    return f"{value:g}" if abs(value) < 1e6 else f"{value:.0e}".replace("+0", "").replace("+", "")


def _bounds(metadata: list) -> tuple[str, tuple] | None:
    lo = hi = None
    lo_open = hi_open = False
    longest = None
    flat = []
    for m in metadata:  # a Field(...) inside Annotated holds its constraints in its own metadata
        flat += [m, *getattr(m, "metadata", [])]
    for m in flat:
        for attr, is_lo, is_open in (("ge", 1, 0), ("gt", 1, 1), ("le", 0, 0), ("lt", 0, 1)):
            value = getattr(m, attr, None)
            if value is None:
                continue
            if is_lo:
                lo, lo_open = value, bool(is_open)
            else:
                hi, hi_open = value, bool(is_open)
        longest = getattr(m, "max_length", None) or longest
    if longest is not None:
        return "list", (None, False, longest, False)
    if lo is None and hi is None:
        return None
    return "value", (lo, lo_open, hi, hi_open)


def _bounds_in(annotation: Any) -> tuple[str, tuple] | None:
    """Bounds inside an annotation: Annotated[...], X | None, tuple[X, X, X] (each)."""
    metadata = getattr(annotation, "__metadata__", None)
    if metadata is not None:
        return _bounds(list(metadata)) or _bounds_in(annotation.__origin__)
    origin = getattr(annotation, "__origin__", None)
    args = [a for a in getattr(annotation, "__args__", ()) if a is not type(None)]
    for arg in args:
        found = _bounds_in(arg)
        if found is not None:
            if origin is tuple and found[0] == "value":
                return "each", found[1]
            return found
    return None
