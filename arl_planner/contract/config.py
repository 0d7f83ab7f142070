"""Typed configuration: one validation mechanism for every configuration dataclass and YAML file.

A configuration is a dataclass deriving from :class:`Config` whose fields are declared with
:func:`field`: documentation, optional code default, and rules (bounds, choices, non-empty,
pattern). Constructing one validates and normalises every field from its type hint and those
rules; :func:`from_dict` builds one from YAML or JSON, refusing unknown fields and missing
fields that have no default. Errors name the file or class, the field, the bad value and what
was expected.

The YAML files in ``msg_configs/`` (scenarios, models, topics) are the single source of their
defaults, so their dataclasses declare none; the code configurations (``TD3Config``,
``AdaptiveConfig``, the expert driver) keep theirs in the code.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import re
import types
import typing
from collections.abc import Mapping
from numbers import Integral, Real
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file or value is invalid; the message says where and what was expected."""


def config_dir() -> Path:
    """Return the ``msg_configs`` directory: the source tree's, or the installed share dir."""
    source = Path(__file__).resolve().parents[2] / "msg_configs"
    if source.is_dir():
        return source
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("arl_planner")) / "msg_configs"


def load_yaml(path: Path | str) -> dict[str, Any]:
    """Read a YAML mapping, refusing files that are missing, unparsable or not a mapping."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: no such file")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def named_file(folder: str, name_or_path: str | Path, what: str) -> Path:
    """Resolve a ``.yaml`` path as it is, or a name to ``msg_configs/<folder>/<name>.yaml``.

    Raises:
        ConfigError: For an unknown name, listing the known ones.
    """
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml"):
        return path
    candidate = config_dir() / folder / f"{name_or_path}.yaml"
    if not candidate.is_file():
        known = sorted(p.stem for p in (config_dir() / folder).glob("*.yaml"))
        raise ConfigError(f"unknown {what} {str(name_or_path)!r}; known: {known} "
                          "or a path to a .yaml file")
    return candidate


def merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """Deep-merge ``override`` into a copy of ``base``: mappings merge, other values replace."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


_CONTAINER_KEYS = ("nonempty", "key_field")
"""Metadata that applies to a list or mapping itself, not to its items."""


def field(*, doc: str, default: Any = dataclasses.MISSING,
          default_factory: Any = dataclasses.MISSING,
          ge: float | None = None, le: float | None = None, gt: float | None = None,
          choices: tuple[Any, ...] | None = None, nonempty: bool = False,
          pattern: str | None = None, key_field: str | None = None) -> Any:
    """Declare a field of a configuration dataclass: its documentation, default and rules.

    Args:
        doc: What the field means, with its unit.
        default, default_factory: The code default, as for :func:`dataclasses.field`; a field
            without one must be given (by the caller, or by every YAML file it is loaded from).
        ge, le, gt: Bounds of a number (of each item of a list or each value of a mapping).
        choices: The allowed values (of each item or value).
        nonempty: A string, list or mapping must not be empty.
        pattern: A string (each item or value) must match this regular expression in full.
        key_field: For a mapping of dataclasses: the name of the field that each entry's key
            fills (the entries of the YAML mapping then leave it out).
    """
    meta = {"doc": doc, "ge": ge, "le": le, "gt": gt, "choices": choices, "nonempty": nonempty,
            "pattern": pattern, "key_field": key_field}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


class Config:
    """Base of a configuration dataclass: construction validates every init field.

    ``__post_init__`` checks each init field against its type hint and its :func:`field`
    metadata, normalises it (a list becomes a tuple where the hint is a tuple, an int a float
    where it is a float, a mapping a nested dataclass) and then runs :meth:`cross_check`.
    Subclasses are (frozen) dataclasses and leave ``__post_init__`` alone::

        @dataclass(frozen=True)
        class Car(Config):
            length: float = field(doc="body length [m]", default=4.5, gt=0.0)

    Raises:
        ConfigError: Naming the class and field, the bad value and what was expected.
    """

    def __post_init__(self) -> None:
        owner = type(self).__name__
        for f, hint in _init_fields(type(self)):
            value = getattr(self, f.name)
            converted = _convert(hint, value, f.metadata, f"{owner}.{f.name}")
            if converted is not value:
                object.__setattr__(self, f.name, converted)  # works on frozen dataclasses too
        self.cross_check()

    def cross_check(self) -> None:
        """Rules that span fields, run once every field is valid; raise :class:`ConfigError`."""


