"""Typed, frozen settings from plain mappings (YAML), with errors that name the key path.

Every settings class is a frozen dataclass whose fields are declared with :func:`setting`, which carries the
documentation, the unit, the allowed range or choices. :func:`from_mapping` builds an instance from a
mapping and rejects unknown keys (naming the closest valid key), wrong types and values out of range;
:func:`to_mapping` writes it back (the resolved configuration beside every output);
:func:`describe` lists the fields for the configuration reference of the docs (docs/reference/configuration.md).

Supported field types: bool, int, float, str, ``tuple[float, ...]`` (fixed length from the default or
``length=``), ``X | None``, nested settings dataclasses, ``tuple[Nested, ...]`` lists of them, and
``tuple[str, ...]``.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from typing import Any

from .errors import ConfigError

_MISSING = dataclasses.MISSING


def setting(default: Any = _MISSING, *, doc: str, unit: str = "", range: tuple | None = None,
            choices: tuple | None = None, length: int | None = None, default_factory=_MISSING,
            open_low: bool = False, omit_if_none: bool = False):
    """A settings field. ``range=(lo, hi)`` is inclusive (``open_low`` excludes lo); ``None`` ends are open.
    ``omit_if_none``: :func:`to_mapping` leaves the key out while its value is None (an optional section added
    later, so that configurations written before it existed keep their bytes)."""
    meta = {"doc": doc, "unit": unit, "range": range, "choices": choices, "length": length, "open_low": open_low,
            "omit_if_none": omit_if_none}
    if default_factory is not _MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    if isinstance(default, (list, dict, set)):
        raise TypeError("use a tuple or default_factory for mutable defaults")
    return dataclasses.field(default=default, metadata=meta)


def _suggest(key: str, valid: list[str]) -> str:
    close = difflib.get_close_matches(key, valid, n=1, cutoff=0.5)
    if close:
        return f"; did you mean '{close[0]}'?"
    return f"; valid keys: {', '.join(sorted(valid))}"


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp)).replace("typing.", "")


def _hints(cls) -> dict:
    return typing.get_type_hints(cls)


def from_mapping(cls, data: Any, key_path: str = "", file: str | None = None):
    """Build settings dataclass ``cls`` from ``data`` (a mapping or None for all defaults)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"expected a mapping of settings, got {type(data).__name__}", key_path=key_path, file=file)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = _hints(cls)
    for key in data:
        if not isinstance(key, str) or key not in fields:
            raise ConfigError(f"unknown key '{key}'{_suggest(str(key), list(fields))}",
                              key_path=_join(key_path, str(key)), file=file)
    kwargs = {}
    for name, f in fields.items():
        path = _join(key_path, name)
        if name in data:
            kwargs[name] = _convert(hints[name], data[name], f, path, file)
        elif f.default is _MISSING and f.default_factory is _MISSING:
            raise ConfigError("this key is required", key_path=path, file=file)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as err:
        raise ConfigError(str(err), key_path=key_path, file=file) from None


def _convert(tp, value, f, path: str, file):
    meta = f.metadata if f is not None else {}
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if value is None:
            return None
        first_error = None
        for a in non_none:             # e.g. ``str | dict``: a preset name or a mapping
            try:
                return _convert(a, value, f, path, file)
            except ConfigError as err:
                first_error = first_error or err
        raise first_error
    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, path, file)
    if origin is tuple:
        fixed = bool(args) and args[-1] is not Ellipsis
        elem = args[0]
        n = meta.get("length") or (len(args) if fixed else None)
        if not isinstance(value, (list, tuple)) and elem is float and n:
            value = [_scalar(float, value, meta, path, file)] * n   # a scalar applies to every axis
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"expected a list, got {value!r}", key_path=path, file=file)
        if n is not None and len(value) != n:
            raise ConfigError(f"expected a list of {n} values, got {len(value)}", key_path=path, file=file)
        out = []
        for i, v in enumerate(value):
            sub = f"{path}[{i}]"
            et = args[i] if fixed else elem
            if dataclasses.is_dataclass(et):
                out.append(from_mapping(et, v, sub, file))
            elif typing.get_origin(et) is tuple:
                out.append(_convert(et, v, None, sub, file))
            else:
                out.append(_scalar(et, v, meta, sub, file))
        return tuple(out)
    return _scalar(tp, value, meta, path, file)


