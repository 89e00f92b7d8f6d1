"""One configuration file for every parameter of the system.

Each service declares its parameters as a frozen dataclass whose fields are made with
:func:`param` (default, allowed range, one line of justification).  The sections are
registered with :func:`section` under the name they have in the YAML file
(``services/common/a3cqp.yaml``).  :func:`load_config` reads the file (or the one named by
``--config`` / ``A3CQP_CONFIG``), overlays it on the defaults and validates every value:
a bad value raises :class:`ConfigError` naming the field and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import yaml

DEFAULT_CONFIG_PATH = Path(__file__).with_name("a3cqp.yaml")
CONFIG_ENV_VAR = "A3CQP_CONFIG"

_SECTIONS: dict[str, type] = {}


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


def param(default: Any, lo: float | None = None, hi: float | None = None, doc: str = "",
          choices: tuple | None = None, length: int | tuple[int, ...] | None = None) -> Any:
    """A configuration field with its allowed range (inclusive) or its allowed choices.

    A list keeps the length of its default (7 joints, 6 axes, a [lo, hi] range) unless ``length``
    says which lengths it may have (an empty default: any)."""
    if length is None and isinstance(default, list) and default:
        length = len(default)
    meta = {"lo": lo, "hi": hi, "doc": doc, "choices": choices,
            "length": (length,) if isinstance(length, int) else length}
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def section(name: str):
    """Register a frozen dataclass as the configuration section ``name``."""

    def register(cls):
        cls = dataclasses.dataclass(frozen=True)(cls) if not dataclasses.is_dataclass(cls) else cls
        _SECTIONS[name] = cls
        cls.section_name = name
        return cls

    return register


def _check_scalar(path: str, value: Any, typ: type, meta: dict) -> Any:
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{path}: expected true/false, got {value!r}")
        return value
    if typ in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: expected a number, got {value!r}")
        if typ is int and not float(value).is_integer():
            raise ConfigError(f"{path}: expected an integer, got {value!r}")
        try:
            value = typ(value)
        except OverflowError:
            raise ConfigError(f"{path}: must be finite, got {value!r}") from None
        if not math.isfinite(value):
            raise ConfigError(f"{path}: must be finite, got {value!r}")
        lo, hi = meta.get("lo"), meta.get("hi")
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ConfigError(f"{path}: {value!r} is out of the allowed range [{lo}, {hi}]")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{path}: expected a string, got {value!r}")
        choices = meta.get("choices")
        if choices and value not in choices:
            raise ConfigError(f"{path}: {value!r} is not one of {list(choices)}")
        return value
    raise ConfigError(f"{path}: unsupported type {typ}")


def _check_value(path: str, value: Any, typ: Any, meta: dict) -> Any:
    origin = get_origin(typ)
    if origin in (list, tuple):
        (item_type, *_rest) = get_args(typ) or (float,)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path}: expected a list, got {value!r}")
        items = [_check_scalar(f"{path}[{i}]", v, item_type, meta) for i, v in enumerate(value)]
        lengths = meta.get("length")
        if lengths is not None and len(items) not in lengths:
            expected = " or ".join(str(n) for n in lengths)
            raise ConfigError(f"{path}: expected a list of {expected} values, got {len(items)}")
        return tuple(items)
    return _check_scalar(path, value, typ, meta)


def build_section(cls: type, values: dict | None, prefix: str) -> Any:
    """Build the dataclass ``cls`` from ``values`` (a partial dict), validating each field."""
    if values is not None and not isinstance(values, dict):
        raise ConfigError(f"{prefix}: expected a mapping of fields, got {values!r}")
    values = dict(values or {})
    hints = get_type_hints(cls)
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(known), key=str)
    if unknown:
        raise ConfigError(f"{prefix}: unknown field(s) {unknown}; known: {sorted(known)}")
    kwargs = {}
    for name, fld in known.items():
        path = f"{prefix}.{name}"
        typ = hints[name]
        if dataclasses.is_dataclass(typ):
            kwargs[name] = build_section(typ, values.get(name), path)
            continue
        if name in values:
            kwargs[name] = _check_value(path, values[name], typ, dict(fld.metadata))
        else:
            default = fld.default if fld.default is not dataclasses.MISSING else fld.default_factory()
            kwargs[name] = _check_value(path, default, typ, dict(fld.metadata))
    return cls(**kwargs)


@dataclasses.dataclass(frozen=True)
class Config:
    """All sections, by name: ``cfg.sim``, ``cfg.controller``, …"""

    sections: dict
    source: str

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name == "sections":  # unpickling (another process) asks before __init__
            raise AttributeError(name)
        try:
            return self.sections[name]
        except KeyError:
            raise AttributeError(name) from None


SECTION_MODULES_GROUP = "a3cqp.config_sections"
"""The entry-point group (pyproject.toml) naming every module that declares a section: the packages
above register themselves, so this layer names none of them."""


def _register_known_sections() -> None:
    """Import every module that declares a section, so that all of them are validated."""
    import importlib
    from importlib.metadata import entry_points

    from services.common import settings  # noqa: F401 - this layer's own sections

    modules = entry_points(group=SECTION_MODULES_GROUP)
    if not modules:
        raise ConfigError(f"no configuration sections are registered (entry points "
                          f"{SECTION_MODULES_GROUP!r}): install the package (deploy/install.sh)")
    for module in modules:
        importlib.import_module(module.value)


def load_config(path: str | os.PathLike | None = None, overrides: dict | None = None) -> Config:
    """Read and validate the configuration.

    ``path`` defaults to ``$A3CQP_CONFIG`` or the shipped ``a3cqp.yaml``.  ``overrides`` is a
    nested dict applied on top (used by tests and command-line flags).
    """
    _register_known_sections()
    path = Path(path or os.environ.get(CONFIG_ENV_VAR) or DEFAULT_CONFIG_PATH)
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError:
        raise ConfigError(f"config file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"config file {path} cannot be read: {exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {exc}") from None
    if not isinstance(raw, dict):
        raise ConfigError(f"config file {path}: the top level must be a mapping of sections")
    raw = _merge(raw, overrides or {})
    unknown = sorted(set(raw) - set(_SECTIONS), key=str)
    if unknown:
        raise ConfigError(f"{path}: unknown section(s) {unknown}; known: {sorted(_SECTIONS)}")
    sections = {}
    for name, cls in _SECTIONS.items():
        values = raw.get(name)
        if values is not None and not isinstance(values, dict):
            raise ConfigError(f"{name}: expected a mapping of fields, got {values!r}")
        sections[name] = build_section(cls, values, name)
    return Config(sections=sections, source=str(path))


def _merge(base: dict, extra: dict) -> dict:
    out = dict(base)
    for key, value in extra.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out
