"""What a setting is: a dataclass field whose metadata says its flag, help, checks and TOML key.

``ProcessOptions`` (settings/process.py) declares each of its settings with ``setting(...)``; the
command-line flags (settings/flags.py), the TOML loader (settings/loading.py), the template
(settings/template.py) and the one check of each value (``check_value``) all read that metadata.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mvhmr_logs.errors import ConfigError


@dataclass(frozen=True)
class Setting:
    """The metadata of one setting.

    ``flag``: the typer declarations (``("-o", "--out")``, ``("--flip-test/--no-flip-test",)``), empty
    for a setting only a config file sets; ``key``: its TOML key (default: the long flag's name with
    ``_`` for ``-``, else the field's name); ``choices``: the values allowed; ``minimum``: the least
    value allowed (numbers); ``bounds``: (low, high) inclusive; ``result``: whether it changes the
    tracks (recorded in ``ProcessOptions.config()``; a resume must agree on it); ``example``: a value
    the TOML template shows, commented out, for a setting whose default is None; ``words``: values
    allowed beside the type's own (``auto`` for a count), given on the command line as text."""

    help: str
    flag: tuple[str, ...] = ()
    key: str | None = None
    choices: tuple[str, ...] | None = None
    minimum: float | None = None
    bounds: tuple[float, float] | None = None
    unit: str = ""
    result: bool = True
    example: Any = None
    aliases: tuple[str, ...] = ()
    words: tuple[str, ...] = ()

    @property
    def long_flag(self) -> str | None:
        """``--out`` of ``("-o", "--out")``, ``--flip-test`` of ``--flip-test/--no-flip-test``."""
        longs = [f.split("/")[0] for f in self.flag if f.startswith("--")]
        return longs[0] if longs else None


class SettingError(ConfigError):
    """A setting's value is invalid: ``name`` is the field; the message names its flag (or key)."""

    def __init__(self, name: str, meta: Setting, problem: str) -> None:
        self.name, self.problem = name, problem
        super().__init__(f"{meta.long_flag or f'setting {toml_key(name, meta)!r}'} {problem}")


def setting(default: Any = None, help: str = "", **meta: Any) -> Any:
    """A dataclass field holding one setting (``Setting``'s fields as keywords)."""
    if "flag" in meta and isinstance(meta["flag"], str):
        meta["flag"] = (meta["flag"],)
    return field(default=default, metadata={"setting": Setting(help=help, **meta)})


def settings_of(cls: type) -> dict[str, Setting]:
    """Field name → ``Setting`` of each field of ``cls`` declared with ``setting``, in order."""
    return {f.name: f.metadata["setting"] for f in dataclasses.fields(cls) if "setting" in f.metadata}


def toml_key(name: str, meta: Setting) -> str:
    """The setting's key in a config file (``min_views``, ``start``, ``subject_height``)."""
    if meta.key is not None:
        return meta.key
    return meta.long_flag[2:].replace("-", "_") if meta.long_flag else name


def value_type(cls: type, name: str) -> tuple[type, bool]:
    """The type of field ``name`` of ``cls`` without ``None``, and whether None is allowed."""
    hint = typing.get_type_hints(cls)[name]
    args = typing.get_args(hint)
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        rest = [a for a in args if a is not type(None)]
        base = rest[0]
        return (typing.get_origin(base) or base), len(rest) < len(args)
    return (typing.get_origin(hint) or hint), False


def coerce(kind: type, value: Any, meta: Setting | None = None) -> Any:
    """A flag's or TOML value as the field holds it: paths as ``Path``, camera lists (a list, or
    one comma-separated string) as a tuple of names, the digits of a count that also takes words
    (``--max-people 3``) as its number. Other values are left for ``check_value``."""
    if value is None:
        return None
    if meta is not None and meta.words and kind is int and isinstance(value, str):
        text = value.strip().lower()
        return int(text) if text.isdigit() else text
    if kind is Path and isinstance(value, str | Path):
        return Path(value)
    if kind is tuple:
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        if isinstance(value, list | tuple):
            return tuple(str(v) for v in value)
    return value


def check_value(name: str, meta: Setting, kind: type, optional: bool, value: Any) -> None:
    """The one check of a setting's value: its type, then ``choices``, ``minimum`` and ``bounds``.
    Raises ``SettingError`` naming the setting's flag."""
    if value is None:
        if optional:
            return
        raise SettingError(name, meta, "must be given")
    if value in meta.words:
        return
    if kind is bool:
        if not isinstance(value, bool):
            raise SettingError(name, meta, f"must be true or false, got {value!r}")
        return
    if kind in (int, float):
        if isinstance(value, bool) or not isinstance(value, int if kind is int else int | float):
            what = "an integer" if kind is int else "a number"
            if meta.words:
                words = meta.words[0] if len(meta.words) == 1 else f"one of {', '.join(meta.words)}"
                what += f" or {words}"
            raise SettingError(name, meta, f"must be {what}, got {value!r}")
        if not math.isfinite(value):
            raise SettingError(name, meta, f"must be a finite number, got {value}")
    elif kind is str and not isinstance(value, str):
        raise SettingError(name, meta, f"must be a string, got {value!r}")
    elif kind is Path and not isinstance(value, Path):
        raise SettingError(name, meta, f"must be a path, got {value!r}")
    elif kind is tuple and not isinstance(value, tuple):
        raise SettingError(name, meta, f"must be a list of names, got {value!r}")
    if meta.choices is not None and value not in meta.choices:
        raise SettingError(name, meta, f"must be one of {', '.join(meta.choices)}, not {value!r}")
    if meta.minimum is not None and value < meta.minimum:
        raise SettingError(name, meta, f"must be at least {meta.minimum:g}, got {value}")
    if meta.bounds is not None and not meta.bounds[0] <= value <= meta.bounds[1]:
        low, high = meta.bounds
        raise SettingError(name, meta, f"is in {meta.unit or 'units'} ({low:g} to {high:g}), got {value}")
