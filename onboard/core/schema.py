"""Typed YAML -> frozen dataclass loader.

Vessel, scenario, ship and fleet files are all declared as frozen dataclasses; this module turns
YAML into them. The point is error quality: a bad file must fail before the boat moves, with a
one-line message naming the file, the key path and the reason, e.g.
``vessel.yaml: controller.heading.k1: must be > 0 (got -3.0) [1/s]``.

Declare fields with :func:`num` / :func:`integer` (or ``dataclasses.field(metadata=...)``) to get
range checks; metadata keys are ``min``/``max`` (inclusive), ``gt``/``lt`` (exclusive), ``unit``,
``doc`` and ``allow_nonfinite``. Range checks apply to every number inside the field, so a
``tuple[float, ...]`` field is checked elementwise.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import enum
import math
import operator
import reprlib
import types
from collections.abc import Mapping
from typing import Any, Final, Literal, TypeVar, Union, cast, get_args, get_origin, get_type_hints

import yaml

__all__ = [
    "MISSING",
    "ConfigError",
    "build",
    "deep_merge",
    "integer",
    "load_yaml_text",
    "num",
    "to_plain",
]

T = TypeVar("T")


class ConfigError(Exception):
    """A configuration problem, located by file (``source``) and dotted key path (``key``)."""

    def __init__(self, source: str, key: str, reason: str) -> None:
        super().__init__(source, key, reason)
        self.source = source
        self.key = key
        self.reason = reason

    def __str__(self) -> str:
        # One line always: these end up in logs and CI output where a wrapped message is lost.
        reason = " ".join(self.reason.split())
        return f"{self.source}: {self.key}: {reason}" if self.key else f"{self.source}: {reason}"


class _Missing(enum.Enum):
    MISSING = "MISSING"


MISSING: Final = _Missing.MISSING
"""Sentinel for "no default": the field is a required key."""


def _field(default: object, meta: dict[str, Any]) -> Any:
    bounds = {k: meta[k] for k in ("min", "max", "gt", "lt") if meta.get(k) is not None}
    meta = {k: v for k, v in meta.items() if v is not None and v != ""}
    if isinstance(default, int | float) and not isinstance(default, bool):
        # Catch a declaration whose own default violates its range at import time, not in the field.
        problem = _range_problem(default, bounds, str(meta.get("unit", "")))
        if problem:
            raise ValueError(f"default {default!r} {problem}")
    if default is MISSING:
        return dataclasses.field(metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def num(
    default: float | _Missing | None = MISSING,
    *,
    min: float | None = None,
    max: float | None = None,
    gt: float | None = None,
    lt: float | None = None,
    unit: str = "",
    doc: str = "",
    allow_nonfinite: bool = False,
) -> Any:
    """A float field with optional range checks; no default means required."""
    meta = {"min": min, "max": max, "gt": gt, "lt": lt, "unit": unit, "doc": doc}
    return _field(default, {**meta, "allow_nonfinite": allow_nonfinite or None})


def integer(
    default: int | _Missing | None = MISSING,
    *,
    min: int | None = None,
    max: int | None = None,
    gt: int | None = None,
    lt: int | None = None,
    unit: str = "",
    doc: str = "",
) -> Any:
    """An int field with optional range checks; no default means required."""
    return _field(default, {"min": min, "max": max, "gt": gt, "lt": lt, "unit": unit, "doc": doc})


# --------------------------------------------------------------------------- loading YAML


# libyaml's parser where PyYAML was built with it (the wheels are): the same safe loader, several
# times faster than the pure-Python one, which is most of what loading a ship file costs.
_SAFE_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load_yaml_text(text: str, source: str = "<string>") -> dict[str, Any]:
    """Parse YAML text that must hold a mapping at the top level."""
    try:
        data = yaml.load(text, Loader=_SAFE_LOADER)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        what = e.problem or e.context or "invalid YAML"
        raise ConfigError(source, "", f"YAML syntax error{where}: {what}") from e
    except yaml.YAMLError as e:
        raise ConfigError(source, "", f"YAML error: {e}") from e
    if not isinstance(data, dict):
        raise ConfigError(source, "", f"expected a mapping at the top level, got {_describe(data)}")
    return data


# --------------------------------------------------------------------------- building


def build(cls: type[T], data: Any, source: str, key: str = "") -> T:
    """Construct ``cls`` (normally a dataclass) from plain YAML data, checking every value."""
    return cast(T, _convert(cls, data, source, key, {}))


def _describe(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"bool {str(value).lower()}"
    kind = "mapping" if isinstance(value, dict) else type(value).__name__
    return f"{kind} {reprlib.repr(value)}"


def _child(key: str, name: str) -> str:
    if not name.isidentifier():
        return f"{key}[{name!r}]"
    return f"{key}.{name}" if key else name


def _range_problem(value: float, meta: Mapping[str, Any], unit: str) -> str:
    # "fails if value < bound" rather than "passes if value >= bound", so an allowed NaN passes.
    for name, op, fails in (
        ("min", ">=", operator.lt),
        ("max", "<=", operator.gt),
        ("gt", ">", operator.le),
        ("lt", "<", operator.ge),
    ):
        bound = meta.get(name)
        if bound is not None and fails(value, bound):
            return f"must be {op} {bound} (got {value!r})" + (f" [{unit}]" if unit else "")
    return ""


def _number_hint(value: Any) -> str:
    """Explain the usual ways a number turns into a YAML string."""
    try:
        float(value)
    except (TypeError, ValueError):
        return ""
    text = str(value).lower()
    if "inf" in text or "nan" in text:
        return " (YAML spells these .inf, -.inf and .nan)"
    if "e" in text:
        return " (YAML 1.1 reads exponents like 1e3 as strings: write 1.0e+3)"
    return " (remove the quotes)"


def _convert(tp: Any, value: Any, source: str, key: str, meta: Mapping[str, Any]) -> Any:
    def wrong(expected: str, hint: str = "") -> ConfigError:
        return ConfigError(source, key, f"expected {expected}, got {_describe(value)}{hint}")

    def ranged(v: float) -> float:
        problem = _range_problem(v, meta, str(meta.get("unit", "")))
        if problem:
            raise ConfigError(source, key, problem)
        return v

    # YAML 1.1 reads yes/no/on/off as booleans: the usual cause of a bool where a word was meant.
    bool_hint = " (quote it: YAML reads yes/no/on/off as booleans)" if type(value) is bool else ""
    origin, args = get_origin(tp), get_args(tp)
    if tp is Any:
        return value
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return _build_dataclass(tp, value, source, key)
    if origin is Literal:
        for allowed in args:
            if value == allowed and type(value) is type(allowed):
                return allowed
        choices = ", ".join(repr(a) for a in args)
        raise ConfigError(
            source, key, f"must be one of {choices}, got {_describe(value)}{bool_hint}"
        )
    if origin is Union or origin is types.UnionType:
        rest = [a for a in args if a is not type(None)]
        if len(rest) != 1 or len(args) != 2:
            raise TypeError(f"unsupported annotation {tp!r}: only 'X | None' unions are supported")
        return None if value is None else _convert(rest[0], value, source, key, meta)
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise wrong("a list")
        if len(args) == 2 and args[1] is Ellipsis:
            item_types = [args[0]] * len(value)
        elif len(value) != len(args):
            raise ConfigError(
                source, key, f"expected a list of {len(args)} items, got {len(value)}"
            )
        else:
            item_types = list(args)
        return tuple(
            _convert(t, v, source, f"{key}[{i}]", meta)
            for i, (t, v) in enumerate(zip(item_types, value, strict=True))
        )
    if origin is dict:
        if args[0] is not str:
            raise TypeError(f"unsupported annotation {tp!r}: dict keys must be str")
        if not isinstance(value, Mapping):
            raise wrong("a mapping")
        out: dict[str, Any] = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ConfigError(
                    source, f"{key}[{k!r}]", f"expected a string key, got {_describe(k)}"
                )
            out[k] = _convert(args[1], v, source, _child(key, k), meta)
        return out
    if tp is bool:
        if not isinstance(value, bool):
            raise wrong("a boolean (true/false)")
        return value
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return int(ranged(value))
        if isinstance(value, float) and value.is_integer():
            return int(ranged(int(value)))
        raise wrong("an integer", _number_hint(value) if isinstance(value, str) else "")
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise wrong("a number", _number_hint(value) if isinstance(value, str) else "")
        try:
            f = float(value)
        except OverflowError:
            raise ConfigError(source, key, f"number too large (got {value})") from None
        if not math.isfinite(f) and not meta.get("allow_nonfinite", False):
            raise ConfigError(source, key, f"must be a finite number (got {f})")
        return ranged(f)
    if tp is str:
        if not isinstance(value, str):
            raise wrong("a string", bool_hint)
        if "\x00" in value:
            # No file name, id or text of ours holds one, and the OS refuses it in a path.
            raise ConfigError(source, key, "a string with a NUL character")
        return value
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        for member in tp:
            if member.value == value and type(member.value) is type(value):
                return member
        choices = ", ".join(repr(m.value) for m in tp)
        raise ConfigError(
            source, key, f"must be one of {choices}, got {_describe(value)}{bool_hint}"
        )
    raise TypeError(f"unsupported annotation {tp!r} (at key {key!r})")


def _build_dataclass(cls: type[Any], value: Any, source: str, key: str) -> Any:
    if not isinstance(value, Mapping):
        raise ConfigError(source, key, f"expected a mapping, got {_describe(value)}")
    try:
        hints = get_type_hints(cls)
    except NameError as e:
        raise TypeError(f"cannot resolve annotations of {cls.__qualname__}: {e}") from e
    all_fields = dataclasses.fields(cls)
    fields = [f for f in all_fields if f.init]
    names = [f.name for f in fields]
    for k in value:
        if k not in names:
            close = difflib.get_close_matches(str(k), names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(source, _child(key, str(k)), f"unknown key{hint}")
    kwargs: dict[str, Any] = {}
    for f in fields:
        sub = _child(key, f.name)
        if f.name in value:
            kwargs[f.name] = _convert(hints[f.name], value[f.name], source, sub, f.metadata)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(source, sub, "missing required key")
    try:
        return cls(**kwargs)
    except ValueError as e:
        # A __post_init__ check may say "field: reason" to point at the exact key.
        msg = str(e)
        name, sep, rest = msg.partition(": ")
        if sep and name in {f.name for f in all_fields}:
            raise ConfigError(source, _child(key, name), rest) from e
        raise ConfigError(source, key, msg) from e


# --------------------------------------------------------------------------- merging, dumping


def deep_merge(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Merge ``override`` into a copy of ``base``: mappings merge recursively, all else replaces.

    Lists are replaced wholesale (merging waypoint lists by index is never what a variant means),
    and an explicit ``null`` in ``override`` sets the key to None rather than deleting it.
    """
    out = {k: copy.deepcopy(v) for k, v in base.items()}
    for k, v in override.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def to_plain(obj: Any) -> Any:
    """Turn a built config back into JSON-serialisable data; ``build(cls, to_plain(x)) == x``."""
    if isinstance(obj, enum.Enum):
        return to_plain(obj.value)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, Mapping):
        return {str(k): to_plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_plain(v) for v in obj]
    if obj is None or isinstance(obj, str | int | float):
        return obj
    raise TypeError(f"to_plain: cannot convert {type(obj).__name__} {obj!r}")
