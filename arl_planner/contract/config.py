"""Typed configuration: YAML files in ``msg_configs/`` loaded into frozen dataclasses.

The YAML files are the single source of every default; the dataclasses only describe types and
ranges. Loading refuses unknown fields, missing fields, wrong types and out-of-range values with
an error that names the file, the field, the bad value and what was expected.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import types
import typing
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


def field(*, doc: str, ge: float | None = None, le: float | None = None,
          gt: float | None = None, choices: tuple[Any, ...] | None = None) -> Any:
    """Declare a dataclass field with its documentation and allowed range or choices."""
    meta = {"doc": doc, "ge": ge, "le": le, "gt": gt, "choices": choices}
    return dataclasses.field(metadata=meta)


def from_dict(cls: type[T], data: Any, where: str) -> T:
    """Build dataclass ``cls`` from plain ``data``, validating every field.

    Args:
        cls: A dataclass whose fields were declared with :func:`field` (or nested dataclasses).
        data: The mapping read from YAML.
        where: Human-readable location for error messages, e.g. ``"s1.yaml: traffic"``.

    Raises:
        ConfigError: On unknown, missing, mistyped or out-of-range fields.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {unknown}; allowed: {sorted(fields)}")
    missing = sorted(set(fields) - set(data))
    if missing:
        raise ConfigError(f"{where}: missing field(s) {missing}")
    hints = typing.get_type_hints(cls)
    values = {name: _convert(hints[name], data[name], f, f"{where}.{name}")
              for name, f in fields.items()}
    return cls(**values)


def _convert(hint: Any, value: Any, f: dataclasses.Field[Any], where: str) -> Any:
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return from_dict(hint, value, where)
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        errors = []
        for option in typing.get_args(hint):
            try:
                return _convert(option, value, f, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(" / ".join(errors))
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        (item,) = typing.get_args(hint)[:1]
        return tuple(_convert(item, v, f, f"{where}[{i}]") for i, v in enumerate(value))
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if value not in allowed:
            raise ConfigError(f"{where}: got {value!r}, expected one of {list(allowed)}")
        return value
    return _check_scalar(hint, value, f, where)


def _check_scalar(hint: Any, value: Any, f: dataclasses.Field[Any], where: str) -> Any:
    meta = f.metadata
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: got {value!r}, expected true or false")
        return value
    if hint in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: got {value!r}, expected a number")
        if hint is int and not float(value).is_integer():
            raise ConfigError(f"{where}: got {value!r}, expected an integer")
        value = hint(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where}: got {value!r}, expected a finite number")
        for key, sign, holds in (("ge", ">=", operator.ge), ("gt", ">", operator.gt),
                                 ("le", "<=", operator.le)):
            bound = meta.get(key)
            if bound is not None and not holds(value, bound):
                raise ConfigError(f"{where}: got {value!r}, expected {sign} {bound}")
    elif hint is str and not isinstance(value, str):
        raise ConfigError(f"{where}: got {value!r}, expected a string")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{where}: got {value!r}, expected one of {list(choices)}")
    return value


def is_kind(value: Any, kind: type) -> bool:
    """Whether ``value`` is a ``kind`` (int or float) as JSON and YAML give them."""
    # JSON has no int/float split (2.0 may come back as 2), bool is an int subclass, and
    # numpy scalars are Real / Integral without being float / int.
    if isinstance(value, bool):
        return False
    abstract = {float: Real, int: Integral}.get(kind, kind)
    return isinstance(value, abstract)
