"""Typed, composable configs: frozen dataclasses loaded from YAML, with strict keys.

An experiment is a small YAML override on a base config (CAT-K style):

.. code-block:: yaml

    # configs/stage2.yaml
    base: base.yaml            # resolved relative to this file (or a packaged config name)
    optim:
      lr: 1.0e-4
    data:
      prompt_mask_ratio: 0.5

and ``prosim train --config stage2.yaml optim.lr=3e-4 trainer.max_steps=100`` applies dotted
overrides last. An unknown or misspelt key, or a value of the wrong type, is a
:class:`prosim.errors.ConfigError` naming the key path and the file; nothing is silently accepted.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import os
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import yaml

from prosim.errors import ConfigError

T = TypeVar("T")
PACKAGED_CONFIGS = Path(__file__).resolve().parent / "configs"


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, key: str, source: str | None) -> Any:
    """Convert a YAML value to the annotated type ``tp`` or raise a ConfigError naming ``key``."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        others = [a for a in args if a is not type(None)]
        if len(others) == 1:  # ``X | None``: X's own error names the nested key
            return _coerce(value, others[0], key, source)
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key, source)
            except ConfigError as err:
                errors.append(err.message)
        raise ConfigError(
            f"{value!r} matches none of {[_type_name(a) for a in args]}", path=source, field=key
        )
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{value!r} is not one of {list(args)}", path=source, field=key)
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(
                f"expected a mapping for {_type_name(tp)}, got {type(value).__name__}", path=source, field=key
            )
        return from_dict(tp, value, source=source, prefix=key)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        if isinstance(value, tp):
            return value
        for member in tp:
            if value == member.value or (isinstance(value, str) and value.lower() == member.name.lower()):
                return member
        raise ConfigError(f"{value!r} is not one of {[m.value for m in tp]}", path=source, field=key)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"expected a list, got {type(value).__name__}", path=source, field=key)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"expected {len(args)} items, got {len(value)}", path=source, field=key)
            return tuple(
                _coerce(v, a, f"{key}[{i}]", source) for i, (v, a) in enumerate(zip(value, args, strict=True))
            )
        item = args[0] if args else Any
        out = [_coerce(v, item, f"{key}[{i}]", source) for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"expected a mapping, got {type(value).__name__}", path=source, field=key)
        return dict(value)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"expected true/false, got {value!r}", path=source, field=key)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"expected an integer, got {value!r}", path=source, field=key)
        return value
    if tp is float:
        if isinstance(value, str):  # YAML 1.1 reads "1e-4" (no dot) as a string
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"expected a number, got {value!r}", path=source, field=key)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"expected a string, got {value!r}", path=source, field=key)
        return value
    if tp is Path:
        return Path(value)
    return value