def from_dict(cls: type[T], data: Any, where: str) -> T:
    """Build dataclass ``cls`` from plain ``data`` (YAML, JSON), validating every field.

    Args:
        cls: A dataclass whose fields were declared with :func:`field` (usually a
            :class:`Config`); fields hinted as dataclasses are built from nested mappings.
        data: The mapping read from YAML.
        where: Human-readable location for error messages, e.g. ``"s1.yaml"``.

    Raises:
        ConfigError: On unknown fields, on missing fields that have no default, and on
            mistyped or out-of-range values.
    """
    return _build(cls, data, where, ": ")


def _build(cls: type[T], data: Any, where: str, sep: str) -> T:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a mapping, got {data!r}")
    fields = {f.name: (f, hint) for f, hint in _init_fields(cls)}
    unknown = sorted(set(data) - set(fields), key=str)
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {unknown}; allowed: {sorted(fields)}")
    missing = sorted(name for name, (f, _) in fields.items() if name not in data
                     and f.default is dataclasses.MISSING
                     and f.default_factory is dataclasses.MISSING)
    if missing:
        raise ConfigError(f"{where}: missing field(s) {missing}")
    values = {name: _convert(hint, data[name], f.metadata, f"{where}{sep}{name}")
              for name, (f, hint) in fields.items() if name in data}
    try:
        return cls(**values)
    except ConfigError as exc:  # a cross-field rule: the fields themselves are valid
        raise ConfigError(f"{where}: {exc}") from exc


_INIT_FIELDS: dict[type, tuple[tuple[dataclasses.Field[Any], Any], ...]] = {}


def _init_fields(cls: type) -> tuple[tuple[dataclasses.Field[Any], Any], ...]:
    # The init fields of dataclass `cls` with their resolved type hints (cached); init=False
    # fields are the object's own state, not configuration.
    if cls not in _INIT_FIELDS:
        if not dataclasses.is_dataclass(cls):
            raise TypeError(f"{cls.__name__} is not a dataclass")
        hints = typing.get_type_hints(cls)
        _INIT_FIELDS[cls] = tuple((f, hints[f.name]) for f in dataclasses.fields(cls) if f.init)
    return _INIT_FIELDS[cls]


def _bad(where: str, value: Any, expected: str) -> ConfigError:
    return ConfigError(f"{where}: got {value!r}, expected {expected}")


