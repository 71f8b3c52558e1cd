"""A run's settings from defaults ← an optional TOML file ← flags (flags win), in one function."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mvhmr_logs.errors import ConfigError
from mvhmr_logs.settings.fields import SettingError, settings_of, toml_key
from mvhmr_logs.settings.process import ProcessOptions


def file_keys() -> dict[str, str]:
    """TOML key → field name: each setting's key (``min_views``, ``start``), its flag's spelling
    with ``-`` (``min-views``) and its aliases (``start_s``, ``output``)."""
    keys: dict[str, str] = {}
    for name, meta in settings_of(ProcessOptions).items():
        key = toml_key(name, meta)
        for spelling in (key, key.replace("_", "-"), name, *meta.aliases):
            keys[spelling] = name
    return keys


def read_toml(path: Path) -> dict[str, Any]:
    """The TOML file at ``path``; a missing, unreadable or malformed file is a one-line ConfigError."""
    try:
        return tomllib.loads(Path(path).read_text())
    except FileNotFoundError as error:
        raise ConfigError(f"config file not found: {path}") from error
    except tomllib.TOMLDecodeError as error:
        raise ConfigError(f"{path}: not valid TOML ({error})") from error
    except UnicodeDecodeError as error:
        raise ConfigError(f"{path}: not TOML text (byte {error.start} is not UTF-8)") from None
    except OSError as error:
        raise ConfigError(f"{path}: cannot be read ({error.strerror or error})") from None


def file_settings(path: Path) -> dict[str, Any]:
    """Field name → value of each setting in the config file ``path``: keys at the top level or
    under ``[process]``, the TTA settings under ``[tta]`` (and ``[tta.weights]``) as ``tta``."""
    data = read_toml(path)
    tta = data.pop("tta", None)
    process = data.pop("process", {})
    if not isinstance(process, Mapping):
        raise ConfigError(f"{path}: [process] must be a table of settings")
    known = file_keys()
    values: dict[str, Any] = {}
    for key, value in [*data.items(), *process.items()]:
        if key not in known:
            raise ConfigError(f"{path}: unknown setting {key!r} (mvhmr-logs config --dump lists them)")
        if known[key] in values:
            raise ConfigError(f"{path}: {key!r} is set twice")
        values[known[key]] = value
    if tta is not None:
        if not isinstance(tta, Mapping):
            raise ConfigError(f"{path}: [tta] must be a table")
        # an empty table (the template's [tta.weights], all commented out) sets nothing
        values["tta"] = {k: v for k, v in tta.items() if not (isinstance(v, Mapping) and not v)}
    return values


ConfigFiles = Path | str | Sequence[Path | str] | None


def load_options(
    input_path: Path | str, flags: Mapping[str, Any], config_file: ConfigFiles = None
) -> ProcessOptions:
    """Defaults ← ``config_file`` (``file_settings``; several: each in turn, later ones win, their
    ``[tta]`` tables merged key by key) ← ``flags`` (field name → value; None: not given), checked once
    (``ProcessOptions``). A bad value from a file names the file, flag and key."""
    if config_file is None:
        files: Sequence[Path | str] = []
    else:
        files = [config_file] if isinstance(config_file, str | Path) else config_file
    values: dict[str, Any] = {}
    origin: dict[str, Path] = {}  # field name → the file its value came from
    for file in map(Path, files):
        for name, value in file_settings(file).items():
            values[name] = merged_tables(values[name], value) if name == "tta" and name in values else value
            origin[name] = file
    if files:
        values["config_file"] = Path(files[-1])
    unknown = set(flags) - set(settings_of(ProcessOptions))
    if unknown:  # a caller's mistake, not a user's
        raise TypeError(f"not settings of ProcessOptions: {', '.join(sorted(unknown))}")
    for name, value in flags.items():
        if value is not None:
            values[name] = value
            origin.pop(name, None)
    try:
        return ProcessOptions(input=Path(input_path), **values)
    except SettingError as error:
        if error.name not in origin:
            raise
        key = toml_key(error.name, settings_of(ProcessOptions)[error.name])
        raise ConfigError(f"{origin[error.name]}: {error} (key {key!r})") from None


def merged_tables(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``, tables merged key by key (``[tta.weights]``)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merged_tables(out[key], value)
        else:
            out[key] = value
    return out