def from_dict(cls: type[T], data: Mapping[str, Any], source: str | None = None, prefix: str = "") -> T:
    """Build dataclass ``cls`` from ``data``; unknown keys and wrong types are errors."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        key = f"{prefix}.{unknown[0]}" if prefix else unknown[0]
        raise ConfigError(f"unknown key; valid keys here are {sorted(fields)}", path=source, field=key)
    kwargs = {
        name: _coerce(value, hints[name], f"{prefix}.{name}" if prefix else name, source)
        for name, value in data.items()
    }
    try:
        return cls(**kwargs)
    except TypeError as err:
        raise ConfigError(str(err), path=source, field=prefix or None) from None
    except ConfigError as err:  # a __post_init__ check: name the dotted key and the file
        raise ConfigError(
            err.message, path=err.path or source, field=_dotted(cls, prefix, err.field)
        ) from None


def _dotted(cls: type, prefix: str, name: str | None) -> str | None:
    """``name`` as raised by ``cls.__post_init__`` (bare, or ``Cls.name``) as the dotted key under ``prefix``."""
    if not prefix:
        return name
    if name is None:
        return prefix
    name = name.removeprefix(f"{cls.__name__}.")
    return name if name == prefix or name.startswith(f"{prefix}.") else f"{prefix}.{name}"


def check_ints(config: Any, names: Iterable[str], minimum: int = 1, prefix: str | None = None) -> None:
    """The shared range check of config ``__post_init__``s: each field in ``names`` must be an ``int`` (not a
    bool) ``>= minimum``, else :class:`ConfigError` naming ``prefix.name`` (``prefix`` defaults to the
    config's class name; ``""`` names the bare field)."""
    owner = type(config).__name__ if prefix is None else prefix
    for name in names:
        value = getattr(config, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            want = "a positive integer" if minimum == 1 else f"an integer >= {minimum}"
            raise ConfigError(f"expected {want}, got {value!r}", field=f"{owner}.{name}" if owner else name)


def is_finite_number(value: Any) -> bool:
    """True for an ``int`` or ``float`` (not a bool) that is finite."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def check_numbers(
    config: Any, positive: Iterable[str] = (), non_negative: Iterable[str] = (), prefix: str | None = None
) -> None:
    """The float counterpart of :func:`check_ints`: each field in ``positive`` must be a finite number > 0,
    each in ``non_negative`` one >= 0, else :class:`ConfigError` naming ``prefix.name`` (as in
    :func:`check_ints`)."""
    owner = type(config).__name__ if prefix is None else prefix
    for names, ok, want in (
        (positive, lambda v: v > 0, "a positive number"),
        (non_negative, lambda v: v >= 0, "a number >= 0"),
    ):
        for name in names:
            value = getattr(config, name)
            if not (is_finite_number(value) and ok(value)):
                raise ConfigError(
                    f"expected {want}, got {value!r}", field=f"{owner}.{name}" if owner else name
                )


def to_dict(config: Any) -> dict[str, Any]:
    """Plain-YAML-friendly dict of a config dataclass (enums by value, tuples as lists)."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, enum.Enum):
            return v.value
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, Path):
            return str(v)
        return v

    return plain(config)


def _deep_merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = _deep_merge(dict(out[k]), v)
        else:
            out[k] = v
    return out


def resolve_config_path(name: str | os.PathLike[str], relative_to: Path | None = None) -> Path:
    """A config file path: as given, relative to ``relative_to``, or a packaged config name."""
    p = Path(name)
    candidates = [p]
    if relative_to is not None and not p.is_absolute():
        candidates.insert(0, relative_to / p)
    candidates += [PACKAGED_CONFIGS / p, PACKAGED_CONFIGS / f"{p}.yaml"]
    for c in candidates:
        if c.is_file():
            return c
    raise ConfigError(f"config file not found (looked in {[str(c) for c in candidates]})", path=str(name))


def load_yaml_tree(path: str | os.PathLike[str], _seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """Read a YAML config and its ``base:`` chain, merged (the override wins)."""
    file = resolve_config_path(path)
    if file.resolve() in _seen:
        raise ConfigError("config inherits from itself", path=str(file))
    try:
        data = yaml.safe_load(file.read_text()) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"invalid YAML: {err}", path=str(file)) from None
    if not isinstance(data, dict):
        raise ConfigError("expected a mapping at the top level", path=str(file))
    base = data.pop("base", None)
    if base is None:
        return data
    base_file = resolve_config_path(base, relative_to=file.parent)
    return _deep_merge(load_yaml_tree(base_file, _seen + (file.resolve(),)), data)


def parse_overrides(overrides: Sequence[str]) -> dict[str, Any]:
    """``["optim.lr=1e-4", "trainer.devices=2"]`` -> nested dict; values parsed as YAML scalars."""
    out: dict[str, Any] = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not key=value")
        key, _, raw = item.partition("=")
        try:
            value = yaml.safe_load(raw) if raw != "" else ""
        except yaml.YAMLError:
            value = raw
        node = out
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {item!r} conflicts with another override")
        node[parts[-1]] = value
    return out


def load_config(cls: type[T], path: str | os.PathLike[str] | None = None, overrides: Sequence[str] = ()) -> T:
    """Load ``cls`` from a YAML file (with ``base:`` inheritance) plus dotted ``overrides``."""
    data: dict[str, Any] = {}
    source = None
    if path is not None:
        data = load_yaml_tree(path)
        source = str(resolve_config_path(path))
    if overrides:
        data = _deep_merge(data, parse_overrides(overrides))
        source = source or "command line"
    return from_dict(cls, data, source=source)