def _convert(hint: Any, value: Any, meta: Mapping[str, Any], where: str) -> Any:
    if hint is Any or hint is object:
        return value
    if hint is type(None):
        if value is not None:
            raise _bad(where, value, "null")
        return None
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if isinstance(value, hint):
            return value  # validated when it was built
        if isinstance(value, Mapping):
            return _build(hint, value, where, ".")
        raise _bad(where, value, f"a {hint.__name__} or a mapping of its fields")
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        errors = []
        for option in args:
            try:
                return _convert(option, value, meta, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(" / ".join(errors))
    if origin is typing.Literal:
        if value not in args:
            raise _bad(where, value, f"one of {list(args)}")
        return value
    items = {k: v for k, v in meta.items() if k not in _CONTAINER_KEYS}
    if hint is tuple or origin is tuple:
        return _convert_tuple(args, value, meta, items, where)
    if hint is dict or origin is dict:
        return _convert_dict(args, value, meta, items, where)
    return _check_scalar(hint, value, meta, where)


def _convert_tuple(args: tuple[Any, ...], value: Any, meta: Mapping[str, Any],
                   items: Mapping[str, Any], where: str) -> tuple[Any, ...]:
    if not isinstance(value, (list, tuple)):
        raise _bad(where, value, "a list")
    if meta.get("nonempty") and not value:
        raise _bad(where, value, "a non-empty list")
    if len(args) == 2 and args[1] is Ellipsis:
        hints: tuple[Any, ...] = (args[0],) * len(value)
    elif args:
        if len(value) != len(args):
            raise _bad(where, value, f"a list of {len(args)} items")
        hints = args
    else:
        hints = (Any,) * len(value)
    return tuple(_convert(h, v, items, f"{where}[{i}]")
                 for i, (h, v) in enumerate(zip(hints, value, strict=True)))


def _convert_dict(args: tuple[Any, ...], value: Any, meta: Mapping[str, Any],
                  items: Mapping[str, Any], where: str) -> Mapping[Any, Any]:
    if not isinstance(value, Mapping):
        raise _bad(where, value, "a mapping")
    if meta.get("nonempty") and not value:
        raise _bad(where, value, "a non-empty mapping")
    if not args:
        return value
    key_hint, value_hint = args
    key_field = meta.get("key_field")
    out = {}
    for key, entry in value.items():
        at = f"{where}.{key}"
        key = _convert(key_hint, key, {}, f"{where}: key {key!r}")
        if key_field is not None and isinstance(entry, Mapping):
            if key_field in entry:
                raise ConfigError(f"{at}: unknown field(s) [{key_field!r}]; {key_field} is "
                                  "the entry's key")
            entry = {key_field: key, **entry}
        converted = _convert(value_hint, entry, items, at)
        if key_field is not None and getattr(converted, key_field) != key:
            raise ConfigError(f"{at}: {key_field} is {getattr(converted, key_field)!r}, "
                              f"expected the entry's key {key!r}")
        out[key] = converted
    return out


def _check_scalar(hint: Any, value: Any, meta: Mapping[str, Any], where: str) -> Any:
    if hint is bool:
        if not isinstance(value, bool):
            raise _bad(where, value, "true or false")
    elif hint in (int, float):
        raw, value = value, _number(hint, value, where)
        for key, sign, holds in (("ge", ">=", operator.ge), ("gt", ">", operator.gt),
                                 ("le", "<=", operator.le)):
            bound = meta.get(key)
            if bound is not None and not holds(value, bound):
                raise _bad(where, raw, f"{sign} {bound}")
    elif hint is str:
        if not isinstance(value, str):
            choices = meta.get("choices")
            raise _bad(where, value, "a string" if choices is None else f"one of {list(choices)}")
        if meta.get("nonempty") and not value:
            raise _bad(where, value, "a non-empty string")
        pattern = meta.get("pattern")
        if pattern is not None and not re.fullmatch(pattern, value):
            doc = meta.get("doc")
            raise _bad(where, value,
                       f"a string matching {pattern!r}" + (f" ({doc})" if doc else ""))
    elif isinstance(hint, type) and not isinstance(value, hint):
        raise _bad(where, value, f"a {hint.__name__}")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise _bad(where, value, f"one of {list(choices)}")
    return value


def _number(hint: type, value: Any, where: str) -> int | float:
    # numbers.Real / Integral admit numpy scalars; bool is an int but never a number here.
    if isinstance(value, bool) or not isinstance(value, Real):
        raise _bad(where, value, "an integer" if hint is int else "a number")
    if isinstance(value, Integral):
        return int(value) if hint is int else float(value)
    if not math.isfinite(value):
        raise _bad(where, value, "a finite number")
    if hint is float:
        return float(value)
    if not float(value).is_integer():
        raise _bad(where, value, "an integer")
    return int(float(value))


def is_kind(value: Any, kind: type) -> bool:
    """Whether ``value`` is a ``kind`` (int or float) as JSON and YAML give them."""
    # JSON has no int/float split (2.0 may come back as 2), bool is an int subclass, and
    # numpy scalars are Real / Integral without being float / int.
    if isinstance(value, bool):
        return False
    abstract = {float: Real, int: Integral}.get(kind, kind)
    return isinstance(value, abstract)