def _scalar(tp, value, meta, path, file):
    unit = f" in {meta.get('unit')}" if meta.get("unit") else ""
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"expected true or false, got {value!r}", key_path=path, file=file)
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"expected an integer{unit}, got {value!r}", key_path=path, file=file)
        v = value
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            if isinstance(value, str):
                try:
                    value = float(value)   # YAML 1.1 reads '1e-3' as a string
                except ValueError:
                    hint = " (give the number alone; the unit is in the key name)" if any(c.isalpha() for c in value) else ""
                    raise ConfigError(f"expected a number{unit}, got {value!r}{hint}", key_path=path, file=file) from None
            else:
                raise ConfigError(f"expected a number{unit}, got {value!r}", key_path=path, file=file)
        v = float(value)
        if math.isnan(v):
            raise ConfigError("expected a number, got NaN", key_path=path, file=file)
    elif tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"expected a string, got {value!r}", key_path=path, file=file)
        v = value
    else:
        if isinstance(value, tp):
            return value
        raise ConfigError(f"expected {_type_name(tp)}, got {value!r}", key_path=path, file=file)
    choices = meta.get("choices")
    if choices is not None and v not in choices:
        sug = difflib.get_close_matches(str(v), [str(c) for c in choices], n=1, cutoff=0.5)
        hint = f"; did you mean '{sug[0]}'?" if sug else ""
        raise ConfigError(f"expected one of {', '.join(map(str, choices))}, got {v!r}{hint}", key_path=path, file=file)
    rng = meta.get("range")
    if rng is not None and tp in (int, float):
        lo, hi = rng
        if lo is not None and (v < lo or (meta.get("open_low") and v == lo)):
            op = ">" if meta.get("open_low") else ">="
            raise ConfigError(f"must be {op} {lo}{unit}, got {v}", key_path=path, file=file)
        if hi is not None and v > hi:
            raise ConfigError(f"must be <= {hi}{unit}, got {v}", key_path=path, file=file)
    return v


def to_mapping(obj) -> Any:
    """Plain YAML-ready data of a settings object (inverse of :func:`from_mapping`)."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_mapping(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not (f.metadata.get("omit_if_none") and getattr(obj, f.name) is None)}
    if isinstance(obj, tuple):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, float) and math.isinf(obj):
        return obj
    return obj


def describe(cls, prefix: str = "") -> list[tuple[str, str, str, str]]:
    """(key path, type/default, unit, doc) rows for every field, nested ones included."""
    rows = []
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        path = _join(prefix, f.name)
        tp = hints[f.name]
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        inner = args[0] if typing.get_origin(tp) in (typing.Union, types.UnionType) and args else tp
        if dataclasses.is_dataclass(inner):
            rows.append((path, "section", "", f.metadata.get("doc", "")))
            rows.extend(describe(inner, path))
            continue
        if typing.get_origin(inner) is tuple and typing.get_args(inner) and dataclasses.is_dataclass(typing.get_args(inner)[0]):
            rows.append((path, "list", "", f.metadata.get("doc", "")))
            rows.extend(describe(typing.get_args(inner)[0], path + "[]"))
            continue
        default = f.default if f.default is not _MISSING else (f.default_factory() if f.default_factory is not _MISSING else "required")
        extra = []
        if f.metadata.get("choices"):
            extra.append("one of " + ", ".join(map(str, f.metadata["choices"])))
        if f.metadata.get("range"):
            lo, hi = f.metadata["range"]
            extra.append(f"range [{'' if lo is None else lo}, {'' if hi is None else hi}]")
        doc = f.metadata.get("doc", "") + (f" ({'; '.join(extra)})" if extra else "")
        shown = "required" if default == "required" else _yaml_inline(to_mapping(default))
        rows.append((path, f"`{shown}`", f.metadata.get("unit", ""), doc))
    return rows


def _yaml_inline(value) -> str:
    import yaml
    return yaml.safe_dump(value, default_flow_style=True, width=1000).strip().removesuffix("...").strip()
