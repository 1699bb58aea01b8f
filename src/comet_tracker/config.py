"""Typed, frozen configuration dataclasses loaded from TOML.

Every config in the project is a frozen dataclass. ``from_dict`` builds one from a nested mapping and
rejects unknown keys and wrong types with an error that names the offending key path, so a typo in a
TOML file fails at load time instead of silently using a default (pytracking's ``dispalcement_scale``
problem). ``to_dict`` is the inverse and is what gets saved beside checkpoints and results.
"""
from __future__ import annotations

import dataclasses
import difflib
import json
import math
import sys
import types
import typing
import warnings
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Sequence, TypeVar

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration key is unknown, missing or of the wrong type."""


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value: Any, tp: Any, path: str) -> Any:
    """Check ``value`` against annotation ``tp`` and convert lists to tuples / dicts to dataclasses."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, path)
            except ConfigError:
                pass  # try the next member; the message below names the whole union
        raise ConfigError(f"{path}: expected {_type_name(tp)}, got {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{path}: expected one of {list(args)}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"{path}: expected a table for {tp.__name__}, got {value!r}")
        return from_dict(tp, value, _path=path)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"{path}: expected {len(args)} items, got {len(value)}")
            items = [_coerce(v, a, f"{path}[{i}]") for i, (v, a) in enumerate(zip(value, args))]
        else:
            inner = args[0] if args else Any
            items = [_coerce(v, inner, f"{path}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else list(items)
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{path}: expected a table, got {value!r}")
        kt, vt = args if args else (Any, Any)
        return {_coerce(k, kt, path): _coerce(v, vt, f"{path}.{k}") for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        return value
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ConfigError(f"{path}: expected {_type_name(tp)}, got {value!r}")
    return value


def check_positive(name: str, v: float, allow_zero: bool = False) -> None:
    """``ConfigError`` unless ``v`` is a finite number > 0 (>= 0 with ``allow_zero``)."""
    ok = math.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        raise ConfigError(f"{name}: expected a {'non-negative' if allow_zero else 'positive'} number, got {v!r}")


def check_count(name: str, v: int, minimum: int = 0) -> None:
    """``ConfigError`` unless ``v`` is an int (not a bool) >= ``minimum``."""
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise ConfigError(f"{name}: expected an integer >= {minimum}, got {v!r}")


def resolve_alias(cls: type, key: str, warn: bool = True) -> str:
    """``key`` with a leading alias of ``cls`` replaced by the path it stands for.

    A config class may declare ``__config_aliases__`` (alias -> dotted path of a nested field, e.g.
    ``"box_refinement_iter"`` -> ``"algorithm.box_refinement_iter"``) and ``__config_deprecated__``
    (aliases that warn with ``DeprecationWarning`` when used, unless ``warn`` is false). Keys that are
    fields of ``cls`` or no alias are returned unchanged.
    """
    aliases = getattr(cls, "__config_aliases__", None)
    head, dot, rest = key.partition(".")
    if not aliases or head not in aliases or head in {f.name for f in dataclasses.fields(cls)}:
        return key
    if warn and head in getattr(cls, "__config_deprecated__", ()):
        warnings.warn(f"config key {head!r} is deprecated; use {aliases[head]!r}", DeprecationWarning, stacklevel=3)
    return aliases[head] + dot + rest


def unknown_key_message(cls: type, unknown: Sequence[str], path: str = "") -> str:
    """The error for keys ``cls`` does not have: close matches first, then every valid key (aliases included)."""
    names = sorted(f.name for f in dataclasses.fields(cls) if f.init)
    aliases = sorted(set(getattr(cls, "__config_aliases__", {})) - set(getattr(cls, "__config_deprecated__", ())))
    close = [m for k in unknown for m in difflib.get_close_matches(k, names + aliases, n=3)]
    where = f" in [{path}]" if path else ""
    hint = f" (did you mean {', '.join(repr(m) for m in dict.fromkeys(close))}?)" if close else ""
    valid = ", ".join(names) + (f"; or by flat name (an alias): {', '.join(aliases)}" if aliases else "")
    return (f"unknown config key{'s' if len(unknown) > 1 else ''} {', '.join(repr(k) for k in unknown)}{where}"
            f"{hint}; valid keys: {valid}")


def _nest_aliases(cls: type, data: Mapping[str, Any]) -> dict[str, Any]:
    """``data`` with every alias key of ``cls`` moved to the nested table its path names."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        parts = resolve_alias(cls, key).split(".")
        table = out
        for i, part in enumerate(parts[:-1]):
            sub = table.get(part)
            if dataclasses.is_dataclass(sub):
                sub = to_dict(sub)
            if sub is None:
                sub = {}
            if not isinstance(sub, Mapping):
                raise ConfigError(f"{'.'.join(parts[:i + 1])}: expected a table, got {sub!r}")
            table[part] = table = dict(sub)
        leaf = parts[-1]
        if leaf in table and len(parts) > 1:
            raise ConfigError(f"{key!r}: {'.'.join(parts)} is given twice")
        if leaf in table and isinstance(table[leaf], dict) and isinstance(value, Mapping):
            value = {**value, **table[leaf]}
        table[leaf] = value
    return out


def from_dict(cls: type[T], data: Mapping[str, Any], _path: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; unknown keys and wrong types raise ``ConfigError``.

    Keys may be aliases the class declares (:func:`resolve_alias`); they fill the nested tables they stand for.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"{_path or cls.__name__}: expected a table, got {data!r}")
    if getattr(cls, "__config_aliases__", None):
        data = _nest_aliases(cls, data)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(unknown_key_message(cls, unknown, _path))
    kwargs = {}
    for name, value in data.items():
        key_path = f"{_path}.{name}" if _path else name
        kwargs[name] = _coerce(value, hints[name], key_path)
    try:
        obj = cls(**kwargs)
    except TypeError as exc:  # missing required fields
        raise ConfigError(f"{_path or cls.__name__}: {exc}") from None
    return obj


def replace(obj: T, _path: str = "", **overrides: Any) -> T:
    """``dataclasses.replace`` with the same key and type checking as ``from_dict``.

    Dotted keys (``"train.lr"``) reach into nested dataclasses; aliases the class declares
    (:func:`resolve_alias`) stand for the paths they name. One setting given under two names is an error.
    """
    nested: dict[str, dict[str, Any]] = {}
    flat: dict[str, Any] = {}
    named: dict[str, str] = {}
    for key, value in overrides.items():
        path = resolve_alias(type(obj), key)
        if path in named:
            raise ConfigError(f"{named[path]!r} and {key!r} both set {path}")
        named[path] = key
        head, _, rest = path.partition(".")
        if rest:
            nested.setdefault(head, {})[rest] = value
        else:
            flat[path] = value
    data = to_dict(obj)
    for head, sub in nested.items():
        if head not in data:
            raise ConfigError(f"unknown config section: {unknown_key_message(type(obj), [head], _path)}")
        if not isinstance(data[head], dict):
            raise ConfigError(f"{_path + '.' if _path else ''}{head}: not a section, cannot set {head}.{next(iter(sub))}")
        child = getattr(obj, head)
        data[head] = to_dict(replace(child, _path=f"{_path}.{head}" if _path else head, **sub))
    for key, value in flat.items():
        if dataclasses.is_dataclass(value):
            value = to_dict(value)
        data[key] = value
    return from_dict(type(obj), data, _path=_path)


def differences(old: Any, new: Any, skip: Callable[[str], bool] = lambda path: False, path: str = "") -> list[str]:
    """Dotted paths where two ``to_dict``-style values differ (``"(root)"`` when the values themselves do).

    Tables are compared key by key, lists of equal length item by item (``path[i]``); ``skip(path)``
    leaves a key out with everything under it. Used to say what changed between a saved config (or
    a pool's key, or a head's network) and the current one.
    """
    if isinstance(old, Mapping) and isinstance(new, Mapping):
        out: list[str] = []
        for k in sorted(set(old) | set(new)):
            sub = f"{path}.{k}" if path else str(k)
            if not skip(sub):
                out += differences(old.get(k), new.get(k), skip, sub)
        return out
    if isinstance(old, list) and isinstance(new, list) and len(old) == len(new):
        return [d for i, (a, b) in enumerate(zip(old, new)) for d in differences(a, b, skip, f"{path}[{i}]")]
    return [] if old == new else [path or "(root)"]


def _at(value: Any, path: str) -> Any:
    """The value at a :func:`differences` path (``"a.b[2]"``; ``"(root)"`` is ``value`` itself)."""
    for part in path.split(".") if path != "(root)" else ():
        key, *indices = part.split("[")
        value = value.get(key) if isinstance(value, Mapping) else None
        for i in indices:
            value = value[int(i.rstrip("]"))] if isinstance(value, list) else None
    return value


def describe_differences(old: Any, new: Any, skip: Callable[[str], bool] = lambda path: False) -> list[str]:
    """:func:`differences` of two dataclasses (or ``to_dict`` values) as ``"path: old -> new"`` lines,
    e.g. to say in which settings two trackers of one comparison differ."""
    a = to_dict(old) if dataclasses.is_dataclass(old) else old
    b = to_dict(new) if dataclasses.is_dataclass(new) else new
    return [f"{p}: {_at(a, p)!r} -> {_at(b, p)!r}" for p in differences(a, b, skip)]


def to_dict(obj: Any) -> Any:
    """Plain nested dict/list/scalars of a config dataclass (tuples become lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    if isinstance(obj, Path):
        return str(obj)
    return obj


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing file or a syntax error names the file."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"config file not found: {p}")
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: {exc}") from None


def load_config(cls: type[T], path: str | Path) -> T:
    """Load a TOML file into dataclass ``cls``; errors name the file and the key."""
    try:
        return from_dict(cls, load_toml(path))
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def save_json(obj: Any, path: str | Path) -> None:
    """Write a config (or any JSON-able object) atomically as indented JSON."""
    from .files import atomic_write_text

    atomic_write_text(path, json.dumps(to_dict(obj), indent=2, sort_keys=False) + "\n")


def toml_scalar(v: Any) -> Optional[str]:
    """``v`` written as a TOML boolean, number or string; ``None`` for anything else (each writer
    decides how it writes lists and tables, and what it refuses)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    return None


_BARE_KEY = frozenset("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-")


def _toml_key(key: str) -> str:
    return key if key and set(key) <= _BARE_KEY else json.dumps(key)


def _toml_value(v: Any) -> str:
    """A value on the right of ``=``: scalars, arrays and (non-empty) inline tables."""
    scalar = toml_scalar(v)
    if scalar is not None:
        return scalar
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        items = [f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items() if x is not None]
        return "{" + ", ".join(items) + "}"
    if v is None:
        raise ConfigError("TOML cannot store None; leave the key out instead")
    raise ConfigError(f"cannot write {v!r} as TOML")


def dump_toml(obj: Any) -> str:
    """Serialise a config dataclass (or a plain mapping) as TOML that the loaders read back equal.

    Nested dataclasses become ``[tables]``, lists of them ``[[arrays of tables]]`` (each item's
    mapping-valued fields as inline tables); ``None`` values and empty tables are left out (they are
    the defaults of optional fields).
    """
    data = obj if isinstance(obj, Mapping) else to_dict(obj)
    lines: list[str] = []

    def is_table_list(v: Any) -> bool:
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    def emit(table: Mapping[str, Any], prefix: str) -> None:
        scalars = {k: v for k, v in table.items() if v is not None and not isinstance(v, dict) and not is_table_list(v)}
        tables = {k: v for k, v in table.items() if isinstance(v, dict) and v}
        arrays = {k: v for k, v in table.items() if is_table_list(v)}
        if prefix and scalars:
            lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
        if scalars:
            lines.append("")
        for k, v in tables.items():
            emit(v, f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k))
        for k, items in arrays.items():
            name = f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k)
            for item in items:
                lines.append(f"[[{name}]]")
                for ik, iv in item.items():
                    if iv is not None and not (isinstance(iv, dict) and not iv):
                        lines.append(f"{_toml_key(ik)} = {_toml_value(iv)}")
                lines.append("")

    emit(data, "")
    return "\n".join(lines).rstrip() + "\n"


def _parse_value(text: str) -> Any:
    """A ``--set`` value in TOML syntax; bare words that are not TOML values are taken as strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_overrides(items: Sequence[str]) -> list[tuple[str, Any]]:
    """``["a.b=1", "c=x"]`` -> ``[("a.b", 1), ("c", "x")]``: the ``--set`` flags of train, track and eval (TOML values)."""
    out = []
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set: expected KEY=VALUE (e.g. optimizer.lr=1e-3 or lost_motion_model=none), got {item!r}")
        out.append((key, _parse_value(value.strip())))
    return out
